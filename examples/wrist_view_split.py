"""Splits `tabletop` evaluations by whether the wrist camera sees the target in the first frame.

A one-frame policy that reads only its wrist camera can find the named object when it is already in
that camera's view; otherwise it has to locate it in the third-person camera. Splitting success this
way tells the two apart without touching the policy: success near chance (one of the scene's three to
four objects) on the out-of-view scenes means the third-person camera is not used to find the target.

Usage:
    python examples/wrist_view_split.py runs/A_eval/eval_info.json [runs/B_eval/eval_info.json ...]

Each `eval_info.json` must come from `lerobot-eval --env.type=fuse_sim --env.task=tabletop
--env.ambiguous_prob=0` with `--seed` equal to `--seed` here (episode i of lerobot-eval resets with
seed + i) and the default 64x64 cameras.
"""

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_fuse.recipes.results import wilson_interval
from lerobot_fuse.sim.env import FuseSimEnv


def target_in_wrist_view(episodes: int, seed: int, size: int = 64) -> np.ndarray:
    """(episodes,) bool: whether the target lies inside the wrist image of each scene's first frame."""
    env = FuseSimEnv(
        task="tabletop", ambiguous_prob=0.0, sensors="vision", camera_height=size, camera_width=size
    )
    seen = []
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        target = env.target_position()
        pixel = env.cameras.wrist_pixel(target[:2], env.position, float(env.rpy[2]))
        seen.append(bool(((pixel >= 0) & (pixel < size)).all()))
    return np.array(seen)


def load_successes(path: Path) -> np.ndarray:
    """Per-episode successes of a single-task `lerobot-eval` run."""
    info = json.loads(path.read_text())
    tasks = info.get("per_task", [])
    if len(tasks) != 1:
        raise ValueError(
            f"{path}: expected one entry in 'per_task' (a single-task evaluation), found {len(tasks)}"
        )
    return np.asarray(tasks[0]["metrics"]["successes"], dtype=bool)


def _rate(successes: np.ndarray) -> str:
    low, high = wilson_interval(int(successes.sum()), len(successes))
    return f"{int(successes.sum()):2d}/{len(successes):2d} [{100 * low:.0f}, {100 * high:.0f}]%"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("eval_info", nargs="+", type=Path)
    parser.add_argument("--seed", type=int, default=1000, help="lerobot-eval's --seed (default 1000)")
    args = parser.parse_args()
    runs = {path: load_successes(path) for path in args.eval_info}
    episodes = {len(successes) for successes in runs.values()}
    if len(episodes) != 1:
        raise ValueError(f"the evaluations have different episode counts: {sorted(episodes)}")
    seen = target_in_wrist_view(episodes.pop(), args.seed)
    print(f"target in the wrist camera at the first frame: {seen.sum()}/{len(seen)} scenes")
    print(f"{'evaluation':40s} {'success':>16s} {'in wrist view':>16s} {'out of view':>16s}")
    for path, successes in runs.items():
        name = path.parent.name
        print(
            f"{name:40s} {_rate(successes):>16s} {_rate(successes[seen]):>16s} {_rate(successes[~seen]):>16s}"
        )


if __name__ == "__main__":
    main()
