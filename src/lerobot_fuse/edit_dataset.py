"""`lerobot-fuse edit-dataset`: LeRobot's episode-deleting and splitting edits, sensor files included.

`lerobot-edit-dataset`'s ``delete_episodes`` and ``split`` write a fresh root without ``sensors/`` and
``meta/fuse_sensors.json``; these subcommands run the same LeRobot functions and carry the sensor files
over (`lerobot_fuse.sensor_files.delete_episodes_with_sensor_files`, `split_with_sensor_files`).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def parse_split(text: str) -> tuple[str, float | list[int]]:
    """``name=0.8`` (a fraction) or ``name=0,1,2`` (episode indices) -> (name, value).

    Raises:
        argparse.ArgumentTypeError: `text` has no ``=``, an empty name, or a value that is neither.
    """
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"split {text!r}: expected NAME=FRACTION or NAME=EP,EP,...")
    try:
        if "." in value:
            return name, float(value)
        return name, [int(v) for v in value.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"split {text!r}: expected a fraction (0.8) or comma-separated episode indices (0,1,2), "
            f"found {value!r}"
        ) from None


def _load(args):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if args.out.resolve() == args.root.resolve():
        raise SystemExit(f"--out {args.out} is the source root; write the edited data set to a new root")
    return LeRobotDataset(args.repo_id, root=args.root)


def _run_delete(args) -> int:
    from lerobot_fuse.sensor_files import delete_episodes_with_sensor_files

    new = delete_episodes_with_sensor_files(
        _load(args), args.episodes, output_dir=args.out, repo_id=args.new_repo_id
    )
    log.info("deleted episodes %s: %d episodes left in %s", args.episodes, new.meta.total_episodes, new.root)
    return 0


def _run_split(args) -> int:
    from lerobot_fuse.sensor_files import split_with_sensor_files

    splits = dict(args.splits)
    if len(splits) != len(args.splits):
        raise SystemExit(f"--splits: a split name is given twice in {[name for name, _ in args.splits]}")
    kinds = {isinstance(v, float) for v in splits.values()}
    if len(kinds) > 1:
        raise SystemExit("--splits: give every split as a fraction or every split as episode indices")
    for name, split in split_with_sensor_files(_load(args), splits, output_dir=args.out).items():
        log.info("split %r: %d episodes in %s", name, split.meta.total_episodes, split.root)
    return 0


def add_parser(subparsers) -> None:
    """`lerobot-fuse edit-dataset {delete-episodes,split}`: LeRobot's edits, sensor files carried over."""
    parser = subparsers.add_parser(
        "edit-dataset", help="lerobot-edit-dataset's delete_episodes/split, keeping FuSe's sensor files"
    )
    operations = parser.add_subparsers(dest="operation", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--root", type=Path, required=True, help="root of the source data set")
    common.add_argument("--repo-id", required=True, help="repo id of the source data set")
    delete = operations.add_parser(
        "delete-episodes", parents=[common], help="delete episodes (LeRobot's delete_episodes)"
    )
    delete.add_argument("--episodes", type=int, nargs="+", required=True, help="episode indices to delete")
    delete.add_argument("--out", type=Path, required=True, help="root of the new data set (must not exist)")
    delete.add_argument("--new-repo-id", default=None, help="repo id of the new data set (LeRobot's default)")
    delete.set_defaults(func=_run_delete)
    split = operations.add_parser("split", parents=[common], help="split episodes (LeRobot's split_dataset)")
    split.add_argument(
        "--splits",
        type=parse_split,
        nargs="+",
        required=True,
        metavar="NAME=FRACTION|NAME=EP,EP",
        help="e.g. train=0.8 val=0.2, or train=0,1,2 val=3",
    )
    split.add_argument("--out", type=Path, required=True, help="base folder; split NAME goes to OUT/NAME")
    split.set_defaults(func=_run_split)
