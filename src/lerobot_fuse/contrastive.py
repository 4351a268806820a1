"""FuSe's contrastive loss: observations (all sensors, no language) against each modal command.

Observation embedding: the language readouts of a pass without language, pooled, projected. Language
embedding: the command's token embeddings through a trainable projection, the *same* pooling block, and
a second projection. Logits are a normalised dot product times a learnable temperature; the loss is
CLIP's symmetric cross-entropy with in-batch negatives, computed per command type against the same
observation embedding and averaged. Under data parallelism the negatives come from every process.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_fuse.readouts import AttentionPooling


def soft_normalize(v: Tensor, epsilon: float = 0.1) -> Tensor:
    """`v / (|v| + epsilon)`: the released code's normalisation (bounded, no division by ~0)."""
    return v / (v.norm(dim=-1, keepdim=True) + epsilon)


def _gather_across_processes(x: Tensor) -> tuple[Tensor, int]:
    """All rows of `x` from every process (gradients flow back to each process's own rows).

    Returns the gathered tensor and the offset of this process's rows in it. Processes may hold
    different numbers of rows (a last, smaller batch): rows are padded to the largest count, and the
    caller's validity mask removes the padding.
    """
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return x, 0
    from torch.distributed.nn.functional import all_gather

    world, rank = dist.get_world_size(), dist.get_rank()
    count = torch.tensor([x.shape[0]], device=x.device)
    counts = [torch.zeros_like(count) for _ in range(world)]
    dist.all_gather(counts, count)
    counts = [int(c) for c in counts]
    padded = F.pad(x, (0,) * (2 * (x.ndim - 1)) + (0, max(counts) - x.shape[0]))
    parts = all_gather(padded)
    gathered = torch.cat([part[:n] for part, n in zip(parts, counts, strict=True)])
    return gathered, sum(counts[:rank])


def text_identity(tokens: Tensor, mask: Tensor) -> Tensor:
    """An int64 key per command, equal exactly when two commands have the same tokens.

    Args:
        tokens: (..., T) token ids.
        mask: (..., T) bool, True on real tokens (padding does not count).

    Returns:
        (...) int64 keys: a polynomial hash modulo a 61-bit prime (collisions are negligible for
        the few hundred distinct commands of a batch). An empty command gets key 0.
    """
    prime, base = (1 << 61) - 1, 1_000_003
    key = torch.zeros(tokens.shape[:-1], dtype=torch.int64, device=tokens.device)
    for t in range(tokens.shape[-1]):
        step = (key * base + tokens[..., t].long() + 1) % prime
        key = torch.where(mask[..., t], step, key)
    return key


def clip_loss(
    observation: Tensor,
    language: Tensor,
    valid: Tensor,
    temperature: Tensor,
    text_ids: Tensor | None = None,
) -> Tensor:
    """Symmetric InfoNCE over the batch (and every process's batch under data parallelism).

    Args:
        observation: (B, E) observation embeddings.
        language: (B, E) language embeddings; row i is the positive of observation i.
        valid: (B,) bool; invalid rows (an empty command) are neither positives nor negatives.
        temperature: Scalar multiplier of the similarities.
        text_ids: (B,) keys of the command texts (`text_identity`). A batch-mate whose command is the
            same text as row i's is no negative of row i: its pair is left out of row i's softmax (in
            both directions), since no embedding can tell identical texts apart. None: every other row
            is a negative.

    Returns:
        Mean of the observation->language and language->observation cross-entropies over the valid
        local rows (0 when there is none).
    """
    obs = soft_normalize(observation)
    lang = soft_normalize(language)
    all_obs, offset = _gather_across_processes(obs)
    all_lang, _ = _gather_across_processes(lang)
    all_valid, _ = _gather_across_processes(valid.float())
    all_valid = all_valid.bool()
    # Only valid local rows are scored: an invalid row's own column is blocked, so its loss is undefined.
    rows = valid.nonzero().squeeze(1)
    targets = rows + offset
    blocked = ~all_valid[None].expand(rows.numel(), -1)
    if text_ids is not None:
        all_ids, _ = _gather_across_processes(text_ids)
        same_text = text_ids[rows][:, None] == all_ids[None]
        same_text[torch.arange(rows.numel(), device=rows.device), targets] = False
        blocked = blocked | same_text
    lowest = torch.finfo(obs.dtype).min
    logits_o2l = (obs[rows] @ all_lang.T * temperature).masked_fill(blocked, lowest)
    logits_l2o = (lang[rows] @ all_obs.T * temperature).masked_fill(blocked, lowest)
    if rows.numel() == 0:
        return (logits_o2l.sum() + logits_l2o.sum()) * 0.0
    return 0.5 * (F.cross_entropy(logits_o2l, targets) + F.cross_entropy(logits_l2o, targets))


class ContrastiveHead(nn.Module):
    """Projections, shared pooling and temperature of the contrastive loss."""

    def __init__(self, width: int, embed_dim: int, pooling: AttentionPooling, temperature_init: float = 1.0):
        super().__init__()
        self.pooling = pooling
        self.text_projection = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width))
        self.observation_out = nn.Linear(width, embed_dim)
        self.language_out = nn.Linear(width, embed_dim)
        self.temperature = nn.Parameter(torch.tensor(float(temperature_init)))

    def embed_observation(self, readouts: Tensor) -> Tensor:
        """(B, R, D) readout outputs of the no-language pass -> (B, E)."""
        return self.observation_out(self.pooling(readouts))

    def embed_language(self, token_features: Tensor, token_mask: Tensor) -> Tensor:
        """(N, T, D) token embeddings of commands and their (N, T) bool mask -> (N, E)."""
        # A command with no token at all (an invalid, empty one) pools over one dummy position; its row
        # is excluded from the loss by its validity bit.
        padding = ~token_mask
        padding[:, 0] &= token_mask.any(dim=1)
        return self.language_out(self.pooling(self.text_projection(token_features), padding))

    def loss(
        self, observation: Tensor, commands: Tensor, valid: Tensor, text_ids: Tensor | None = None
    ) -> Tensor:
        """Average of `clip_loss` over the command types that have a valid command in the batch.

        Args:
            observation: (B, E) observation embeddings.
            commands: (B, K, E) embeddings of K command types.
            valid: (B, K) bool validity of each command.
            text_ids: (B, K) keys of the command texts (`text_identity`); batch-mates with the same
                text are not negatives of each other.
        """
        # Every type is computed on every process (the gathers must match); types with no valid
        # command in the local batch do not dilute the average.
        losses = torch.stack(
            [
                clip_loss(
                    observation,
                    commands[:, k],
                    valid[:, k],
                    self.temperature,
                    None if text_ids is None else text_ids[:, k],
                )
                for k in range(commands.shape[1])
            ]
        )
        present = valid.any(dim=0).float()
        return (losses * present).sum() / present.sum().clamp_min(1.0)
