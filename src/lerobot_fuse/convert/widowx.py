"""`lerobot-fuse convert widowx`: a TFDS/RLDS `digit_dataset` build to a LeRobotDataset v3.

Pipeline per source episode: read the record (CRC-checked) -> decode the mapped features (in worker
processes when asked) -> build LeRobot frames -> `add_frame` / `save_episode`. Every
`commit_every` episodes the data set is finalized and committed (see `state.py`), so an interrupted
run resumes with no duplicated or half-written episode.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import shutil
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_fuse.language import LANGUAGE_TABLE_PATH, LanguageTable
from lerobot_fuse.sensor_files import SensorFiles, default_sensor_keys, split_features

from . import state as state_mod
from .language_table import LanguageTableBuilder, load_attributes
from .mapping import Plan, load_mapping, resolve_plan
from .records import RecordError, decode_episode, iter_records
from .tfds_build import FeatureSpec, TfdsBuild

logger = logging.getLogger(__name__)

# Test hook: simulate a hard crash (no finalizers run) after this many episodes saved by this process.
CRASH_ENV = "LEROBOT_FUSE_CONVERT_CRASH_AFTER"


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
    image_writer_threads: int = 0
    parallel_encoding: bool = False


@dataclass
class Timings:
    """Seconds spent per stage, measured in the converting process."""

    read: float = 0.0
    decode: float = 0.0  # parse + image decode (wall time the main process waits for it with workers)
    frames: float = 0.0  # add_frame: validation + staging images as PNG
    save: float = 0.0  # save_episode: parquet write, video encode, stats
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


def _episode_frames(plan: Plan, decoded: dict) -> list[dict]:
    """The LeRobot frames of one decoded episode."""
    steps = decoded["num_steps"]
    columns: dict[str, np.ndarray] = {}
    by_name = {e.name: e for e in plan.entries}
    for entry in plan.present:
        if entry.spec is None:  # background fallback: first frame of another entry, repeated
            first = decoded[by_name[entry.fallback_of].source][0]
            columns[entry.target] = np.repeat(first[None], steps, axis=0)
        elif entry.type == "waveform":
            chunks = decoded[entry.source].astype(np.float32)
            flat = chunks.reshape(-1)
            per_step = chunks.shape[1]
            window = np.zeros((steps, entry.window), np.float32)
            for t in range(steps):
                end = (t + 1) * per_step
                piece = flat[max(0, end - entry.window) : end]
                window[t, entry.window - len(piece) :] = piece
            columns[entry.target] = window
        elif entry.type == "float":
            columns[entry.target] = (
                decoded[entry.source].astype(np.float32).reshape((steps, *entry.feature["shape"]))
            )
        else:
            columns[entry.target] = decoded[entry.source]
    if plan.valid_source:
        valid = bool(np.asarray(decoded[plan.valid_source]).reshape(-1)[0])
        columns[plan.valid_target] = np.full((steps, 1), valid)
    elif plan.audio_always_valid:
        columns[plan.valid_target] = np.ones((steps, 1), bool)
    tasks = decoded[plan.instruction]
    frames = []
    for t in range(steps):
        frame = {key: value[t] for key, value in columns.items()}
        frame["task"] = tasks[t].strip()
        frames.append(frame)
    return frames


def _episode_language(
    plan: Plan, decoded: dict
) -> list[tuple[str, list[str] | None, list[list[str]] | None]]:
    """(instruction, source commands, source rephrasings) of each distinct instruction of the episode."""
    out = []
    seen = set()
    for t, instruction in enumerate(decoded[plan.instruction]):
        instruction = instruction.strip()
        if instruction in seen:
            continue
        seen.add(instruction)
        commands = rephrasings = None
        if plan.command_keys:
            commands = [decoded[k][t] for k in plan.command_keys]
            rephrasings = [[decoded[k][t] for k in keys] for keys in plan.rephrasing_keys]
        out.append((instruction, commands, rephrasings))
    return out


_WORKER: dict = {}


def _init_worker(specs: list[FeatureSpec], wanted: set[str]) -> None:
    _WORKER["specs"] = specs
    _WORKER["wanted"] = wanted


def _decode_job(job: tuple) -> tuple:
    key, payload = job
    started = time.perf_counter()
    try:
        decoded = decode_episode(payload, _WORKER["specs"], _WORKER["wanted"])
        return key, decoded, None, time.perf_counter() - started
    except RecordError as err:
        return key, None, str(err), time.perf_counter() - started


def _metadata_of(build: TfdsBuild, decoded: dict) -> dict:
    meta = {}
    for spec in build.specs:
        if not spec.per_step and spec.path in decoded:
            value = decoded[spec.path]
            meta[spec.path] = value if isinstance(value, str) else np.asarray(value).tolist()
    return meta


def _options_fingerprint(options: ConvertOptions, mapping: dict) -> dict:
    return {"splits": list(options.splits), "mapping": mapping, "source": str(Path(options.src).resolve())}


def convert_widowx(options: ConvertOptions) -> ConvertResult:
    """Converts (or resumes converting) a `digit_dataset` build; see the module docstring.

    Raises:
        BuildError, MappingError, ResumeError: Bad input, named with its file and key.
    """
    from lerobot.datasets.io_utils import load_info, write_info
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    started = time.perf_counter()
    timings = Timings()
    build = TfdsBuild(options.src)
    mapping = load_mapping(options.mapping_file, options.overrides)
    plan = resolve_plan(mapping, build)
    for split in options.splits:
        build.shards(split)  # fails early on an unknown split or a missing shard
    attributes = load_attributes(plan.attributes) if plan.attributes else None
    fingerprint = _options_fingerprint(options, mapping)
    root = Path(options.out)

    state = None
    if root.exists():
        if options.overwrite:
            shutil.rmtree(root)
        else:
            state = state_mod.read_state(root)
            if state is None and any(root.iterdir()):
                raise state_mod.ResumeError(
                    f"--out {root}: exists and is not a conversion in progress (no {state_mod.STATE_PATH}); "
                    "pass --overwrite to replace it"
                )
            if state is None:
                root.rmdir()
    resumed = False
    if state is not None:
        if state["options"] != fingerprint:
            changed = [k for k in fingerprint if state["options"].get(k) != fingerprint[k]]
            raise state_mod.ResumeError(
                f"--out {root}: conversion was started with other {', '.join(changed)}; rerun with the same "
                "options to resume, or pass --overwrite to start again"
            )
        resumed = state_mod.rollback(root, state)
    if not resumed:
        state = {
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

    table = (
        LanguageTable.load(root / LANGUAGE_TABLE_PATH)
        if resumed and (root / LANGUAGE_TABLE_PATH).is_file()
        else None
    )
    language = LanguageTableBuilder(attributes, plan.generate_rephrasings, table)
    done = {e["source"] for e in state["episodes"]}
    skipped_ids = {s["source"] for s in state["skipped"]}
    resumed_from = len(state["episodes"])

    writer_kwargs = {"image_writer_threads": options.image_writer_threads}
    dataset = None
    # Tactile frames and audio go to sensor files beside the parquet rows (lerobot_fuse.sensor_files).
    file_keys = set(default_sensor_keys(plan.features()))
    row_features, file_features = split_features(plan.features(), file_keys)
    for spec in file_features.values():
        rate = (spec.get("info") or {}).get("sample_rate")
        if len(spec["shape"]) == 1 and rate and float(rate) % plan.fps == 0:
            spec["stream_hop"] = int(float(rate)) // plan.fps  # stored as a stream when windows overlap
    sensor_files: SensorFiles | None = None

    def open_dataset():
        nonlocal sensor_files
        if state["commit"] is None:
            created = LeRobotDataset.create(
                options.repo_id,
                fps=plan.fps,
                features=row_features,
                root=root,
                robot_type=plan.robot_type,
                use_videos=True,
                **writer_kwargs,
            )
            if file_features:
                SensorFiles.write_meta(root, file_features, plan.fps)
        else:
            created = LeRobotDataset.resume(options.repo_id, root=root, **writer_kwargs)
        sensor_files = SensorFiles(root) if file_features else None
        return created

    def do_commit() -> None:
        nonlocal dataset
        begin = time.perf_counter()
        if dataset is not None:
            dataset.finalize()
            dataset = None
        info = load_info(root)
        info.splits = dict(state["splits"])
        write_info(info, root)
        language.save(root / LANGUAGE_TABLE_PATH)
        state_mod.commit(root, state)
        timings.commit += time.perf_counter() - begin

    total = sum(build.num_episodes(s) or 0 for s in options.splits)
    if options.max_episodes is not None:
        total = min(total, options.max_episodes)
    progress = None
    if options.progress:
        from tqdm import tqdm

        progress = tqdm(
            total=total, initial=min(len(done), total), unit="ep", desc="convert widowx", dynamic_ncols=True
        )

    crash_after = int(os.environ.get(CRASH_ENV, "0") or 0)
    saved_here = 0
    pending = 0
    # Episode-level scalars and texts are small: all are kept as provenance in the state file.
    wanted = plan.wanted() | {s.path for s in build.specs if not s.per_step and s.kind in ("text", "tensor")}

    def jobs() -> Iterator[tuple]:
        for split in options.splits:
            for shard in build.shards(split):
                begin = time.perf_counter()
                count = 0
                for record in iter_records(shard.path):
                    count += 1
                    key = (split, shard.path.name, record.index)
                    source = f"{split}/{shard.path.name}#{record.index}"
                    if source in done or source in skipped_ids:
                        continue
                    timings.read += time.perf_counter() - begin
                    yield key, record
                    begin = time.perf_counter()
                if (
                    shard.expected_records is not None
                    and count < shard.expected_records
                    and not (record_was_fatal.get(shard.path.name))
                ):
                    yield (split, shard.path.name, count), None

    record_was_fatal: dict[str, bool] = {}

    def decoded_stream() -> Iterator[tuple]:
        raw = jobs()

        def payloads():
            for key, record in raw:
                if record is None:
                    yield key, None
                elif record.payload is None:
                    if record.fatal:
                        record_was_fatal[key[1]] = True
                    yield key, record
                else:
                    yield key, record.payload

        if options.workers > 0:
            # At most 2 episodes per worker in flight: the shards are never read far ahead of the writer.
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(options.workers, initializer=_init_worker, initargs=(build.specs, wanted)) as pool:
                inflight: deque = deque()

                def resolve(item):
                    key, pending_result = item
                    if not hasattr(pending_result, "get"):
                        return key, pending_result
                    begin = time.perf_counter()
                    key, decoded, error, _ = pending_result.get()
                    timings.decode += time.perf_counter() - begin
                    return key, (decoded, error)

                for key, payload in payloads():
                    if isinstance(payload, bytes):
                        inflight.append((key, pool.apply_async(_decode_job, ((key, payload),))))
                    else:
                        inflight.append((key, payload))
                    while len(inflight) > 2 * options.workers:
                        yield resolve(inflight.popleft())
                while inflight:
                    yield resolve(inflight.popleft())
        else:
            _init_worker(build.specs, wanted)
            for key, payload in payloads():
                if isinstance(payload, bytes):
                    key, decoded, error, seconds = _decode_job((key, payload))
                    timings.decode += seconds
                    yield key, (decoded, error)
                else:
                    yield key, payload

    converted_total = len(state["episodes"])
    try:
        for key, item in decoded_stream():
            if options.max_episodes is not None and converted_total >= options.max_episodes:
                break
            split, shard_name, index = key
            source = f"{split}/{shard_name}#{index}"
            if item is None:
                state["skipped"].append(
                    {
                        "source": source,
                        "split": split,
                        "shard": shard_name,
                        "record": index,
                        "error": "shard holds fewer records than dataset_info.json says (missing records from here on)",
                    }
                )
                continue
            if not isinstance(item, tuple):  # a RawRecord carrying a read error
                state["skipped"].append(
                    {
                        "source": source,
                        "split": split,
                        "shard": shard_name,
                        "record": index,
                        "error": item.error,
                    }
                )
                logger.warning("skipping %s record %d: %s", shard_name, index, item.error)
                continue
            decoded, error = item
            if error is None and decoded["num_steps"] == 0:
                error = "episode has no steps"
            if error is None:
                missing = sorted(p for p in wanted if build.spec_by_path[p].per_step and p not in decoded)
                if missing:
                    error = f"feature(s) {missing} declared in features.json are missing from the record"
            if error is not None:
                state["skipped"].append(
                    {"source": source, "split": split, "shard": shard_name, "record": index, "error": error}
                )
                logger.warning("skipping %s record %d: %s", shard_name, index, error)
                continue
            if dataset is None:
                dataset = open_dataset()
            begin = time.perf_counter()
            frames = _episode_frames(plan, decoded)
            for frame in frames:
                dataset.add_frame({k: v for k, v in frame.items() if k not in file_keys})
            timings.frames += time.perf_counter() - begin
            begin = time.perf_counter()
            dataset.save_episode(parallel_encoding=options.parallel_encoding)
            if sensor_files is not None:
                sensor_files.write_episode(
                    dataset.meta.total_episodes - 1, {k: np.stack([f[k] for f in frames]) for k in file_keys}
                )
            timings.save += time.perf_counter() - begin
            for instruction, commands, rephrasings in _episode_language(plan, decoded):
                language.add(instruction, commands, rephrasings)
            episode_index = len(state["episodes"])
            state["episodes"].append(
                {
                    "episode_index": episode_index,
                    "source": source,
                    "split": split,
                    "shard": shard_name,
                    "record": index,
                    "frames": decoded["num_steps"],
                    "metadata": _metadata_of(build, decoded),
                }
            )
            start, _, _ = state["splits"].get(split, f"{episode_index}:").partition(":")
            state["splits"][split] = f"{start}:{episode_index + 1}"
            converted_total += 1
            saved_here += 1
            pending += 1
            if progress is not None:
                progress.update(1)
            if crash_after and saved_here >= crash_after:
                os._exit(17)
            if pending >= options.commit_every:
                do_commit()
                pending = 0
        if dataset is not None:
            do_commit()
        elif state["commit"] is None:
            raise RecordError(f"{build.path}: no episode could be converted; skipped: {state['skipped'][:5]}")
        state["complete"] = True
        state_mod.write_state(root, state)
    finally:
        if progress is not None:
            progress.close()

    if options.push_to_hub:
        LeRobotDataset(options.repo_id, root=root).push_to_hub()

    episodes: dict[str, int] = {}
    for e in state["episodes"]:
        episodes[e["split"]] = episodes.get(e["split"], 0) + 1
    return ConvertResult(
        root=root,
        episodes=episodes,
        frames=sum(e["frames"] for e in state["episodes"]),
        skipped=state["skipped"],
        plan=plan,
        language_counts=language.counts(),
        seconds=time.perf_counter() - started,
        timings=timings,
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
