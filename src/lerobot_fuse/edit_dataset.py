"""`lerobot-fuse edit-dataset`: LeRobot's episode-deleting, splitting and merging edits, sensor files included.

`lerobot-edit-dataset`'s ``delete_episodes``, ``split`` and ``merge`` write a fresh root without
``sensors/`` and ``meta/fuse_sensors.json`` (and ``merge`` without FuSe's language table); these
subcommands run the same LeRobot functions and carry the sensor files over
(`lerobot_fuse.sensor_files.delete_episodes_with_sensor_files`, `split_with_sensor_files`,
`aggregate_with_sensor_files`). ``merge`` is what a DAgger round on a multisensory task needs: the
demonstrations and the takeovers recorded by `lerobot-fuse sim record --policy` become one training set.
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


def _run_merge(args) -> int:
    from lerobot_fuse.sensor_files import aggregate_with_sensor_files

    if len(args.repo_ids) != len(args.roots):
        raise SystemExit(
            f"--repo-ids: expected one repo id per --roots entry ({len(args.roots)}), found {len(args.repo_ids)}"
        )
    missing = [str(root) for root in args.roots if not (root / "meta" / "info.json").is_file()]
    if missing:
        raise SystemExit(f"--roots: no LeRobot data set (meta/info.json) in {missing}")
    if args.out.exists():
        raise SystemExit(f"--out {args.out} exists; the merged data set goes to a new root")
    try:
        root = aggregate_with_sensor_files(args.repo_ids, args.roots, args.new_repo_id, args.out)
    except ValueError as error:
        raise SystemExit(str(error)) from None
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(args.new_repo_id, root=root)
    log.info(
        "merged %d data sets: %d episodes, %d frames in %s",
        len(args.roots),
        meta.total_episodes,
        meta.total_frames,
        root,
    )
    return 0


def add_parser(subparsers) -> None:
    """`lerobot-fuse edit-dataset {delete-episodes,split,merge}`: LeRobot's edits, sensor files carried over."""
    parser = subparsers.add_parser(
        "edit-dataset", help="lerobot-edit-dataset's delete_episodes/split/merge, keeping FuSe's sensor files"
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
    merge = operations.add_parser(
        "merge",
        help="merge data sets (LeRobot's aggregate_datasets) with their sensor files and language tables",
    )
    merge.add_argument(
        "--roots", type=Path, nargs="+", required=True, help="roots of the data sets, in order"
    )
    merge.add_argument("--repo-ids", nargs="+", required=True, help="their repo ids, one per root")
    merge.add_argument("--out", type=Path, required=True, help="root of the merged data set (must not exist)")
    merge.add_argument("--new-repo-id", required=True, help="repo id of the merged data set")
    merge.set_defaults(func=_run_merge)
