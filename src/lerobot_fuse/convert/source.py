"""The converter's first two stages: the source records of a build, and the episodes decoded from them.

`source_records` walks the selected shard files in order and yields one `SourceRecord` per TFRecord
record (its payload, or the read error that replaces it), including a record-shaped error for records
that `dataset_info.json` promises but the shard does not hold. `decode_episodes` turns those into
`SourceEpisode`s: the decoded arrays, or the one error that makes the episode a skip. Nothing here
writes anything; the writer (`writer.py`) turns every error into a skip entry in one place.
"""

from __future__ import annotations

import multiprocessing
import queue
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from .records import RecordError, decode_episode, iter_records
from .tfds_build import FeatureSpec, Shard, TfdsBuild

MISSING_RECORDS = "shard holds fewer records than dataset_info.json says (missing records from here on)"


@dataclass(frozen=True)
class SourceRef:
    """Where an episode comes from: split, shard file name and record index within that shard."""

    split: str
    shard: str
    record: int

    @property
    def source(self) -> str:
        """The id recorded in the converter state, ``split/shard#record``."""
        return f"{self.split}/{self.shard}#{self.record}"


@dataclass
class SourceRecord:
    """One record as read from its shard: the payload, or why there is none."""

    ref: SourceRef
    payload: bytes | None
    error: str | None = None


@dataclass
class SourceEpisode:
    """One decoded episode, or the error that makes it a skip."""

    ref: SourceRef
    decoded: dict | None
    error: str | None = None


@dataclass
class StageSeconds:
    """Wall seconds of the source stages.

    `read` and `decode` are what the writer waits for (with a decoding thread or workers, decoding
    overlaps writing and only the wait counts); `decode_busy` is the decoding itself, wherever it runs
    (in-process decoding only).
    """

    read: float = 0.0
    decode: float = 0.0
    decode_busy: float = 0.0


def selected_shards(build: TfdsBuild, splits: list[str], names: list[str] | None = None) -> list[Shard]:
    """The shard files to convert, in conversion order (split order, then shard index).

    Args:
        build: The source build.
        splits: Splits in the order their episodes are written.
        names: Shard file names to keep (None: every shard of the splits).

    Raises:
        BuildError: A split is unknown or a shard named by ``dataset_info.json`` is missing.
        ValueError: A name in `names` is not a shard of the selected splits.
    """
    shards = [shard for split in splits for shard in build.shards(split)]
    if names is None:
        return shards
    known = {shard.path.name for shard in shards}
    unknown = sorted(set(names) - known)
    if unknown:
        raise ValueError(
            f"{build.path}: shard(s) {unknown} are not shards of split(s) {splits}; expected names like "
            f"{sorted(known)[:2]}"
        )
    return [shard for shard in shards if shard.path.name in set(names)]


def source_records(shards: Iterable[Shard], skip: set[str], seconds: StageSeconds) -> Iterator[SourceRecord]:
    """Every record of `shards`, in order, except those whose source id is in `skip` (done earlier).

    A read error is yielded in place of its record. When a shard ends early without a fatal read
    error (the file is complete but holds fewer records than promised), one more record-shaped error
    at the first missing index says so.
    """
    for shard in shards:
        begin = time.perf_counter()
        count = 0
        fatal = False
        for record in iter_records(shard.path):
            count += 1
            fatal = fatal or record.fatal
            ref = SourceRef(shard.split, shard.path.name, record.index)
            if ref.source in skip:
                continue
            seconds.read += time.perf_counter() - begin
            yield SourceRecord(ref, record.payload, record.error)
            begin = time.perf_counter()
        seconds.read += time.perf_counter() - begin
        missing = SourceRef(shard.split, shard.path.name, count)
        if (
            shard.expected_records is not None
            and count < shard.expected_records
            and not fatal
            and missing.source not in skip
        ):
            yield SourceRecord(missing, None, MISSING_RECORDS)


_WORKER: dict = {}


def _init_decoder(specs: list[FeatureSpec], wanted: set[str]) -> None:
    _WORKER["specs"] = specs
    _WORKER["wanted"] = wanted


