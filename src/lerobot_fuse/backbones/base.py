"""The small interface between FuSe and a pretrained vision-language-action backbone.

A backbone adapter owns the LeRobot module of the pretrained policy (so checkpoint keys stay LeRobot's)
and rebuilds only what FuSe changes: the prefix is assembled from token groups, its attention mask comes
from `lerobot_fuse.attention`, and new sensor tokens join it where the backbone says (`prefix`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import torch
from safetensors.torch import load_file
from torch import Tensor, nn

from lerobot_fuse.attention import (
    TokenGroup,
    batch_segments,
    concat_groups,
    position_ids,
    prefix_attention,
    shared_block_attention,
)


def resolve_checkpoint_dir(path: str) -> Path:
    """A local checkpoint directory for a hub id or path (only config and weights are fetched)."""
    local = Path(path)
    if local.is_dir():
        return local
    from huggingface_hub import snapshot_download

    return Path(snapshot_download(repo_id=path, allow_patterns=["config.json", "model.safetensors"]))


@dataclass
class Observation:
    """Everything a backbone embeds of one batch, handed over in one call (`Backbone.embed_observation`).

    Attributes:
        cameras: One CONTEXT group per camera (the "visual" modality of FuSe's passes).
        language: The instruction as a CONTEXT group (left out of the auxiliary passes).
        state: The proprioception as a STATE prefix group, or None where the backbone puts the state
            elsewhere (pi0: a suffix token; pi05: text in the prompt).
        action_inputs: What the action part needs besides the prefix (pi0: the padded state).
    """

    cameras: list[TokenGroup]
    language: TokenGroup
    state: TokenGroup | None = None
    action_inputs: dict[str, Tensor] = field(default_factory=dict)

    @property
    def batch_size(self) -> int:
        return self.language.tokens.shape[0]


class Backbone(nn.Module, ABC):
    """What FuSe asks of a backbone. Attention rules come from `lerobot_fuse.attention`.

    Class attributes:
        module_name: Attribute holding LeRobot's own module (its state-dict keys are the checkpoint's).
        checkpoint_prefix: Prefix of that module's keys in the backbone checkpoint's ``model.safetensors``.

    Attributes:
        width: Width of the trunk's tokens (new sensor tokens are projected to it).
        action_dim: Size of the (unpadded) action vector FuSe trains on.
        chunk_size: Actions per chunk.
    """

    module_name: ClassVar[str]
    checkpoint_prefix: ClassVar[str] = "model."
    width: int
    action_dim: int
    chunk_size: int

    def __init__(self, checkpoint_dir: Path):
        super().__init__()
        self.checkpoint_dir = Path(checkpoint_dir)

    @property
    @abstractmethod
    def tokenizer(self): ...

    @classmethod
    @abstractmethod
    def tokenizer_name(cls, fuse_config) -> str:
        """Name or directory of the backbone's tokenizer, for the preprocessor (no model is built)."""

    @classmethod
    @abstractmethod
    def processor_steps(cls, fuse_config, tokenizer_name: str) -> tuple[list, list]:
        """The backbone's own preprocessing steps: (after FuSe's language step, after normalisation).

        The first list runs on the sampled instruction before the batch moves to the device (SmolVLA,
        pi0: newline and tokenizer); the second after state normalisation (pi05 writes the normalised
        state into the prompt, then tokenizes).
        """

    @classmethod
    @abstractmethod
    def load_bare_policy(cls, checkpoint_dir: str | Path, **config_overrides):
        """The bare LeRobot policy of a backbone checkpoint, loaded by LeRobot's own `from_pretrained`.

        What FuSe is compared with (the equivalence tests, the benchmarks).
        """

    @abstractmethod
    def embed_observation(self, batch: dict[str, Tensor]) -> Observation:
        """Embeds cameras, instruction and state of a preprocessed batch."""

    def prefix(
        self, observation: Observation, sensors: list[TokenGroup], with_language: bool = True
    ) -> list[TokenGroup]:
        """The prefix of a pass: where FuSe's sensor tokens join the backbone's own observation tokens.

        The default (SmolVLA, pi0, pi05) puts them in the bidirectional image+language block, after the
        language and before a prefix state token.
        """
        language = [observation.language] if with_language else []
        state = [observation.state] if observation.state is not None else []
        return [*observation.cameras, *language, *sensors, *state]

    @abstractmethod
    def text_features(self, tokens: Tensor) -> Tensor:
        """The text features of tokens (B, T) -> (B, T, width), for the contrastive loss."""

    def run_prefix(self, embeddings: Tensor, attention: Tensor, positions: Tensor) -> Tensor:
        """Runs the trunk over prefix embeddings (B, L, D) with a (B, L, L) bool mask and (B, L) positions.

        Returns its output tokens (B, L, width). A backbone whose trunk takes no arbitrary attention mask
        overrides `encode`, `encode_segments` and `encode_shared` instead.
        """
        raise NotImplementedError(f"{type(self).__name__} takes no arbitrary attention mask")

    def encode(self, groups: list[TokenGroup]) -> Tensor:
        """Runs the trunk over a prefix; returns its output tokens (B, L, width)."""
        embeddings, visible, roles = concat_groups(groups)
        return self.run_prefix(embeddings, prefix_attention(visible, roles), position_ids(visible, roles))

    def encode_segments(self, segments: list[list[TokenGroup]]) -> list[Tensor]:
        """Runs the trunk over several independent prefixes; returns each one's output tokens.

        Prefixes of similar length are stacked along the batch, one trunk call per group
        (`lerobot_fuse.attention.batch_segments`): the outputs are those of one call per prefix, and no
        attention is computed between tokens of different prefixes.
        """
        outputs: list[Tensor | None] = [None] * len(segments)
        for call in batch_segments([concat_groups(groups) for groups in segments]):
            out = self.run_prefix(call.embeddings, call.attention, call.positions)
            for rows, index, length in zip(
                out.chunk(len(call.indices)), call.indices, call.lengths, strict=True
            ):
                outputs[index] = rows[:, :length]
        return outputs

    def encode_shared(
        self, shared: list[TokenGroup], segments: list[list[TokenGroup]], sees_shared: list[bool]
    ) -> list[Tensor]:
        """Runs the trunk once over a shared block and segments that read it; returns each segment's outputs.

        The shared block attends to itself only, so it is computed once for all segments
        (`lerobot_fuse.attention.shared_block_attention`); each segment sees it when `sees_shared` says so.
        """
        embeddings, visible, roles = concat_groups(shared)
        parts = [concat_groups(groups) for groups in segments]
        attention, positions = shared_block_attention(
            (visible, roles), [(v, r) for _, v, r in parts], sees_shared
        )
        out = self.run_prefix(torch.cat([embeddings, *(e for e, _, _ in parts)], dim=1), attention, positions)
        return list(out[:, embeddings.shape[1] :].split([e.shape[1] for e, _, _ in parts], dim=1))

    @abstractmethod
    def action_loss(
        self,
        prefix: list[TokenGroup],
        observation: Observation,
        actions: Tensor,
        noise: Tensor | None = None,
        time: Tensor | None = None,
    ) -> Tensor:
        """Per-element action loss (B, chunk, action_dim) of normalised actions (B, chunk, action_dim).

        `noise` may be (B, chunk, action_dim) or already padded to the backbone's action width.
        """

    @abstractmethod
    def sample_actions(
        self, prefix: list[TokenGroup], observation: Observation, noise: Tensor | None = None
    ) -> Tensor:
        """Normalised actions (B, chunk, action_dim) for a prefix (the padding is cut off here)."""

    def checkpoint_state_dict(self) -> dict[str, Tensor]:
        """The backbone checkpoint's tensors under the checkpoint's key names (``model.safetensors``).

        An adapter whose checkpoints come in other key layouts remaps them here (pi0/pi05: LeRobot's own
        remapping of openpi's names).
        """
        weights = self.checkpoint_dir / "model.safetensors"
        if not weights.is_file():
            raise FileNotFoundError(f"backbone_path: no model.safetensors in {self.checkpoint_dir}")
        return load_file(str(weights))

    def load_pretrained_weights(self) -> dict[str, list[str]]:
        """Loads the backbone checkpoint into `module_name`.

        Returns:
            {"loaded", "missing", "unexpected", "mismatched"}: key lists; "loaded" and "missing" are named
            in this adapter's namespace (``<module_name>.<key>``), the others in the checkpoint's.
        """
        state = {
            key.removeprefix(self.checkpoint_prefix): value
            for key, value in self.checkpoint_state_dict().items()
            if key.startswith(self.checkpoint_prefix)
        }
        module = getattr(self, self.module_name)
        own = module.state_dict()
        mismatched = [k for k, v in state.items() if k in own and own[k].shape != v.shape]
        for key in mismatched:
            state.pop(key)
        result = module.load_state_dict(state, strict=False)
        return {
            "loaded": [f"{self.module_name}.{k}" for k in state if k not in result.unexpected_keys],
            "missing": [f"{self.module_name}.{k}" for k in result.missing_keys],
            "unexpected": list(result.unexpected_keys),
            "mismatched": mismatched,
        }


def flow_matching_inputs(
    core, actions: Tensor, noise: Tensor | None, time: Tensor | None, pad
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Padded actions and noise, time, and the noisy actions `t * noise + (1 - t) * actions` of a step.

    Args:
        core: The LeRobot flow-matching module whose `sample_noise` / `sample_time` draw what is not given.
        actions: (B, chunk, action_dim) normalised actions.
        noise: None, or (B, chunk, action_dim) or already padded noise.
        time: None, or (B,) flow times.
        pad: The backbone's padding of actions to its action width.
    """
    actions = pad(actions)
    noise = core.sample_noise(actions.shape, actions.device) if noise is None else pad(noise)
    time = core.sample_time(actions.shape[0], actions.device) if time is None else time
    t = time[:, None, None]
    return actions, noise, time, t * noise + (1 - t) * actions
