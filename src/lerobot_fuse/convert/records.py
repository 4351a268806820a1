"""Reading TFRecord shards and decoding TFDS-serialized RLDS episodes into numpy arrays.

The record framing (length, masked CRC32C of the length, payload, masked CRC32C of the payload) is
checked record by record with the `crc32c` package; the `tfrecord` package's own iterator skips those
checks, so only its `tf.train.Example` protobuf bindings are used. A record whose payload CRC fails is
skipped and reading goes on with the next one (its length was intact); a broken length or a truncated
file ends the shard, since nothing after it can be found reliably.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .tfds_build import FeatureSpec

_MASK_DELTA = 0xA282EAD8


class RecordError(ValueError):
    """A record that cannot be used; the message names the key, what was expected and what was found."""


@dataclass
class RawRecord:
    """One record of a shard: its payload, or the reason it could not be read."""

    index: int
    payload: bytes | None
    error: str | None = None
    fatal: bool = False  # True when the rest of the shard cannot be read either


def _masked_crc(data: bytes) -> int:
    import crc32c

    crc = crc32c.crc32c(data)
    return ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + _MASK_DELTA) & 0xFFFFFFFF


def iter_records(path: str | Path, check_crc: bool = True) -> Iterator[RawRecord]:
    """Yields the records of one TFRecord file (uncompressed, as TFDS writes them).

    Args:
        path: The shard file.
        check_crc: Verify both CRCs of every record.

    Yields:
        A `RawRecord` per record. Errors are yielded, not raised, with the record index they concern;
        after a fatal one (broken length, truncation) the iterator stops.
    """
    with open(path, "rb") as f:
        index = 0
        while True:
            header = f.read(12)
            if not header:
                return
            if len(header) < 12:
                yield RawRecord(
                    index, None, f"truncated shard: {len(header)} header byte(s), expected 12", True
                )
                return
            (length,) = struct.unpack("<Q", header[:8])
            (length_crc,) = struct.unpack("<I", header[8:])
            if check_crc and _masked_crc(header[:8]) != length_crc:
                yield RawRecord(index, None, "length CRC mismatch (corrupt record header)", True)
                return
            payload = f.read(length)
            footer = f.read(4)
            if len(payload) < length or len(footer) < 4:
                yield RawRecord(
                    index,
                    None,
                    f"truncated shard: record needs {length + 4} bytes, found {len(payload) + len(footer)}",
                    True,
                )
                return
            if check_crc and _masked_crc(payload) != struct.unpack("<I", footer)[0]:
                yield RawRecord(index, None, "data CRC mismatch (corrupt record)")
            else:
                yield RawRecord(index, payload)
            index += 1


def parse_example(payload: bytes) -> dict[str, tuple[str, list]]:
    """Parses a serialized `tf.train.Example` into {key: (kind, values)}.

    `kind` is "bytes_list", "float_list" or "int64_list"; values are the repeated field (lazy protobuf
    containers, cheap to hold).
    """
    from tfrecord import example_pb2

    example = example_pb2.Example()
    try:
        example.ParseFromString(payload)
    except Exception as err:  # protobuf raises its own DecodeError
        raise RecordError(f"not a tf.train.Example ({err})") from err
    parsed = {}
    for key, feature in example.features.feature.items():
        kind = feature.WhichOneof("kind")
        parsed[key] = (kind, getattr(feature, kind).value if kind else [])
    return parsed


_LIST_FOR_DTYPE = {"float32": "float_list", "float64": "float_list", "float16": "float_list"}


def decode_image(data: bytes, spec: FeatureSpec, step: int | None = None) -> np.ndarray:
    """Decodes one encoded image (PNG/JPEG/...) to an HxWxC uint8 array and checks it against `spec`."""
    import cv2

    where = f"'{spec.path}'" + (f" step {step}" if step is not None else "")
    array = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise RecordError(f"{where}: undecodable {spec.encoding} image ({len(data)} bytes)")
    if array.ndim == 2:
        array = array[:, :, None]
    if array.shape[2] == 3:
        array = cv2.cvtColor(array, cv2.COLOR_BGR2RGB)
    elif array.shape[2] == 4:
        array = cv2.cvtColor(array, cv2.COLOR_BGRA2RGBA)
    if spec.shape and (
        len(spec.shape) != 3 or any(e >= 0 and e != f for e, f in zip(spec.shape, array.shape, strict=True))
    ):
        raise RecordError(f"{where}: image shape expected {spec.shape} (features.json), found {array.shape}")
    if str(array.dtype) != spec.dtype:
        raise RecordError(f"{where}: image dtype expected {spec.dtype}, found {array.dtype}")
    return array


def _tensor(kind: str, values, spec: FeatureSpec, steps: int | None) -> np.ndarray:
    where = f"'{spec.path}'"
    dtype = np.dtype("bool" if spec.dtype == "bool" else spec.dtype)
    if spec.encoding in ("bytes", "zlib"):
        if kind != "bytes_list":
            raise RecordError(f"{where}: {spec.encoding}-encoded tensor expected bytes_list, found {kind}")
        raw = [zlib.decompress(v) if spec.encoding == "zlib" else v for v in values]
        elements = [np.frombuffer(v, dtype=dtype) for v in raw]
        count = len(elements)
        array = np.concatenate(elements) if elements else np.zeros(0, dtype)
        if steps is None and count != 1:
            raise RecordError(f"{where}: expected 1 encoded element, found {count}")
    else:
        expected_kind = (
            "bytes_list" if spec.dtype == "string" else _LIST_FOR_DTYPE.get(spec.dtype, "int64_list")
        )
        if kind != expected_kind:
            raise RecordError(f"{where}: dtype {spec.dtype} expected {expected_kind}, found {kind}")
        array = np.asarray(values, dtype=np.float64 if expected_kind == "float_list" else np.int64).astype(
            dtype
        )
    size = spec.size
    if size < 0:
        raise RecordError(f"{where}: tensors with unknown dimensions {spec.shape} are not supported")
    if steps is None:
        if array.size != size:
            raise RecordError(f"{where}: expected {size} values for shape {spec.shape}, found {array.size}")
        return array.reshape(spec.shape)
    if array.size != size * steps:
        raise RecordError(
            f"{where}: expected {steps} steps x shape {spec.shape} = {size * steps} values, found {array.size}"
        )
    return array.reshape((steps, *spec.shape))


def _step_count(parsed: dict, specs: list[FeatureSpec]) -> int:
    """Number of steps, from the features whose count per step is known; all must agree."""
    counts: dict[str, int] = {}
    for spec in specs:
        if not spec.per_step or spec.path not in parsed:
            continue
        kind, values = parsed[spec.path]
        if spec.kind in ("image", "text") or spec.encoding in ("bytes", "zlib"):
            counts[spec.path] = len(values)
        elif spec.kind == "tensor" and spec.size > 0:
            if len(values) % spec.size:
                raise RecordError(
                    f"'{spec.path}': {len(values)} values is not a multiple of shape {spec.shape} ({spec.size})"
                )
            counts[spec.path] = len(values) // spec.size
    if not counts:
        raise RecordError("no step feature found in the record")
    distinct = set(counts.values())
    if len(distinct) > 1:
        detail = ", ".join(f"{k}: {v}" for k, v in counts.items())
        raise RecordError(f"steps have inconsistent lengths ({detail})")
    return distinct.pop()


def _decode_frames(values, spec: FeatureSpec) -> np.ndarray:
    """The (T, H, W, C) frames of a per-step image feature.

    A frame whose encoded bytes equal the previous frame's is not decoded again: TFDS stores the
    tactile backgrounds once per step although they are constant within an episode, and decoding
    them cost as much as the live tactile frames.
    """
    frames = np.empty((len(values), *spec.shape), np.uint8)
    previous = None
    for t, data in enumerate(values):
        if previous is not None and data == previous:
            frames[t] = frames[t - 1]
        else:
            frames[t] = decode_image(data, spec, t)
        previous = data
    return frames


def decode_episode(payload: bytes, specs: list[FeatureSpec], wanted: set[str] | None = None) -> dict:
    """Decodes one serialized RLDS episode.

    Args:
        payload: The record's bytes.
        specs: Every leaf of the build (the step count is cross-checked over all of them).
        wanted: Paths to decode (others are left out); None decodes all supported features.

    Returns:
        {"num_steps": T, "present": set of paths found in the record, path: value}, where a step
        feature's value is an array (T, *shape) (images: T x H x W x C uint8) or a list of T strings,
        and an episode feature's value is an array of its shape or a string.

    Raises:
        RecordError: Undecodable record, image or tensor, wrong shape or type, inconsistent steps.
    """
    parsed = parse_example(payload)
    steps = _step_count(parsed, specs)
    episode: dict = {"num_steps": steps, "present": {s.path for s in specs if s.path in parsed}}
    for spec in specs:
        if spec.kind == "unsupported" or (wanted is not None and spec.path not in wanted):
            continue
        if spec.path not in parsed:
            # Left out of `episode`; the converter reports a mapped feature missing from a record.
            continue
        kind, values = parsed[spec.path]
        n = steps if spec.per_step else None
        if spec.kind == "text":
            texts = [v.decode("utf-8", errors="replace") for v in values]
            if n is None:
                if len(texts) != 1:
                    raise RecordError(f"'{spec.path}': expected 1 text, found {len(texts)}")
                episode[spec.path] = texts[0]
            else:
                episode[spec.path] = texts
        elif spec.kind == "image":
            if kind != "bytes_list":
                raise RecordError(f"'{spec.path}': encoded image expected bytes_list, found {kind}")
            if n is None:
                if len(values) != 1:
                    raise RecordError(f"'{spec.path}': expected 1 image, found {len(values)}")
                episode[spec.path] = decode_image(values[0], spec)
            else:
                episode[spec.path] = _decode_frames(values, spec)
        else:
            episode[spec.path] = _tensor(kind, values, spec, n)
    return episode
