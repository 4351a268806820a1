# @package _global_
# FuSe on the bag task alone (fuse_sim demonstrations of bag).
defaults:
  - override /dataset: fuse_sim_bag
policy:
  audio_sample_rate: 8000
# The bag hides the objects from both cameras: touch and sound carry the task (the paper's Fig. 4).
