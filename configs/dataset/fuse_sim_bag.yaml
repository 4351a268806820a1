# Multisensory fuse_sim demonstrations of the bag task:
#   lerobot-fuse sim record --task bag --episodes 200 --out outputs/data/fuse_sim_bag
repo_id: fuse_sim/bag
root: outputs/data/fuse_sim_bag
