"""Who may attend to whom in FuSe's prefix: the one place these rules are written down.

The prefix is a list of token groups, each with a role:

- ``CONTEXT``: cameras, language, tactile and audio tokens. One bidirectional block: every context token
  attends to every visible context token.
- ``SENSOR``: FuSe's tokens (tactile, audio, history, match) when `FuseConfig.sensor_attention` is
  ``"after_context"``. Attend to the visible context and to each other; context does not attend to them,
  so adding them leaves the camera and language outputs of a frozen trunk as they were before finetuning;
  they take no rotary position either (`position_ids`), so no token after them moves.
- ``STATE``: proprioception. Attends to the visible context, sensors and itself; neither attends to it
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
    SENSOR = 3


# ATTENDS[query_role][key_role]: may a query token of this role attend to a key token of that role?
ATTENDS = {
    Role.CONTEXT: {Role.CONTEXT: True, Role.STATE: False, Role.READOUT: False, Role.SENSOR: False},
    Role.STATE: {Role.CONTEXT: True, Role.STATE: True, Role.READOUT: False, Role.SENSOR: True},
    Role.READOUT: {Role.CONTEXT: True, Role.STATE: True, Role.READOUT: True, Role.SENSOR: True},
    Role.SENSOR: {Role.CONTEXT: True, Role.STATE: False, Role.READOUT: False, Role.SENSOR: True},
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
    """(B, L, L) bool mask: entry [b, i, j] is true when token i may attend to token j.

    Args:
        visible: (B, L) visibility.
        roles: (L,) roles shared by the batch, or (B, L) per sample (segments of different layouts
            stacked along the batch, `batch_segments`).
    """
    table = torch.tensor(
        [[ATTENDS[Role(q)][Role(k)] for k in range(len(Role))] for q in range(len(Role))],
        dtype=torch.bool,
        device=visible.device,
    )
    roles = roles if roles.ndim == 2 else roles[None]
    allowed = table[roles[:, :, None], roles[:, None, :]]
    attend = allowed & visible[:, None, :]
    eye = torch.eye(roles.shape[1], dtype=torch.bool, device=visible.device)
    return attend | eye[None]


def position_ids(visible: Tensor, roles: Tensor | None = None, shift_for_sensors: bool = False) -> Tensor:
    """Rotary positions counting visible tokens only, as SmolVLA does for padding.

    With `roles`, ``SENSOR`` tokens (``sensor_attention="after_context"``) do not advance the count: they
    share the position of the token before them (the instruction's last), and every other token keeps
    the position it had without them. SmolVLA needs unchanged absolute positions: its cross-attention
    layers read the prefix's keys after rotation and number the action expert's queries from 0, so only
    then does a frozen trunk compute for the pretrained tokens what it did before finetuning (the `cpu`
    run's untrained after-context FuSe on buttons frames: behaviour-cloning loss 0.491 with every token
    counted, 0.480 with the sensor tokens numbered on, 0.472 with this rule, 0.471 with them masked).
    `shift_for_sensors` adds the number S of visible sensor tokens of the sequence to every position: the
    same relative positions, for trunks whose rotary attention reads nothing else (pi0, pi05) and whose
    LeRobot denoising numbers the suffix on from the count of all visible prefix tokens.

    Args:
        visible: (B, L) visibility.
        roles: (L,) or (B, L) roles of the first tokens; tokens past them (a suffix) count as usual.
        shift_for_sensors: Add S to every position (see above).
    """
    if roles is None:
        return torch.cumsum(visible.long(), dim=1) - 1
    sensor = _sensor_tokens(visible, roles)
    positions = torch.cumsum((visible & ~sensor).long(), dim=1) - 1
    if shift_for_sensors:
        positions = positions + (visible & sensor).sum(dim=1, keepdim=True)
    return positions


def positions_taken(visible: Tensor, roles: Tensor) -> Tensor:
    """(B, 1) how many positions a prefix takes for the suffix after it: its visible non-sensor tokens."""
    return (visible & ~_sensor_tokens(visible, roles)).sum(dim=1, keepdim=True)


def _sensor_tokens(visible: Tensor, roles: Tensor) -> Tensor:
    """(B, L) bool: which tokens are ``SENSOR`` tokens (`roles` may cover only the first of the L)."""
    roles = roles if roles.ndim == 2 else roles[None].expand(visible.shape[0], -1)
    return torch.nn.functional.pad(roles == int(Role.SENSOR), (0, visible.shape[1] - roles.shape[1]))


@dataclass
class SegmentBatch:
    """Independent prefixes of similar length stacked along the batch for one trunk call.

    Attributes:
        indices: Which segments (positions in the list given to `batch_segments`), in stacking order:
            rows ``k * B : (k + 1) * B`` hold segment ``indices[k]``.
        lengths: Each stacked segment's own length (its tokens come first in its rows, padding after).
        embeddings: (len(indices) * B, L, D), L the longest of them; padding is zeros.
        attention: (len(indices) * B, L, L) each segment's own `prefix_attention`; padding is invisible.
        positions: (len(indices) * B, L) each segment's own `position_ids`.
    """

    indices: list[int]
    lengths: list[int]
    embeddings: Tensor
    attention: Tensor
    positions: Tensor


def batch_segments(
    segments: list[tuple[Tensor, Tensor, Tensor]], min_fill: float = 0.5
) -> list[SegmentBatch]:
    """Groups independent prefixes into trunk calls: similar lengths stacked along the batch.

    No token attends across segments, so each segment's outputs are those of a call on it alone; the
    attention computed is the sum of the segments' own (squared lengths), not that of one long packed
    sequence. Segments shorter than `min_fill` times a call's longest go to the next call, so padding
    costs at most ``1 / min_fill`` times the tokens of a call.

    Args:
        segments: Per segment, the (embeddings (B, L_i, D), visibility (B, L_i), roles (L_i,)) of
            `concat_groups`.
        min_fill: Shortest segment length that joins a call, as a fraction of its longest.
    """
    order = sorted(range(len(segments)), key=lambda i: -segments[i][0].shape[1])
    calls: list[list[int]] = []
    for index in order:
        if not calls or segments[index][0].shape[1] < min_fill * segments[calls[-1][0]][0].shape[1]:
            calls.append([])
        calls[-1].append(index)
    batches = []
    for indices in calls:
        length = segments[indices[0]][0].shape[1]
        embeddings, visible, roles = [], [], []
        for index in indices:
            tokens, seen, role = segments[index]
            pad = length - tokens.shape[1]
            embeddings.append(torch.nn.functional.pad(tokens, (0, 0, 0, pad)))
            visible.append(torch.nn.functional.pad(seen, (0, pad), value=False))
            padded_roles = torch.nn.functional.pad(role, (0, pad), value=int(Role.CONTEXT))
            roles.append(padded_roles[None].expand(tokens.shape[0], -1))
        visible_all, all_roles = torch.cat(visible), torch.cat(roles)
        batches.append(
            SegmentBatch(
                indices=indices,
                lengths=[segments[i][0].shape[1] for i in indices],
                embeddings=torch.cat(embeddings),
                attention=prefix_attention(visible_all, all_roles),
                positions=position_ids(visible_all, all_roles),
            )
        )
    return batches


def shared_block_attention(
    shared: tuple[Tensor, Tensor], segments: list[tuple[Tensor, Tensor]], sees_shared: list[bool]
) -> tuple[Tensor, Tensor]:
    """Attention mask and positions of one sequence: a shared block, then segments that may read it.

    The shared block's tokens attend among themselves only (`prefix_attention`), so their outputs are
    computed once for every segment that reads them. Segment i's tokens attend to their own segment by
    `prefix_attention` and, when ``sees_shared[i]``, to the visible shared tokens as the role rules
    allow; its positions continue after the shared block's when it reads it and start at 0 otherwise,
    so a segment's tokens get exactly the attention and positions they would have after the shared
    block in a prefix of their own in which the shared tokens do not attend to them.

    Args:
        shared: The shared block's (visibility (B, S), roles (S,)).
        segments: Per segment, (visibility (B, L_i), roles (L_i,)).
        sees_shared: Per segment, whether it reads the shared block.

    Returns:
        (B, S + sum L_i, S + sum L_i) bool attention mask and (B, S + sum L_i) positions.
    """
    shared_visible, shared_roles = shared
    batch, size = shared_visible.shape
    total = size + sum(visible.shape[1] for visible, _ in segments)
    attention = torch.zeros(batch, total, total, dtype=torch.bool, device=shared_visible.device)
    attention[:, :size, :size] = prefix_attention(shared_visible, shared_roles)
    positions = [position_ids(shared_visible, shared_roles)]
    start = size
    for (visible, roles), sees in zip(segments, sees_shared, strict=True):
        end = start + visible.shape[1]
        # The segment as the tail of a prefix [shared, segment]: its rows of that prefix's mask.
        joint_visible = torch.cat([shared_visible & sees, visible], dim=1)
        joint_roles = torch.cat([shared_roles, roles])
        joint = prefix_attention(joint_visible, joint_roles)[:, size:]
        attention[:, start:end, :size] = joint[:, :, :size]
        attention[:, start:end, start:end] = joint[:, :, size:]
        positions.append(position_ids(joint_visible, joint_roles)[:, size:])
        start = end
    return attention, torch.cat(positions, dim=1)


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
