"""FuSe's sensor files: tactile frames and audio kept out of the parquet rows, one array per episode.

LeRobot 0.6.1 decodes *every column* of every row a sample touches (the frame itself and each row of its
action chunk), so wide sensor columns in the parquet (PNG tactile frames, an 8000-float audio window)
make a multisensory sample several times as costly as a vision-only one. This layout keeps those
features beside the LeRobotDataset instead, as plain NumPy arrays that load by memory map:

- ``meta/fuse_sensors.json`` (format ``fuse-sensors/1``) lists the features (LeRobot feature specs:
  dtype, shape, names, info) and the file pattern;
- ``sensors/{key}/chunk-{chunk:03d}/episode_{episode:06d}.npy`` holds one episode of one key:
  ``(T, *shape)`` (row t is frame t), or ``(1, *shape)`` for a value constant over the episode (the
  tactile backgrounds), or, for a 1-D feature with a ``stream_hop``, the episode's sample stream of
  length ``shape[0] + (T - 1) * stream_hop`` from which frame t's trailing window is
  ``stream[t * hop : t * hop + shape[0]]`` (the audio).

Images are stored as uint8 HWC and come back exactly as LeRobot's loader returns an ``image`` feature
(float32 CHW in [0, 1]); float features come back as stored. `FuseSensorFilesProcessorStep` (the first
FuSe step of the preprocessor) adds the keys to a training batch from each sample's episode index and
timestamp; keys already present (a data set in the row layout, or an environment that supplies them)
pass through. The parquet rows then hold what a vision-only recording holds plus the microphone bit.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import ProcessorStep, ProcessorStepRegistry, TransitionKey
from torch import Tensor

from lerobot_fuse.training_dataset import take_training_dataset_root

if TYPE_CHECKING:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

log = logging.getLogger(__name__)

SENSORS_META_PATH = "meta/fuse_sensors.json"
SENSORS_FORMAT = "fuse-sensors/1"
SENSOR_FILE_PATTERN = "sensors/{key}/chunk-{chunk:03d}/episode_{episode:06d}.npy"
EPISODES_PER_CHUNK = 1000


class SensorFileError(ValueError):
    """A sensor file is missing, truncated or of the wrong shape."""


def is_sensor_files_dataset(root: str | Path | None) -> bool:
    """Whether the data set at `root` keeps sensors in sensor files (has ``meta/fuse_sensors.json``)."""
    return root is not None and (Path(root) / SENSORS_META_PATH).is_file()


def _to_policy_feature(spec: dict) -> PolicyFeature:
    shape = tuple(spec["shape"])
    if spec["dtype"] == "image":
        return PolicyFeature(type=FeatureType.VISUAL, shape=(shape[2], shape[0], shape[1]))
    return PolicyFeature(type=FeatureType.STATE, shape=shape)


def _image_to_tensor(array: np.ndarray) -> Tensor:
    """uint8 HWC -> float32 CHW in [0, 1], the same values LeRobot's loader gives an image feature."""
    return torch.from_numpy(np.array(array)).permute(2, 0, 1).contiguous().float().div(255)


