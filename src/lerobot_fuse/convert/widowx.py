"""`lerobot-fuse convert widowx`: a TFDS/RLDS `digit_dataset` build to a LeRobotDataset v3.

The conversion is four stages, each in its own place:

1. source records (`source.source_records`): the selected shard files, record by record (CRC-checked);
2. decoded episodes (`source.decode_episodes`): the mapped features as arrays (in worker processes
   when asked), or the error that makes the record a skip;
3. the writer (`writer.EpisodeWriter`): LeRobot frames, `add_frame` / `save_episode`, the sensor files,
   the language table, skips, and a commit every `commit_every` episodes (`state.py`), so an
   interrupted run resumes with no duplicated or half-written episode;
4. the summary (`ConvertResult`, `format_summary`).

`convert_widowx` wires them for one output root. `sharded.py` runs it on subsets of the shard files
as datatrove tasks and merges the partial data sets.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_fuse.language import LANGUAGE_TABLE_PATH, LanguageTable

from . import state as state_mod
from .language_table import LanguageTableBuilder, load_attributes
from .mapping import Plan, load_mapping, resolve_plan
from .source import StageSeconds, decode_episodes, selected_shards, source_records
from .tfds_build import TfdsBuild
from .writer import EpisodeWriter, WriterSettings


@dataclass
class ConvertOptions:
    """Options of one conversion (the command line's, as a dataclass)."""

    src: Path
    out: Path
    repo_id: str
    splits: list[str] = field(default_factory=lambda: ["train", "val"])
    max_episodes: int | None = None
    workers: int = 0
    push_to_hub: bool = False
    mapping_file: Path | None = None
    overrides: list[str] = field(default_factory=list)
    allow_skips: bool = False
    commit_every: int = 100
    overwrite: bool = False
    progress: bool = True
    # Shard file names to convert (None: every shard of `splits`); a shard job's subset.
    shards: list[str] | None = None
    # A shard job may end with no episode at all (every record skipped); a whole conversion may not.
    allow_empty: bool = False
    streaming_encoding: bool = True
    encoder_threads: int | None = None
    image_writer_processes: int = 0
    image_writer_threads: int = 0


@dataclass
class Timings:
    """Seconds spent per stage, measured in the converting process."""

    read: float = 0.0  # file I/O + CRC (in the decoding thread: overlaps writing)
    decode: float = 0.0  # the writer waiting for the next decoded episode
    decode_busy: float = 0.0  # parse + image decode itself (in-process decoding; overlaps writing)
    frames: float = 0.0  # building frames + add_frame (feeding the video encoders)
    save: float = 0.0  # save_episode (parquet, waiting for the encoders, stats) + sensor files
    commit: float = 0.0


@dataclass
class ConvertResult:
    """What a conversion did."""

    root: Path
    episodes: dict[str, int]
    frames: int
    skipped: list[dict]
    plan: Plan
    language_counts: dict[str, int]
    seconds: float
    timings: Timings
    resumed_from: int = 0

    @property
    def ok(self) -> bool:
        return not self.skipped


def options_fingerprint(options: ConvertOptions, mapping: dict) -> dict:
    """What must not change between a run and the run that resumes it."""
    fingerprint = {
        "splits": list(options.splits),
        "mapping": mapping,
        "source": str(Path(options.src).resolve()),
    }
    if options.shards is not None:
        fingerprint["shards"] = list(options.shards)
    return fingerprint


def _fresh_state(options: ConvertOptions, build: TfdsBuild, fingerprint: dict) -> dict:
    return {
        "format": state_mod.FORMAT,
        "repo_id": options.repo_id,
        "options": fingerprint,
        "build": {"path": str(build.path), "name": build.name, "version": build.version},
        "episodes": [],
        "skipped": [],
        "splits": {},
        "commit": None,
        "complete": False,
    }


def open_state(options: ConvertOptions, build: TfdsBuild, fingerprint: dict) -> tuple[dict, bool]:
    """The state to convert with: rolled back to the last commit of an earlier run, or fresh.

    Returns:
        (state, resumed): `resumed` is True when an earlier run's commit was restored.

    Raises:
        ResumeError: `--out` holds something else, or a conversion started with other options.
    """
    root = Path(options.out)
    if not root.exists():
        return _fresh_state(options, build, fingerprint), False
    if options.overwrite:
        shutil.rmtree(root)
        return _fresh_state(options, build, fingerprint), False
    state = state_mod.read_state(root)
    if state is None:
        if any(root.iterdir()):
            raise state_mod.ResumeError(
                f"--out {root}: exists and is not a conversion in progress (no {state_mod.STATE_PATH}); "
                "pass --overwrite to replace it"
            )
        root.rmdir()
        return _fresh_state(options, build, fingerprint), False
    if state["options"] != fingerprint:
        changed = sorted(set(fingerprint) | set(state["options"]))
        changed = [k for k in changed if state["options"].get(k) != fingerprint.get(k)]
        raise state_mod.ResumeError(
            f"--out {root}: conversion was started with other {', '.join(changed)}; rerun with the same "
            "options to resume, or pass --overwrite to start again"
        )
    if state_mod.rollback(root, state):
        return state, True
    return _fresh_state(options, build, fingerprint), False


def convert_widowx(options: ConvertOptions) -> ConvertResult:
    """Converts (or resumes converting) a `digit_dataset` build; see the module docstring.

    Raises:
        BuildError, MappingError, ResumeError: Bad input, named with its file and key.
        ValueError: A shard name in `options.shards` that the build does not have.
    """
    started = time.perf_counter()
    build = TfdsBuild(options.src)
    mapping = load_mapping(options.mapping_file, options.overrides)
    plan = resolve_plan(mapping, build)
    shards = selected_shards(build, options.splits, options.shards)  # fails early on a missing shard
    attributes = load_attributes(plan.attributes) if plan.attributes else None
    root = Path(options.out)
    state, resumed = open_state(options, build, options_fingerprint(options, mapping))
    table_path = root / LANGUAGE_TABLE_PATH
    table = LanguageTable.load(table_path) if resumed and table_path.is_file() else None
    writer = EpisodeWriter(
        root,
        options.repo_id,
        state,
        plan,
        build,
        LanguageTableBuilder(attributes, plan.generate_rephrasings, table),
        WriterSettings(
            streaming_encoding=options.streaming_encoding,
            encoder_threads=options.encoder_threads,
            image_writer_processes=options.image_writer_processes,
            image_writer_threads=options.image_writer_threads,
        ),
        options.commit_every,
    )
    resumed_from = writer.converted
    done = {e["source"] for e in state["episodes"]} | {s["source"] for s in state["skipped"]}
    # Episode-level scalars and texts are small: all are kept as provenance in the state file.
    wanted = plan.wanted() | {s.path for s in build.specs if not s.per_step and s.kind in ("text", "tensor")}

    source_seconds = StageSeconds()
    records = source_records(shards, done, source_seconds)
    episodes = decode_episodes(records, build, wanted, options.workers, source_seconds)
    progress = _progress_bar(options, shards, resumed_from)
    try:
        for episode in episodes:
            if options.max_episodes is not None and writer.converted >= options.max_episodes:
                break
            if episode.error is not None:
                writer.skip(episode.ref, episode.error)
                continue
            writer.write(episode.ref, episode.decoded)
            if progress is not None:
                progress.update(1)
        writer.finish(allow_empty=options.allow_empty)
    finally:
        episodes.close()  # stops the decoding workers of an interrupted run
        if progress is not None:
            progress.close()

    if options.push_to_hub:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        LeRobotDataset(options.repo_id, root=root).push_to_hub()
    return _result(writer, plan, time.perf_counter() - started, source_seconds, resumed_from)


def _progress_bar(options: ConvertOptions, shards: list, done: int):
    if not options.progress:
        return None
    from tqdm import tqdm

    total = sum(s.expected_records or 0 for s in shards)
    if options.max_episodes is not None:
        total = min(total, options.max_episodes)
    return tqdm(total=total, initial=min(done, total), unit="ep", desc="convert widowx", dynamic_ncols=True)


def _result(
    writer: EpisodeWriter, plan: Plan, seconds: float, source: StageSeconds, resumed_from: int
) -> ConvertResult:
    state = writer.state
    episodes: dict[str, int] = {}
    for e in state["episodes"]:
        episodes[e["split"]] = episodes.get(e["split"], 0) + 1
    spent = writer.seconds
    return ConvertResult(
        root=writer.root,
        episodes=episodes,
        frames=sum(e["frames"] for e in state["episodes"]),
        skipped=state["skipped"],
        plan=plan,
        language_counts=writer.language.counts(),
        seconds=seconds,
        timings=Timings(
            read=source.read,
            decode=source.decode,
            decode_busy=source.decode_busy,
            frames=spent.frames,
            save=spent.save,
            commit=spent.commit,
        ),
        resumed_from=resumed_from,
    )


def format_summary(result: ConvertResult) -> str:
    """The end-of-run summary printed by the command."""
    lines = [f"converted into {result.root}"]
    for split, count in result.episodes.items():
        lines.append(f"  {split}: {count} episodes")
    if result.resumed_from:
        lines.append(f"  resumed after {result.resumed_from} episodes converted by an earlier run")
    rate = result.frames / result.seconds if result.seconds else 0.0
    lines.append(f"  frames: {result.frames} ({rate:.1f} frames/s in this run, {result.seconds:.1f} s)")
    lines.append(f"  features written: {', '.join(sorted(result.plan.features()))}")
    if result.plan.absent:
        lines.append(f"  mapped but absent from the build: {', '.join(result.plan.absent)}")
    if result.plan.unmapped:
        lines.append(f"  source features NOT converted (no mapping entry): {', '.join(result.plan.unmapped)}")
    if result.plan.ignored:
        lines.append(f"  source features ignored by the mapping: {', '.join(result.plan.ignored)}")
    counts = ", ".join(f"{n} from {origin}" for origin, n in sorted(result.language_counts.items()))
    lines.append(f"  language table: {sum(result.language_counts.values())} instructions ({counts})")
    if result.skipped:
        lines.append(f"  SKIPPED {len(result.skipped)} record(s):")
        for s in result.skipped:
            lines.append(f"    {s['shard']} record {s['record']}: {s['error']}")
    else:
        lines.append("  skipped: none")
    return "\n".join(lines)
