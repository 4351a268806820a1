# Plain SmolVLA (`--policy.type=smolvla`) built from an architecture (no pretrained weights): the
# vision-only pretraining that stands in for large-scale pretraining. `recipe.backbone.vlm_model_name`
# names the VLM (a hub id, or the `vlm/` folder of `lerobot-fuse make-tiny-backbone OUT`).
type: smolvla
vlm_model_name: ${recipe.backbone.vlm_model_name}
load_vlm_weights: ${recipe.backbone.load_vlm_weights}
num_vlm_layers: ${recipe.backbone.num_vlm_layers}
resize_imgs_with_padding: ${recipe.backbone.image_size}
# Pretraining trains the whole VLM, not only the action expert (SmolVLA's finetuning default), camera
# encoder included: SmolVLA freezes it by default, right for a pretrained SigLIP, but here it would keep
# a random (tiny) or simulator-grounded (cpu) vision tower from ever adapting to the demonstrations.
train_expert_only: false
freeze_vision_encoder: false
push_to_hub: false
chunk_size: 4
n_action_steps: 4
optimizer_lr: 3.0e-4
optimizer_weight_decay: 0.01
optimizer_grad_clip_norm: 1.0
scheduler_warmup_steps: 2000
scheduler_decay_steps: ${steps}