class SensorFiles:
    """Reads (and writes) the sensor files of one data set root.

    Args:
        root: The LeRobotDataset root.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        meta_path = self.root / SENSORS_META_PATH
        if not meta_path.is_file():
            raise FileNotFoundError(
                f"{meta_path}: no FuSe sensor-file metadata (expected {SENSORS_META_PATH})"
            )
        meta = json.loads(meta_path.read_text())
        if meta.get("format") != SENSORS_FORMAT:
            raise ValueError(f"{meta_path}: expected format {SENSORS_FORMAT!r}, found {meta.get('format')!r}")
        self.features: dict[str, dict] = meta["features"]
        self.pattern: str = meta.get("path", SENSOR_FILE_PATTERN)
        self.episodes_per_chunk: int = int(meta.get("episodes_per_chunk", EPISODES_PER_CHUNK))
        self.fps: int = int(meta["fps"])
        self._lengths: dict[int, int] | None = None
        self._open = lru_cache(maxsize=512)(self._load)

    @staticmethod
    def write_meta(root: str | Path, features: dict[str, dict], fps: int) -> Path:
        """Writes ``meta/fuse_sensors.json`` for `features` (LeRobot feature specs, plus ``stream_hop``)."""
        path = Path(root) / SENSORS_META_PATH
        path.parent.mkdir(parents=True, exist_ok=True)
        clean = {key: {**spec, "shape": list(spec["shape"])} for key, spec in features.items()}
        meta = {
            "format": SENSORS_FORMAT,
            "fps": fps,
            "path": SENSOR_FILE_PATTERN,
            "episodes_per_chunk": EPISODES_PER_CHUNK,
            "features": clean,
        }
        path.write_text(json.dumps(meta, indent=2) + "\n")
        return path

    def policy_features(self) -> dict[str, PolicyFeature]:
        """The sensor features as LeRobot's `dataset_to_policy_features` would type them."""
        return {key: _to_policy_feature(spec) for key, spec in self.features.items()}

    def path(self, key: str, episode: int) -> Path:
        """The file of `key` for `episode`."""
        chunk = episode // self.episodes_per_chunk
        return self.root / self.pattern.format(key=key, chunk=chunk, episode=episode)

    def episode_length(self, episode: int) -> int:
        """Frames of `episode`, from LeRobot's episode metadata."""
        if self._lengths is None:
            import pyarrow.parquet as pq

            lengths: dict[int, int] = {}
            for file in sorted((self.root / "meta" / "episodes").glob("*/*.parquet")):
                table = pq.read_table(file, columns=["episode_index", "length"]).to_pydict()
                lengths.update(zip(table["episode_index"], table["length"], strict=True))
            self._lengths = lengths
        if episode not in self._lengths:
            raise SensorFileError(f"{self.root}: episode {episode} is not in meta/episodes")
        return self._lengths[episode]

    def expected_rows(self, key: str, episode: int) -> int:
        """Leading size of a complete per-frame (or stream) file of `key` for `episode`."""
        spec, length = self.features[key], self.episode_length(episode)
        hop = spec.get("stream_hop")
        return spec["shape"][0] + (length - 1) * hop if hop else length

    def _load(self, key: str, episode: int) -> np.ndarray:
        path = self.path(key, episode)
        if not path.is_file():
            raise SensorFileError(f"{path}: sensor file of '{key}' for episode {episode} is missing")
        try:
            array = np.load(path, mmap_mode="r")
        except (ValueError, OSError) as error:
            raise SensorFileError(
                f"{path}: sensor file of '{key}' for episode {episode} is unreadable or truncated ({error})"
            ) from error
        spec = self.features[key]
        shape = tuple(spec["shape"])
        rows = self.expected_rows(key, episode)
        if spec.get("stream_hop") and array.ndim == 1:
            if len(array) != rows:
                raise SensorFileError(
                    f"{path}: '{key}' stream of episode {episode} should hold {rows} samples "
                    f"({self.episode_length(episode)} frames), found {len(array)}"
                )
        elif array.shape[1:] != shape or len(array) not in (1, self.episode_length(episode)):
            raise SensorFileError(
                f"{path}: '{key}' of episode {episode} should have shape "
                f"({self.episode_length(episode)} or 1, {', '.join(map(str, shape))}), found {array.shape}"
            )
        return array

    def frame_array(self, key: str, episode: int, frame: int) -> np.ndarray:
        """The stored value of `key` at `frame` of `episode` (uint8 HWC for images)."""
        array = self._open(key, episode)
        hop = self.features[key].get("stream_hop")
        if hop and array.ndim == 1:
            start = frame * hop
            return array[start : start + self.features[key]["shape"][0]]
        return array[0 if len(array) == 1 else frame]

    def frame_tensor(self, key: str, episode: int, frame: int) -> Tensor:
        """The value of `key` at `frame` as LeRobot's loader would give it (float32 CHW for images)."""
        array = self.frame_array(key, episode, frame)
        if self.features[key]["dtype"] == "image":
            return _image_to_tensor(array)
        return torch.from_numpy(np.array(array))

    def window_tensor(self, key: str, episode: int, frame: int, window: int) -> Tensor:
        """The `window` frames of `key` ending at `frame`, oldest first, the episode's first frame repeated
        before its start (as LeRobot's ``observation_delta_indices`` give row-layout keys)."""
        return torch.stack(
            [self.frame_tensor(key, episode, max(frame - k, 0)) for k in range(window - 1, -1, -1)]
        )

    def frame(self, episode: int, frame: int, keys: list[str] | None = None) -> dict[str, Tensor]:
        """Every sensor key (or `keys`) at `frame` of `episode`."""
        return {key: self.frame_tensor(key, episode, frame) for key in keys or self.features}

    def write_episode(self, episode: int, values: dict[str, np.ndarray]) -> None:
        """Writes one episode's files from per-frame arrays (``(T, *shape)`` for every key).

        A key whose frames are all equal is stored as one row; a 1-D key with a ``stream_hop`` whose
        consecutive windows overlap exactly is stored as its stream (otherwise per frame).
        """
        for key, frames in values.items():
            spec = self.features[key]
            frames = np.asarray(frames, dtype=np.uint8 if spec["dtype"] == "image" else spec["dtype"])
            if frames.shape[1:] != tuple(spec["shape"]):
                raise SensorFileError(
                    f"'{key}' of episode {episode}: expected frames of shape {tuple(spec['shape'])}, "
                    f"found {frames.shape[1:]}"
                )
            stored = _compact(frames, spec.get("stream_hop"))
            path = self.path(key, episode)
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path, stored)


