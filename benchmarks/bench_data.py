"""Per-sample loading time of multisensory FuSe data against the vision-only recording of the same episodes.

Records the same `fuse_sim` episodes (same seeds) three times: vision-only (cameras, state, action), and
multisensory in the row layout (tactile and audio as parquet columns, FuSe's former
`observation_delta_indices == [0]`) and in the sensor-file layout (`lerobot_fuse.sensor_files`, no
observation history). Each is loaded through LeRobot's own `LeRobotDataset`, `EpisodeAwareSampler` and
`DataLoader` as `lerobot-train` builds them (delta timestamps from the policy config's delta indices,
action chunk of FuSe's default 4); the sensor-file variant also runs the preprocessor step that adds its
keys, inside the timed loop (lerobot-train counts it in `data_s` too). Then, at 0 workers, where the time
of one sample goes: the parquet row of the frame, the action-chunk query, the camera decoding, the
sensor files.

Usage:
    .venv/bin/python benchmarks/bench_data.py --episodes 4 --batches 6
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("USE_TF", "0")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402

VARIANTS = ("vision-only", "rows (before)", "sensor files (after)")


def record(root: Path, episodes: int, seed: int) -> dict[str, Path]:
    from lerobot_fuse.sim.recorder import record_dataset

    roots = {}
    for name, kwargs in zip(
        VARIANTS,
        (dict(vision_only=True), dict(layout="rows"), dict(layout="sensor_files")),
        strict=True,
    ):
        roots[name] = root / name.split()[0]
        record_dataset(
            "tabletop", episodes, roots[name], repo_id="bench/tabletop", seed=seed, progress=False, **kwargs
        )
    return roots


def open_dataset(root: Path, observation_history: bool):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_fuse.video_backend import video_backend

    meta = LeRobotDatasetMetadata("bench/tabletop", root=root)
    indices = SimpleNamespace(
        observation_delta_indices=[0] if observation_history else None,
        action_delta_indices=list(range(4)),
        reward_delta_indices=None,
    )
    delta = resolve_delta_timestamps(indices, meta)
    return LeRobotDataset("bench/tabletop", root=root, delta_timestamps=delta, video_backend=video_backend())


def sensor_step(root: Path):
    from lerobot.processor.converters import batch_to_transition

    from lerobot_fuse.sensor_files import FuseSensorFilesProcessorStep, is_sensor_files_dataset

    if not is_sensor_files_dataset(root):
        return None
    step = FuseSensorFilesProcessorStep(root=str(root))
    return lambda batch: step(batch_to_transition(batch))


def per_sample_ms(dataset, step, batch_size: int, workers: int, batches: int) -> float:
    """Mean milliseconds per sample over `batches` batches (after one warm-up batch)."""
    from lerobot.datasets.sampler import EpisodeAwareSampler

    sampler = EpisodeAwareSampler(
        dataset.meta.episodes["dataset_from_index"],
        dataset.meta.episodes["dataset_to_index"],
        shuffle=True,
        seed=0,
    )
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, sampler=sampler, num_workers=workers, drop_last=True
    )
    iterator = iter(loader)
    times = []
    for i in range(batches + 1):
        start = time.perf_counter()
        try:
            batch = next(iterator)
        except StopIteration:
            iterator = iter(loader)
            batch = next(iterator)
        if step is not None:
            step(batch)
        if i:
            times.append(time.perf_counter() - start)
    return 1000 * statistics.mean(times) / batch_size


def breakdown(dataset, step, samples: int) -> dict[str, float]:
    """Milliseconds per sample of each part of LeRobot's `get_item` (and the sensor-file step)."""
    reader = dataset.reader
    parts = {"frame row": 0.0, "action chunk rows": 0.0, "camera decoding": 0.0, "sensor files": 0.0}
    for idx in range(samples):
        start = time.perf_counter()
        item = reader.hf_dataset[idx]
        parts["frame row"] += time.perf_counter() - start
        ep, abs_idx = item["episode_index"].item(), item["index"].item()
        start = time.perf_counter()
        query, _ = reader._get_query_indices(abs_idx, ep)
        reader._query_hf_dataset(query)
        parts["action chunk rows"] += time.perf_counter() - start
        start = time.perf_counter()
        reader._query_videos(reader._get_query_timestamps(item["timestamp"].item(), query), ep)
        parts["camera decoding"] += time.perf_counter() - start
        if step is not None:
            start = time.perf_counter()
            step({"episode_index": item["episode_index"][None], "timestamp": item["timestamp"][None]})
            parts["sensor files"] += time.perf_counter() - start
    return {k: 1000 * v / samples for k, v in parts.items()}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--batches", type=int, default=6, help="timed batches per setting")
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        roots = record(Path(tmp), args.episodes, args.seed)
        datasets = {
            name: open_dataset(root, observation_history=name.startswith("rows"))
            for name, root in roots.items()
        }
        steps = {name: sensor_step(root) for name, root in roots.items()}
        frames = len(datasets[VARIANTS[0]])
        print(
            f"{args.episodes} episodes, {frames} frames, batch {args.batch}, pyav/torchcodec as LeRobot picks"
        )
        print("\nms per sample   " + "".join(f"{name:>22}" for name in VARIANTS) + "   ratio rows / files")
        for workers in args.workers:
            ms = {
                name: per_sample_ms(datasets[name], steps[name], args.batch, workers, args.batches)
                for name in VARIANTS
            }
            vision = ms[VARIANTS[0]]
            cells = "".join(f"{ms[name]:>22.2f}" for name in VARIANTS)
            print(
                f"{workers} workers      {cells}   {ms[VARIANTS[1]] / vision:.2f}x / {ms[VARIANTS[2]] / vision:.2f}x"
            )
        print("\nwhere one sample's time goes (ms, 0 workers)")
        parts = {name: breakdown(datasets[name], steps[name], min(frames, 48)) for name in VARIANTS}
        print(f"{'':20}" + "".join(f"{name:>22}" for name in VARIANTS))
        for part in parts[VARIANTS[0]]:
            print(f"{part:20}" + "".join(f"{parts[name][part]:>22.2f}" for name in VARIANTS))


if __name__ == "__main__":
    main()
