"""Sharded conversion on datatrove: one task per block of TFRecord files, then one merge.

The shard files of the selected splits, in conversion order (split, then shard index), are cut into
`tasks` contiguous blocks. Task ``r`` converts block ``r`` with `convert_widowx` into its own partial
data set, ``{work_dir}/world_{N}_rank_{r:05d}``, exactly as an unsharded run would (same mapping,
commits, resume, skips). The merge concatenates the partials in rank order with LeRobot's
`aggregate_datasets` (through `aggregate_with_sensor_files`, which carries the sensor files and the
language tables), so episode order is that of the unsharded conversion, and writes the converter
state of the whole (its episodes renumbered, every skip, the splits) so that `lerobot-fuse check`
reads the result like any conversion.

datatrove runs the tasks: `LocalPipelineExecutor` on this machine (`workers` at once), or
`SlurmPipelineExecutor` as a job array with the merge as a second job that depends on it. Its
completion markers (``{logs}/completions/{rank:05d}``) make a rerun skip finished tasks; a task
that did not finish is run again and resumes its partial from the last commit.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

from datatrove.pipeline.base import PipelineStep

from lerobot_fuse.language import LANGUAGE_TABLE_PATH

from . import state as state_mod
from .source import selected_shards
from .tfds_build import TfdsBuild
from .widowx import ConvertOptions, convert_widowx, options_fingerprint

logger = logging.getLogger(__name__)

MERGE_SCRATCH = "merging"


class ShardingError(RuntimeError):
    """A sharded conversion that cannot go on (unfinished tasks, foreign output, bad task count)."""


def shard_blocks(names: list[str], tasks: int) -> list[list[str]]:
    """Cuts the shard file names (in conversion order) into `tasks` contiguous, near-equal blocks.

    Raises:
        ShardingError: `tasks` is below 1 or above the number of shard files.
    """
    if not 1 <= tasks <= len(names):
        raise ShardingError(
            f"--tasks {tasks}: expected between 1 and the number of shard files of the selected splits "
            f"({len(names)})"
        )
    size, extra = divmod(len(names), tasks)
    blocks, start = [], 0
    for rank in range(tasks):
        end = start + size + (1 if rank < extra else 0)
        blocks.append(names[start:end])
        start = end
    return blocks


def partial_root(work_dir: Path, world_size: int, rank: int) -> Path:
    """Where task `rank` of `world_size` writes its partial data set."""
    return Path(work_dir) / f"world_{world_size}_rank_{rank:05d}"


def partial_repo_id(repo_id: str, world_size: int, rank: int) -> str:
    return f"{repo_id}_world_{world_size}_rank_{rank:05d}"


@dataclass
class ShardPlan:
    """What a sharded conversion does: the options of the whole and each task's shard files."""

    options: ConvertOptions
    work_dir: Path
    blocks: list[list[str]]

    @property
    def tasks(self) -> int:
        return len(self.blocks)

    def task_options(self, rank: int) -> ConvertOptions:
        """The `convert_widowx` options of task `rank` (its shards, its partial root, resumable)."""
        return replace(
            self.options,
            out=partial_root(self.work_dir, self.tasks, rank),
            repo_id=partial_repo_id(self.options.repo_id, self.tasks, rank),
            shards=list(self.blocks[rank]),
            allow_empty=True,
            overwrite=False,
            progress=False,
            push_to_hub=False,
            max_episodes=None,
        )


def plan_shards(options: ConvertOptions, tasks: int, work_dir: Path | None = None) -> ShardPlan:
    """Reads the build's shard list and assigns blocks of it to `tasks` tasks.

    Args:
        options: Options of the whole conversion (`out` is the merged data set).
        tasks: Number of shard tasks.
        work_dir: Folder of the partial data sets (default ``{out}.shards`` beside `out`).

    Raises:
        BuildError: A split or shard file is missing.
        ShardingError: `tasks` does not fit the number of shard files; `--max-episodes` or `--shards`
            was given (a sharded run converts whole shards).
    """
    if options.max_episodes is not None:
        raise ShardingError("--max-episodes cannot be combined with --executor (tasks convert whole shards)")
    if options.overwrite:
        raise ShardingError(
            "--overwrite cannot be combined with --executor: delete --out, the work dir and the logs dir "
            "(datatrove's completion markers) yourself to start again"
        )
    if options.shards is not None:
        raise ShardingError("a sharded conversion chooses the shards of each task itself; pass no shard list")
    build = TfdsBuild(options.src)
    names = [shard.path.name for shard in selected_shards(build, options.splits)]
    out = Path(options.out)
    work_dir = Path(work_dir) if work_dir is not None else out.with_name(out.name + ".shards")
    return ShardPlan(options, work_dir, shard_blocks(names, tasks))


