"""Who may attend to whom in FuSe's prefix: the one place these rules are written down.

The prefix is a list of token groups, each with a role:

- ``CONTEXT``: cameras, language, tactile and audio tokens. One bidirectional block: every context token
  attends to every visible context token.
- ``STATE``: proprioception. Attends to the visible context and to itself; context does not attend to it
  (SmolVLA's layout: the state opens a new block after images and language).
- ``READOUT``: FuSe's language readout tokens. Attend to everything visible (context, state, readouts);
  nothing but readouts attends to them, so adding them never changes any other token's output.

A token is *visible* when its group's per-sample mask is true: padding and sensors masked out (absent,
invalid or excluded from a generative pass) are invisible to every token. Inputs of invisible tokens
therefore cannot change any visible output. Each token also attends to itself, so no row is empty.

Action tokens (the backbone's suffix) attend to every visible non-readout prefix token; the prefix never
attends to them. How suffix tokens see each other is the backbone's rule, given as block starts
(`with_action_suffix`): SmolVLA's action tokens are causal (every token starts a block), pi0's suffix is a
state token followed by one bidirectional block of actions, pi05's is one bidirectional block. Where the
state sits (a STATE group in the prefix, a suffix token, or text in the prompt) is also the backbone's
choice. Readouts are never in an action pass.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import torch
from torch import Tensor


class Role(IntEnum):
    CONTEXT = 0
    STATE = 1
    READOUT = 2


# ATTENDS[query_role][key_role]: may a query token of this role attend to a key token of that role?
ATTENDS = {
    Role.CONTEXT: {Role.CONTEXT: True, Role.STATE: False, Role.READOUT: False},
    Role.STATE: {Role.CONTEXT: True, Role.STATE: True, Role.READOUT: False},
    Role.READOUT: {Role.CONTEXT: True, Role.STATE: True, Role.READOUT: True},
}


@dataclass
class TokenGroup:
    """Consecutive prefix tokens that share a role and a visibility mask.

    Attributes:
        name: What the tokens are ("camera:observation.images.primary", "language", "tactile", ...).
        role: Their `Role`.
        tokens: (B, n, D) embeddings.
        mask: (B, n) bool, true where a token is visible.
    """

    name: str
    role: Role
    tokens: Tensor
    mask: Tensor


def concat_groups(groups: list[TokenGroup]) -> tuple[Tensor, Tensor, Tensor]:
    """Concatenates groups into (embeddings (B, L, D), visibility (B, L), roles (L,))."""
    embeddings = torch.cat([g.tokens for g in groups], dim=1)
    visible = torch.cat([g.mask for g in groups], dim=1)
    roles = torch.cat([torch.full((g.tokens.shape[1],), int(g.role), dtype=torch.long) for g in groups]).to(
        embeddings.device
    )
    return embeddings, visible, roles


def prefix_attention(visible: Tensor, roles: Tensor) -> Tensor:
    """(B, L, L) bool mask: entry [b, i, j] is true when token i may attend to token j."""
    table = torch.tensor(
        [[ATTENDS[Role(q)][Role(k)] for k in range(len(Role))] for q in range(len(Role))],
        dtype=torch.bool,
        device=visible.device,
    )
    allowed = table[roles[:, None], roles[None, :]]
    attend = allowed[None] & visible[:, None, :]
    eye = torch.eye(roles.shape[0], dtype=torch.bool, device=visible.device)
    return attend | eye[None]


def position_ids(visible: Tensor) -> Tensor:
    """Rotary positions counting visible tokens only, as SmolVLA does for padding."""
    return torch.cumsum(visible.long(), dim=1) - 1


def packed_prefixes(segments: list[tuple[Tensor, Tensor]]) -> tuple[Tensor, Tensor]:
    """Attention mask and positions of independent prefixes packed into one sequence.

    Each segment, given as its (visibility (B, L_i), roles (L_i,)), keeps its own `prefix_attention` and
    `position_ids`; no token attends across segments. A trunk run over the packed sequence gives every
    segment's tokens exactly the outputs a run over that segment alone would.

    Returns:
        (B, L, L) bool attention mask (block-diagonal) and (B, L) positions, L = sum of the L_i.
    """
    batch = segments[0][0].shape[0]
    total = sum(visible.shape[1] for visible, _ in segments)
    device = segments[0][0].device
    attention = torch.zeros(batch, total, total, dtype=torch.bool, device=device)
    start = 0
    for visible, roles in segments:
        end = start + visible.shape[1]
        attention[:, start:end, start:end] = prefix_attention(visible, roles)
        start = end
    positions = torch.cat([position_ids(visible) for visible, _ in segments], dim=1)
    return attention, positions


def with_action_suffix(
    prefix_att: Tensor, prefix_visible: Tensor, roles: Tensor, block_starts: Tensor | list[bool]
) -> Tensor:
    """Extends a prefix mask with the backbone's action suffix.

    Prefix tokens never attend to suffix tokens; suffix tokens attend to visible non-readout prefix tokens
    and to the suffix tokens of their own block and of earlier blocks.

    Args:
        prefix_att: (B, L, L) prefix mask from `prefix_attention`.
        prefix_visible: (B, L) prefix visibility.
        roles: (L,) prefix roles.
        block_starts: (S,) bool, true where a suffix token opens a new block (LeRobot's suffix
            ``att_masks``): all true is causal, one leading true is bidirectional.

    Returns:
        (B, L + S, L + S) bool attention mask.
    """
    batch, prefix_len = prefix_visible.shape
    device = prefix_visible.device
    starts = torch.as_tensor(block_starts, dtype=torch.long, device=device)
    suffix_len = starts.shape[0]
    readable = prefix_visible & (roles != int(Role.READOUT))[None]
    top = torch.cat(
        [prefix_att, torch.zeros(batch, prefix_len, suffix_len, dtype=torch.bool, device=device)], dim=2
    )
    block = torch.cumsum(starts, dim=0)
    among_suffix = block[None, :] <= block[:, None]
    bottom = torch.cat(
        [
            readable[:, None, :].expand(batch, suffix_len, prefix_len),
            among_suffix[None].expand(batch, -1, -1),
        ],
        dim=2,
    )
    return torch.cat([top, bottom], dim=1)


def causal_blocks(length: int) -> list[bool]:
    """Block starts of a causal suffix (each token sees itself and the tokens before it)."""
    return [True] * length
