"""What the PaliGemma backbones (pi0, pi05) share: the adapter, and model sizes LeRobot cannot name.

LeRobot's `PI0Config`/`PI05Config` accept only the ``gemma_300m`` and ``gemma_2b`` variants and
`PaliGemmaWithExpertModel` fixes SigLIP So400m's sizes, so the smallest model they express has about 3B
parameters. For tests and CPU runs, `PaliGemmaSizes` names a model of any size; it is stored beside the
checkpoint's ``config.json`` (``fuse_paligemma_sizes.json``) and read by the subclasses below
(`SizedPaliGemmaWithExpert`, and per backbone a sized core and policy in ``pi0.py``/``pi05.py``), which
change only what gets built. A checkpoint without that file is built by LeRobot's own classes.

The adapter owns the backbone's LeRobot core (`PI0Pytorch` / `PI05Pytorch`, checkpoint keys under
``model.``). FuSe's tactile and audio tokens join the bidirectional image+language prefix (their
``embed_prefix``), each group with its own learned position embedding (`encoders.py`); the action part is
LeRobot's own suffix (`embed_suffix`) with its block structure, so the action expert sees the sensors
through the prefix exactly as it sees the cameras.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import ClassVar

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs import PreTrainedConfig
from lerobot.policies.common.flow_matching import euler_integrate
from lerobot.policies.common.vla_utils import pad_vector, prepare_attention_masks_4d, resize_with_pad_torch
from lerobot.policies.pi0.modeling_pi0 import PaliGemmaWithExpertModel
from lerobot.policies.pi_gemma import PaliGemmaForConditionalGenerationWithPiGemma, PiGemmaForCausalLM
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS
from torch import Tensor, nn
from transformers.models.auto import CONFIG_MAPPING

from lerobot_fuse.attention import (
    Role,
    TokenGroup,
    concat_groups,
    position_ids,
    prefix_attention,
    with_action_suffix,
)
from lerobot_fuse.backbones.base import Backbone, Observation, flow_matching_inputs, resolve_checkpoint_dir

SIZES_FILE = "fuse_paligemma_sizes.json"
TOKENIZER_SUBDIR = "tokenizer"
# The published checkpoints' tokenizer (gated on the Hub: a tiny checkpoint carries its own instead).
PALIGEMMA_TOKENIZER = "google/paligemma-3b-pt-224"
# LeRobot's joint attention (`compute_layer_complete`) reshapes its output with 8 heads.
NUM_HEADS = 8


@dataclass
class PaliGemmaSizes:
    """Sizes of a PaliGemma + action-expert model (both Gemmas share depth, heads and head size).

    Attributes:
        width, depth, mlp_dim, head_dim, num_kv_heads: The PaliGemma language model.
        expert_width, expert_mlp_dim: The action expert.
        vision_width, vision_depth, vision_mlp_dim, vision_heads, patch_size: The SigLIP encoder.
        vocab_size: Token embeddings (the tokenizer's length).
    """

    width: int = 64
    depth: int = 2
    mlp_dim: int = 128
    head_dim: int = 16
    num_kv_heads: int = 1
    expert_width: int = 32
    expert_mlp_dim: int = 64
    vision_width: int = 32
    vision_depth: int = 2
    vision_mlp_dim: int = 64
    vision_heads: int = 2
    patch_size: int = 16
    vocab_size: int = 1024

    def save(self, directory: str | Path) -> None:
        (Path(directory) / SIZES_FILE).write_text(json.dumps(dataclasses.asdict(self), indent=2) + "\n")

    @classmethod
    def load(cls, directory: str | Path) -> PaliGemmaSizes | None:
        """The sizes stored in a checkpoint directory, or None for a checkpoint of LeRobot's own sizes."""
        path = Path(directory) / SIZES_FILE
        if not path.is_file():
            return None
        values = json.loads(path.read_text())
        unknown = set(values) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"{path}: unknown size fields {sorted(unknown)}")
        return cls(**values)


