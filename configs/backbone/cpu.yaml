# @package recipe.backbone
# The CPU reproduction's SmolVLA: 64 image tokens per camera and a VLM pretrained to point at named
# fuse_sim objects (the stand-in for a real VLM's image-text pretraining), written by
# `lerobot-fuse make-tiny-backbone outputs/cpu_backbone --size cpu --grounding-steps 1200` (its
# features: both fuse_sim cameras and the 7-D state). `experiment=pretrain_grounded` finetunes it.
path: outputs/cpu_backbone
vlm_model_name: ${.path}/vlm
load_vlm_weights: false
num_vlm_layers: 4
image_size: [64, 64]
