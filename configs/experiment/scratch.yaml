# @package _global_
# Baseline: FuSe's architecture and losses, backbone randomly initialised (no vision-only pretraining).
defaults:
  - override /dataset: fuse_sim
policy:
  load_backbone_weights: false
  audio_sample_rate: 8000
