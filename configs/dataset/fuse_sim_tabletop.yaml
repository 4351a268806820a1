# Multisensory fuse_sim demonstrations of the tabletop task:
#   lerobot-fuse sim record --task tabletop --episodes 200 --out outputs/data/fuse_sim_tabletop
repo_id: fuse_sim/tabletop
root: outputs/data/fuse_sim_tabletop
