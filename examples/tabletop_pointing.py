"""Does a tabletop policy fail where its grounded VLM points at the wrong object?

Renders the first frame of each `lerobot-eval` episode (seeds `--seed`, `--seed + 1`, ... as
`lerobot-eval --seed` uses them), asks the backbone's grounding heads (kept by `make-tiny-backbone
--grounding-steps`) which image token the instruction names, and splits each given evaluation's
per-episode successes by whether the third-person camera pointed at the target. With the VLM frozen
during behaviour cloning (the recipes' `train_expert_only`), the policy's VLM is the backbone's.

Usage:
    python examples/tabletop_pointing.py BACKBONE_DIR [EVAL_INFO_JSON ...] [--episodes 50] [--seed 1000]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from lerobot_fuse.sim.env import FuseSimEnv
from lerobot_fuse.vlm_grounding import frame_example, pointing, stack_examples


def evaluation_scenes(episodes: int, seed: int, camera_size: int = 64) -> dict:
    """First frames of the tabletop evaluation episodes, in `grounding_examples`' layout."""
    env = FuseSimEnv(
        task="tabletop",
        ambiguous_prob=0.0,
        sensors="vision",
        camera_height=camera_size,
        camera_width=camera_size,
    )
    frames = []
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode)
        frames.append(frame_example(env, observation, env.scene.instruction))
    return stack_examples(frames)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("backbone", help="a grounded make-tiny-backbone directory")
    parser.add_argument("eval_info", nargs="*", help="lerobot-eval eval_info.json files on the same seeds")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1000)
    args = parser.parse_args()
    found = pointing(args.backbone, evaluation_scenes(args.episodes, args.seed))
    for camera, (hits, visible) in found.items():
        print(
            f"{camera}: target in view in {visible.sum()}/{len(visible)}, pointed at in {hits[visible].sum()}"
        )
    hits, visible = found["primary"]
    right, wrong = hits & visible, ~hits & visible
    for path in args.eval_info:
        with open(path) as f:
            successes = np.array(json.load(f)["per_task"][0]["metrics"]["successes"][: args.episodes])
        print(
            f"{path}: success {successes.mean():.0%}; where the third-person camera points right "
            f"{successes[right].sum()}/{right.sum()}, wrong {successes[wrong].sum()}/{wrong.sum()}"
        )


if __name__ == "__main__":
    main()
