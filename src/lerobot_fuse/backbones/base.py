"""The small interface between FuSe and a pretrained vision-language-action backbone."""

from __future__ import annotations

from abc import ABC, abstractmethod

from torch import Tensor, nn

from lerobot_fuse.attention import TokenGroup


class Backbone(nn.Module, ABC):
    """What FuSe asks of a backbone. Attention rules come from `lerobot_fuse.attention`.

    Attributes:
        width: Width of the trunk's tokens (new sensor tokens are projected to it).
        tokenizer: The backbone's text tokenizer (a `transformers` tokenizer).
    """

    width: int

    @property
    @abstractmethod
    def tokenizer(self): ...

    @abstractmethod
    def camera_groups(self, batch: dict[str, Tensor]) -> list[TokenGroup]:
        """Embeds the configured cameras of a batch (CONTEXT groups, one per camera)."""

    @abstractmethod
    def language_group(self, tokens: Tensor, mask: Tensor) -> TokenGroup:
        """Embeds instruction tokens (B, T) with their (B, T) bool mask as a CONTEXT group."""

    @abstractmethod
    def state_group(self, batch: dict[str, Tensor]) -> TokenGroup:
        """Embeds the proprioceptive state as a STATE group."""

    @abstractmethod
    def text_features(self, tokens: Tensor) -> Tensor:
        """The frozen text features of tokens (B, T) -> (B, T, width), for the contrastive loss."""

    @abstractmethod
    def encode(self, groups: list[TokenGroup]) -> Tensor:
        """Runs the trunk over a prefix; returns its output tokens (B, L, width)."""

    def encode_segments(self, segments: list[list[TokenGroup]]) -> list[Tensor]:
        """Runs the trunk over several independent prefixes; returns each one's output tokens.

        The default runs `encode` once per prefix; a backbone that accepts an arbitrary attention mask
        packs them into one call (`lerobot_fuse.attention.packed_prefixes`) with the same outputs.
        """
        return [self.encode(groups) for groups in segments]

    @abstractmethod
    def action_loss(
        self,
        groups: list[TokenGroup],
        actions: Tensor,
        noise: Tensor | None = None,
        time: Tensor | None = None,
    ) -> Tensor:
        """Per-element action loss (B, chunk, action_dim) of normalised actions (B, chunk, action_dim)."""

    @abstractmethod
    def sample_actions(self, groups: list[TokenGroup], noise: Tensor | None = None) -> Tensor:
        """Normalised actions (B, chunk, action_dim) for a prefix."""

    @abstractmethod
    def load_pretrained_weights(self) -> dict[str, list[str]]:
        """Loads the backbone checkpoint; returns {"loaded", "missing", "unexpected", "mismatched"} keys."""
