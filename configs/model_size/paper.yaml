# @package policy
# The paper's encoder and head sizes (FuseConfig defaults): ViT-S/16 tactile encoder at 224x224,
# ResNet-26 v2 audio encoder with 16 tokens, 24 language readouts, 512-d contrastive embeddings.
tactile_encoder: vit_small_patch16_224
tactile_size: 224
audio_tokens: 16
num_readout_tokens: 24
contrastive_dim: 512
