"""FuSe's language readouts: learned tokens that read the observation, and the pooling block over them."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_fuse.attention import Role, TokenGroup


class LanguageReadouts(nn.Module):
    """`num_tokens` learned tokens appended to the prefix with the READOUT role (see `attention.py`)."""

    def __init__(self, num_tokens: int, width: int):
        super().__init__()
        self.tokens = nn.Parameter(torch.randn(1, num_tokens, width) * 0.02)

    def group(self, batch_size: int) -> TokenGroup:
        tokens = self.tokens.expand(batch_size, -1, -1)
        mask = torch.ones(batch_size, tokens.shape[1], dtype=torch.bool, device=tokens.device)
        return TokenGroup("readout", Role.READOUT, tokens, mask)


class AttentionPooling(nn.Module):
    """Multi-head attention pooling (one learned query) followed by a residual MLP, as Octo's MAP head."""

    def __init__(self, width: int, num_heads: int):
        super().__init__()
        if width % num_heads:
            raise ValueError(f"pooling_heads ({num_heads}) must divide the backbone width ({width})")
        self.query = nn.Parameter(torch.randn(1, 1, width) * 0.02)
        self.attention = nn.MultiheadAttention(width, num_heads, batch_first=True)
        self.norm = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width))

    def forward(self, tokens: Tensor, padding: Tensor | None = None) -> Tensor:
        """(B, n, D) tokens (and (B, n) bool, true where padded) -> (B, D)."""
        query = self.query.expand(tokens.shape[0], -1, -1)
        pooled, _ = self.attention(query, tokens, tokens, key_padding_mask=padding, need_weights=False)
        pooled = pooled[:, 0]
        return pooled + self.mlp(self.norm(pooled))
