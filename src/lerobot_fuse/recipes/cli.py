"""`lerobot-fuse train` (a Hydra recipe run by LeRobot's own `train()`) and `lerobot-fuse reproduce`."""

from __future__ import annotations

import argparse
import logging
import sys

SCALES = ("tiny", "small", "cpu", "paper")


def _train(args: argparse.Namespace) -> int:
    from lerobot_fuse.recipes.compose import RecipeError, format_command, recipe_args, train_recipe

    try:
        if args.print_command:
            print(format_command(recipe_args(args.overrides, args.config_dir)))
            return 0
        train_recipe(args.overrides, args.config_dir)
    except RecipeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from lerobot_fuse.recipes.reproduce import ReproduceError, reproduce

    try:
        reproduce(args.scale, args.out, stages=args.stages, force=args.force, config_dir=args.config_dir)
    except ReproduceError as err:
        logging.getLogger(__name__).error("%s", err)
        return 1
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Adds `train` and `reproduce` to the project's command line."""
    train = subparsers.add_parser(
        "train",
        help="train from a Hydra recipe in configs/ (e.g. experiment=bag policy.beta=0 steps=2000)",
        description=(
            "Composes configs/train.yaml with Hydra overrides, decodes it into LeRobot's TrainPipelineConfig "
            "with draccus and runs LeRobot's train(). Groups: policy, dataset, backbone, sensors, model_size, "
            "experiment; any TrainPipelineConfig field can be set with key=value."
        ),
    )
    train.add_argument("overrides", nargs="*", help="Hydra overrides: group=option or key=value")
    train.add_argument(
        "--print-command", action="store_true", help="print the equivalent lerobot-train command"
    )
    train.add_argument(
        "--config-dir", default=None, help="recipes folder (default: the configs shipped with the package)"
    )
    train.set_defaults(func=_train)

    from lerobot_fuse.recipes.stages import STAGE_NAMES

    reproduce = subparsers.add_parser(
        "reproduce",
        help="the paper's experiments in fuse_sim, end to end (resumable stage by stage)",
        description=(
            "Records demonstrations, pretrains a vision-only backbone, trains FuSe and its baselines and "
            "ablations, evaluates them with lerobot-eval, scores describe, and writes DIR/results.md and "
            "DIR/results.png. Each stage writes a done-marker under DIR/.done; a rerun skips finished stages."
        ),
    )
    reproduce.add_argument(
        "--scale",
        choices=SCALES,
        required=True,
        help="tiny: smoke test; small: the bag comparison on 2 CPU cores; cpu: every experiment on a CPU",
    )
    reproduce.add_argument("--out", required=True, help="output folder (reused by reruns)")
    reproduce.add_argument(
        "--stages", nargs="+", choices=STAGE_NAMES, default=None, help="run only these stages (default all)"
    )
    reproduce.add_argument("--force", action="store_true", help="rerun the chosen stages even if done")
    reproduce.add_argument(
        "--config-dir", default=None, help="recipes folder (default: the configs shipped with the package)"
    )
    reproduce.set_defaults(func=_reproduce)
