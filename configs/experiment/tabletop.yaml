# @package _global_
# FuSe on the tabletop task alone (fuse_sim demonstrations of tabletop).
defaults:
  - override /dataset: fuse_sim_tabletop
policy:
  audio_sample_rate: 8000
