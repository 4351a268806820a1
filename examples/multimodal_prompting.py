"""Multimodal prompting: the same ambiguous scenes, a visual instruction vs a visual+tactile one.

Every fuse_sim tabletop scene here holds a distractor of the target's colour, so "the object that looks
yellow" may be either; "looks yellow and feels squishy" is unique. Each instruction is evaluated with
LeRobot's eval loop (as `lerobot-eval` runs it):

    python examples/multimodal_prompting.py --policy outputs/train/fuse/checkpoints/last/pretrained_model
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="a FuSe pretrained_model folder")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--episode-length", type=int, default=0, help="step limit (0: the task's)")
    parser.add_argument("--out", default=None, help="where lerobot-eval writes (default: a temp dir)")
    args = parser.parse_args(argv)

    from lerobot_fuse.recipes.results import episode_outcomes, wilson_interval
    from lerobot_fuse.recipes.runners import eval_args, run_eval

    out = Path(args.out or tempfile.mkdtemp(prefix="multimodal_prompting_"))
    for instruction in ("visual", "visual,tactile"):
        env = {"task": "tabletop", "ambiguous_prob": 1.0, "instruction": instruction}
        if args.episode_length:
            env["episode_length"] = args.episode_length
        info = run_eval(eval_args(args.policy, env, args.episodes, 10, out / instruction.replace(",", "_")))
        n, success, partial = episode_outcomes(info)
        low, high = wilson_interval(success, n)
        print(
            f"instruction={instruction}: success {success}/{n} [{100 * low:.0f}%, {100 * high:.0f}%], "
            f"partial {partial}/{n}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