def _decode(payload: bytes) -> tuple[dict | None, str | None, float]:
    """Decodes one payload with the specs set by `_init_decoder` (also the pool workers' job)."""
    started = time.perf_counter()
    try:
        decoded = decode_episode(payload, _WORKER["specs"], _WORKER["wanted"])
    except RecordError as err:
        return None, str(err), time.perf_counter() - started
    return decoded, None, time.perf_counter() - started


def _check_decoded(decoded: dict, build: TfdsBuild, wanted: set[str]) -> str | None:
    """Why a cleanly decoded episode still cannot be converted (None when it can)."""
    if decoded["num_steps"] == 0:
        return "episode has no steps"
    missing = sorted(p for p in wanted if build.spec_by_path[p].per_step and p not in decoded)
    if missing:
        return f"feature(s) {missing} declared in features.json are missing from the record"
    return None


def decode_episodes(
    records: Iterable[SourceRecord], build: TfdsBuild, wanted: set[str], workers: int, seconds: StageSeconds
) -> Iterator[SourceEpisode]:
    """Decodes `records` in order: in a thread of this process (workers 0) or in `workers` processes.

    In-process decoding runs one episode ahead of the writer in a background thread: the image
    decoder (OpenCV) releases the GIL, so the next episode decodes while LeRobot's video encoders
    work on the current one. With workers, at most two episodes per worker are in flight, so the
    shards are never read far ahead of the writer.
    """
    if workers <= 0:
        yield from _prefetched(_decode_in_process(records, build, wanted, seconds), seconds)
        return
    yield from _decode_in_workers(records, build, wanted, workers, seconds)


def _finish(record: SourceRecord, decoded: dict | None, error: str | None, build, wanted) -> SourceEpisode:
    if error is None and decoded is not None:
        error = _check_decoded(decoded, build, wanted)
    return SourceEpisode(record.ref, decoded if error is None else None, error)


def _decode_in_process(
    records: Iterable[SourceRecord], build: TfdsBuild, wanted: set[str], seconds: StageSeconds
) -> Iterator[SourceEpisode]:
    _init_decoder(build.specs, wanted)
    for record in records:
        if record.payload is None:
            yield SourceEpisode(record.ref, None, record.error)
            continue
        decoded, error, took = _decode(record.payload)
        seconds.decode_busy += took
        yield _finish(record, decoded, error, build, wanted)


_DONE = object()


def _prefetched(episodes: Iterator[SourceEpisode], seconds: StageSeconds) -> Iterator[SourceEpisode]:
    """`episodes`, produced one ahead in a daemon thread; its errors are raised here, in order."""
    ready: queue.Queue = queue.Queue(maxsize=1)
    stop = threading.Event()

    def offer(item) -> bool:
        """Puts `item` once there is room; False when the consumer has stopped."""
        while not stop.is_set():
            try:
                ready.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for episode in episodes:
                if not offer(episode):
                    return
            offer(_DONE)
        except BaseException as err:  # handed to the consumer, which re-raises it
            offer(err)

    thread = threading.Thread(target=produce, name="fuse-decode", daemon=True)
    thread.start()
    try:
        while True:
            begin = time.perf_counter()
            item = ready.get()
            seconds.decode += time.perf_counter() - begin
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join()


def _decode_in_workers(
    records: Iterable[SourceRecord], build: TfdsBuild, wanted: set[str], workers: int, seconds: StageSeconds
) -> Iterator[SourceEpisode]:
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers, initializer=_init_decoder, initargs=(build.specs, wanted)) as pool:
        inflight: deque = deque()

        def oldest() -> SourceEpisode:
            record, pending = inflight.popleft()
            if pending is None:
                return SourceEpisode(record.ref, None, record.error)
            begin = time.perf_counter()
            decoded, error, _ = pending.get()
            seconds.decode += time.perf_counter() - begin
            return _finish(record, decoded, error, build, wanted)

        for record in records:
            pending = pool.apply_async(_decode, (record.payload,)) if record.payload is not None else None
            inflight.append((record, pending))
            while len(inflight) > 2 * workers:
                yield oldest()
        while inflight:
            yield oldest()
