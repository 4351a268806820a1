# Vision-only finetuning: continue training the pretrained SmolVLA backbone (`--policy.path`) on the
# new data, cameras and state only (the baseline FuSe is compared against). The checkpoint's own config
# supplies the architecture and input features; tactile and audio keys of the data set are unused.
path: ${recipe.backbone.path}
push_to_hub: false
optimizer_lr: 3.0e-4
optimizer_weight_decay: 0.01
optimizer_grad_clip_norm: 1.0
scheduler_warmup_steps: 2000
scheduler_decay_steps: ${steps}