def _compact(frames: np.ndarray, hop: int | None) -> np.ndarray:
    """The smallest exact form of an episode's frames: one row, a stream, or the frames themselves."""
    if len(frames) > 1 and (frames == frames[:1]).all():
        return frames[:1]
    if hop and frames.ndim == 2 and 0 < hop <= frames.shape[1]:
        window = frames.shape[1]
        if len(frames) == 1 or (frames[1:, : window - hop] == frames[:-1, hop:]).all():
            return np.concatenate([frames[0], frames[1:, window - hop :].reshape(-1)])
    return frames


@ProcessorStepRegistry.register(name="fuse_sensor_files_processor")
@dataclass
class FuseSensorFilesProcessorStep(ProcessorStep):
    """Adds the sensor-file keys of a training batch from each sample's episode index and timestamp.

    Runs before FuSe's tactile and audio steps. A key already in the observation (a data set in the row
    layout; an environment that supplies the audio window and tactile frames) passes through, as does
    a transition without ``episode_index`` and ``timestamp`` (acting). Adds nothing when `root` is None
    or has no sensor files.

    Attributes:
        root: Root of the training data set (None at inference).
        window_keys: Keys given as a window of frames (tactile images, for observation history).
        window: Frames of that window, oldest first, the episode's first frame repeated before its start
            (as LeRobot's ``observation_delta_indices`` give the other keys); 1 gives the frame alone.
    """

    root: str | None = None
    window_keys: list[str] = field(default_factory=list)
    window: int = 1
    _files: SensorFiles | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        training = take_training_dataset_root("sensor_files")
        if training is not None and training != self.root:
            # Rebuilt from a checkpoint by `lerobot-train --policy.path` on another data set: that one's
            # files are the training batch's (`lerobot_fuse.training_dataset`).
            log.info("sensor files: reading %s, the data set being trained on, not %s", training, self.root)
            self.root = training
        if is_sensor_files_dataset(self.root):
            self._files = SensorFiles(self.root)

    def __call__(self, transition: dict) -> dict:
        complementary = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        observation = transition.get(TransitionKey.OBSERVATION)
        if self._files is None or observation is None:
            return transition
        missing = [key for key in self._files.features if key not in observation]
        episodes, timestamps = complementary.get("episode_index"), complementary.get("timestamp")
        if not missing or episodes is None or timestamps is None:
            return transition
        episodes = torch.as_tensor(episodes).reshape(-1).tolist()
        frames = torch.round(torch.as_tensor(timestamps).reshape(-1) * self._files.fps).long().tolist()
        observation = dict(observation)
        for key in missing:
            if self.window > 1 and key in self.window_keys:
                values = [
                    self._files.window_tensor(key, e, f, self.window)
                    for e, f in zip(episodes, frames, strict=True)
                ]
            else:
                values = [self._files.frame_tensor(key, e, f) for e, f in zip(episodes, frames, strict=True)]
            observation[key] = torch.stack(values)
        return {**transition, TransitionKey.OBSERVATION: observation}

    def get_config(self) -> dict[str, Any]:
        return {"root": self.root, "window_keys": list(self.window_keys), "window": self.window}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        if self._files is None:
            return features
        observation = {**features.get(PipelineFeatureType.OBSERVATION, {}), **self._files.policy_features()}
        return {**features, PipelineFeatureType.OBSERVATION: observation}


