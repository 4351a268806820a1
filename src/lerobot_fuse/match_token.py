"""An extension of FuSe, not in the paper: a learned touch-language match as a token of the action pass.

FuSe's contrastive head learns a score between what the sensors show (a pass without language) and a
command. On the bag task the actions have to make exactly that comparison (does what the fingers feel
belong to the named object?), and behaviour cloning alone does not learn it from a few hundred
demonstrations (docs/reproduce.md, rows B1-B13). With ``--policy.match_token=true`` the score of the
current observation against the instruction the policy acts on becomes one more token of the action
pass (group `MATCH`, seen by no auxiliary pass), so the expert can read the comparison FuSe already
trains. The score is computed without gradient: behaviour cloning trains the token's embedding, never
the contrastive head, which keeps the head's meaning what its own loss makes it.

``--policy.match_source=generative`` scores with the generative head instead: the log-likelihood of the
instruction's tactile command (from the language table: how the named object feels, in words) given the
tactile-only pass, i.e. how well the command describes what the fingers feel. On the bag's decision
frames this separates the named object from another far better than the contrastive score (ROC AUC 1.00
against 0.51 for one checkpoint; docs/reproduce.md B33), and the actions take a match only when it is
nearly exact (B24-B27). A frame whose instruction has no tactile command gets a masked token.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_fuse.attention import Role, TokenGroup
from lerobot_fuse.contrastive import ContrastiveHead, soft_normalize
from lerobot_fuse.generative import DescriptionDecoder
from lerobot_fuse.vocabulary import COMBINATIONS, TACTILE

MATCH = "match"
# The sensors of the generative match's pass: the command it scores is the one naming exactly these.
GENERATIVE_MATCH_SENSORS = frozenset({TACTILE})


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


def generative_score(
    decoder: DescriptionDecoder, readouts: Tensor, command_tokens: Tensor, command_mask: Tensor
) -> Tensor:
    """Log-likelihood (B,) of each sample's tactile command given its tactile-only pass.

    Args:
        decoder: The trained description decoder.
        readouts: (B, R, D) readout outputs of the pass showing only `GENERATIVE_MATCH_SENSORS`.
        command_tokens: (B, T) the command naming those sensors, tokenised as for the generative loss.
        command_mask: (B, T) bool, True on real tokens.
    """
    modality = torch.full(
        (readouts.shape[0],), COMBINATIONS.index(GENERATIVE_MATCH_SENSORS), device=readouts.device
    )
    return decoder.log_likelihood(readouts, modality, command_tokens, command_mask)


class MatchToken(nn.Module):
    """Embeds the detached match score as one token of the action pass."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.embed = nn.Linear(1, width)

    def forward(self, score: Tensor, present: Tensor | None = None, role: Role = Role.CONTEXT) -> TokenGroup:
        """(B,) scores -> a one-token `MATCH` group of `role`.

        Samples where `present` (B,) is False are masked.
        """
        tokens = self.embed(score.detach()[:, None, None])
        mask = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)
        if present is not None:
            mask = mask & present[:, None]
        return TokenGroup(MATCH, role, tokens, mask)
