"""Benchmark of `lerobot-fuse convert widowx`: frames/s and where the time goes.

Writes a synthetic `digit_dataset` build with TensorFlow Datasets (in a subprocess; needs the `test`
extra), converts it in this process, and reports the wall time split into stages measured in this
same process: reading records (file I/O + CRC), decoding (protobuf parse + PNG/JPEG decode), feeding
LeRobot's streaming video encoders (or, with --no-streaming, staging camera frames as PNG and encoding
at episode end), waiting for the encoders, parquet writing, statistics, sensor files, commits, and the
rest. With --tasks N the build is written in N or more shard files and converted as N datatrove tasks
(--executor-workers at once) plus the merge; only the wall time is reported then (the tasks run in
other processes).

    .venv/bin/python benchmarks/bench_convert.py --episodes 4 --steps 30 --camera 640x480 --tactile 320x240
    .venv/bin/python benchmarks/bench_convert.py ... --tasks 2 --executor-workers 2
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BUILD_CODE = r"""
import sys, numpy as np, tensorflow_datasets as tfds
out, episodes, steps, cw, ch, tw, th, shards = sys.argv[1], *map(int, sys.argv[2:9])
def image(h, w, jpeg):
    return tfds.features.Image(shape=(h, w, 3), dtype=np.uint8, encoding_format="jpeg" if jpeg else "png")
class DigitDataset(tfds.core.GeneratorBasedBuilder, skip_registration=True):
    VERSION = tfds.core.Version("1.0.0")
    def _info(self):
        obs = {"image_0": image(ch, cw, True), "image_1": image(ch, cw, True),
               "digit_0": image(th, tw, False), "digit_1": image(th, tw, False),
               "digit_0_background": image(th, tw, False), "digit_1_background": image(th, tw, False),
               "mel_spectro": tfds.features.Tensor(shape=(128, 128), dtype=np.float32),
               "state": tfds.features.Tensor(shape=(7,), dtype=np.float32)}
        return tfds.core.DatasetInfo(builder=self, features=tfds.features.FeaturesDict({
            "steps": tfds.features.Dataset({"observation": tfds.features.FeaturesDict(obs),
                "action": tfds.features.Tensor(shape=(7,), dtype=np.float32),
                "language_instruction": tfds.features.Text()}),
            "episode_metadata": tfds.features.FeaturesDict({"has_mic": tfds.features.Scalar(dtype=np.bool_)})}))
    def _split_generators(self, dl_manager):
        return {"train": self._generate_examples()}
    def _generate_examples(self):
        rng = np.random.default_rng(0)
        yy, xx = np.mgrid[0:ch, 0:cw]
        for e in range(episodes):
            bg = rng.integers(0, 256, (th, tw, 3), dtype=np.uint8)
            def cam(t):
                img = np.stack([xx * 255 // cw, yy * 255 // ch, np.full_like(xx, 40 * e % 256)], -1).astype(np.uint8)
                x0 = (3 * t) % max(1, cw - cw // 4); img[ch // 4: ch // 2, x0: x0 + cw // 4] = 250
                return img
            def tac():
                return np.clip(bg.astype(int) + rng.integers(-20, 20, bg.shape), 0, 255).astype(np.uint8)
            yield f"e{e}", {"steps": [{"observation": {"image_0": cam(t), "image_1": cam(t + 5), "digit_0": tac(),
                "digit_1": tac(), "digit_0_background": bg, "digit_1_background": bg,
                "mel_spectro": rng.standard_normal((128, 128)).astype(np.float32),
                "state": rng.standard_normal(7).astype(np.float32)},
                "action": rng.standard_normal(7).astype(np.float32), "language_instruction": "Grab the silver keys."}
                for t in range(steps)], "episode_metadata": {"has_mic": True}}
b = DigitDataset(data_dir=out)
b.download_and_prepare(download_config=tfds.download.DownloadConfig(num_shards=shards or None))
print(b.data_dir)
"""


class Timer:
    """Wraps functions and adds up the wall time spent in them (non-reentrant per name)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    def wrap(self, owner, attribute: str, name: str) -> None:
        original = getattr(owner, attribute)

        def timed(*args, **kwargs):
            begin = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - begin

        setattr(owner, attribute, timed)


def parse_size(text: str) -> tuple[int, int]:
    width, height = text.lower().split("x")
    return int(width), int(height)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--camera", type=parse_size, default=(160, 120), help="WxH of the two cameras")
    parser.add_argument("--tactile", type=parse_size, default=(80, 60), help="WxH of the DIGIT frames")
    parser.add_argument("--decode-workers", type=int, default=0)
    parser.add_argument("--encoder-threads", type=int, default=None)
    parser.add_argument("--no-streaming", action="store_true", help="PNG staging + encode at episode end")
    parser.add_argument("--tasks", type=int, default=0, help="sharded: datatrove tasks (0: unsharded)")
    parser.add_argument("--executor-workers", type=int, default=1, help="sharded: tasks at once")
    parser.add_argument("--shards", type=int, default=0, help="shard files of the build (0: TFDS decides)")
    parser.add_argument("--tactile-storage", choices=["image", "video"], default="image")
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()

    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="bench_convert_"))
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", "CUDA_VISIBLE_DEVICES": ""}
    (cw, ch), (tw, th) = args.camera, args.tactile
    begin = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", BUILD_CODE, str(workdir / "tfds"), str(args.episodes), str(args.steps),
         str(cw), str(ch), str(tw), str(th), str(max(args.shards, args.tasks))],
        env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if proc.returncode != 0:
        sys.exit(f"TFDS build failed (is the test extra installed?):\n{proc.stderr[-3000:]}")
    build_dir = Path(proc.stdout.strip().splitlines()[-1])
    print(f"source build: {build_dir} ({time.perf_counter() - begin:.1f} s to write with TFDS)")

    from lerobot.datasets import dataset_writer, video_utils

    from lerobot_fuse import sensor_files
    from lerobot_fuse.convert import widowx

    options = widowx.ConvertOptions(
        src=build_dir,
        out=workdir / "out",
        repo_id="bench/widowx",
        splits=["train"],
        workers=args.decode_workers,
        overrides=[f"tactile_storage={args.tactile_storage}"],
        overwrite=True,
        progress=False,
        streaming_encoding=not args.no_streaming,
        encoder_threads=args.encoder_threads,
    )
    if args.tasks:
        run_sharded(options, args, workdir)
        return

    timer = Timer()
    # With --no-streaming LeRobot encodes the cameras at episode end in a process pool (one per camera):
    # that time is in "other save_episode" (a wrapper could not be pickled to those processes).
    timer.wrap(dataset_writer, "concatenate_video_files", "video concat")
    timer.wrap(dataset_writer, "write_image", "png staging (add_frame)")
    timer.wrap(dataset_writer, "compute_episode_stats", "stats")
    timer.wrap(dataset_writer.DatasetWriter, "_save_episode_data", "parquet write")
    timer.wrap(video_utils.StreamingVideoEncoder, "feed_frame", "feed video encoders (add_frame)")
    timer.wrap(video_utils.StreamingVideoEncoder, "finish_episode", "wait for video encoders (streaming)")
    timer.wrap(sensor_files.SensorFiles, "write_episode", "sensor files (.npy)")

    import resource

    cpu_before = resource.getrusage(resource.RUSAGE_SELF)
    result = widowx.convert_widowx(options)
    cpu_after = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (cpu_after.ru_utime + cpu_after.ru_stime) - (cpu_before.ru_utime + cpu_before.ru_stime)
    total = result.seconds
    t = result.timings
    stages = {
        "wait for decoded episode": t.decode,
        **timer.seconds,
        "commit (finalize + snapshot)": t.commit,
    }
    # The writer's own totals include the wrapped LeRobot stages; what is left is reported as "other".
    in_frames = ("png staging (add_frame)", "feed video encoders (add_frame)")
    stages["other add_frame (frames, validation)"] = max(
        0.0, t.frames - sum(timer.seconds.get(k, 0.0) for k in in_frames)
    )
    in_save = (
        "video concat",
        "stats",
        "parquet write",
        "wait for video encoders (streaming)",
        "sensor files (.npy)",
    )
    stages["other save_episode"] = max(0.0, t.save - sum(timer.seconds.get(k, 0.0) for k in in_save))
    stages["rest (setup, LeRobot metadata, language)"] = max(0.0, total - sum(stages.values()))

    frames = result.frames
    print(
        f"converted {sum(result.episodes.values())} episodes, {frames} frames (cameras {cw}x{ch}, tactile "
        f"{tw}x{th}, tactile as {args.tactile_storage}, decode workers {args.decode_workers}, "
        f"{'PNG staging' if args.no_streaming else 'streaming encoding'}, encoder threads {args.encoder_threads})"
    )
    print(
        f"wall {total:.2f} s -> {frames / total:.2f} frames/s, {sum(result.episodes.values()) / total:.3f} episodes/s"
    )
    print(
        f"decoding (overlaps writing when in-process): read {t.read:.2f} s, parse + image decode "
        f"{t.decode_busy:.2f} s"
    )
    print(
        f"cpu {cpu:.2f} s (user + sys, all threads of this process; subprocesses not counted) -> "
        f"{result.frames / cpu:.2f} frames per CPU-second"
    )
    print("where the writer's time goes (share of wall time):")
    for name, seconds in sorted(stages.items(), key=lambda kv: -kv[1]):
        print(f"  {name:<42s} {seconds:7.2f} s  {100 * seconds / total:5.1f} %")


