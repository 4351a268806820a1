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
    widowx.add_argument(
        "--decode-workers",
        type=int,
        default=0,
        help="decoding worker processes per conversion (0: in-process)",
    )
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
    widowx.add_argument(
        "--encoder-threads",
        type=int,
        default=None,
        help="threads per video encoder (default: the codec's choice)",
    )
    widowx.add_argument(
        "--no-streaming-encoding",
        action="store_true",
        help="stage camera frames as PNG and encode at episode end (LeRobot's default; slower)",
    )
    sharding = widowx.add_argument_group(
        "sharding (datatrove)",
        "Convert blocks of shard files as separate tasks into partial data sets, then merge them into --out.",
    )
    sharding.add_argument(
        "--executor", choices=["local", "slurm"], default=None, help="run shard tasks with datatrove"
    )
    sharding.add_argument("--tasks", type=int, default=1, help="number of shard tasks")
    sharding.add_argument(
        "--workers",
        type=int,
        default=None,
        help="shard tasks running at once (local default 1; slurm: no limit)",
    )
    sharding.add_argument(
        "--work-dir", type=Path, default=None, help="partial data sets (default OUT.shards)"
    )
    sharding.add_argument(
        "--logs-dir", type=Path, default=None, help="datatrove logs (default WORK_DIR/logs)"
    )
    sharding.add_argument("--partition", default=None, help="slurm: partition")
    sharding.add_argument("--time", default=None, help="slurm: time limit per task, e.g. 04:00:00")
    sharding.add_argument("--cpus-per-task", type=int, default=2, help="slurm: CPUs per task")
    sharding.add_argument("--mem-per-cpu-gb", type=int, default=4, help="slurm: memory per CPU in GB")
    sharding.add_argument("--venv", default=None, help="slurm: virtual environment the jobs activate")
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


def _options(args: argparse.Namespace):
    from .widowx import ConvertOptions

    overrides = list(args.overrides)
    if args.attributes is not None:
        overrides.append(f"language.attributes={args.attributes.resolve()}")
    if args.tactile_storage is not None:
        overrides.append(f"tactile_storage={args.tactile_storage}")
    return ConvertOptions(
        src=args.src,
        out=args.out,
        repo_id=args.repo_id,
        splits=["train", "val"] if args.split == "both" else [args.split],
        max_episodes=args.max_episodes,
        workers=args.decode_workers,
        push_to_hub=args.push_to_hub,
        mapping_file=args.mapping,
        overrides=overrides,
        allow_skips=args.allow_skips,
        commit_every=max(1, args.commit_every),
        overwrite=args.overwrite,
        progress=not args.no_progress,
        image_writer_threads=args.image_writer_threads,
        encoder_threads=args.encoder_threads,
        streaming_encoding=not args.no_streaming_encoding,
    )


def slurm_settings(args: argparse.Namespace):
    """The `SlurmSettings` of the command line (partition and time are required)."""
    from .sharded import ShardingError, SlurmSettings

    missing = [flag for flag, value in (("--partition", args.partition), ("--time", args.time)) if not value]
    if missing:
        raise ShardingError(f"--executor slurm needs {' and '.join(missing)}")
    return SlurmSettings(
        partition=args.partition,
        time=args.time,
        cpus_per_task=args.cpus_per_task,
        mem_per_cpu_gb=args.mem_per_cpu_gb,
        logs_dir=args.logs_dir,
        workers=args.workers if args.workers is not None else -1,
        venv_path=args.venv,
    )


def run_convert(args: argparse.Namespace) -> int:
    """Runs the conversion; exit status 0, EXIT_SKIPPED when records were skipped, EXIT_BAD_INPUT on bad input."""
    from .mapping import MappingError
    from .records import RecordError
    from .state import ResumeError
    from .tfds_build import BuildError
    from .widowx import convert_widowx, format_summary

    bad_input: tuple = (BuildError, MappingError, ResumeError, RecordError, ValueError)
    if args.executor is None and (args.workers is not None or args.tasks != 1):
        print(
            "error: --tasks and --workers need --executor local|slurm (decoding: --decode-workers)",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    try:
        options = _options(args)
        if args.executor is None:
            result = convert_widowx(options)
            print(format_summary(result))
            skipped = result.skipped
        else:
            from .sharded import ShardingError, plan_shards

            bad_input = (*bad_input, ShardingError)
            plan = plan_shards(options, args.tasks, args.work_dir)
            if args.executor == "slurm":
                return _submit_slurm(plan, slurm_settings(args))
            skipped = _run_local(plan, args)
    except bad_input as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if skipped and not args.allow_skips:
        print(f"error: {len(skipped)} record(s) skipped (pass --allow-skips to accept)", file=sys.stderr)
        return EXIT_SKIPPED
    return 0


def _run_local(plan, args: argparse.Namespace) -> list[dict]:
    """Runs the shard tasks here, merges, prints the summary; returns the skipped records."""
    from .sharded import run_local

    state = run_local(plan, args.workers or 1, args.logs_dir)
    print(format_sharded_summary(plan, state))
    return state["skipped"]


def format_sharded_summary(plan, state: dict) -> str:
    """The end-of-run summary of a sharded conversion (from the merged converter state)."""
    counts: dict[str, int] = {}
    for entry in state["episodes"]:
        counts[entry["split"]] = counts.get(entry["split"], 0) + 1
    lines = [f"merged {plan.tasks} shard task(s) from {plan.work_dir} into {plan.options.out}"]
    lines += [f"  {split}: {count} episodes" for split, count in counts.items()]
    lines.append(f"  frames: {sum(e['frames'] for e in state['episodes'])}")
    if state["skipped"]:
        lines.append(f"  SKIPPED {len(state['skipped'])} record(s):")
        lines += [f"    {s['shard']} record {s['record']}: {s['error']}" for s in state["skipped"]]
    else:
        lines.append("  skipped: none")
    return "\n".join(lines)


def _submit_slurm(plan, settings) -> int:
    from .sharded import slurm_executors

    _, merge = slurm_executors(plan, settings)
    merge.run()  # submits the array of shard tasks, then the merge that depends on it
    print(f"submitted {plan.tasks} shard task(s) and the merge; logs in {merge.logging_dir.path}")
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