def load_frame(dataset, index: int, window_keys: tuple[str, ...] = (), window: int = 1) -> dict:
    """``dataset[index]`` with the sensor-file keys added (unchanged for a data set in the row layout).

    Args:
        dataset: A LeRobotDataset.
        index: Global frame index.
        window_keys: Sensor-file keys given as a window of `window` frames, oldest first, the episode's
            first frame repeated before its start (observation history; `FuseSensorFilesProcessorStep`).
        window: Frames of that window.
    """
    item = dataset[index]
    if is_sensor_files_dataset(dataset.root):
        files = SensorFiles(dataset.root)
        frame = round(float(item["timestamp"]) * files.fps)
        episode = int(item["episode_index"])
        item.update(files.frame(episode, frame))
        for key in window_keys if window > 1 else ():
            if key in files.features:
                item[key] = files.window_tensor(key, episode, frame, window)
    return item


def split_features(features: dict[str, dict], sensor_keys: set[str]) -> tuple[dict, dict]:
    """(parquet features, sensor-file features) of a LeRobot feature spec; `sensor_keys` go to files."""
    rows = {k: v for k, v in features.items() if k not in sensor_keys}
    files = {k: v for k, v in features.items() if k in sensor_keys}
    return rows, files


def convert_to_sensor_files(
    source: str | Path, output: str | Path, keys: list[str] | None = None, repo_id: str | None = None
) -> Path:
    """Converts a data set in the row layout (sensors as parquet columns) to the sensor-file layout.

    Cameras, parquet rows of the other keys, statistics and episode metadata are copied by LeRobot's own
    `remove_feature`; the removed columns are written as sensor files, `meta/fuse_language.json` is
    copied.

    Args:
        source: Root of the row-layout data set.
        output: Root of the new data set (must not exist).
        keys: Keys to move to files; default every tactile and audio feature except ``audio.valid``.
        repo_id: Repo id of the new data set (default: the source's).

    Returns:
        The output root.
    """
    import pyarrow.parquet as pq
    from lerobot.datasets.dataset_tools import remove_feature
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_fuse.language import LANGUAGE_TABLE_PATH, TARGET_COMMANDS_PATH

    source, output = Path(source), Path(output)
    if is_sensor_files_dataset(source):
        raise ValueError(f"{source}: already in the sensor-file layout ({SENSORS_META_PATH} exists)")
    dataset = LeRobotDataset(repo_id or "local/fuse_rows", root=source)
    keys = keys if keys is not None else default_sensor_keys(dataset.meta.features)
    unknown = [k for k in keys if k not in dataset.meta.features]
    if unknown:
        raise KeyError(f"convert_to_sensor_files: {unknown} are not features of {source}")
    converted = remove_feature(dataset, keys, output_dir=output, repo_id=repo_id or dataset.repo_id)
    specs = {key: dict(dataset.meta.features[key]) for key in keys}
    for spec in specs.values():
        spec.pop("fps", None)
        window_seconds = (spec.get("info") or {}).get("window_seconds")
        if len(spec["shape"]) == 1 and window_seconds:
            spec["stream_hop"] = int(spec["shape"][0] / (window_seconds * dataset.meta.fps))
    SensorFiles.write_meta(output, specs, dataset.meta.fps)
    files = SensorFiles(output)
    for data_file in sorted((source / "data").glob("*/*.parquet")):
        table = pq.read_table(data_file, columns=["episode_index", "frame_index", *keys]).to_pandas()
        for episode, rows in table.groupby("episode_index", sort=True):
            rows = rows.sort_values("frame_index")
            values = {}
            for key in keys:
                if specs[key]["dtype"] == "image":
                    values[key] = np.stack([_decode_image(cell) for cell in rows[key]])
                else:
                    values[key] = np.stack([np.asarray(v) for v in rows[key]])
            files.write_episode(int(episode), values)
    for meta_file in (LANGUAGE_TABLE_PATH, TARGET_COMMANDS_PATH):
        if (source / meta_file).is_file():
            shutil.copy2(source / meta_file, output / meta_file)
    del converted  # written by LeRobot; the sensor files complete it
    return output


