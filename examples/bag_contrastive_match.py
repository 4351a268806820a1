"""Does a FuSe policy's contrastive head score the touch/command match where the bag policy must decide?

On the bag task the decision is made when the fingers first close on an object: lift it if it is the
named one, open and move on if not. This takes the first two frames of every contact in a recording and
scores each frame's observation (all sensors, no language) against that frame's own modal commands with
the checkpoint's contrastive head (`lerobot_fuse.match_token.contrastive_score`, the score
`--policy.match_token` hands to the actions). It prints, per command type, the ROC AUC of that score for
"touching the named object" against "touching another one" (0.5: the head does not tell them apart),
and, for the plain instruction, the mean score on as many frames touching nothing and the AUC of the
named object against those (a score that is as high while searching cannot say "lift" on its own).
The row "as in training" scores the instruction the training preprocessor hands the action pass (a
sampled modal command, rephrased with probability `rephrase_prob`): what `--policy.match_token` sees.
The row "generative: tactile" is `--policy.match_source=generative`'s score instead: the generative
head's log-likelihood of the frame's tactile command given the tactile-only pass.
For a checkpoint trained with `--policy.match_token=true` it also prints whether the actions read the
token: the behaviour-cloning loss on the same frames as recorded and with the scores of the frames on
the named object and of those on another object exchanged (a policy that acts on the token loses much).

Which object the fingers touch is not in an ordinary recording: pass a second recording of the same
episodes made with `sim record ... --privileged-match` (same task, episodes, seed and search), whose
state's eighth value is +1 / -1 / 0 while the fingers touch the target / another object / nothing.

Usage:
    python examples/bag_contrastive_match.py CHECKPOINT DATA_ROOT MATCH_DATA_ROOT [--frames 300]
"""

from __future__ import annotations

import argparse
import glob
import random
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE

from lerobot_fuse.match_token import GENERATIVE_MATCH_SENSORS, contrastive_score, generative_score
from lerobot_fuse.policy.loading import load_policy_and_processors
from lerobot_fuse.sensor_files import load_frame
from lerobot_fuse.vocabulary import (
    COMMAND_INDEX,
    COMMAND_MASK,
    COMMAND_ORDER,
    COMMAND_TOKENS,
    COMMAND_VALID,
    CONTRASTIVE_COMMANDS,
    MODALITIES,
    SIMPLE_COMMAND,
)

MATCH_INDEX = 7  # the probe's value follows the 7 values of the ordinary state


def recorded_states(root: Path) -> torch.Tensor:
    """Every frame's state (N, S) in data set order, read from the parquet files."""
    files = sorted(glob.glob(str(root / "data" / "*" / "*.parquet")))
    if not files:
        raise FileNotFoundError(f"no data/*/*.parquet under {root}")
    frames = pd.concat([pd.read_parquet(f, columns=["index", OBS_STATE]) for f in files]).sort_values("index")
    return torch.tensor(np.stack(frames[OBS_STATE].to_numpy()))


def decision_frames(match: torch.Tensor) -> tuple[list[int], list[int]]:
    """Indices of the first two frames of each contact: on the target, on another object."""
    touching = match != 0
    first = torch.zeros_like(touching)
    first[0] = touching[0]
    first[1:] = touching[1:] & ~touching[:-1]
    second = torch.zeros_like(touching)
    second[1:] = first[:-1] & touching[1:]
    decision = first | second
    return (decision & (match > 0)).nonzero().squeeze(1).tolist(), (decision & (match < 0)).nonzero().squeeze(
        1
    ).tolist()


