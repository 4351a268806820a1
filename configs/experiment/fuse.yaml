# @package _global_
# FuSe: finetune the pretrained backbone on multisensory fuse_sim demonstrations of every task
# (tabletop, bag, buttons, compositional) with both auxiliary losses. The paper's main model.
defaults:
  - override /dataset: fuse_sim
policy:
  audio_sample_rate: 8000
