"""SmolVLA as a FuSe backbone: SmolVLM prefix (cameras, language, new sensors, state) + flow-matching expert.

The adapter owns LeRobot's own `VLAFlowMatching` module (so checkpoint keys are SmolVLA's, under
``model.``) and rebuilds only what FuSe changes: the prefix is assembled from token groups and its
attention mask comes from `lerobot_fuse.attention` instead of SmolVLA's fixed layout. SmolVLA's own
rules that FuSe keeps: the state is a STATE token closing the prefix, the action suffix is causal.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies.common.flow_matching import euler_integrate
from lerobot.policies.common.vla_utils import pad_vector, resize_with_pad
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
from lerobot.policies.smolvla.modeling_smolvla import VLAFlowMatching, make_att_2d_masks
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE
from torch import Tensor

from lerobot_fuse.attention import (
    Role,
    TokenGroup,
    causal_blocks,
    concat_groups,
    position_ids,
    positions_taken,
    prefix_attention,
    with_action_suffix,
)
from lerobot_fuse.backbones.base import Backbone, Observation, flow_matching_inputs, resolve_checkpoint_dir


def load_smolvla_config(backbone_path: str, fuse_config) -> tuple[SmolVLAConfig, Path]:
    """The backbone's SmolVLA config with FuSe's features and action settings applied."""
    checkpoint_dir = resolve_checkpoint_dir(backbone_path)
    base = PreTrainedConfig.from_pretrained(checkpoint_dir)
    if not isinstance(base, SmolVLAConfig):
        raise ValueError(
            f"backbone_path '{backbone_path}': expected a SmolVLA checkpoint (type 'smolvla'), found '{base.type}'"
        )
    vlm = Path(base.vlm_model_name)
    if not vlm.is_absolute() and (checkpoint_dir / vlm).is_dir():
        vlm = checkpoint_dir / vlm
    values = {f.name: getattr(base, f.name) for f in dataclasses.fields(base) if f.init}
    values.update(
        vlm_model_name=str(vlm) if vlm.exists() else base.vlm_model_name,
        load_vlm_weights=False,  # SmolVLA checkpoints hold the VLM's weights themselves
        input_features=dict(fuse_config.input_features),
        output_features=dict(fuse_config.output_features),
        chunk_size=fuse_config.chunk_size,
        n_action_steps=fuse_config.n_action_steps,
        num_steps=fuse_config.num_denoising_steps,
        tokenizer_max_length=fuse_config.tokenizer_max_length,
        train_expert_only=not fuse_config.train_vlm,
        freeze_vision_encoder=fuse_config.freeze_vision_encoder,
        device=fuse_config.device,
        push_to_hub=False,
        compile_model=False,
        rtc_config=None,
    )
    return SmolVLAConfig(**values), checkpoint_dir


class SmolVLABackbone(Backbone):
    """FuSe's view of SmolVLA."""

    module_name = "flow"

    def __init__(self, fuse_config):
        smolvla_config, checkpoint_dir = load_smolvla_config(fuse_config.backbone_path, fuse_config)
        super().__init__(checkpoint_dir)
        self.smolvla_config = smolvla_config
        self.camera_keys = list(fuse_config.camera_keys)
        self.flow = VLAFlowMatching(self.smolvla_config)
        self.vlm = self.flow.vlm_with_expert
        self.width = self.vlm.config.text_config.hidden_size
        self.action_dim = fuse_config.action_feature.shape[0]
        self.chunk_size = self.smolvla_config.chunk_size

    @property
    def tokenizer(self):
        return self.vlm.processor.tokenizer

    @classmethod
    def tokenizer_name(cls, fuse_config) -> str:
        return load_smolvla_config(fuse_config.backbone_path, fuse_config)[0].vlm_model_name

    @classmethod
    def load_bare_policy(cls, checkpoint_dir: str | Path, **config_overrides):
        from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

        config = PreTrainedConfig.from_pretrained(checkpoint_dir)
        vlm = Path(checkpoint_dir) / config.vlm_model_name
        if not Path(config.vlm_model_name).is_absolute() and vlm.is_dir():
            config.vlm_model_name = str(vlm.resolve())
        for key, value in config_overrides.items():
            setattr(config, key, value)
        return SmolVLAPolicy.from_pretrained(checkpoint_dir, config=config)

    @classmethod
    def processor_steps(cls, fuse_config, tokenizer_name: str) -> tuple[list, list]:
        from lerobot.processor import NewLineTaskProcessorStep, TokenizerProcessorStep

        tokenize = TokenizerProcessorStep(
            tokenizer_name=tokenizer_name,
            padding="longest",
            padding_side="right",
            max_length=fuse_config.tokenizer_max_length,
        )
        return [NewLineTaskProcessorStep(), tokenize], []

    def embed_observation(self, batch: dict[str, Tensor]) -> Observation:
        return Observation(
            cameras=self.camera_groups(batch),
            language=self.language_group(batch[OBS_LANGUAGE_TOKENS], batch[OBS_LANGUAGE_ATTENTION_MASK]),
            state=self.state_group(batch),
        )

    def camera_groups(self, batch: dict[str, Tensor]) -> list[TokenGroup]:
        groups = []
        width, height = self.smolvla_config.resize_imgs_with_padding or (None, None)
        for key in self.camera_keys:
            image = batch[key]
            image = image[:, -1] if image.ndim == 5 else image
            if width is not None:
                image = resize_with_pad(image, height, width, pad_value=0)
            tokens = self.vlm.embed_image(image * 2.0 - 1.0)
            tokens = tokens * math.sqrt(tokens.shape[-1])
            present = batch.get(f"{key}_padding_mask")
            present = (
                torch.ones(image.shape[0], dtype=torch.bool, device=image.device)
                if present is None
                else present.bool()
            )
            if self.smolvla_config.add_image_special_tokens:
                start = self._special_tokens(self.flow.global_image_start_token, image.shape[0])
                end = self._special_tokens(self.flow.image_end_token, image.shape[0])
                tokens = torch.cat([start, tokens, end], dim=1)
            mask = present[:, None].expand(-1, tokens.shape[1])
            groups.append(TokenGroup(f"camera:{key}", Role.CONTEXT, tokens, mask))
        return groups

    def _special_tokens(self, ids: Tensor, batch_size: int) -> Tensor:
        return self.vlm.embed_language_tokens(ids.to(self.vlm.vlm.device))[None].expand(batch_size, -1, -1)

    def language_group(self, tokens: Tensor, mask: Tensor) -> TokenGroup:
        embeddings = self.text_features(tokens)
        return TokenGroup("language", Role.CONTEXT, embeddings * math.sqrt(embeddings.shape[-1]), mask.bool())

    def state_group(self, batch: dict[str, Tensor]) -> TokenGroup:
        state = batch[OBS_STATE]
        state = state[:, -1] if state.ndim == 3 else state
        tokens = self.flow.state_proj(pad_vector(state, self.smolvla_config.max_state_dim))[:, None]
        mask = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)
        return TokenGroup("state", Role.STATE, tokens, mask)

    def text_features(self, tokens: Tensor) -> Tensor:
        return self.vlm.embed_language_tokens(tokens)

    def run_prefix(self, embeddings: Tensor, attention: Tensor, positions: Tensor) -> Tensor:
        # A cache is requested only because SmolVLA's prefix-only path runs every layer as
        # self-attention when it fills one; the cache itself is discarded.
        (outputs, _), _ = self.vlm.forward(
            attention_mask=attention,
            position_ids=positions,
            past_key_values=None,
            inputs_embeds=[embeddings, None],
            use_cache=True,
        )
        return outputs

    def pad_actions(self, actions: Tensor) -> Tensor:
        return pad_vector(actions, self.smolvla_config.max_action_dim)

    def action_loss(
        self,
        prefix: list[TokenGroup],
        observation: Observation,
        actions: Tensor,
        noise: Tensor | None = None,
        time: Tensor | None = None,
    ) -> Tensor:
        action_dim = actions.shape[-1]
        actions, noise, time, noisy = flow_matching_inputs(self.flow, actions, noise, time, self.pad_actions)
        embeddings, visible, roles = concat_groups(prefix)
        suffix, suffix_visible, _ = self.flow.embed_suffix(noisy, time)
        attention = with_action_suffix(
            prefix_attention(visible, roles), visible, roles, causal_blocks(suffix.shape[1])
        )
        (_, suffix_out), _ = self.vlm.forward(
            attention_mask=attention,
            position_ids=position_ids(torch.cat([visible, suffix_visible], dim=1), roles),
            past_key_values=None,
            inputs_embeds=[embeddings, suffix],
            use_cache=False,
        )
        velocity = self.flow.action_out_proj(suffix_out[:, -self.smolvla_config.chunk_size :].float())
        return torch.nn.functional.mse_loss(noise - actions, velocity, reduction="none")[..., :action_dim]

    def sample_actions(
        self, prefix: list[TokenGroup], observation: Observation, noise: Tensor | None = None
    ) -> Tensor:
        embeddings, visible, roles = concat_groups(prefix)
        shape = (embeddings.shape[0], self.smolvla_config.chunk_size, self.smolvla_config.max_action_dim)
        noise = self.flow.sample_noise(shape, embeddings.device) if noise is None else self.pad_actions(noise)
        _, cache = self.vlm.forward(
            attention_mask=prefix_attention(visible, roles),
            position_ids=position_ids(visible, roles),
            past_key_values=None,
            inputs_embeds=[embeddings, None],
            use_cache=True,
        )
        actions = euler_integrate(
            lambda x_t, t: self._denoise_step(visible, roles, cache, x_t, t),
            noise,
            self.smolvla_config.num_steps,
        )
        return actions[..., : self.action_dim]

    def _denoise_step(self, visible: Tensor, roles: Tensor, cache, x_t: Tensor, t: Tensor) -> Tensor:
        """The velocity at (x_t, t) over a cached prefix: LeRobot's `VLAFlowMatching.denoise_step`, with
        the suffix numbered on from the positions the prefix takes (`positions_taken`).

        FuSe's after-context tokens take none, as in the training pass; LeRobot's step numbers the suffix
        on from every visible prefix token.
        """
        suffix, suffix_visible, suffix_blocks = self.flow.embed_suffix(x_t, t)
        batch, prefix_len = visible.shape
        prefix_keys = visible[:, None, :].expand(batch, suffix.shape[1], prefix_len)
        attention = torch.cat([prefix_keys, make_att_2d_masks(suffix_visible, suffix_blocks)], dim=2)
        positions = positions_taken(visible, roles) + torch.cumsum(suffix_visible, dim=1) - 1
        (_, suffix_out), _ = self.vlm.forward(
            attention_mask=attention,
            position_ids=positions,
            past_key_values=cache,
            inputs_embeds=[None, suffix],
            use_cache=self.smolvla_config.use_cache,
        )
        if cache is not None:
            cache.crop(prefix_len)  # the self-attention layers appended the suffix's keys and values
        return self.flow.action_out_proj(suffix_out[:, -self.smolvla_config.chunk_size :].float())
