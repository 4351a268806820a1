# @package _global_
# Ablation: the generative loss only (lambda = 0).
defaults:
  - override /dataset: fuse_sim
policy:
  lambda_: 0.0
  audio_sample_rate: 8000
