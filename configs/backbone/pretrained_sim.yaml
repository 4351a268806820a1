# @package recipe.backbone
# The SmolVLA pretrained on vision-only fuse_sim demonstrations by `experiment=pretrain_backbone`
# (its last checkpoint), as `lerobot-fuse reproduce` trains it; set `recipe.backbone.path=...` to move it.
path: outputs/train/pretrain_backbone/checkpoints/last/pretrained_model
vlm_model_name: outputs/tiny_backbone/vlm
load_vlm_weights: false
num_vlm_layers: 4
image_size: [64, 64]