class ConvertShardTask(PipelineStep):
    """datatrove step: converts the shard files of this task's rank into its partial data set."""

    name = "convert widowx shards"
    type = "lerobot-fuse"

    def __init__(self, plan: ShardPlan) -> None:
        super().__init__()
        self.plan = plan

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        if world_size != self.plan.tasks:
            raise ShardingError(f"executor runs {world_size} tasks, the shard plan has {self.plan.tasks}")
        options = self.plan.task_options(rank)
        logger.info("task %d/%d: shards %s -> %s", rank, world_size, options.shards, options.out)
        result = convert_widowx(options)
        self.stat_update("episodes", value=sum(result.episodes.values()))
        self.stat_update("frames", value=result.frames)
        self.stat_update("skipped", value=len(result.skipped))


class MergeShardsTask(PipelineStep):
    """datatrove step (one task): merges the finished partial data sets into the output."""

    name = "merge widowx shards"
    type = "lerobot-fuse"

    def __init__(self, plan: ShardPlan) -> None:
        super().__init__()
        self.plan = plan

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        merge_partials(self.plan)


def _merged_state(plan: ShardPlan, partial_states: list[dict]) -> dict:
    """The converter state of the merged data set: the partials' episodes renumbered, all skips."""
    from lerobot_fuse.convert.mapping import load_mapping

    options = plan.options
    episodes, splits, skipped = [], {}, []
    for partial in partial_states:
        skipped += partial["skipped"]
        for entry in partial["episodes"]:
            index = len(episodes)
            episodes.append({**entry, "episode_index": index})
            start, _, _ = splits.get(entry["split"], f"{index}:").partition(":")
            splits[entry["split"]] = f"{start}:{index + 1}"
    first = partial_states[0]
    return {
        "format": state_mod.FORMAT,
        "repo_id": options.repo_id,
        # The whole conversion's options: what an unsharded run of the same build would record.
        "options": options_fingerprint(options, load_mapping(options.mapping_file, options.overrides)),
        "build": first["build"],
        "episodes": episodes,
        "skipped": skipped,
        "splits": splits,
        "commit": None,
        "complete": True,
        "merged_from": {"tasks": plan.tasks, "work_dir": str(plan.work_dir.resolve())},
    }


def merge_partials(plan: ShardPlan) -> Path:
    """Merges the tasks' partial data sets (in rank order) into `plan.options.out`.

    The merge is written to a scratch folder and moved into place at the end, so an interrupted
    merge leaves no half-written output; a rerun merges again from the partials.

    Returns:
        The merged root.

    Raises:
        ShardingError: A partial is missing or unfinished, or the output exists and is not this merge.
    """
    from lerobot.datasets.io_utils import load_info, write_info

    from lerobot_fuse.sensor_files import aggregate_with_sensor_files

    out = Path(plan.options.out)
    states = []
    for rank in range(plan.tasks):
        root = partial_root(plan.work_dir, plan.tasks, rank)
        state = state_mod.read_state(root) if root.is_dir() else None
        if state is None or not state.get("complete"):
            raise ShardingError(
                f"{root}: partial data set of task {rank} is {'unfinished' if state else 'missing'}; rerun "
                f"the sharded conversion to finish it (if datatrove marked the task complete, delete its "
                f"marker completions/{rank:05d} in the logs dir first)"
            )
        states.append(state)
    merged = _merged_state(plan, states)
    if out.exists():
        existing = state_mod.read_state(out) if out.is_dir() else None
        if existing is not None and existing.get("merged_from") == merged["merged_from"]:
            if existing["episodes"] == merged["episodes"] and existing.get("complete"):
                logger.info("%s is already the merge of %s", out, plan.work_dir)
                return out
        raise ShardingError(
            f"--out {out}: exists and is not the merge of {plan.work_dir}; remove it or choose another --out"
        )
    with_episodes = [rank for rank, state in enumerate(states) if state["episodes"]]
    if not with_episodes:
        raise ShardingError(
            f"{plan.work_dir}: no task converted a single episode; skipped: {merged['skipped'][:5]}"
        )
    scratch = plan.work_dir / MERGE_SCRATCH
    if scratch.exists():
        shutil.rmtree(scratch)
    roots = [partial_root(plan.work_dir, plan.tasks, rank) for rank in with_episodes]
    aggregate_with_sensor_files(
        [partial_repo_id(plan.options.repo_id, plan.tasks, rank) for rank in with_episodes],
        roots,
        plan.options.repo_id,
        scratch,
    )
    info = load_info(scratch)
    info.splits = dict(merged["splits"])
    write_info(info, scratch)
    if not (scratch / LANGUAGE_TABLE_PATH).is_file():
        raise ShardingError(f"{scratch}: the merge wrote no {LANGUAGE_TABLE_PATH}")
    state_mod.commit(scratch, merged)  # lists the merged files, as a finished conversion does
    out.parent.mkdir(parents=True, exist_ok=True)
    os.replace(scratch, out)
    logger.info("merged %d partial data sets into %s", len(roots), out)
    return out