class SizedPaliGemmaWithExpert(PaliGemmaWithExpertModel):
    """LeRobot's `PaliGemmaWithExpertModel` built at `PaliGemmaSizes` (its forward is LeRobot's)."""

    def __init__(
        self,
        sizes: PaliGemmaSizes,
        use_adarms: tuple[bool, bool],
        precision: str,
        image_size: int,
        freeze_vision_encoder: bool,
        train_expert_only: bool,
    ):
        nn.Module.__init__(self)
        self.freeze_vision_encoder = freeze_vision_encoder
        self.train_expert_only = train_expert_only
        gemma = dict(
            num_attention_heads=NUM_HEADS,
            head_dim=sizes.head_dim,
            num_hidden_layers=sizes.depth,
            num_key_value_heads=sizes.num_kv_heads,
            hidden_activation="gelu_pytorch_tanh",
            vocab_size=sizes.vocab_size,
            dtype="float32",
        )
        text = dict(
            gemma,
            hidden_size=sizes.width,
            intermediate_size=sizes.mlp_dim,
            use_adarms=use_adarms[0],
            adarms_cond_dim=sizes.width if use_adarms[0] else None,
        )
        vision = dict(
            hidden_size=sizes.vision_width,
            intermediate_size=sizes.vision_mlp_dim,
            num_hidden_layers=sizes.vision_depth,
            num_attention_heads=sizes.vision_heads,
            patch_size=sizes.patch_size,
            image_size=image_size,
            projection_dim=sizes.width,
            projector_hidden_act="gelu_fast",
            dtype="float32",
        )
        vlm_config = CONFIG_MAPPING["paligemma"](
            text_config=text,
            vision_config=vision,
            image_token_index=sizes.vocab_size,
            projection_dim=sizes.width,
            hidden_size=sizes.width,
        )
        expert_config = CONFIG_MAPPING["gemma"](
            **gemma,
            hidden_size=sizes.expert_width,
            intermediate_size=sizes.expert_mlp_dim,
            use_adarms=use_adarms[1],
            adarms_cond_dim=sizes.expert_width if use_adarms[1] else None,
        )
        self.paligemma = PaliGemmaForConditionalGenerationWithPiGemma(config=vlm_config)
        self.gemma_expert = PiGemmaForCausalLM(config=expert_config)
        self.gemma_expert.model.embed_tokens = None
        self.to_bfloat16_for_selected_params(precision)
        self._set_requires_grad()


class SizedPolicyMixin:
    """Makes a LeRobot PI0/PI05 policy class build its core at the checkpoint's `PaliGemmaSizes`.

    `from_pretrained` reads the sizes file beside ``config.json``; `save_pretrained` writes it. Everything
    else (loading, the forward pass, sampling) is the LeRobot class's own.
    """

    sized_core_class: ClassVar[type]

    def __init__(self, config, sizes: PaliGemmaSizes | None = None, **kwargs):
        if sizes is None:
            super().__init__(config, **kwargs)
            self.sizes = None
            return
        # LeRobot's policy __init__ builds its core from the config's variant names; this builds the
        # same attributes with the sized core instead.
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self.config = config
        self.sizes = sizes
        self.init_rtc_processor()
        self.model = self.sized_core_class(config, sizes, rtc_processor=self.rtc_processor)
        self.model.to(config.device)
        self.reset()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs):
        sizes = PaliGemmaSizes.load(resolve_checkpoint_dir(str(pretrained_name_or_path)))
        return super().from_pretrained(pretrained_name_or_path, sizes=sizes, **kwargs)

    def _save_pretrained(self, save_directory: Path, **kwargs) -> None:
        super()._save_pretrained(save_directory, **kwargs)
        if self.sizes is not None:
            self.sizes.save(save_directory)


def load_policy_config(backbone_path: str, fuse_config, config_class: type) -> tuple[PreTrainedConfig, Path]:
    """The backbone's PI0/PI05 config with FuSe's features and action settings applied."""
    checkpoint_dir = resolve_checkpoint_dir(backbone_path)
    base = PreTrainedConfig.from_pretrained(checkpoint_dir)
    if not isinstance(base, config_class):
        expected = config_class.__name__.removesuffix("Config").lower()
        raise ValueError(
            f"backbone_path '{backbone_path}': expected a {config_class.__name__} checkpoint "
            f"(type '{expected}'), found '{base.type}'"
        )
    values = {f.name: getattr(base, f.name) for f in dataclasses.fields(base) if f.init}
    values.update(
        input_features=dict(fuse_config.input_features),
        output_features=dict(fuse_config.output_features),
        chunk_size=fuse_config.chunk_size,
        n_action_steps=fuse_config.n_action_steps,
        num_inference_steps=fuse_config.num_denoising_steps,
        tokenizer_max_length=fuse_config.tokenizer_max_length,
        train_expert_only=not fuse_config.train_vlm,
        freeze_vision_encoder=fuse_config.freeze_vision_encoder,
        device=fuse_config.device,
        push_to_hub=False,
        compile_model=False,
        gradient_checkpointing=False,
        rtc_config=None,
    )
    return config_class(**values), checkpoint_dir


