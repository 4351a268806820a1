"""LeRobot's Multi-Task DiT as a FuSe backbone: CLIP tokens, a small fusion transformer, LeRobot's own DiT.

`MultiTaskDiTPolicy` has no token sequence to join: its `ObservationEncoder` concatenates the state, the
CLIP CLS feature of each camera and a CLIP text vector into one conditioning vector, which a diffusion
transformer over the action chunk reads through adaLN modulation. The adapter keeps LeRobot's modules
(`ObservationEncoder`, `DiffusionTransformer`, the diffusion or flow-matching objective, under their own
checkpoint keys) and adds one new module, owned by the adapter, that plays the VLM trunk's role:

- the camera CLS features, the text vector and the state each become a one-token group of width
  ``fusion_width`` (`Observation`); FuSe's tactile, audio and readout tokens join them (`Backbone.prefix`);
- `FusionTransformer` (``fusion_layers`` pre-LN layers) runs over that prefix with `attention.py`'s mask,
  so sensors are maskable per sample and readouts are read by nobody (`run_prefix`: the auxiliary passes
  are `Backbone.encode_segments` calls on a sequence of a few dozen tokens);
- the action pass pools the fusion transformer's outputs (`readouts.AttentionPooling`) and appends the
  pooled vector to LeRobot's own conditioning vector; LeRobot's DiT, built with a conditioning input
  ``fusion_width`` wider, and its objective do the rest. The new input columns of the DiT's adaLN layers
  start at zero (`checkpoint_state_dict`), so at initialisation FuSe reproduces the bare policy.

LeRobot's classes express a tiny model through their config (any DiT width and depth, any local CLIP
folder), so nothing here subclasses them. Only one observation step is supported (the checkpoint's
``n_obs_steps`` must be 1; FuSe's own history is `n_obs_steps` of its config).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import einops
import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs import PreTrainedConfig
from lerobot.policies.multi_task_dit.configuration_multi_task_dit import MultiTaskDiTConfig
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE
from torch import Tensor, nn

from lerobot_fuse.attention import Role, TokenGroup, concat_groups, position_ids, prefix_attention
from lerobot_fuse.backbones.base import Backbone, Observation, resolve_checkpoint_dir
from lerobot_fuse.readouts import AttentionPooling

CLIP_SUBDIR = "clip"  # LeRobot's config requires "clip" in the encoders' names
# Keys of the DiT layers that read the conditioning vector: (6 * hidden, timestep_dim + conditioning_dim).
ADALN_WEIGHT = "noise_predictor.transformer_blocks.{}.adaLN_modulation.1.weight"


def _resolve_clip(name: str, checkpoint_dir: Path) -> str:
    """A CLIP folder named relative to the checkpoint (tiny checkpoints) as an absolute path."""
    local = checkpoint_dir / name
    return str(local.resolve()) if not Path(name).is_absolute() and local.is_dir() else name


def freeze_clip_vision(encoder: nn.Module) -> None:
    """Freezes the CLIP vision encoder(s) of LeRobot's `ObservationEncoder` (shared, or one per camera)."""
    for module in (encoder.vision_encoder, encoder.vision_encoders):
        if module is not None:
            module.requires_grad_(False)


def load_multi_task_dit_config(backbone_path: str, fuse_config) -> tuple[MultiTaskDiTConfig, Path]:
    """The backbone's Multi-Task DiT config with FuSe's features and action settings applied."""
    checkpoint_dir = resolve_checkpoint_dir(backbone_path)
    base = PreTrainedConfig.from_pretrained(checkpoint_dir)
    if not isinstance(base, MultiTaskDiTConfig):
        raise ValueError(
            f"backbone_path '{backbone_path}': expected a Multi-Task DiT checkpoint (type 'multi_task_dit'), "
            f"found '{base.type}'"
        )
    if base.n_obs_steps != 1:
        raise ValueError(
            f"backbone_path '{backbone_path}': the multi_task_dit adapter supports checkpoints of one "
            f"observation step (n_obs_steps=1), found n_obs_steps={base.n_obs_steps}"
        )
    values = {f.name: getattr(base, f.name) for f in dataclasses.fields(base) if f.init}
    values.update(
        vision_encoder_name=_resolve_clip(base.vision_encoder_name, checkpoint_dir),
        text_encoder_name=_resolve_clip(base.text_encoder_name, checkpoint_dir),
        input_features=dict(fuse_config.input_features),
        output_features=dict(fuse_config.output_features),
        horizon=fuse_config.chunk_size,
        n_action_steps=fuse_config.n_action_steps,
        drop_n_last_frames=None,
        num_inference_steps=fuse_config.num_denoising_steps,
        num_integration_steps=fuse_config.num_denoising_steps,
        tokenizer_max_length=fuse_config.tokenizer_max_length,
        device=fuse_config.device,
        push_to_hub=False,
    )
    return MultiTaskDiTConfig(**values), checkpoint_dir


