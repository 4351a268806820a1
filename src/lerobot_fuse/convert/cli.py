"""Subcommands `lerobot-fuse convert widowx ...` and `lerobot-fuse check ...`."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

logger = logging.getLogger(__name__)

EXIT_SKIPPED = 3
EXIT_BAD_INPUT = 2


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Adds `convert` (with its `widowx` subcommand) and `check` to the project's command line."""
    convert = subparsers.add_parser("convert", help="convert a data set to LeRobotDataset v3")
    kinds = convert.add_subparsers(dest="source_kind", required=True)
    widowx = kinds.add_parser(
        "widowx",
        help="the WidowX FuSe data set (TFDS/RLDS build `digit_dataset`)",
        description="Convert a TFDS `digit_dataset` build to a LeRobotDataset v3. Trailing arguments are Hydra "
        "overrides of the mapping (configs/convert/widowx.yaml), e.g. features.wrist.source=steps/observation/cam1",
    )
    widowx.add_argument(
        "--src", type=Path, required=True, help="TFDS build directory (dataset_info.json, ...)"
    )
    widowx.add_argument("--out", type=Path, required=True, help="output data set root")
    widowx.add_argument("--repo-id", required=True, help="data set repo id, e.g. user/fuse_widowx")
    widowx.add_argument("--split", choices=["train", "val", "both"], default="both", help="source split(s)")
    widowx.add_argument("--max-episodes", type=int, default=None, help="convert at most this many episodes")
    widowx.add_argument("--workers", type=int, default=0, help="decoding worker processes (0: in-process)")
    widowx.add_argument("--mapping", type=Path, default=None, help="mapping YAML instead of the default")
    widowx.add_argument("--attributes", type=Path, default=None, help="attribute file for the language table")
    widowx.add_argument(
        "--tactile-storage",
        choices=["image", "video"],
        default=None,
        help="tactile frames: lossless image or video",
    )
    widowx.add_argument(
        "--commit-every", type=int, default=100, help="episodes between resumable commit points"
    )
    widowx.add_argument("--allow-skips", action="store_true", help="exit 0 even when records were skipped")
    widowx.add_argument("--overwrite", action="store_true", help="delete --out first instead of resuming")
    widowx.add_argument(
        "--push-to-hub", action="store_true", help="push with LeRobot's push_to_hub at the end"
    )
    widowx.add_argument("--no-progress", action="store_true", help="no progress bar")
    widowx.add_argument(
        "--image-writer-threads", type=int, default=0, help="LeRobot's async image writer threads"
    )
    widowx.add_argument("overrides", nargs="*", help="Hydra overrides of the mapping")
    widowx.set_defaults(func=run_convert)

    check = subparsers.add_parser("check", help="compare a converted data set with its source build")
    check.add_argument("root", type=Path, help="converted data set root")
    check.add_argument("--src", type=Path, required=True, help="the TFDS build it was converted from")
    check.add_argument("--samples", type=int, default=5, help="episodes whose values are compared")
    check.add_argument("--seed", type=int, default=0)
    check.add_argument(
        "--video-tolerance", type=float, default=12.0, help="max mean absolute error (0-255) of a video frame"
    )
    check.set_defaults(func=run_check)


def run_convert(args: argparse.Namespace) -> int:
    """Runs the conversion; exit status 0, EXIT_SKIPPED when records were skipped, EXIT_BAD_INPUT on bad input."""
    from .mapping import MappingError
    from .records import RecordError
    from .state import ResumeError
    from .tfds_build import BuildError
    from .widowx import ConvertOptions, convert_widowx, format_summary

    overrides = list(args.overrides)
    if args.attributes is not None:
        overrides.append(f"language.attributes={args.attributes.resolve()}")
    if args.tactile_storage is not None:
        overrides.append(f"tactile_storage={args.tactile_storage}")
    options = ConvertOptions(
        src=args.src,
        out=args.out,
        repo_id=args.repo_id,
        splits=["train", "val"] if args.split == "both" else [args.split],
        max_episodes=args.max_episodes,
        workers=args.workers,
        push_to_hub=args.push_to_hub,
        mapping_file=args.mapping,
        overrides=overrides,
        allow_skips=args.allow_skips,
        commit_every=max(1, args.commit_every),
        overwrite=args.overwrite,
        progress=not args.no_progress,
        image_writer_threads=args.image_writer_threads,
    )
    try:
        result = convert_widowx(options)
    except (BuildError, MappingError, ResumeError, RecordError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(format_summary(result))
    if result.skipped and not args.allow_skips:
        print(
            f"error: {len(result.skipped)} record(s) skipped (pass --allow-skips to accept)", file=sys.stderr
        )
        return EXIT_SKIPPED
    return 0


def run_check(args: argparse.Namespace) -> int:
    """Runs `check`; exit status 0 when source and output agree, 1 otherwise."""
    from .check import check_conversion

    try:
        report = check_conversion(args.root, args.src, args.samples, args.seed, args.video_tolerance)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(report.format())
    return 0 if report.ok else 1
