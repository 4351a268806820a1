# FuSe's encoders and heads at the `tiny` model size with the VLM frozen and chunks of 4: the FuSe flags of
# every bag run in docs/reproduce.md (B1-B71). Sourced by examples/dagger_bag.sh and examples/bag_match.sh.
BAG_FUSE_FLAGS=(
    --policy.train_vlm=false --policy.chunk_size=4 --policy.n_action_steps=4 --policy.optimizer_lr=1e-3
    --policy.scheduler_warmup_steps=100 --policy.optimizer_weight_decay=0.01
    --policy.optimizer_grad_clip_norm=1.0
    '--policy.tactile_keys=["observation.tactile.left","observation.tactile.right"]'
    --policy.tactile_encoder=vit_tiny_patch16_224 --policy.tactile_size=32 --policy.tactile_encoder_width=32
    --policy.tactile_encoder_depth=1 --policy.audio_sample_rate=8000 --policy.audio_n_fft=256
    --policy.audio_n_mels=32 --policy.audio_frames=32 '--policy.audio_encoder_layers=[1,1,1,1]'
    '--policy.audio_encoder_channels=[16,16,32,32]' --policy.audio_encoder_groups=4 --policy.audio_tokens=4
    --policy.num_readout_tokens=4 --policy.pooling_heads=4 --policy.contrastive_dim=16
    --policy.generative_width=32 --policy.generative_heads=2 --policy.generative_layers=1
    --policy.max_description_length=24
)
