"""The two-stage compositional task: press the unseen blue button, describe its sound, press the match.

Stage 1 prompts "Push the blue button." (a button no demonstration had); once it is pressed, the
policy's `describe` on the audio names the sound it heard, and that description is the stage-2 prompt
("Push the button that plays piano."), which the policy learned on the training buttons:

    python examples/two_stage_compositional.py --policy outputs/train/fuse/checkpoints/last/pretrained_model
"""

from __future__ import annotations

import argparse
import json
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="a FuSe pretrained_model folder")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--episode-length", type=int, default=0, help="step limit (0: the task's)")
    parser.add_argument("--out", default=None, help="write the per-episode records here (JSON)")
    args = parser.parse_args(argv)

    from lerobot_fuse.recipes.evaluation import two_stage_episodes

    result = two_stage_episodes(
        args.policy, args.episodes, episode_length=args.episode_length or None, out=args.out
    )
    for episode in result["episodes"]:
        print(json.dumps({k: episode[k] for k in ("seed", "first_stage", "description", "success")}))
    n = result["n_episodes"]
    print(
        f"full task {result['successes']}/{n}, first stage only {result['partial_successes']}/{n}, "
        f"description named the sound {result['descriptions_correct']}/{n}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
