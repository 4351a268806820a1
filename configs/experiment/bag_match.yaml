# @package _global_
# FuSe on the bag with the generative head's touch-command match as an action token (docs/reproduce.md
# B67-B70: 52.5% of 400 new scenes against vision-only's 30%), from a SmolVLA backbone (`backbone=cpu`,
# random weights) with its VLM frozen: the first of `reproduce --scale small`'s two FuSe stages.
defaults:
  - override /dataset: fuse_sim_bag
  - override /model_size: tiny
policy:
  train_vlm: false
  match_token: true
  match_source: generative
  audio_sample_rate: 8000
  optimizer_lr: 1.0e-3
  scheduler_warmup_steps: 100