class LeRobotMultiTaskDiT(nn.Module):
    """LeRobot's modules of `MultiTaskDiTPolicy` under its attribute names, so checkpoint keys match.

    Built as `MultiTaskDiTPolicy.__init__` builds them, except that the DiT's conditioning input is
    `extra_conditioning` wider (the pooled fusion output is appended to LeRobot's conditioning vector).
    """

    def __init__(self, config: MultiTaskDiTConfig, extra_conditioning: int):
        from lerobot.policies.multi_task_dit.modeling_multi_task_dit import (
            DiffusionObjective,
            DiffusionTransformer,
            FlowMatchingObjective,
            ObservationEncoder,
        )
        from lerobot.utils.import_utils import require_package

        super().__init__()
        require_package("transformers", extra="multi_task_dit")
        require_package("diffusers", extra="multi_task_dit")
        config.validate_features()
        self.observation_encoder = ObservationEncoder(config)
        self.lerobot_conditioning_dim = self.observation_encoder.conditioning_dim
        self.noise_predictor = DiffusionTransformer(
            config, conditioning_dim=self.lerobot_conditioning_dim + extra_conditioning
        )
        objective_class = DiffusionObjective if config.is_diffusion else FlowMatchingObjective
        self.objective = objective_class(
            config,
            action_dim=config.action_feature.shape[0],
            horizon=config.horizon,
            do_mask_loss_for_padding=config.do_mask_loss_for_padding,
        )


