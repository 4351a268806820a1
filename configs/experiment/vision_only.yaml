# @package _global_
# Baseline: finetune the same pretrained backbone on the same demonstrations with cameras and state
# only (plain SmolVLA from its checkpoint, no tactile, no audio, no auxiliary losses).
defaults:
  - override /dataset: fuse_sim
  - override /policy: smolvla_finetune
  - override /sensors: none
  - override /model_size: none
