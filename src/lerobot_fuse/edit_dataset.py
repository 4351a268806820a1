"""`lerobot-fuse edit-dataset`: LeRobot's episode-deleting, splitting and merging edits, sensor files included.

`lerobot-edit-dataset`'s ``delete_episodes``, ``split`` and ``merge`` write a fresh root without
``sensors/`` and ``meta/fuse_sensors.json`` (and ``merge`` without FuSe's language table); these
subcommands run the same LeRobot functions and carry the sensor files over
(`lerobot_fuse.sensor_files.delete_episodes_with_sensor_files`, `split_with_sensor_files`,
`aggregate_with_sensor_files`). ``merge`` is what a DAgger round on a multisensory task needs: the
demonstrations and the takeovers recorded by `lerobot-fuse sim record --policy` become one training set.

``copy-stats`` is FuSe's own: it gives a data set the normalisation statistics of another data set or of a
policy checkpoint, for the features named. `lerobot-train` normalises a finetuning run with its data set's
statistics, so a policy finetuned on the robot it was pretrained on starts from inputs and outputs scaled
unlike those it learned; with the pretraining's statistics copied in, it starts where it stopped.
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


STATS_BACKUP = "meta/stats_before_copy.json"


def read_stats(source: Path) -> dict[str, dict]:
    """Normalisation statistics {feature: {stat: array}} of a data set root or a policy checkpoint dir.

    A data set's are its ``meta/stats.json``; a checkpoint's are those its saved normaliser step holds
    (``policy_preprocessor_step_*_normalizer_processor.safetensors``, LeRobot's processor files).

    Raises:
        FileNotFoundError: `source` holds neither.
    """
    from lerobot.datasets.io_utils import load_stats

    stats = load_stats(source)
    if stats is not None:
        return stats
    normalizers = sorted(source.glob("policy_preprocessor_step_*_normalizer_processor.safetensors"))
    if not normalizers:
        raise FileNotFoundError(
            f"{source}: expected a data set root (meta/stats.json) or a policy checkpoint "
            "(policy_preprocessor_step_*_normalizer_processor.safetensors), found neither"
        )
    from safetensors.torch import load_file

    stats = {}
    for name, tensor in load_file(normalizers[0]).items():
        feature, _, stat = name.rpartition(".")
        stats.setdefault(feature, {})[stat] = tensor.numpy()
    return stats


def copy_stats(root: Path, source: Path, features: list[str]) -> dict[str, dict]:
    """Replaces the statistics of `features` in `root`'s ``meta/stats.json`` by those of `source`.

    The data set's own statistics are kept in ``meta/stats_before_copy.json`` (written once, so a second
    copy does not overwrite the originals). Every statistic of a feature must have the data set's shape.

    Returns:
        The data set's statistics as written.

    Raises:
        KeyError: A feature is missing from the data set's or the source's statistics.
        ValueError: A statistic's shape differs between them.
    """
    import shutil

    import numpy as np
    from lerobot.datasets.io_utils import load_stats, write_stats

    own = load_stats(root)
    if own is None:
        raise FileNotFoundError(f"{root}: no meta/stats.json; expected a LeRobot data set root")
    theirs = read_stats(source)
    for feature in features:
        for where, stats in ((root, own), (source, theirs)):
            if feature not in stats:
                raise KeyError(f"{where}: no statistics for {feature!r}; it has {sorted(stats)}")
        for stat, value in own[feature].items():
            if stat not in theirs[feature]:
                raise KeyError(f"{source}: {feature!r} has no {stat!r}; it has {sorted(theirs[feature])}")
            if np.shape(value) != np.shape(theirs[feature][stat]):
                raise ValueError(
                    f"{source}: {feature}.{stat} has shape {np.shape(theirs[feature][stat])}, "
                    f"expected the data set's {np.shape(value)}"
                )
    backup = root / STATS_BACKUP
    if not backup.exists():
        shutil.copyfile(root / "meta" / "stats.json", backup)
    for feature in features:
        own[feature] = {stat: theirs[feature][stat] for stat in own[feature]}
    write_stats(own, root)
    return own


def _run_copy_stats(args) -> int:
    try:
        copy_stats(args.root, args.source, args.features)
    except (KeyError, ValueError, FileNotFoundError) as error:
        raise SystemExit(str(error).strip("'\"")) from None
    log.info("copied the statistics of %s from %s into %s", args.features, args.source, args.root)
    return 0


def add_parser(subparsers) -> None:
    """`lerobot-fuse edit-dataset {delete-episodes,split,merge,copy-stats}`."""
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
    stats = operations.add_parser(
        "copy-stats",
        help="give a data set another data set's or a policy checkpoint's normalisation statistics",
    )
    stats.add_argument("--root", type=Path, required=True, help="root of the data set to edit (in place)")
    stats.add_argument(
        "--from",
        dest="source",
        type=Path,
        required=True,
        help="a data set root (meta/stats.json) or a policy checkpoint dir (its saved normaliser)",
    )
    stats.add_argument(
        "--features",
        nargs="+",
        default=["observation.state", "action"],
        help="features whose statistics to copy (default: observation.state action)",
    )
    stats.set_defaults(func=_run_copy_stats)