class FusionTransformer(nn.Module):
    """FuSe's trunk over the DiT policy's observation tokens and the new sensors: torch's pre-LayerNorm
    encoder with `attention.py`'s (B, L, L) mask (no positions: the groups are told apart by their own
    projections and the sensor encoders' position embeddings)."""

    def __init__(self, width: int, num_layers: int, num_heads: int):
        super().__init__()
        if width % num_heads:
            raise ValueError(f"fusion_heads ({num_heads}) must divide fusion_width ({width})")
        self.num_heads = num_heads
        layer = nn.TransformerEncoderLayer(
            width,
            num_heads,
            dim_feedforward=4 * width,
            dropout=0.0,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(
            layer, num_layers, norm=nn.LayerNorm(width), enable_nested_tensor=False
        )

    def forward(self, tokens: Tensor, attention: Tensor) -> Tensor:
        # `attention.py` writes True = may attend (every row holds its own token); torch masks where True,
        # one (L, L) mask per sample and head.
        blocked = (~attention).repeat_interleave(self.num_heads, dim=0)
        return self.encoder(tokens, mask=blocked)


class MultiTaskDiTBackbone(Backbone):
    """FuSe's view of LeRobot's Multi-Task DiT (see the module docstring)."""

    module_name = "dit"
    checkpoint_prefix = ""  # LeRobot's multi_task_dit keys carry no prefix

    def __init__(self, fuse_config):
        dit_config, checkpoint_dir = load_multi_task_dit_config(fuse_config.backbone_path, fuse_config)
        super().__init__(checkpoint_dir)
        self.dit_config = dit_config
        self.camera_keys = list(fuse_config.camera_keys)
        self.width = fuse_config.fusion_width
        self.action_dim = fuse_config.action_feature.shape[0]
        self.chunk_size = dit_config.horizon
        self.dit = LeRobotMultiTaskDiT(dit_config, extra_conditioning=self.width)
        encoder = self.dit.observation_encoder
        if fuse_config.freeze_vision_encoder:
            freeze_clip_vision(encoder)
        # New modules (random init; the checkpoint has none of them).
        vision = encoder.vision_encoder or encoder.vision_encoders[0]
        self.camera_projections = nn.ModuleList(
            [nn.Linear(vision.embed_dim, self.width) for _ in self.camera_keys]
        )
        self.language_projection = nn.Linear(encoder.text_dim, self.width)
        self.state_projection = nn.Linear(encoder.robot_state_dim, self.width)
        self.text_projection = nn.Linear(encoder.text_encoder.text_embed_dim, self.width)
        self.fusion = FusionTransformer(self.width, fuse_config.fusion_layers, fuse_config.fusion_heads)
        self.pooling = AttentionPooling(self.width, fuse_config.fusion_heads)
        self._tokenizer = None

    # --- tokenizer and processor -------------------------------------------------------------------
    @property
    def tokenizer(self):
        if self._tokenizer is None:
            from transformers import AutoTokenizer

            self._tokenizer = AutoTokenizer.from_pretrained(self.dit_config.text_encoder_name)
        return self._tokenizer

    @classmethod
    def tokenizer_name(cls, fuse_config) -> str:
        return load_multi_task_dit_config(fuse_config.backbone_path, fuse_config)[0].text_encoder_name

    @classmethod
    def processor_steps(cls, fuse_config, tokenizer_name: str) -> tuple[list, list]:
        from lerobot.processor import TokenizerProcessorStep

        config, _ = load_multi_task_dit_config(fuse_config.backbone_path, fuse_config)
        # LeRobot's multi_task_dit processor tokenises the task with these settings (no newline step).
        tokenize = TokenizerProcessorStep(
            tokenizer_name=tokenizer_name,
            padding=config.tokenizer_padding,
            padding_side=config.tokenizer_padding_side,
            max_length=fuse_config.tokenizer_max_length,
            truncation=config.tokenizer_truncation,
        )
        return [tokenize], []

    @classmethod
    def load_bare_policy(cls, checkpoint_dir: str | Path, **config_overrides):
        from lerobot.policies.multi_task_dit.modeling_multi_task_dit import MultiTaskDiTPolicy

        checkpoint_dir = Path(checkpoint_dir)
        config = PreTrainedConfig.from_pretrained(checkpoint_dir)
        config.vision_encoder_name = _resolve_clip(config.vision_encoder_name, checkpoint_dir)
        config.text_encoder_name = _resolve_clip(config.text_encoder_name, checkpoint_dir)
        for key, value in config_overrides.items():
            setattr(config, key, value)
        return MultiTaskDiTPolicy.from_pretrained(checkpoint_dir, config=config)

    def checkpoint_state_dict(self) -> dict[str, Tensor]:
        """The checkpoint's tensors, the DiT's adaLN weights given zero columns for the pooled fusion vector.

        The conditioning vector is LeRobot's followed by the pooled vector, so the new columns are the
        last ``width`` ones; at zero the DiT reads exactly what the bare policy reads. A checkpoint whose
        conditioning differs otherwise (another state size or camera count) keeps its shapes, and those
        tensors are reported as mismatched.
        """
        state = super().checkpoint_state_dict()
        own = self.dit.state_dict()
        for index in range(len(self.dit.noise_predictor.transformer_blocks)):
            key = ADALN_WEIGHT.format(index)
            if key in state and key in own and state[key].shape[1] + self.width == own[key].shape[1]:
                state[key] = F.pad(state[key], (0, self.width))
        return state

    # --- observation -------------------------------------------------------------------------------
    def camera_features(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, cameras, F) CLIP CLS features, computed as LeRobot's `ObservationEncoder.encode` does."""
        encoder = self.dit.observation_encoder
        frames = []
        for key in self.camera_keys:
            if key not in batch:
                raise KeyError(f"batch lacks camera '{key}' (B, 3, H, W); keys present: {sorted(batch)}")
            image = batch[key]
            frames.append(image[:, -1] if image.ndim == 5 else image)
        images = torch.stack(frames, dim=1)
        preprocess = encoder._apply_preprocessing  # noqa: SLF001  LeRobot's resize and crop
        if encoder.vision_encoders is not None:  # one CLIP per camera, each its own crop
            features = [
                encoder.vision_encoders[i](preprocess(images[:, i])).flatten(1)
                for i in range(images.shape[1])
            ]
            return torch.stack(features, dim=1)
        # One call over every camera, as LeRobot batches them (one random crop for the whole call).
        flat = preprocess(einops.rearrange(images, "b n c h w -> (b n) c h w"))
        return einops.rearrange(
            encoder.vision_encoder(flat).flatten(1), "(b n) f -> b n f", n=images.shape[1]
        )

    def embed_observation(self, batch: dict[str, Tensor]) -> Observation:
        if OBS_STATE not in batch:
            raise KeyError(f"batch lacks '{OBS_STATE}' (the state); keys present: {sorted(batch)}")
        state = batch[OBS_STATE]
        state = state[:, -1] if state.ndim == 3 else state
        cameras = self.camera_features(batch)
        text = self.dit.observation_encoder.text_encoder(
            batch[OBS_LANGUAGE_TOKENS], batch[OBS_LANGUAGE_ATTENTION_MASK]
        )
        # LeRobot's conditioning vector of one observation step: state, cameras, text.
        conditioning = torch.cat([state, cameras.flatten(1), text], dim=-1)
        batch_size = state.shape[0]
        ones = torch.ones(batch_size, 1, dtype=torch.bool, device=state.device)
        camera_groups = []
        for index, key in enumerate(self.camera_keys):
            present = batch.get(f"{key}_padding_mask")
            mask = ones if present is None else present.bool().reshape(batch_size, 1)
            tokens = self.camera_projections[index](cameras[:, index])[:, None]
            camera_groups.append(TokenGroup(f"camera:{key}", Role.CONTEXT, tokens, mask))
        return Observation(
            cameras=camera_groups,
            language=TokenGroup("language", Role.CONTEXT, self.language_projection(text)[:, None], ones),
            state=TokenGroup("state", Role.STATE, self.state_projection(state)[:, None], ones),
            action_inputs={"conditioning": conditioning},
        )

    def text_features(self, tokens: Tensor) -> Tensor:
        # CLIP's text transformer is causal, so with right padding a valid token's output does not
        # depend on the padding after it; the contrastive head masks the padding itself.
        clip_text = self.dit.observation_encoder.text_encoder.text_encoder
        with torch.no_grad():  # frozen, as LeRobot keeps it
            hidden = clip_text(input_ids=tokens).last_hidden_state
        return self.text_projection(hidden)

    # --- trunk and actions ---------------------------------------------------------------------------
    def run_prefix(self, embeddings: Tensor, attention: Tensor, positions: Tensor) -> Tensor:
        return self.fusion(embeddings, attention)

    def conditioning(self, prefix: list[TokenGroup], observation: Observation) -> Tensor:
        """LeRobot's conditioning vector followed by the pooled fusion output of the prefix (B, C + width)."""
        embeddings, visible, roles = concat_groups(prefix)
        outputs = self.run_prefix(embeddings, prefix_attention(visible, roles), position_ids(visible, roles))
        hidden = ~visible | (roles == int(Role.READOUT))[None]
        pooled = self.pooling(outputs, padding=hidden)
        return torch.cat([observation.action_inputs["conditioning"], pooled], dim=-1)

    def _diffusion_timesteps(self, time: Tensor) -> Tensor:
        """Integer diffusion steps; a float time in [0, 1] is scaled to the schedule's range."""
        if time.is_floating_point():
            steps = self.dit.objective.noise_scheduler.config.num_train_timesteps
            time = (time * (steps - 1)).round()
        return time.long()

    def action_loss(
        self,
        prefix: list[TokenGroup],
        observation: Observation,
        actions: Tensor,
        noise: Tensor | None = None,
        time: Tensor | None = None,
    ) -> Tensor:
        """Per-element loss of LeRobot's objective (its `compute_loss` before the mean).

        `compute_loss` returns only the batch mean and FuSe masks padded actions itself, so its lines are
        repeated here with LeRobot's scheduler and timestep sampler, drawing noise and then time in the
        same order (the equivalence test compares it with `compute_loss`). `time`: diffusion steps (an
        integer tensor, or floats in [0, 1]) or flow times in LeRobot's convention (t = 1 is the data).
        """
        conditioning = self.conditioning(prefix, observation)
        objective, model = self.dit.objective, self.dit.noise_predictor
        noise = torch.randn_like(actions) if noise is None else noise[..., : actions.shape[-1]]
        if self.dit_config.is_diffusion:
            scheduler = objective.noise_scheduler
            if time is None:
                steps = scheduler.config.num_train_timesteps
                time = torch.randint(0, steps, (actions.shape[0],), device=actions.device).long()
            time = self._diffusion_timesteps(time)
            noisy = scheduler.add_noise(actions, noise, time)
            target = noise if scheduler.config.prediction_type == "epsilon" else actions
        else:
            if time is None:
                time = objective._sample_timesteps(actions.shape[0], actions.device)  # noqa: SLF001
            t = time.view(-1, 1, 1)
            sigma_min = self.dit_config.sigma_min
            noisy = t * actions + (1 - (1 - sigma_min) * t) * noise
            target = actions - (1 - sigma_min) * noise
        predicted = model(noisy, time, conditioning_vec=conditioning)
        return F.mse_loss(predicted, target, reduction="none")

    def sample_actions(
        self, prefix: list[TokenGroup], observation: Observation, noise: Tensor | None = None
    ) -> Tensor:
        """LeRobot's `conditional_sample` on the grown conditioning vector (its loops when noise is given).

        With DDPM the scheduler also draws fresh noise at every step (from torch's global generator), so
        given noise alone does not fix the actions; with DDIM and flow matching it does.
        """
        conditioning = self.conditioning(prefix, observation)
        objective, model = self.dit.objective, self.dit.noise_predictor
        if noise is None:
            actions = objective.conditional_sample(model, conditioning.shape[0], conditioning)
        elif self.dit_config.is_diffusion:
            actions = noise[..., : self.action_dim]
            objective.noise_scheduler.set_timesteps(objective.num_inference_steps)
            for t in objective.noise_scheduler.timesteps:
                steps = torch.full(actions.shape[:1], t, dtype=torch.long, device=actions.device)
                output = model(actions, steps, conditioning_vec=conditioning)
                actions = objective.noise_scheduler.step(output, t, actions).prev_sample
        else:
            grid = torch.linspace(0, 1, self.dit_config.num_integration_steps + 1, device=conditioning.device)
            integrate = (
                objective._euler_integrate  # noqa: SLF001
                if self.dit_config.integration_method == "euler"
                else objective._rk4_integrate  # noqa: SLF001
            )
            actions = integrate(model, noise[..., : self.action_dim], grid, conditioning)
        return actions[..., : self.action_dim]


# Sizes of `make_tiny_multi_task_dit`. "base" is the architecture of LeRobot's `MultiTaskDiTConfig` defaults
# (a 512-wide, 6-layer DiT) over openai/clip-vit-base-patch16's sizes (ViT-B/16 at 224, a 512-wide text
# transformer); LeRobot publishes no trained checkpoint of this policy, so both sizes are random.
_SMALL_CLIP = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2)
MULTI_TASK_DIT_SIZES = {
    "tiny": dict(
        clip_text=dict(_SMALL_CLIP),
        clip_vision=dict(_SMALL_CLIP, image_size=32, patch_size=8),
        projection_dim=32,
        text_vocab_size=None,  # the tokenizer's own size
        dit=dict(
            horizon=4,
            n_action_steps=4,
            num_inference_steps=10,
            num_integration_steps=10,
            hidden_dim=32,
            num_layers=2,
            num_heads=2,
            timestep_embed_dim=16,
            image_crop_shape=None,
        ),
    ),
    "base": dict(
        clip_text=dict(hidden_size=512, intermediate_size=2048, num_hidden_layers=12, num_attention_heads=8),
        clip_vision=dict(
            hidden_size=768,
            intermediate_size=3072,
            num_hidden_layers=12,
            num_attention_heads=12,
            image_size=224,
            patch_size=16,
        ),
        projection_dim=512,
        text_vocab_size=49408,
        dit=dict(),  # LeRobot's defaults (horizon 32, 24 actions per call, hidden 512, 6 layers, 8 heads)
    ),
}


