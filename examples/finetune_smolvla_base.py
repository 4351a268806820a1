"""Finetune the published SmolVLA (`lerobot/smolvla_base`) with FuSe on a LeRobot data set.

On a GPU, with a data set in the project's schema (e.g. the converted WidowX data, see docs/convert.md):

    python examples/finetune_smolvla_base.py --dataset-repo-id local/digit_dataset \
        --dataset-root outputs/data/digit_dataset --output-dir outputs/train/fuse_widowx

runs the `widowx` recipe (paper defaults: 50k steps, batch 1024, AdamW, cosine with 2k warmup) through
LeRobot's own `train()`. Extra arguments are Hydra overrides (`steps=2000 batch_size=64`). Add
`--print-command` to see the equivalent `lerobot-train` command. `--tiny-backbone DIR` swaps in a CPU-sized
backbone from `lerobot-fuse make-tiny-backbone DIR` (how the tests run this example).
"""

from __future__ import annotations

import argparse
import sys


def overrides_for(args: argparse.Namespace, extra: list[str]) -> list[str]:
    """The recipe overrides of this example."""
    overrides = [
        "experiment=widowx" if args.tiny_backbone is None else "experiment=fuse",
        f"dataset.repo_id={args.dataset_repo_id}",
        f"dataset.root={args.dataset_root}",
        f"output_dir={args.output_dir}",
    ]
    if args.tiny_backbone is not None:
        overrides += [
            "backbone=tiny",
            f"recipe.backbone.path={args.tiny_backbone}",
            "model_size=tiny",
            "policy.device=cpu",
            "num_workers=0",
            "batch_size=2",
            "policy.scheduler_warmup_steps=1",
        ]
    return overrides + extra


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset-repo-id", required=True)
    parser.add_argument("--dataset-root", required=True)
    parser.add_argument("--output-dir", required=True)
    parser.add_argument("--tiny-backbone", default=None, help="a make-tiny-backbone folder (CPU tests)")
    parser.add_argument("--print-command", action="store_true")
    args, extra = parser.parse_known_args(argv)

    from lerobot_fuse.recipes.compose import format_command, recipe_args, train_recipe

    overrides = overrides_for(args, extra)
    if args.print_command:
        print(format_command(recipe_args(overrides)))
        return 0
    train_recipe(overrides)
    return 0


if __name__ == "__main__":
    sys.exit(main())
