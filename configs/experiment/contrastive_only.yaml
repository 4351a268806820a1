# @package _global_
# Ablation: the contrastive loss only (beta = 0).
defaults:
  - override /dataset: fuse_sim
policy:
  beta: 0.0
  audio_sample_rate: 8000
