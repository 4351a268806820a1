# @package _global_
# Stand-in for large vision-only pretraining, from a grounded backbone (`make-tiny-backbone --size cpu
# --grounding-steps N`, whose VLM already points at named objects): plain SmolVLA finetuned from that
# checkpoint (`--policy.path`, float32 weights and SmolVLA's processors) on vision-only demonstrations,
# with the VLM frozen as in SmolVLA's own finetuning, so the action expert learns to read it.
defaults:
  - override /dataset: fuse_sim_vision
  - override /policy: smolvla_finetune
  - override /sensors: none
  - override /model_size: none

policy:
  vlm_model_name: ${recipe.backbone.vlm_model_name}
  train_expert_only: true
  freeze_vision_encoder: true