def local_tokenizer_name(backbone_path: str) -> str:
    """The checkpoint's own tokenizer folder when it has one (tiny checkpoints), else PaliGemma's."""
    local = Path(backbone_path) / TOKENIZER_SUBDIR
    return str(local.resolve()) if local.is_dir() else PALIGEMMA_TOKENIZER


class PaliGemmaBackbone(Backbone):
    """FuSe's view of a PaliGemma VLA (shared by pi0 and pi05; see the module docstring).

    Class attributes (set per backbone):
        config_class: LeRobot's config class of the checkpoints.
        core_class: LeRobot's core module, built from the config's variants.
        sized_core_class: Its sized subclass, built from `PaliGemmaSizes`.
        policy_class: LeRobot's policy class, able to load sized checkpoints (`SizedPolicyMixin`).
    """

    module_name = "core"
    policy_class: ClassVar[type]
    config_class: ClassVar[type]
    core_class: ClassVar[type]
    sized_core_class: ClassVar[type]

    def __init__(self, fuse_config):
        policy_config, checkpoint_dir = load_policy_config(
            fuse_config.backbone_path, fuse_config, self.config_class
        )
        super().__init__(checkpoint_dir)
        self.policy_config = policy_config
        sizes = PaliGemmaSizes.load(checkpoint_dir)
        self.core = (
            self.core_class(policy_config) if sizes is None else self.sized_core_class(policy_config, sizes)
        )
        self.trunk = self.core.paligemma_with_expert
        # LeRobot switches both Gemmas to eager attention on its first sampling call; doing it once here
        # keeps every FuSe pass (training and auxiliary ones too) on the same kernels.
        self.trunk.paligemma.model.language_model.config._attn_implementation = "eager"  # noqa: SLF001
        self.trunk.gemma_expert.model.config._attn_implementation = "eager"  # noqa: SLF001
        self.camera_keys = list(fuse_config.camera_keys)
        self.width = self.trunk.paligemma.config.text_config.hidden_size
        self.action_dim = fuse_config.action_feature.shape[0]
        self.chunk_size = policy_config.chunk_size
        self._tokenizer_name = local_tokenizer_name(str(checkpoint_dir))
        self._tokenizer = None

    @property
    def tokenizer(self):
        if self._tokenizer is None:
            from transformers import AutoTokenizer

            self._tokenizer = AutoTokenizer.from_pretrained(self._tokenizer_name)
        return self._tokenizer

    @classmethod
    def tokenizer_name(cls, fuse_config) -> str:
        return local_tokenizer_name(str(resolve_checkpoint_dir(fuse_config.backbone_path)))

    @classmethod
    def policy_config_for(cls, fuse_config) -> tuple[PreTrainedConfig, Path]:
        return load_policy_config(fuse_config.backbone_path, fuse_config, cls.config_class)

    @classmethod
    def load_bare_policy(cls, checkpoint_dir: str | Path, **config_overrides) -> PreTrainedPolicy:
        config = PreTrainedConfig.from_pretrained(checkpoint_dir)
        for key, value in config_overrides.items():
            setattr(config, key, value)
        return cls.policy_class.from_pretrained(checkpoint_dir, config=config)

    def checkpoint_state_dict(self) -> dict[str, Tensor]:
        """The checkpoint's tensors as LeRobot's `PI0Policy`/`PI05Policy.from_pretrained` remaps them.

        LeRobot's own `_fix_pytorch_state_dict_keys` (openpi's PyTorch names: pi0's ``time_mlp_*`` as
        ``action_time_mlp_*`` and the reverse for pi05, expert norms dropped where adaRMS replaces them,
        PaliGemma's LM head copied into its tied token embeddings), then ``model.`` prepended where
        missing, as its `from_pretrained` does: FuSe loads what LeRobot loads, from LeRobot-format
        checkpoints (``lerobot/pi0_base``) and openpi PyTorch ones alike.
        """
        state = super().checkpoint_state_dict()
        # The method reads only `self.model` (the core) of the policy it belongs to.
        fixed = self.policy_class._fix_pytorch_state_dict_keys(  # noqa: SLF001
            SimpleNamespace(model=self.core), state, self.policy_config
        )
        return {
            key if key.startswith(self.checkpoint_prefix) else f"model.{key}": v for key, v in fixed.items()
        }

    # --- observation -------------------------------------------------------------------------------
    def camera_groups(self, batch: dict[str, Tensor]) -> list[TokenGroup]:
        height, width = self.policy_config.image_resolution
        groups = []
        for key in self.camera_keys:
            if key not in batch:
                raise KeyError(f"batch lacks camera '{key}' (B, 3, H, W); keys present: {sorted(batch)}")
            image = batch[key]
            image = (image[:, -1] if image.ndim == 5 else image).to(torch.float32)
            if tuple(image.shape[-2:]) != (height, width):
                image = resize_with_pad_torch(image.permute(0, 2, 3, 1), height, width).permute(0, 3, 1, 2)
            tokens = self.trunk.embed_image(image * 2.0 - 1.0)
            present = batch.get(f"{key}_padding_mask")
            present = (
                torch.ones(image.shape[0], dtype=torch.bool, device=image.device)
                if present is None
                else present.bool()
            )
            groups.append(
                TokenGroup(
                    f"camera:{key}", Role.CONTEXT, tokens, present[:, None].expand(-1, tokens.shape[1])
                )
            )
        return groups

    def embed_observation(self, batch: dict[str, Tensor]) -> Observation:
        language = TokenGroup(
            "language",
            Role.CONTEXT,
            self.text_features(batch[OBS_LANGUAGE_TOKENS]),
            batch[OBS_LANGUAGE_ATTENTION_MASK].bool(),
        )
        return Observation(
            cameras=self.camera_groups(batch), language=language, action_inputs=self.action_inputs(batch)
        )

    def action_inputs(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """What the action suffix reads besides the prefix (pi0: the state)."""
        return {}

    def text_features(self, tokens: Tensor) -> Tensor:
        # FuSe's heads are float32; a bfloat16 trunk (`dtype="bfloat16"`) embeds in bfloat16, and the
        # round trip back into the trunk is exact.
        return self.trunk.embed_language_tokens(tokens).to(torch.float32)

    # --- trunk ---------------------------------------------------------------------------------------
    def _trunk_dtype(self) -> torch.dtype:
        return self.trunk.paligemma.model.language_model.layers[0].self_attn.q_proj.weight.dtype

    def run_prefix(self, embeddings: Tensor, attention: Tensor, positions: Tensor) -> Tensor:
        (outputs, _), _ = self.trunk.forward(
            attention_mask=prepare_attention_masks_4d(attention),
            position_ids=positions,
            past_key_values=None,
            inputs_embeds=[embeddings.to(self._trunk_dtype()), None],
            use_cache=False,
        )
        return outputs.to(torch.float32)

    def embed_suffix(self, observation: Observation, noisy_actions: Tensor, time: Tensor):
        """LeRobot's `embed_suffix` of the backbone: (tokens, visibility, block starts, adaRMS condition)."""
        raise NotImplementedError

    def denoise_step(self, observation: Observation, prefix_visible: Tensor, cache, x_t: Tensor, t: Tensor):
        """LeRobot's `denoise_step` of the backbone over a cached prefix."""
        raise NotImplementedError

    def pad_actions(self, actions: Tensor) -> Tensor:
        return pad_vector(actions, self.policy_config.max_action_dim)

    def action_loss(
        self,
        prefix: list[TokenGroup],
        observation: Observation,
        actions: Tensor,
        noise: Tensor | None = None,
        time: Tensor | None = None,
    ) -> Tensor:
        action_dim = actions.shape[-1]
        actions, noise, time, noisy = flow_matching_inputs(self.core, actions, noise, time, self.pad_actions)
        embeddings, visible, roles = concat_groups(prefix)
        suffix, suffix_visible, block_starts, adarms_cond = self.embed_suffix(observation, noisy, time)
        attention = with_action_suffix(
            prefix_attention(visible, roles), visible, roles, block_starts[0].bool()
        )
        dtype = self._trunk_dtype()
        (_, suffix_out), _ = self.trunk.forward(
            attention_mask=prepare_attention_masks_4d(attention),
            position_ids=position_ids(
                torch.cat([visible, suffix_visible], dim=1), roles, shift_for_sensors=True
            ),
            past_key_values=None,
            inputs_embeds=[embeddings.to(dtype), suffix.to(dtype)],
            use_cache=False,
            adarms_cond=[None, adarms_cond],
        )
        velocity = self.core.action_out_proj(suffix_out[:, -self.chunk_size :].to(torch.float32))
        return F.mse_loss(noise - actions, velocity, reduction="none")[..., :action_dim]

    def sample_actions(
        self, prefix: list[TokenGroup], observation: Observation, noise: Tensor | None = None
    ) -> Tensor:
        embeddings, visible, roles = concat_groups(prefix)
        shape = (embeddings.shape[0], self.chunk_size, self.policy_config.max_action_dim)
        noise = self.core.sample_noise(shape, embeddings.device) if noise is None else self.pad_actions(noise)
        _, cache = self.trunk.forward(
            attention_mask=prepare_attention_masks_4d(prefix_attention(visible, roles)),
            position_ids=position_ids(visible, roles, shift_for_sensors=True),
            past_key_values=None,
            inputs_embeds=[embeddings.to(self._trunk_dtype()), None],
            use_cache=True,
        )
        actions = euler_integrate(
            lambda x_t, t: self.denoise_step(observation, visible, cache, x_t, t),
            noise,
            self.policy_config.num_inference_steps,
        )
        return actions[..., : self.action_dim]


# Sized presets of `make-tiny-backbone --backbone pi0|pi05 --size`: (sizes, image side). `cpu` is a
# benchmark size where the backbone, not FuSe's encoders, dominates: 196 image tokens per camera at 224,
# 4 Gemma layers of width 256, about 8M parameters.
PRESETS = {
    "tiny": (PaliGemmaSizes(), 64),
    "cpu": (
        PaliGemmaSizes(
            width=256,
            depth=4,
            mlp_dim=1024,
            head_dim=32,
            expert_width=128,
            expert_mlp_dim=512,
            vision_width=128,
            vision_depth=4,
            vision_mlp_dim=512,
            vision_heads=4,
        ),
        224,
    ),
}

# LeRobot's smallest pi0/pi05 (``paligemma_variant=gemma_300m``) as sizes: its own classes cannot build it,
# because `PaliGemmaWithExpertModel` fixes SigLIP's projection at 2048 whatever the variant's width (1024).
SMALL = PaliGemmaSizes(
    width=1024,
    depth=18,
    mlp_dim=4096,
    head_dim=256,
    expert_width=1024,
    expert_mlp_dim=4096,
    vision_width=1152,
    vision_depth=27,
    vision_mlp_dim=4304,
    vision_heads=16,
    patch_size=14,
)


def write_tiny_checkpoint(
    policy_class: type,
    config_class: type,
    out_dir: str | Path,
    size: str,
    seed: int,
    cameras: tuple[str, ...],
    state_dim: int,
) -> Path:
    """Writes a PI0/PI05 checkpoint with `save_pretrained` of the policy class, and a local tokenizer.

    ``tiny``: `PaliGemmaSizes()` (about 0.3M parameters, 16 image tokens per camera at 64x64), weights
    included; ``cpu``: `PRESETS["cpu"]`, for benchmarks. The two LeRobot sizes are config only (random
    float32 weights would be gigabytes of noise; FuSe builds them with ``load_backbone_weights=false``):
    ``small`` is `SMALL` (LeRobot's ``paligemma_variant=gemma_300m`` beside the gemma_300m expert, SigLIP
    So400m at 224, with this tokenizer's 1024-token vocabulary: about 1B parameters), written with its
    sizes file; ``base`` is LeRobot's default and the published size (gemma_2b + gemma_300m, about 3.5B;
    ``lerobot/pi0_base`` holds the real weights).
    """

    from lerobot_fuse.backbones.tiny_backbone import build_tokenizer, tiny_policy_features

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tokenizer = build_tokenizer(1024)
    tokenizer.save_pretrained(out_dir / TOKENIZER_SUBDIR)
    if size not in (*PRESETS, "small", "base"):
        raise ValueError(f"--size for pi0/pi05 must be one of {[*PRESETS, 'small', 'base']}, found {size!r}")
    sizes, resolution = PRESETS.get(size, (None, 224))
    features, outputs = tiny_policy_features(cameras, resolution, state_dim)
    values = dict(
        input_features=features,
        output_features=outputs,
        device="cpu",
        push_to_hub=False,
    )
    if size == "small":
        config_class(**values, paligemma_variant="gemma_300m").save_pretrained(out_dir)
        dataclasses.replace(SMALL, vocab_size=len(tokenizer)).save(out_dir)
        return out_dir
    if size == "base":
        config_class(**values).save_pretrained(out_dir)
        return out_dir
    config = config_class(**values, chunk_size=4, n_action_steps=4, image_resolution=(resolution, resolution))
    torch.manual_seed(seed)
    policy = policy_class(config, sizes=dataclasses.replace(sizes, vocab_size=len(tokenizer)))
    policy.save_pretrained(out_dir)
    return out_dir