def run_sharded(options, args: argparse.Namespace, workdir: Path) -> None:
    """Converts as `args.tasks` datatrove tasks plus the merge and reports the wall time."""
    import json
    import shutil

    from lerobot_fuse.convert.sharded import local_executor, merge_partials, plan_shards

    work_dir = workdir / f"shards_{args.tasks}x{args.executor_workers}"
    out = workdir / f"out_{args.tasks}x{args.executor_workers}"
    for path in (work_dir, out):
        shutil.rmtree(path, ignore_errors=True)
    options.out = out
    plan = plan_shards(options, args.tasks, work_dir)
    begin = time.perf_counter()
    local_executor(plan, args.executor_workers).run()
    tasks_done = time.perf_counter()
    merge_partials(plan)
    total = time.perf_counter() - begin
    merged = json.loads((out / "meta/fuse_convert.json").read_text())
    frames = sum(e["frames"] for e in merged["episodes"])
    print(
        f"sharded: {args.tasks} task(s), {args.executor_workers} at once, {len(merged['episodes'])} episodes, "
        f"{frames} frames: wall {total:.2f} s = tasks {tasks_done - begin:.2f} s (process start included) + "
        f"merge {total - (tasks_done - begin):.2f} s -> {frames / total:.2f} frames/s "
        f"({frames / (tasks_done - begin):.2f} without the merge)"
    )


if __name__ == "__main__":
    main()