def aggregate_with_sensor_files(
    repo_ids: list[str],
    roots: list[str | Path],
    aggr_repo_id: str,
    aggr_root: str | Path,
    **aggregate_kwargs,
) -> Path:
    """LeRobot's `aggregate_datasets`, then the sensor files renumbered to the aggregated episodes.

    LeRobot's tool merges rows, videos, statistics and episode metadata but knows nothing of
    ``sensors/`` and ``meta/fuse_sensors.json``. This runs it unchanged and then copies each input's
    sensor files to the episode index the aggregated ``meta/episodes`` gives that episode: the
    aggregated episodes, in data order, are matched to the inputs' episodes in input order and data
    order, and each pair must agree in length and tasks. Inputs with no sensor files (vision-only, or
    the row layout) aggregate exactly as with `aggregate_datasets` alone; inputs that mix the two
    layouts are refused before anything is written. The inputs' ``meta/fuse_language.json`` tables
    (keyed by task) are merged into one (`_merge_language_tables`), and their per-episode
    ``meta/fuse_target_commands.json`` flags renumbered the same way (`_merge_target_commands`).

    Args:
        repo_ids: Repo ids of the inputs (as `aggregate_datasets` takes them).
        roots: Roots of the inputs, one per repo id.
        aggr_repo_id: Repo id of the aggregated data set.
        aggr_root: Root of the aggregated data set (must not exist; LeRobot creates it).
        **aggregate_kwargs: Further `aggregate_datasets` arguments (file sizes, chunk size, ...).

    Returns:
        The aggregated root.

    Raises:
        ValueError: The inputs mix layouts, their sensor features or fps differ, or the aggregated
            episodes do not match the inputs'.
    """
    from lerobot.datasets.aggregate import aggregate_datasets

    roots = [Path(r) for r in roots]
    aggr_root = Path(aggr_root)
    if len(roots) != len(repo_ids):
        raise ValueError(
            f"aggregate_with_sensor_files: {len(repo_ids)} repo ids but {len(roots)} roots; expected one each"
        )
    sources = _sensor_sources(roots)
    aggregate_datasets(list(repo_ids), aggr_repo_id, roots=roots, aggr_root=aggr_root, **aggregate_kwargs)
    _merge_language_tables(roots, aggr_root)
    _merge_target_commands(roots, aggr_root)
    if not sources:
        return aggr_root
    inputs = [(files, row) for files in sources for row in _episode_table(files.root)]
    mapping = _match_episodes("aggregate_with_sensor_files", inputs, aggr_root, _episode_table(aggr_root))
    _carry_sensor_files(mapping, aggr_root)
    return aggr_root


def _merge_language_tables(roots: list[Path], target_root: Path) -> None:
    """Writes the union of the inputs' language tables to `target_root` (none when no input has one).

    Entries are keyed by task; the first input that has a task gives its entry (as in a conversion,
    where the first episode that carries an instruction decides it), and the instruction order is
    that of the inputs in turn. Extra keys that are mappings (the converter's ``origin``) are merged key by
    key the same way; other extras come from the first table.
    """
    from lerobot_fuse.language import LANGUAGE_TABLE_PATH, LanguageTable

    tables = [
        LanguageTable.load(root / LANGUAGE_TABLE_PATH)
        for root in roots
        if (root / LANGUAGE_TABLE_PATH).is_file()
    ]
    if not tables:
        return
    merged = LanguageTable(extra=dict(tables[0].extra))
    for table in tables:
        for task, entry in table.instructions.items():
            if task not in merged.instructions:
                merged.add(task, entry)
        for key, value in table.extra.items():
            if isinstance(value, dict) and isinstance(merged.extra.get(key), dict):
                merged.extra[key] = {**value, **merged.extra[key]}
    for key, value in merged.extra.items():
        if isinstance(value, dict):
            merged.extra[key] = dict(sorted(value.items()))
    merged.save(target_root / LANGUAGE_TABLE_PATH)


