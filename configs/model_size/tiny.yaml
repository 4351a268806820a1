# @package policy
# Tiny FuSe encoders and heads (a training step in well under a second on a CPU), matched to
# fuse_sim's defaults (32x32 tactile images, 8 kHz audio). Only for `policy=fuse`.
tactile_encoder: vit_tiny_patch16_224
tactile_size: 32
tactile_encoder_width: 32
tactile_encoder_depth: 1
audio_sample_rate: 8000
audio_n_fft: 256
audio_n_mels: 32
audio_frames: 32
audio_encoder_layers: [1, 1, 1, 1]
audio_encoder_channels: [16, 16, 32, 32]
audio_encoder_groups: 4
audio_tokens: 4
num_readout_tokens: 4
pooling_heads: 4
contrastive_dim: 16
generative_width: 32
generative_heads: 2
generative_layers: 1
max_description_length: 24
# The multi_task_dit backbone's fusion transformer (ignored by the other backbones).
fusion_width: 32
fusion_layers: 2
fusion_heads: 2
