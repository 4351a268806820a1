"""The converter's writing stage: decoded episodes into a LeRobotDataset v3, with resumable commits.

`EpisodeWriter` owns everything that is written: LeRobot's dataset (rows and camera videos), the
FuSe sensor files (tactile frames and audio, `lerobot_fuse.sensor_files`), the language table, and
the converter state with its commit points (`state.py`). Skipped records are recorded here and only
here (`skip`).

Speed at the collected resolution comes from LeRobot's own levers: camera frames are streamed to
its per-camera encoder threads (`streaming_encoding`: no PNG staging, statistics computed on the
fly while PyAV encodes with the GIL released), and the wide sensors never enter LeRobot's rows or
its per-dimension statistics. LeRobot's streaming encoder drops frames when its queue is full (it is
meant for live recording), so the queue is unbounded here: a converter must never drop a frame, and
an episode's frames are in memory already.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_fuse.language import LANGUAGE_TABLE_PATH
from lerobot_fuse.sensor_files import SensorFiles, default_sensor_keys, split_features

from . import state as state_mod
from .language_table import LanguageTableBuilder
from .mapping import Plan
from .source import SourceRef
from .tfds_build import TfdsBuild

logger = logging.getLogger(__name__)

UNBOUNDED_QUEUE = 0  # queue.Queue(maxsize=0) never reports Full, so LeRobot never drops a frame


@dataclass
class WriterSettings:
    """How LeRobot writes (the speed levers; none changes a stored value of a lossless feature)."""

    streaming_encoding: bool = True
    encoder_threads: int | None = None
    image_writer_processes: int = 0
    image_writer_threads: int = 0


@dataclass
class WriteSeconds:
    """Wall seconds spent in the writing stage."""

    frames: float = 0.0  # building frames + add_frame (feeding the encoders, or PNG staging)
    save: float = 0.0  # save_episode (parquet, waiting for the encoders, stats) + sensor files
    commit: float = 0.0


def episode_frames(plan: Plan, decoded: dict) -> list[dict]:
    """The LeRobot frames (all mapped features plus ``task``) of one decoded episode."""
    steps = decoded["num_steps"]
    columns: dict[str, np.ndarray] = {}
    by_name = {e.name: e for e in plan.entries}
    for entry in plan.present:
        if entry.spec is None:  # background fallback: first frame of another entry, repeated
            first = decoded[by_name[entry.fallback_of].source][0]
            columns[entry.target] = np.broadcast_to(first[None], (steps, *first.shape))
        elif entry.type == "waveform":
            columns[entry.target] = _trailing_windows(decoded[entry.source], steps, entry.window)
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


def _trailing_windows(chunks: np.ndarray, steps: int, window: int) -> np.ndarray:
    """Per step, the last `window` samples of the per-step chunks so far, zero-padded in front."""
    chunks = chunks.astype(np.float32)
    flat = chunks.reshape(-1)
    per_step = chunks.shape[1]
    windows = np.zeros((steps, window), np.float32)
    for t in range(steps):
        end = (t + 1) * per_step
        piece = flat[max(0, end - window) : end]
        windows[t, window - len(piece) :] = piece
    return windows


def episode_language(plan: Plan, decoded: dict) -> list[tuple[str, list[str] | None, list[list[str]] | None]]:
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


def episode_metadata(build: TfdsBuild, decoded: dict) -> dict:
    """The episode-level scalars and texts of the record, kept as provenance in the state file."""
    meta = {}
    for spec in build.specs:
        if not spec.per_step and spec.path in decoded:
            value = decoded[spec.path]
            meta[spec.path] = value if isinstance(value, str) else np.asarray(value).tolist()
    return meta


class EpisodeWriter:
    """Writes episodes into `root` and commits every `commit_every` of them.

    Args:
        root: The output data set root (the state file is already read, or `state` is fresh).
        repo_id: Repo id of the output.
        state: The converter state (``meta/fuse_convert.json``), resumed or fresh; updated in place.
        plan: The resolved mapping.
        build: The source build (for the episode metadata kept as provenance).
        language: The language table being built.
        settings: LeRobot's writer options.
        commit_every: Episodes between commit points.
    """

    def __init__(
        self,
        root: Path,
        repo_id: str,
        state: dict,
        plan: Plan,
        build: TfdsBuild,
        language: LanguageTableBuilder,
        settings: WriterSettings,
        commit_every: int,
    ) -> None:
        self.root = root
        self.repo_id = repo_id
        self.state = state
        self.plan = plan
        self.build = build
        self.language = language
        self.settings = settings
        self.commit_every = commit_every
        self.seconds = WriteSeconds()
        self._dataset = None
        self._uncommitted = 0
        # Tactile frames and audio go to sensor files beside the parquet rows (lerobot_fuse.sensor_files).
        self.file_keys = set(default_sensor_keys(plan.features()))
        self.row_features, self.file_features = split_features(plan.features(), self.file_keys)
        for spec in self.file_features.values():
            rate = (spec.get("info") or {}).get("sample_rate")
            if len(spec["shape"]) == 1 and rate and float(rate) % plan.fps == 0:
                spec["stream_hop"] = int(float(rate)) // plan.fps  # stored as a stream when windows overlap
        self._sensor_files: SensorFiles | None = None

    @property
    def converted(self) -> int:
        """Episodes in the state (committed or not)."""
        return len(self.state["episodes"])

    def skip(self, ref: SourceRef, error: str) -> None:
        """Records a source record that is not converted, with the reason."""
        self.state["skipped"].append(
            {
                "source": ref.source,
                "split": ref.split,
                "shard": ref.shard,
                "record": ref.record,
                "error": error,
            }
        )
        logger.warning("skipping %s record %d: %s", ref.shard, ref.record, error)

    def _writer_kwargs(self) -> dict:
        settings = self.settings
        kwargs = {
            "image_writer_processes": settings.image_writer_processes,
            "image_writer_threads": settings.image_writer_threads,
            "encoder_threads": settings.encoder_threads,
        }
        if settings.streaming_encoding:
            kwargs.update(streaming_encoding=True, encoder_queue_maxsize=UNBOUNDED_QUEUE)
        return kwargs

    def _open(self):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        if self.state["commit"] is None:
            dataset = LeRobotDataset.create(
                self.repo_id,
                fps=self.plan.fps,
                features=self.row_features,
                root=self.root,
                robot_type=self.plan.robot_type,
                use_videos=True,
                **self._writer_kwargs(),
            )
            if self.file_features:
                SensorFiles.write_meta(self.root, self.file_features, self.plan.fps)
            # Marks the folder as a conversion in progress (no commit yet): a run killed before its
            # first commit is started afresh by the next run instead of refused as foreign content.
            state_mod.write_state(self.root, self.state)
        else:  # new data, video and metadata files after the committed ones (see state.py)
            dataset = LeRobotDataset.resume(self.repo_id, root=self.root, **self._writer_kwargs())
        self._sensor_files = SensorFiles(self.root) if self.file_features else None
        return dataset

    def write(self, ref: SourceRef, decoded: dict) -> None:
        """Writes one decoded episode (and commits when `commit_every` episodes are uncommitted)."""
        if self._dataset is None:
            self._dataset = self._open()
        dataset = self._dataset
        begin = time.perf_counter()
        frames = episode_frames(self.plan, decoded)
        for frame in frames:
            dataset.add_frame({k: v for k, v in frame.items() if k not in self.file_keys})
        self.seconds.frames += time.perf_counter() - begin
        begin = time.perf_counter()
        dataset.save_episode()
        if self._sensor_files is not None:
            sensors = {k: np.stack([f[k] for f in frames]) for k in self.file_keys}
            self._sensor_files.write_episode(dataset.meta.total_episodes - 1, sensors)
        self.seconds.save += time.perf_counter() - begin
        for instruction, commands, rephrasings in episode_language(self.plan, decoded):
            self.language.add(instruction, commands, rephrasings)
        episode_index = len(self.state["episodes"])
        self.state["episodes"].append(
            {
                "episode_index": episode_index,
                "source": ref.source,
                "split": ref.split,
                "shard": ref.shard,
                "record": ref.record,
                "frames": decoded["num_steps"],
                "metadata": episode_metadata(self.build, decoded),
            }
        )
        start, _, _ = self.state["splits"].get(ref.split, f"{episode_index}:").partition(":")
        self.state["splits"][ref.split] = f"{start}:{episode_index + 1}"
        self._uncommitted += 1
        if self._uncommitted >= self.commit_every:
            self.commit()

    def commit(self) -> None:
        """Finalizes what LeRobot has open and records the data set as the point to resume from."""
        from lerobot.datasets.io_utils import load_info, write_info

        begin = time.perf_counter()
        if self._dataset is not None:
            self._dataset.finalize()
            self._dataset = None
        info = load_info(self.root)
        info.splits = dict(self.state["splits"])
        write_info(info, self.root)
        self.language.save(self.root / LANGUAGE_TABLE_PATH)
        state_mod.commit(self.root, self.state)
        self._uncommitted = 0
        self.seconds.commit += time.perf_counter() - begin

    def finish(self, allow_empty: bool = False) -> None:
        """Commits the last episodes and marks the conversion complete.

        Args:
            allow_empty: Accept a conversion without a single episode (a shard job whose records were
                all skipped: its skips are recorded, the merge leaves it out).

        Raises:
            RecordError: Not a single episode could be converted and `allow_empty` is False.
        """
        from .records import RecordError

        if self._uncommitted:
            self.commit()
        elif self.state["commit"] is None and not allow_empty:
            raise RecordError(
                f"{self.build.path}: no episode could be converted; skipped: {self.state['skipped'][:5]}"
            )
        self.state["complete"] = True
        state_mod.write_state(self.root, self.state)