def _merge_target_commands(roots: list[Path], target_root: Path) -> None:
    """Writes the inputs' ``meta/fuse_target_commands.json`` flags under the aggregated episode indices.

    Episodes are paired as for the sensor files (inputs in turn, data order, length and tasks checked);
    an input without the file leaves its episodes unflagged (they keep the table's validity). Nothing
    is written when no input has the file.
    """
    from lerobot_fuse.language import TargetCommands

    commands = [TargetCommands.from_dataset_root(root) for root in roots]
    if all(c is None for c in commands):
        return
    inputs = [(_Root(root), row) for root in roots for row in _episode_table(root)]
    targets = _episode_table(target_root)
    mapping = _match_episodes("aggregate_with_sensor_files", inputs, target_root, targets)
    merged = TargetCommands(total_episodes=len(targets))
    flags_of = {root: c for root, c in zip(roots, commands, strict=True) if c is not None}
    for (source, episode), destination in mapping:
        flags = flags_of.get(source.root, TargetCommands()).episodes.get(episode)
        if flags is not None:
            merged.episodes[destination] = flags
    merged.save(target_root)


@dataclass(frozen=True)
class _Root:
    """A source named by its root only (`_match_episodes` names sources by their ``root``)."""

    root: Path


def _sensor_sources(roots: list[Path]) -> list[SensorFiles]:
    """The inputs' `SensorFiles` (empty when none has any); errors on mixed layouts or differing specs."""
    with_files = [root for root in roots if is_sensor_files_dataset(root)]
    if not with_files:
        return []
    without = [root for root in roots if root not in with_files]
    if without:
        raise ValueError(
            f"aggregate_with_sensor_files: inputs mix layouts: {[str(r) for r in with_files]} keep tactile "
            f"and audio in sensor files ({SENSORS_META_PATH}), {[str(r) for r in without]} have none; "
            "convert the latter with `lerobot-fuse convert-layout` (or re-record) first"
        )
    sources = [SensorFiles(root) for root in roots]
    first = sources[0]
    for other in sources[1:]:
        if other.fps != first.fps:
            raise ValueError(
                f"aggregate_with_sensor_files: {SENSORS_META_PATH} fps {first.fps} in {first.root}, "
                f"{other.fps} in {other.root}"
            )
        for key in sorted(set(first.features) | set(other.features)):
            ours, theirs = first.features.get(key), other.features.get(key)
            if ours != theirs:
                raise ValueError(
                    f"aggregate_with_sensor_files: sensor feature '{key}' differs: {ours} in {first.root}, "
                    f"{theirs} in {other.root}"
                )
    return sources


def _episode_table(root: Path) -> list[dict]:
    """``meta/episodes`` of `root` (episode index, length, tasks), in data order."""
    import pyarrow.parquet as pq

    rows: list[dict] = []
    columns = ["episode_index", "length", "tasks", "dataset_from_index"]
    for file in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        table = pq.read_table(file, columns=columns).to_pydict()
        rows += [dict(zip(columns, values, strict=True)) for values in zip(*table.values(), strict=True)]
    return sorted(rows, key=lambda row: row["dataset_from_index"])


def _match_episodes(
    operation: str, sources: list[tuple[SensorFiles, dict]], target_root: Path, targets: list[dict]
) -> list[tuple[tuple[SensorFiles, int], int]]:
    """Pairs source episodes with the episodes LeRobot wrote, in the given orders, checking each pair.

    Args:
        operation: The caller's name, for the errors.
        sources: (source, source ``meta/episodes`` row) in the order the new episodes follow; a source is
            anything with a ``root`` (its `SensorFiles`, or `_Root`).
        target_root: Root of the data set LeRobot wrote.
        targets: The new ``meta/episodes`` rows, in the same order.

    Returns:
        ((source files, source episode), new episode) for every new episode.

    Raises:
        ValueError: The counts differ, or a pair differs in length or tasks (naming both episodes).
    """
    if len(targets) != len(sources):
        raise ValueError(
            f"{operation}: {target_root}/meta/episodes has {len(targets)} episodes, expected {len(sources)} "
            "from the source"
        )
    mapping = []
    for (files, source), target in zip(sources, targets, strict=True):
        if source["length"] != target["length"] or list(source["tasks"]) != list(target["tasks"]):
            raise ValueError(
                f"{operation}: episode {target['episode_index']} of {target_root} ({target['length']} "
                f"frames, tasks {list(target['tasks'])}) does not match episode {source['episode_index']} "
                f"of {files.root} ({source['length']} frames, tasks {list(source['tasks'])})"
            )
        mapping.append(((files, int(source["episode_index"])), int(target["episode_index"])))
    return mapping


