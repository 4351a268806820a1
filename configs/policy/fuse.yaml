# FuSe (`--policy.type=fuse`) with the paper's finetuning defaults. Every field is documented in
# src/lerobot_fuse/policy/configuration_fuse.py.
type: fuse
backbone_path: ${recipe.backbone.path}
load_backbone_weights: true
push_to_hub: false
# Observation window: LeRobot gives one history list for every key; FuSe reads the current frame.
chunk_size: 4
n_action_steps: 4
# Only the text encoder is frozen in the paper (the VLM's vision tower stays SmolVLA's default).
train_vlm: true
# L = L_BC + beta * L_gen + lambda * L_contrast
beta: 1.0
lambda_: 1.0
generative_combinations_per_step: 7
sample_instructions: true
rephrase_prob: 0.5
# AdamW (weight decay 0.01, grad clip 1.0), cosine schedule with 2k warmup to peak lr 3e-4.
optimizer_lr: 3.0e-4
optimizer_weight_decay: 0.01
optimizer_grad_clip_norm: 1.0
scheduler_warmup_steps: 2000
scheduler_decay_steps: ${steps}
