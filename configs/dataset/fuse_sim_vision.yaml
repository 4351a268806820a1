# Vision-only fuse_sim demonstrations (cameras, state, action, task) for backbone pretraining, as
# `lerobot-fuse reproduce` writes them (stage `pretrain`), or `lerobot-fuse sim record --vision-only`.
repo_id: fuse_sim/vision
root: outputs/data/fuse_sim_vision
