# Multisensory fuse_sim demonstrations of the buttons task:
#   lerobot-fuse sim record --task buttons --episodes 200 --out outputs/data/fuse_sim_buttons
repo_id: fuse_sim/buttons
root: outputs/data/fuse_sim_buttons