def roc_auc(scores: torch.Tensor, positive: torch.Tensor) -> float:
    """Probability that a positive outscores a negative (ties count half)."""
    p, q = scores[positive], scores[~positive]
    return float((p[:, None] > q[None]).float().mean() + 0.5 * (p[:, None] == q[None]).float().mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("data_root", type=Path)
    parser.add_argument("match_data_root", type=Path)
    parser.add_argument("--frames", type=int, default=300, help="decision frames scored, half of each kind")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    policy, preprocessor, _ = load_policy_and_processors(args.checkpoint)
    if policy.config.type != "fuse":
        raise SystemExit(f"{args.checkpoint}: expected a FuSe checkpoint, found type {policy.config.type!r}")
    states, labelled = recorded_states(args.data_root), recorded_states(args.match_data_root)
    if labelled.shape[0] != states.shape[0] or not torch.allclose(
        labelled[:, :MATCH_INDEX], states[:, :MATCH_INDEX]
    ):
        raise SystemExit(
            f"{args.match_data_root} does not hold the episodes of {args.data_root} (frames or states differ): "
            "record it with the same task, episodes, seed and search, adding --privileged-match"
        )
    on_target, on_other = decision_frames(labelled[:, MATCH_INDEX])
    untouched = (labelled[:, MATCH_INDEX] == 0).nonzero().squeeze(1).tolist()
    rng = random.Random(args.seed)
    half = args.frames // 2
    chosen = rng.sample(on_target, min(half, len(on_target))) + rng.sample(on_other, min(half, len(on_other)))
    positive = torch.tensor([True] * min(half, len(on_target)) + [False] * min(half, len(on_other)))
    # Frames touching nothing, scored after the decision frames: the score there is what a token-reading
    # policy sees while it searches, so it should sit apart from the target's.
    decided = len(chosen)
    chosen += rng.sample(untouched, min(half, len(untouched)))
    print(
        f"decision frames: {len(on_target)} on the named object, {len(on_other)} on another; scoring {len(chosen)}"
    )

    meta = LeRobotDatasetMetadata("local/bag", root=args.data_root)
    dataset = LeRobotDataset(
        "local/bag", root=args.data_root, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    window = (tuple(policy.config.tactile_keys), policy.config.n_obs_steps)
    model = policy.model
    scores, valid = [], []
    with torch.no_grad():
        for start in range(0, len(chosen), 32):
            items = [load_frame(dataset, i, *window) for i in chosen[start : start + 32]]
            batch = preprocessor(torch.utils.data.default_collate(items))
            observation, sensors = model.observation_groups(batch)
            readouts = model.readout_outputs(observation, sensors, [frozenset(MODALITIES)])[0]
            per_type = []
            for k in CONTRASTIVE_COMMANDS:
                features = model.backbone.text_features(batch[COMMAND_TOKENS][:, k])
                per_type.append(
                    contrastive_score(model.contrastive, readouts, features, batch[COMMAND_MASK][:, k])
                )
            # The instruction the action pass gets in training: a sampled modal command, often rephrased.
            per_type.append(
                contrastive_score(
                    model.contrastive,
                    readouts,
                    model.backbone.text_features(batch[OBS_LANGUAGE_TOKENS]),
                    batch[OBS_LANGUAGE_ATTENTION_MASK].bool(),
                )
            )
            tactile = COMMAND_INDEX[GENERATIVE_MATCH_SENSORS]
            touch_readouts = model.readout_outputs(observation, sensors, [GENERATIVE_MATCH_SENSORS])[0]
            per_type.append(
                generative_score(
                    model.decoder,
                    touch_readouts,
                    batch[COMMAND_TOKENS][:, tactile],
                    batch[COMMAND_MASK][:, tactile].bool(),
                )
            )
            scores.append(torch.stack(per_type, dim=1))
            valid.append(
                torch.cat(
                    [
                        batch[COMMAND_VALID][:, list(CONTRASTIVE_COMMANDS)].bool(),
                        torch.ones_like(batch[COMMAND_VALID][:, :1], dtype=torch.bool),
                        batch[COMMAND_VALID][:, tactile : tactile + 1].bool(),
                    ],
                    dim=1,
                )
            )
    scores, valid = torch.cat(scores), torch.cat(valid)
    untouched_scores, untouched_valid = scores[decided:], valid[decided:]
    scores, valid = scores[:decided], valid[:decided]
    print(f"{'command':<24}{'AUC':>7}{'on target':>11}{'on other':>10}{'frames':>8}")
    names = [COMMAND_ORDER[k] for k in CONTRASTIVE_COMMANDS] + ["as in training", "generative: tactile"]
    for column, name in enumerate(names):
        keep = valid[:, column]
        if keep.sum() == 0 or positive[keep].all() or not positive[keep].any():
            continue
        s, p = scores[keep, column], positive[keep]
        print(f"{name:<24}{roc_auc(s, p):>7.3f}{s[p].mean():>11.3f}{s[~p].mean():>10.3f}{int(keep.sum()):>8}")
    for name, column in (
        (COMMAND_ORDER[SIMPLE_COMMAND], CONTRASTIVE_COMMANDS.index(SIMPLE_COMMAND)),
        (names[-1], -1),
    ):
        target_scores = scores[positive & valid[:, column], column]
        idle = untouched_scores[untouched_valid[:, column], column]
        both = torch.cat([target_scores, idle])
        print(
            f"{name} on {len(idle)} frames touching nothing: mean {idle.mean():.3f}; AUC of the named "
            f"object against them {roc_auc(both, torch.arange(len(both)) < len(target_scores)):.3f}"
        )
    if policy.config.match_token:
        count = min(int(positive.sum()), int((~positive).sum()), 48)
        first_other = int(positive.sum())
        frames = chosen[:count] + chosen[first_other : first_other + count]
        items = [load_frame(dataset, i, *window) for i in frames]
        recorded, exchanged = token_sensitivity(policy, preprocessor, items)
        print(
            f"behaviour-cloning loss on {2 * count} decision frames: {recorded:.4f}; with the match scores "
            f"of the frames on the named object and on another exchanged: {exchanged:.4f} "
            f"({exchanged - recorded:+.4f})"
        )


class _ExchangedScores(torch.nn.Module):
    """Stands in for the policy's `MatchToken`: embeds the scores in reversed batch order."""

    def __init__(self, token: torch.nn.Module) -> None:
        super().__init__()
        self.token = token

    def forward(self, score: torch.Tensor, present: torch.Tensor | None = None):
        return self.token(score.flip(0), None if present is None else present.flip(0))


def token_sensitivity(policy, preprocessor, items: list[dict]) -> tuple[float, float]:
    """Behaviour-cloning loss on `items` (half on the target, then as many on another object) as recorded
    and with the two halves' match scores exchanged, with the same flow-matching noise and time."""
    raw = torch.utils.data.default_collate(items)
    losses = []
    for exchanged in (False, True):
        token = policy.model.match_token
        if exchanged:
            policy.model.match_token = _ExchangedScores(token)
        torch.manual_seed(0)
        with torch.no_grad():
            losses.append(policy.forward(preprocessor(dict(raw)))[1]["loss_bc"])
        policy.model.match_token = token
    return losses[0], losses[1]


if __name__ == "__main__":
    main()
