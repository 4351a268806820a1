"""Does a policy fail where its grounded VLM points at the wrong object? Which object does it point at?

Renders the first frame of each `lerobot-eval` episode (seeds `--seed`, `--seed + 1`, ... as
`lerobot-eval --seed` uses them), asks the backbone's grounding heads (kept by `make-tiny-backbone
--grounding-steps`) which image token the instruction names, and splits each given evaluation's
per-episode successes by whether the third-person camera pointed at the target. With the VLM frozen
during behaviour cloning (the recipes' `train_expert_only`), the policy's VLM is the backbone's.

The scenes follow the evaluation's env options (`--task`, `--instruction`, `--ambiguous-prob`).
`--rephrase` replaces each command by one of the rephrasings FuSe's action loss draws, to ask whether the VLM
reads those too. In ambiguous scenes (a distractor shares the target's colour) it also counts how often the
head points at that twin instead (docs/reproduce.md, "Ambiguous scenes").

Usage:
    python examples/tabletop_pointing.py BACKBONE_DIR [EVAL_INFO_JSON ...] [--episodes 50] [--seed 1000]
        [--task tabletop|buttons] [--instruction simple] [--ambiguous-prob 0] [--objects seen] [--rephrase]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from lerobot_fuse.language import rephrase
from lerobot_fuse.sim.env import FuseSimEnv
from lerobot_fuse.vlm_grounding import frame_example, pointing, stack_examples


def evaluation_scenes(
    episodes: int,
    seed: int,
    camera_size: int = 64,
    task: str = "tabletop",
    instruction: str = "simple",
    ambiguous_prob: float = 0.0,
    rephrased: bool = False,
    objects: str = "seen",
) -> tuple[dict, dict | None]:
    """First frames of the evaluation episodes, in `grounding_examples`' layout.

    Returns:
        The frames, and the frames of the scenes that hold a distractor of the target's colour with that
        twin's pixels as the "target" (None where no scene does; `ambiguous_prob=1` gives every scene one).
    """
    env = FuseSimEnv(
        task=task,
        objects=objects,
        instruction=instruction,
        ambiguous_prob=ambiguous_prob,
        sensors="vision",
        camera_height=camera_size,
        camera_width=camera_size,
    )
    rng = np.random.default_rng(seed)
    frames, twin_frames = [], []
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode)
        command = env.scene.instruction
        if rephrased:
            variants = rephrase(command)
            command = variants[int(rng.integers(len(variants)))]
        frames.append(frame_example(env, observation, command))
        twin = _same_colour_twin(env)
        if twin is not None:
            twin_frames.append(frame_example(env, observation, command, target=twin))
    return stack_examples(frames), stack_examples(twin_frames) if twin_frames else None


def _same_colour_twin(env: FuseSimEnv) -> np.ndarray | None:
    """Position of a tabletop object with the target's colour, if the scene has one."""
    scene = env.scene
    if scene.target_kind == "button":
        return None
    target = scene.objects[scene.target_index].spec
    for index, placed in enumerate(scene.objects):
        if index != scene.target_index and placed.spec.color == target.color:
            return np.asarray(placed.position, np.float32)
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("backbone", help="a grounded make-tiny-backbone directory")
    parser.add_argument("eval_info", nargs="*", help="lerobot-eval eval_info.json files on the same seeds")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--task", default="tabletop", choices=("tabletop", "buttons"))
    parser.add_argument("--instruction", default="simple", help="as --env.instruction (e.g. visual,tactile)")
    parser.add_argument("--ambiguous-prob", type=float, default=0.0, help="as --env.ambiguous_prob")
    parser.add_argument(
        "--objects", default="seen", choices=("seen", "held_out", "all"), help="as --env.objects"
    )
    parser.add_argument("--rephrase", action="store_true", help="point from a rephrasing of each command")
    args = parser.parse_args()
    scenes, twins = evaluation_scenes(
        args.episodes,
        args.seed,
        task=args.task,
        instruction=args.instruction,
        ambiguous_prob=args.ambiguous_prob,
        rephrased=args.rephrase,
        objects=args.objects,
    )
    print(f"commands such as: {scenes['task'][0]!r}")
    found = pointing(args.backbone, scenes)
    for camera, (hits, visible) in found.items():
        print(
            f"{camera}: target in view in {visible.sum()}/{len(visible)}, pointed at in {hits[visible].sum()}"
        )
    if twins is not None:
        twin_hits, twin_visible = pointing(args.backbone, twins)["primary"]
        print(
            f"primary: {len(twin_hits)} scenes hold a same-colour twin; pointed at it in "
            f"{twin_hits[twin_visible].sum()}/{twin_visible.sum()} where it is in view"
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
