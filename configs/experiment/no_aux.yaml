# @package _global_
# Ablation: FuSe's encoders and instruction sampling, without either auxiliary loss (beta = lambda = 0).
defaults:
  - override /dataset: fuse_sim
policy:
  beta: 0.0
  lambda_: 0.0
  audio_sample_rate: 8000
