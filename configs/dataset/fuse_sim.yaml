# Multisensory fuse_sim demonstrations of every task (tabletop, bag, buttons, compositional), as
# `lerobot-fuse reproduce` writes them (stage `record_multisensory`), or make your own with
# `lerobot-fuse sim record --task T --episodes N --out ROOT`.
repo_id: fuse_sim/multisensory
root: outputs/data/fuse_sim_multisensory
