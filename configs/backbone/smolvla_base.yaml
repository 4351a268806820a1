# @package recipe.backbone
# The published SmolVLA checkpoint (downloaded by LeRobot from the hub; needs a network once).
path: lerobot/smolvla_base
vlm_model_name: HuggingFaceTB/SmolVLM2-500M-Video-Instruct
load_vlm_weights: true
num_vlm_layers: 16
image_size: [512, 512]
