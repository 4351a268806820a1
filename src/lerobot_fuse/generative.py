"""FuSe's generative loss: describe what a combination of sensors perceives, in language.

For each non-empty combination of {visual, tactile, audio}, the trunk runs with the other sensors
masked out through attention and no instruction; one decoder shared by all combinations reads that
pass's language readouts and is told which combination it sees by a learned modality token (its first
input token). It is autoregressive (teacher-forced cross-entropy in training, greedy decoding in
`generate`), so the policy can describe what it touches or hears in free text.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_fuse.vocabulary import COMBINATIONS, MODALITIES


def combination_index(sensors: tuple[str, ...] | list[str] | frozenset[str]) -> int:
    """Index in `COMBINATIONS` of a set of sensor names; a clear error for anything else."""
    wanted = frozenset(sensors)
    if wanted not in COMBINATIONS:
        raise ValueError(f"sensors must be a non-empty subset of {MODALITIES}, found {sorted(wanted)}")
    return COMBINATIONS.index(wanted)


class DescriptionDecoder(nn.Module):
    """A small causal transformer decoder over the backbone tokenizer's vocabulary.

    Input sequence: [modality token, t_1, ..., t_T]; targets: [t_1, ..., t_T, eos]. The decoder
    cross-attends to the readout outputs, projected to its width.
    """

    def __init__(
        self,
        vocab_size: int,
        context_dim: int,
        width: int,
        num_layers: int,
        num_heads: int,
        max_length: int,
        eos_token_id: int,
        num_modalities: int = len(COMBINATIONS),
    ):
        super().__init__()
        self.max_length = max_length
        self.eos_token_id = eos_token_id
        self.token_embedding = nn.Embedding(vocab_size, width)
        self.modality_embedding = nn.Embedding(num_modalities, width)
        self.position_embedding = nn.Parameter(torch.randn(1, max_length + 1, width) * 0.02)
        self.context_projection = nn.Linear(context_dim, width)
        layer = nn.TransformerDecoderLayer(
            width, num_heads, dim_feedforward=4 * width, dropout=0.0, batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, num_layers)
        self.norm = nn.LayerNorm(width)
        self.lm_head = nn.Linear(width, vocab_size)

    def _logits(self, context: Tensor, modality: Tensor, tokens: Tensor) -> Tensor:
        inputs = torch.cat([self.modality_embedding(modality)[:, None], self.token_embedding(tokens)], dim=1)
        inputs = inputs + self.position_embedding[:, : inputs.shape[1]]
        length = inputs.shape[1]
        causal = torch.ones(length, length, dtype=torch.bool, device=inputs.device).triu(1)
        hidden = self.decoder(inputs, self.context_projection(context), tgt_mask=causal)
        return self.lm_head(self.norm(hidden))

    def _targets(self, tokens: Tensor, token_mask: Tensor) -> tuple[Tensor, Tensor]:
        """Clipped tokens and their targets: the tokens, eos right after the last real one, then -100."""
        tokens = tokens[:, : self.max_length]
        token_mask = token_mask[:, : self.max_length]
        lengths = token_mask.sum(dim=1)
        targets = torch.full(
            (tokens.shape[0], tokens.shape[1] + 1), -100, dtype=torch.long, device=tokens.device
        )
        targets[:, :-1] = torch.where(token_mask, tokens, torch.full_like(tokens, -100))
        targets[torch.arange(tokens.shape[0], device=tokens.device), lengths] = self.eos_token_id
        return tokens, targets

    def loss(
        self, context: Tensor, modality: Tensor, tokens: Tensor, token_mask: Tensor, valid: Tensor
    ) -> Tensor:
        """Teacher-forced next-token cross-entropy, averaged over the valid target tokens.

        Args:
            context: (N, R, D) readout outputs.
            modality: (N,) long index into `COMBINATIONS`.
            tokens: (N, T) description token ids, right-padded, without special tokens.
            token_mask: (N, T) bool, true on real tokens.
            valid: (N,) bool; invalid descriptions (empty commands) add nothing.
        """
        tokens, targets = self._targets(tokens, token_mask)
        targets[~valid] = -100
        logits = self._logits(context, modality, tokens)
        if not (targets != -100).any():
            return logits.sum() * 0.0
        return F.cross_entropy(logits.flatten(0, 1), targets.flatten(), ignore_index=-100)

    def log_likelihood(self, context: Tensor, modality: Tensor, tokens: Tensor, token_mask: Tensor) -> Tensor:
        """Log-probability (N,) of each description given its context: its tokens and eos, summed.

        Same arguments as `loss` (without `valid`); how well a text describes what the context shows.
        """
        tokens, targets = self._targets(tokens, token_mask)
        logits = self._logits(context, modality, tokens)
        log_probs = -F.cross_entropy(logits.transpose(1, 2), targets, ignore_index=-100, reduction="none")
        return log_probs.sum(dim=1)

    @torch.no_grad()
    def generate(self, context: Tensor, modality: Tensor, max_length: int | None = None) -> list[list[int]]:
        """Greedy decoding until eos or `max_length` tokens; returns the token ids without eos."""
        max_length = min(max_length or self.max_length, self.max_length)
        tokens = torch.zeros(context.shape[0], 0, dtype=torch.long, device=context.device)
        finished = torch.zeros(context.shape[0], dtype=torch.bool, device=context.device)
        for _ in range(max_length):
            next_token = self._logits(context, modality, tokens)[:, -1].argmax(dim=-1)
            finished |= next_token == self.eos_token_id
            tokens = torch.cat([tokens, next_token[:, None]], dim=1)
            if finished.all():
                break
        out = []
        for row in tokens.tolist():
            out.append(row[: row.index(self.eos_token_id)] if self.eos_token_id in row else row)
        return out