def _check_sensor_files_present(files: SensorFiles, episodes: list[int]) -> None:
    """Errors (naming the file, key and episode) when a source sensor file is missing."""
    for episode in episodes:
        for key in files.features:
            path = files.path(key, episode)
            if not path.is_file():
                raise SensorFileError(f"{path}: sensor file of '{key}' for episode {episode} is missing")


def _carry_sensor_files(mapping: list[tuple[tuple[SensorFiles, int], int]], target_root: Path) -> None:
    """Writes ``meta/fuse_sensors.json`` (the first source's) and copies each file to its new episode."""
    if not mapping:
        return
    first = mapping[0][0][0]
    SensorFiles.write_meta(target_root, first.features, first.fps)
    target = SensorFiles(target_root)
    for (source, episode), destination in mapping:
        _check_sensor_files_present(source, [episode])
        for key in target.features:
            dst = target.path(key, destination)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source.path(key, episode), dst)


def _carry_kept_episodes(operation: str, source: SensorFiles, kept: list[int], target_root: Path) -> None:
    """Carries `source`'s files of the `kept` episodes to `target_root`, new index = rank in `kept`.

    LeRobot's `delete_episodes` and `split_dataset` number the kept episodes 0, 1, ... in order of
    their original index; the new ``meta/episodes`` is read and checked against that (length, tasks).
    The language table (keyed by task) is copied as it is; the per-episode target commands are
    renumbered with the files.
    """
    from lerobot_fuse.language import LANGUAGE_TABLE_PATH, TargetCommands

    rows = {int(row["episode_index"]): row for row in _episode_table(source.root)}
    sources = [(source, rows[episode]) for episode in sorted(kept)]
    targets = sorted(_episode_table(target_root), key=lambda row: row["episode_index"])
    mapping = _match_episodes(operation, sources, target_root, targets)
    _carry_sensor_files(mapping, target_root)
    if (source.root / LANGUAGE_TABLE_PATH).is_file():
        shutil.copy2(source.root / LANGUAGE_TABLE_PATH, target_root / LANGUAGE_TABLE_PATH)
    commands = TargetCommands.from_dataset_root(source.root)
    if commands is not None:
        new_index = {episode: destination for (_, episode), destination in mapping}
        commands.renumbered(new_index, len(targets)).save(target_root)


def delete_episodes_with_sensor_files(
    dataset: LeRobotDataset,
    episode_indices: list[int],
    output_dir: str | Path | None = None,
    repo_id: str | None = None,
) -> LeRobotDataset:
    """LeRobot's `delete_episodes`, then the kept episodes' sensor files renumbered to the new indices.

    LeRobot's function (run unchanged, same arguments) writes a fresh root without ``sensors/`` and
    ``meta/fuse_sensors.json``. This copies each kept episode's files to the index the new
    ``meta/episodes`` gives it (checked by length and tasks) and copies ``meta/fuse_language.json``.
    A data set without sensor files gives exactly LeRobot's result.

    Args:
        dataset: The source `LeRobotDataset`.
        episode_indices: Episodes to delete.
        output_dir: Root of the new data set (LeRobot's default: ``$HF_LEROBOT_HOME/repo_id``).
        repo_id: Repo id of the new data set (LeRobot's default: ``{dataset.repo_id}_modified``).

    Returns:
        The new `LeRobotDataset` (as LeRobot returns it).

    Raises:
        SensorFileError: A sensor file of a kept episode is missing (checked before anything is written).
        ValueError: LeRobot's own argument errors, or a new episode does not match its source episode.
    """
    from lerobot.datasets import dataset_tools

    files = SensorFiles(dataset.root) if is_sensor_files_dataset(dataset.root) else None
    kept = [e for e in range(dataset.meta.total_episodes) if e not in set(episode_indices)]
    if files is not None:
        _check_sensor_files_present(files, kept)
    new_dataset = dataset_tools.delete_episodes(
        dataset, episode_indices, output_dir=output_dir, repo_id=repo_id
    )
    if files is not None:
        _carry_kept_episodes("delete_episodes_with_sensor_files", files, kept, Path(new_dataset.root))
    return new_dataset


