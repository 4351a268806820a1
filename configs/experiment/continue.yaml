# @package _global_
# Train a checkpoint further (`recipe.backbone.path`, any policy type) with a fresh learning-rate schedule;
# the checkpoint's own config keeps its architecture, sensors and losses. The second stage of each of
# `reproduce --scale small`'s bag policies (docs/reproduce.md B68: 2000 steps, then 2000 more this way).
defaults:
  - override /policy: smolvla_finetune
  - override /sensors: none
  - override /model_size: none
