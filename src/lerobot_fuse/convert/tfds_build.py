"""A TFDS build directory read from its own metadata: `dataset_info.json` and `features.json`.

TFDS writes the feature tree of a build to `features.json` (the JSON form of the `FeatureConnector`
protos). This module turns that tree into a flat list of `FeatureSpec`s keyed by the same slash-joined
paths TFDS uses inside each serialized `tf.train.Example` ("steps/observation/image_0",
"episode_metadata/has_mic"), so that the reader never guesses a key, a dtype or a shape.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

SHARD_RE = re.compile(r"^(?P<name>.+)-(?P<split>[^-.]+)\.tfrecord-(?P<index>\d{5})-of-(?P<count>\d{5})$")


class BuildError(ValueError):
    """A TFDS build directory that cannot be read (missing file, unsupported feature, bad metadata)."""


@dataclass(frozen=True)
class FeatureSpec:
    """One leaf feature of a TFDS build.

    Attributes:
        path: Slash-joined key as stored in the serialized example, e.g. "steps/observation/image_0".
        kind: "image", "tensor" (Tensor and Scalar), "text" or "unsupported".
        dtype: Numpy dtype name ("uint8", "float32", "bool", "int64", "string").
        shape: Shape of one element (one step for a step feature); -1 for an unknown dimension.
        encoding: For images the format ("png", "jpeg"); for tensors "none", "bytes" or "zlib".
        per_step: True for the features inside the RLDS `steps` sequence.
        python_class: The TFDS class named in features.json, for messages.
    """

    path: str
    kind: str
    dtype: str
    shape: tuple[int, ...]
    encoding: str
    per_step: bool
    python_class: str

    @property
    def size(self) -> int:
        """Number of scalar values of one element (-1 when a dimension is unknown)."""
        size = 1
        for dim in self.shape:
            if dim < 0:
                return -1
            size *= dim
        return size


@dataclass(frozen=True)
class Shard:
    """One TFRecord file of a split, with the record count `dataset_info.json` promises for it."""

    path: Path
    split: str
    index: int
    expected_records: int | None


def _shape(raw: dict | None) -> tuple[int, ...]:
    return tuple(int(d) for d in (raw or {}).get("dimensions", []))


def parse_features(features: dict, source: str = "features.json") -> list[FeatureSpec]:
    """Flattens a TFDS `features.json` tree into leaf `FeatureSpec`s.

    Args:
        features: The parsed JSON (top level is a FeaturesDict).
        source: Name used in error messages.

    Returns:
        The leaves in the order of the file.

    Raises:
        BuildError: When a sequence is nested inside a sequence (not an RLDS layout this reader knows).
    """
    specs: list[FeatureSpec] = []

    def walk(node: dict, path: str, per_step: bool) -> None:
        cls = node.get("pythonClassName", "")
        if "featuresDict" in node:
            for name, child in node["featuresDict"].get("features", {}).items():
                walk(child, f"{path}/{name}" if path else name, per_step)
        elif "sequence" in node:
            if per_step:
                raise BuildError(f"{source}: feature '{path}' is a sequence inside a sequence; not supported")
            walk(node["sequence"]["feature"], path, True)
        elif "image" in node:
            image = node["image"]
            specs.append(
                FeatureSpec(
                    path,
                    "image",
                    image.get("dtype", "uint8"),
                    _shape(image.get("shape")),
                    image.get("encodingFormat", "png"),
                    per_step,
                    cls,
                )
            )
        elif "tensor" in node:
            tensor = node["tensor"]
            specs.append(
                FeatureSpec(
                    path,
                    "tensor",
                    tensor.get("dtype", "float32"),
                    _shape(tensor.get("shape")),
                    tensor.get("encoding", "none"),
                    per_step,
                    cls,
                )
            )
        elif "text" in node:
            specs.append(FeatureSpec(path, "text", "string", (), "none", per_step, cls))
        elif "classLabel" in node:
            specs.append(FeatureSpec(path, "tensor", "int64", (), "none", per_step, cls))
        else:
            specs.append(FeatureSpec(path, "unsupported", "", (), "", per_step, cls or "<unknown>"))

    walk(features, "", False)
    return specs


class TfdsBuild:
    """A TFDS build directory: its splits, shards and feature specs.

    Args:
        path: The directory holding `dataset_info.json`, `features.json` and the shards (for a build
            downloaded from the Hub, `.../digit_dataset/<version>`). A parent directory holding exactly
            one such build is accepted too.
    """

    def __init__(self, path: str | Path):
        self.path = self._locate(Path(path))
        info_path = self.path / "dataset_info.json"
        features_path = self.path / "features.json"
        try:
            self.info = json.loads(info_path.read_text())
        except json.JSONDecodeError as err:
            raise BuildError(f"{info_path}: not valid JSON ({err})") from err
        try:
            features = json.loads(features_path.read_text())
        except json.JSONDecodeError as err:
            raise BuildError(f"{features_path}: not valid JSON ({err})") from err
        self.name: str = self.info.get("name", self.path.parent.name)
        self.version: str = self.info.get("version", self.path.name)
        self.file_format: str = self.info.get("fileFormat", "tfrecord")
        if self.file_format != "tfrecord":
            raise BuildError(f"{info_path}: fileFormat must be 'tfrecord', found {self.file_format!r}")
        self.specs = parse_features(features, str(features_path))
        self.spec_by_path = {s.path: s for s in self.specs}

    @staticmethod
    def _locate(path: Path) -> Path:
        if not path.is_dir():
            raise BuildError(f"--src {path}: not a directory")
        if (path / "dataset_info.json").is_file() and (path / "features.json").is_file():
            return path
        found = sorted(
            {p.parent for p in path.rglob("features.json") if (p.parent / "dataset_info.json").is_file()}
        )
        if len(found) == 1:
            return found[0]
        if not found:
            raise BuildError(
                f"--src {path}: expected a TFDS build directory with dataset_info.json and features.json, "
                "found neither there nor below it"
            )
        raise BuildError(
            f"--src {path}: holds {len(found)} TFDS builds ({', '.join(map(str, found))}); pick one"
        )

    @property
    def splits(self) -> list[str]:
        """Split names in the order of `dataset_info.json`."""
        return [s["name"] for s in self.info.get("splits", [])]

    def num_episodes(self, split: str) -> int | None:
        """Episode count of a split as `dataset_info.json` records it (None when it does not)."""
        for s in self.info.get("splits", []):
            if s["name"] == split and "shardLengths" in s:
                return sum(int(n) for n in s["shardLengths"])
        return None

    def shards(self, split: str) -> list[Shard]:
        """The shard files of `split`, in order.

        Raises:
            BuildError: When the split is unknown or a shard named by `dataset_info.json` is missing.
        """
        infos = {s["name"]: s for s in self.info.get("splits", [])}
        if split not in infos:
            raise BuildError(f"{self.path}/dataset_info.json: no split {split!r}; splits are {self.splits}")
        lengths = [int(n) for n in infos[split].get("shardLengths", [])]
        found: dict[int, Path] = {}
        for file in self.path.iterdir():
            match = SHARD_RE.match(file.name)
            if match and match["split"] == split and match["name"] == self.name:
                found[int(match["index"])] = file
        if lengths:
            count = len(lengths)
            expected = [f"{self.name}-{split}.tfrecord-{i:05d}-of-{count:05d}" for i in range(count)]
            missing = [name for name in expected if not (self.path / name).is_file()]
            if missing:
                raise BuildError(f"{self.path}: split {split!r} is missing shard file(s) {missing}")
            return [Shard(self.path / expected[i], split, i, lengths[i]) for i in range(count)]
        if not found:
            raise BuildError(f"{self.path}: no shard files for split {split!r}")
        return [Shard(found[i], split, i, None) for i in sorted(found)]
