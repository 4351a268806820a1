# @package _global_
# Stand-in for large vision-only pretraining: plain SmolVLA, built from the backbone's architecture
# (random weights unless recipe.backbone.load_vlm_weights), trained on vision-only demonstrations.
defaults:
  - override /dataset: fuse_sim_vision
  - override /policy: smolvla
  - override /sensors: none
  - override /model_size: none
