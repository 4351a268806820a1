"""`lerobot-fuse check ROOT --src DIR`: does a converted data set agree with its source build?

Compares, per split, the episode counts (source records = converted + skipped), every episode's frame
count (the source's step count, from a cheap parse of each record), and, for a random sample of
episodes, every mapped value of every frame: exactly for lossless features (images stored as PNG,
floats, flags, tasks) and within a mean-absolute-error tolerance for video frames.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .mapping import resolve_plan
from .records import RecordError, _step_count, decode_episode, iter_records, parse_example
from .state import STATE_PATH, read_state
from .tfds_build import TfdsBuild


@dataclass
class CheckReport:
    """Findings of a check; `ok` when there is no mismatch."""

    lines: list[str] = field(default_factory=list)
    mismatches: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.mismatches

    def format(self) -> str:
        status = "OK" if self.ok else f"{len(self.mismatches)} MISMATCH(ES)"
        return "\n".join([*self.lines, *(f"  MISMATCH {m}" for m in self.mismatches), f"check: {status}"])


def _to_uint8(value) -> np.ndarray:
    """A LeRobot image item (float CHW in [0, 1]) back to HWC uint8."""
    array = value.numpy() if hasattr(value, "numpy") else np.asarray(value)
    return np.clip(np.round(array.transpose(1, 2, 0) * 255.0), 0, 255).astype(np.uint8)


def check_conversion(
    root: str | Path, src: str | Path, samples: int = 5, seed: int = 0, video_tolerance: float = 12.0
) -> CheckReport:
    """Compares the converted data set at `root` with the build at `src`.

    Args:
        root: The converted data set (with the converter's `meta/fuse_convert.json`).
        src: The TFDS build directory.
        samples: Number of episodes whose values are compared frame by frame.
        seed: Seed of the episode sample.
        video_tolerance: Largest mean absolute error (0-255 scale) accepted for a video frame.

    Raises:
        FileNotFoundError: `root` has no converter state (not made by `lerobot-fuse convert`).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_fuse.sensor_files import load_frame

    from .writer import episode_frames

    root = Path(root)
    state = read_state(root)
    if state is None:
        raise FileNotFoundError(
            f"{root}/{STATE_PATH}: missing; {root} was not written by lerobot-fuse convert"
        )
    build = TfdsBuild(src)
    plan = resolve_plan(state["options"]["mapping"], build)
    dataset = LeRobotDataset(state["repo_id"], root=root)
    report = CheckReport()
    by_source = {e["source"]: e for e in state["episodes"]}
    skipped = {s["source"] for s in state["skipped"]}

    if dataset.meta.total_episodes != len(state["episodes"]):
        report.mismatches.append(
            f"episodes: meta/info.json has {dataset.meta.total_episodes}, the converter recorded {len(state['episodes'])}"
        )
    for split in state["options"]["splits"]:
        expected = build.num_episodes(split)
        converted = sum(1 for e in state["episodes"] if e["split"] == split)
        skips = sum(1 for s in state["skipped"] if s["split"] == split)
        seen = 0
        for shard in build.shards(split):
            for record in iter_records(shard.path):
                source = f"{split}/{shard.path.name}#{record.index}"
                if record.payload is None:
                    if source not in skipped:
                        report.mismatches.append(
                            f"{source}: unreadable ({record.error}) but not reported skipped"
                        )
                    continue
                seen += 1
                entry = by_source.get(source)
                if entry is None:
                    if source not in skipped:
                        report.mismatches.append(f"{source}: readable source episode missing from the output")
                    continue
                try:
                    steps = _step_count(parse_example(record.payload), build.specs)
                except RecordError as err:
                    report.mismatches.append(f"{source}: converted but its record does not parse ({err})")
                    continue
                length = int(dataset.meta.episodes[entry["episode_index"]]["length"])
                if steps != length:
                    report.mismatches.append(
                        f"{source}: {steps} source steps, output episode {entry['episode_index']} has {length} frames"
                    )
        total = "?" if expected is None else expected
        report.lines.append(
            f"{split}: source {total} episodes ({seen} readable), output {converted}, skipped {skips}"
        )
        if expected is not None and converted + skips < expected:
            report.mismatches.append(
                f"{split}: {expected} source episodes, only {converted} converted + {skips} skipped"
            )
    report.lines.append(
        f"frames: output {dataset.meta.total_frames}, recorded {sum(e['frames'] for e in state['episodes'])}"
    )

    rng = random.Random(seed)
    chosen = sorted(
        rng.sample(state["episodes"], min(samples, len(state["episodes"]))), key=lambda e: e["episode_index"]
    )
    video_keys = set(dataset.meta.video_keys)
    worst_video = 0.0
    compared = 0
    for entry in chosen:
        shard = build.path / entry["shard"]
        payload = next((r.payload for r in iter_records(shard) if r.index == entry["record"]), None)
        if payload is None:
            report.mismatches.append(f"{entry['source']}: cannot be read back from the source")
            continue
        expected_frames = episode_frames(plan, decode_episode(payload, build.specs, plan.wanted()))
        start = int(dataset.meta.episodes[entry["episode_index"]]["dataset_from_index"])
        for t, expected in enumerate(expected_frames):
            item = load_frame(dataset, start + t)
            where = f"episode {entry['episode_index']} ({entry['source']}) frame {t}"
            for key, value in expected.items():
                if key == "task":
                    if item["task"] != value:
                        report.mismatches.append(f"{where} task: source {value!r}, output {item['task']!r}")
                    continue
                if plan.features()[key]["dtype"] in ("image", "video"):
                    found = _to_uint8(item[key])
                    error = float(np.abs(found.astype(np.float32) - value.astype(np.float32)).mean())
                    if key in video_keys:
                        worst_video = max(worst_video, error)
                        if error > video_tolerance:
                            report.mismatches.append(
                                f"{where} {key}: mean abs error {error:.2f} > {video_tolerance}"
                            )
                    elif error != 0.0:
                        report.mismatches.append(
                            f"{where} {key}: lossless image differs (mean abs {error:.3f})"
                        )
                else:
                    found = item[key].numpy() if hasattr(item[key], "numpy") else np.asarray(item[key])
                    if not np.array_equal(
                        found.reshape(-1), np.asarray(value).reshape(-1).astype(found.dtype)
                    ):
                        report.mismatches.append(f"{where} {key}: values differ from the source")
            compared += 1
    report.lines.append(
        f"values: {compared} frames of {len(chosen)} sampled episodes compared"
        + (
            f", worst video frame mean abs error {worst_video:.2f} (tolerance {video_tolerance})"
            if video_keys
            else ""
        )
    )
    return report
