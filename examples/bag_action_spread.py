"""How precisely a bag policy moves: its sampled actions against the in-order expert's, state by state.

A policy that lifts the named object whenever it touches it can still fail the bag by shutting its fingers
beside a pocket (`bag_outcomes.py` counts those "empty closes"). This measures the aim itself. The in-order
expert (`bag_expert_action`) drives each scene `--steps` steps from its start; at every state on that path
the policy's first action is drawn `--samples` times (a fresh chunk each time), and the translation of
those draws is compared with the expert's: the bias (distance from the draws' mean to the expert's
translation) and the spread (norm of the draws' per-axis standard deviation), in metres per step. The
simulator moves at most 5 cm per axis and step, and a squeeze finds a pocket's object within 3-4 cm.

Usage:
    python examples/bag_action_spread.py CHECKPOINT [--scenes 12] [--steps 4] [--samples 12] [--seed 1000]
        [--sensors all|vision] [--privileged-match] [--bag-aim exact|layout]

`--bag-aim` must be the expert the policy was trained on (`sim record --bag-aim`).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from lerobot_fuse.sim.env import FuseSimEnv
from lerobot_fuse.sim.expert import bag_expert_action
from lerobot_fuse.sim.recorder import PolicyActor


def bias_and_spread(draws: np.ndarray, label: np.ndarray) -> tuple[float, float]:
    """(bias, spread) of translations `draws` (N, 3) against the expert's `label` (3,), in metres."""
    if draws.ndim != 2 or draws.shape[1] != 3 or label.shape != (3,):
        raise ValueError(f"expected draws (N, 3) and a label (3,), found {draws.shape} and {label.shape}")
    return float(np.linalg.norm(draws.mean(0) - label)), float(np.linalg.norm(draws.std(0)))


def measure(
    checkpoint: str,
    scenes: int,
    steps: int,
    samples: int,
    seed: int,
    sensors: str = "all",
    privileged_match: bool = False,
    bag_aim: str = "exact",
) -> dict:
    """Median and mean bias and spread over the states of `scenes` expert paths of `steps` steps each."""
    options = {"sensors": sensors, "privileged_match": privileged_match}
    actor = PolicyActor(checkpoint, "bag", None, env_options=options)
    env = FuseSimEnv(task="bag", **options)
    biases, spreads = [], []
    for scene in range(scenes):
        observation, _ = env.reset(seed=seed + scene)
        for _ in range(steps):
            label = bag_expert_action(env, aim=bag_aim)
            draws = []
            for _ in range(samples):
                actor.reset()  # a new chunk for every draw
                draws.append(np.asarray(actor.act(observation, env.scene.instruction), np.float64)[:3])
            bias, spread = bias_and_spread(np.stack(draws), label[:3].astype(np.float64))
            biases.append(bias)
            spreads.append(spread)
            observation, _, terminated, truncated, _ = env.step(label)
            if terminated or truncated:
                break
    return {
        "states": len(biases),
        "bias_median_m": float(np.median(biases)),
        "bias_mean_m": float(np.mean(biases)),
        "spread_median_m": float(np.median(spreads)),
        "spread_mean_m": float(np.mean(spreads)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="a policy checkpoint directory (.../pretrained_model)")
    parser.add_argument("--scenes", type=int, default=12)
    parser.add_argument("--steps", type=int, default=4, help="expert steps from each scene's start")
    parser.add_argument("--samples", type=int, default=12, help="draws of the policy's action per state")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--sensors", choices=("all", "vision"), default="all")
    parser.add_argument("--privileged-match", action="store_true", help="the simulator's touch-match probe")
    parser.add_argument("--bag-aim", choices=("exact", "layout"), default="exact")
    args = parser.parse_args(argv)
    result = measure(
        args.checkpoint,
        args.scenes,
        args.steps,
        args.samples,
        args.seed,
        args.sensors,
        args.privileged_match,
        args.bag_aim,
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
