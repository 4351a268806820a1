"""An extension of FuSe, not in the paper: the contrastive score as a token of the action pass.

FuSe's contrastive head learns a score between what the sensors show (a pass without language) and a
command. On the bag task the actions have to make exactly that comparison (does what the fingers feel
belong to the named object?), and behaviour cloning alone does not learn it from a few hundred
demonstrations (docs/reproduce.md, rows B1-B13). With ``--policy.match_token=true`` the score of the
current observation against the instruction the policy acts on becomes one more token of the action
pass (group `MATCH`, seen by no auxiliary pass), so the expert can read the comparison FuSe already
trains. The score is computed without gradient: behaviour cloning trains the token's embedding, never
the contrastive head, which keeps the head's meaning what its own loss makes it.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_fuse.attention import Role, TokenGroup
from lerobot_fuse.contrastive import ContrastiveHead, soft_normalize

MATCH = "match"


def contrastive_score(
    head: ContrastiveHead, readouts: Tensor, text_features: Tensor, text_mask: Tensor
) -> Tensor:
    """The contrastive logit of each sample's observation against its own text (B,).

    Args:
        head: The trained contrastive head.
        readouts: (B, R, D) readout outputs of the all-sensor pass without language.
        text_features: (B, T, D) the text's token features (`Backbone.text_features`).
        text_mask: (B, T) bool, True on real tokens.
    """
    observation = soft_normalize(head.embed_observation(readouts))
    language = soft_normalize(head.embed_language(text_features, text_mask))
    return (observation * language).sum(dim=-1) * head.temperature


class MatchToken(nn.Module):
    """Embeds the detached contrastive score as one token of the action pass."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.embed = nn.Linear(1, width)

    def forward(self, score: Tensor) -> TokenGroup:
        """(B,) scores -> a one-token `MATCH` group."""
        tokens = self.embed(score.detach()[:, None, None])
        mask = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)
        return TokenGroup(MATCH, Role.CONTEXT, tokens, mask)