def clip_config(size: str, tokenizer_size: int = 0, **token_ids: int):
    """The `transformers.CLIPConfig` of a `MULTI_TASK_DIT_SIZES` size, its text vocabulary at least
    `tokenizer_size` (the tiny size's is the tokenizer's own)."""
    from transformers import CLIPConfig

    spec = MULTI_TASK_DIT_SIZES[size]
    vocab_size = max(spec["text_vocab_size"] or 0, tokenizer_size)
    return CLIPConfig(
        text_config=dict(spec["clip_text"], vocab_size=vocab_size, max_position_embeddings=77, **token_ids),
        vision_config=dict(spec["clip_vision"]),
        projection_dim=spec["projection_dim"],
    )


def make_tiny_multi_task_dit(
    out_dir: str | Path,
    size: str = "tiny",
    seed: int = 0,
    cameras: tuple[str, ...] = ("primary",),
    state_dim: int = 8,
    objective: str = "diffusion",
    noise_scheduler: str = "DDIM",
) -> Path:
    """Writes a random `MultiTaskDiTPolicy` checkpoint (`save_pretrained`) and the CLIP it points at.

    ``OUT/clip`` holds a `transformers.CLIPModel` (vision and text) and a byte-level BPE tokenizer trained
    here that adds CLIP's begin and end tokens; the checkpoint names it relative to itself
    (``vision_encoder_name = text_encoder_name = "clip"``), resolved by `MultiTaskDiTBackbone.load_bare_policy`
    and by FuSe. The DiT's adaLN layers, zero in LeRobot's initialisation (where the conditioning would not
    change the output), are drawn at random so the checkpoint behaves like a trained one.

    Args:
        out_dir: Directory to create.
        size: "tiny" (a CLIP of a few thousand parameters per tower at 32x32 and a 32-wide DiT: the tests')
            or "base" (`MULTI_TASK_DIT_SIZES`: LeRobot's default DiT over CLIP ViT-B/16's architecture at
            224x224, about 200M parameters, for benchmarks; random weights, as LeRobot publishes none).
        seed: Seed of the random initialisation.
        cameras: Camera names of the input features (``observation.images.<name>``).
        state_dim: Size of ``observation.state``.
        objective: "diffusion" (LeRobot's default) or "flow_matching".
        noise_scheduler: The diffusion scheduler, "DDIM" or "DDPM" (LeRobot's default). DDIM is the
            default here because its sampling is a function of the initial noise, as FuSe's tests assume
            of every backbone; DDPM draws fresh noise at every step.
    """
    from lerobot.policies.multi_task_dit.modeling_multi_task_dit import MultiTaskDiTPolicy
    from tokenizers.processors import TemplateProcessing
    from transformers import CLIPModel

    from lerobot_fuse.backbones.tiny_backbone import build_tokenizer, tiny_policy_features

    if size not in MULTI_TASK_DIT_SIZES:
        raise ValueError(
            f"--size for multi_task_dit must be one of {sorted(MULTI_TASK_DIT_SIZES)}, found {size!r}"
        )
    spec = MULTI_TASK_DIT_SIZES[size]
    out_dir = Path(out_dir)
    clip_dir = out_dir / CLIP_SUBDIR
    clip_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    tokenizer = build_tokenizer(1024)
    bos, eos = tokenizer.bos_token, tokenizer.eos_token
    tokenizer.backend_tokenizer.post_processor = TemplateProcessing(
        single=f"{bos} $A {eos}",
        special_tokens=[(bos, tokenizer.bos_token_id), (eos, tokenizer.eos_token_id)],
    )
    tokenizer.model_max_length = 77
    tokenizer.save_pretrained(clip_dir)
    ids = dict(
        bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
    )
    CLIPModel(clip_config(size, len(tokenizer), **ids)).save_pretrained(clip_dir)
    image_side = spec["clip_vision"]["image_size"]
    inputs, outputs = tiny_policy_features(cameras, image_side, state_dim)
    config = MultiTaskDiTConfig(
        n_obs_steps=1,
        objective=objective,
        noise_scheduler_type=noise_scheduler,
        vision_encoder_name=str(clip_dir.resolve()),
        text_encoder_name=str(clip_dir.resolve()),
        image_resize_shape=(image_side, image_side),
        device="cpu",
        push_to_hub=False,
        input_features=inputs,
        output_features=outputs,
        **spec["dit"],
    )
    policy = MultiTaskDiTPolicy(config)
    with torch.no_grad():
        for block in policy.noise_predictor.transformer_blocks:
            nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.1)
            nn.init.normal_(block.adaLN_modulation[-1].bias, std=0.1)
    policy.config.vision_encoder_name = policy.config.text_encoder_name = CLIP_SUBDIR
    policy.save_pretrained(out_dir)
    return out_dir