def local_executor(plan: ShardPlan, workers: int, logs_dir: Path | None = None):
    """datatrove's `LocalPipelineExecutor` running the shard tasks, `workers` at once."""
    from datatrove.executor import LocalPipelineExecutor

    return LocalPipelineExecutor(
        pipeline=[ConvertShardTask(plan)],
        tasks=plan.tasks,
        workers=workers,
        logging_dir=str(logs_dir or plan.work_dir / "logs" / "convert"),
        # Each task may start decoding workers with "spawn" itself; "spawn" here too keeps a task from
        # inheriting the parent's threads (video encoders) through fork.
        start_method="spawn",
    )


@dataclass
class SlurmSettings:
    """Resources of the Slurm jobs (each shard task gets one array element)."""

    partition: str
    time: str
    cpus_per_task: int = 2
    mem_per_cpu_gb: int = 4
    logs_dir: Path | None = None
    workers: int = -1  # array elements at once (-1: no limit)
    job_name: str = "fuse-convert"
    venv_path: str | None = None


def slurm_executors(plan: ShardPlan, settings: SlurmSettings):
    """datatrove `SlurmPipelineExecutor`s: the shard tasks as a job array, then the merge depending on it.

    Nothing is submitted until ``merge.run()`` (which submits the array first).

    Returns:
        (convert, merge) executors.
    """
    from datatrove.executor import SlurmPipelineExecutor

    logs = Path(settings.logs_dir) if settings.logs_dir else plan.work_dir / "logs"
    common = {
        "time": settings.time,
        "partition": settings.partition,
        "cpus_per_task": settings.cpus_per_task,
        "mem_per_cpu_gb": settings.mem_per_cpu_gb,
        "venv_path": settings.venv_path,
        "qos": None,  # the cluster's default QOS
        "mail_type": "NONE",
    }
    convert = SlurmPipelineExecutor(
        pipeline=[ConvertShardTask(plan)],
        tasks=plan.tasks,
        workers=settings.workers,
        job_name=settings.job_name,
        logging_dir=str(logs / "convert"),
        slurm_logs_folder=str(logs / "slurm" / "convert"),
        **common,
    )
    merge = SlurmPipelineExecutor(
        pipeline=[MergeShardsTask(plan)],
        tasks=1,
        job_name=f"{settings.job_name}-merge",
        logging_dir=str(logs / "merge"),
        slurm_logs_folder=str(logs / "slurm" / "merge"),
        depends=convert,
        **common,
    )
    return convert, merge


def run_local(plan: ShardPlan, workers: int, logs_dir: Path | None = None) -> dict:
    """Runs the shard tasks on this machine (finished ones are skipped), then the merge.

    Returns:
        The merged converter state.

    Raises:
        ShardingError: A task failed (its log is named) or the merge cannot be made.
    """
    executor = local_executor(plan, workers, logs_dir)
    try:
        executor.run()
    except Exception as err:  # a task's own error; datatrove logged it in the task's log
        raise ShardingError(
            f"a shard task failed ({type(err).__name__}: {err}); logs in {executor.logging_dir.path}/logs"
        ) from err
    unfinished = executor.get_incomplete_ranks()
    if unfinished:
        raise ShardingError(
            f"shard task(s) {unfinished} did not finish; logs in {executor.logging_dir.path}/logs"
        )
    out = merge_partials(plan)
    return json.loads((out / state_mod.STATE_PATH).read_text())