def split_with_sensor_files(
    dataset: LeRobotDataset, splits: dict[str, float | list[int]], output_dir: str | Path | None = None
) -> dict[str, LeRobotDataset]:
    """LeRobot's `split_dataset`, then each split's sensor files renumbered to its episode indices.

    LeRobot's function runs unchanged with the same arguments; the episodes of each split are those it
    derives (fractions resolved by its own `_fractions_to_episode_indices`), each split's new
    ``meta/episodes`` is checked against them by length and tasks, and ``meta/fuse_language.json`` is
    copied to every split. A data set without sensor files gives exactly LeRobot's result.

    Args:
        dataset: The source `LeRobotDataset`.
        splits: Split name -> fraction of the episodes, or split name -> episode indices.
        output_dir: Base folder; split ``name`` goes to ``output_dir/name`` (LeRobot's default:
            ``$HF_LEROBOT_HOME/{repo_id}_{name}``).

    Returns:
        Split name -> new `LeRobotDataset` (as LeRobot returns them).

    Raises:
        SensorFileError: A source sensor file is missing (checked before anything is written).
        ValueError: LeRobot's own argument errors, or a new episode does not match its source episode.
    """
    from lerobot.datasets import dataset_tools

    files = SensorFiles(dataset.root) if is_sensor_files_dataset(dataset.root) else None
    if files is not None:
        _check_sensor_files_present(files, list(range(dataset.meta.total_episodes)))
    result = dataset_tools.split_dataset(dataset, splits, output_dir=output_dir)
    if files is None:
        return result
    episodes = splits
    if splits and all(isinstance(v, float) for v in splits.values()):
        # Private, but the only way to get LeRobot's own rounding of fractions into episode lists (the
        # split data sets do not record their source episodes); a change in it fails the length check.
        episodes = dataset_tools._fractions_to_episode_indices(dataset.meta.total_episodes, splits)
    for name, split in result.items():
        _carry_kept_episodes(
            f"split_with_sensor_files ({name!r})", files, list(episodes[name]), Path(split.root)
        )
    return result


def default_sensor_keys(features: dict[str, dict]) -> list[str]:
    """The features the sensor-file layout moves out of the rows: tactile frames, audio waveform/mel.

    Tactile features stored as video stay videos (LeRobot decodes them); the microphone bit stays a row.
    """
    return [
        key
        for key, spec in features.items()
        if (key.startswith("observation.tactile.") and spec["dtype"] != "video")
        or (key.startswith("observation.audio.") and key != "observation.audio.valid")
    ]


def _decode_image(cell: dict) -> np.ndarray:
    import io

    from PIL import Image

    if cell.get("bytes") is None:
        raise SensorFileError(f"image cell without bytes (path {cell.get('path')!r})")
    return np.asarray(Image.open(io.BytesIO(cell["bytes"])).convert("RGB"))


def _run_convert(args) -> int:
    import logging

    out = convert_to_sensor_files(args.source, args.out, repo_id=args.repo_id)
    logging.info("wrote the sensor-file layout of %s to %s", args.source, out)
    return 0


def add_parser(subparsers) -> None:
    """`lerobot-fuse convert-layout SRC OUT`: a row-layout data set to the sensor-file layout."""
    parser = subparsers.add_parser(
        "convert-layout", help="convert a data set with tactile/audio parquet columns to FuSe sensor files"
    )
    parser.add_argument("source", type=Path, help="root of the data set in the row layout")
    parser.add_argument("out", type=Path, help="root of the new data set (must not exist)")
    parser.add_argument("--repo-id", default=None, help="repo id of the new data set (default: the source's)")
    parser.set_defaults(func=_run_convert)
