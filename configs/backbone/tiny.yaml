# @package recipe.backbone
# A random tiny SmolVLA that trains on a CPU, written by `lerobot-fuse make-tiny-backbone outputs/tiny_backbone`.
# `path` is its checkpoint (FuSe's backbone_path); `vlm_model_name` its VLM folder (plain smolvla).
path: outputs/tiny_backbone
vlm_model_name: ${.path}/vlm
load_vlm_weights: false
num_vlm_layers: 4
image_size: [64, 64]
