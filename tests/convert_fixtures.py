"""Fixtures for the converter tests: tiny `digit_dataset` builds written by TensorFlow Datasets itself.

The builds are made in a subprocess (``python tests/convert_fixtures.py build OUT VARIANT``) so that
TensorFlow is never imported into the pytest process (it and torch both load big native libraries).
The subprocess also reads the build back with TFDS's own reader (``builder.as_dataset``) and stores the
decoded values as the reference the tests compare the converted data set against: the ground truth is
what TFDS decodes, never what this project's reader returns.

Variants:
    standard: RLDS layout of DESIGN section 3 with the mel spectrogram only (no raw microphone), the
        train split (3 episodes) and the val split (2 episodes) each in two shards; no source language table.
    full: raw microphone (``mic``), ``imu``, the 9 templated commands and their rephrasings per step
        (``all_lang_{i}``, ``rephrased_{i}_{j}``), no wrist camera, the left tactile sensor named
        ``tactile_l`` instead of ``digit_0``, and an extra sensor ``thermal`` that no mapping names.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

H, W = 24, 32
MIC_SAMPLES = 200  # samples per step in the "full" variant (its sample rate is set to 1000 Hz in tests)
INSTRUCTIONS = (
    "Grab the silver keys.",
    "Push the red button.",
    "Grab the yellow block.",
    "Grab the blue duck.",
)
STEPS = (3, 5, 4, 3)
FULL_LANG = {
    "Grab the silver keys.": [
        "Grab the silver keys.",
        "",
        "Grab the object that looks silver, large.",
        "Grab the object that feels metallic, sharp.",
        "Grab the object that sounds jangly.",
        "Grab the object that looks silver, large and feels metallic, sharp.",
        "Grab the object that looks silver, large and sounds jangly.",
        "Grab the object that feels metallic, sharp and sounds jangly.",
        "Grab the object that looks silver, large and feels metallic, sharp and sounds jangly.",
    ],
}


def _camera(t: int, episode: int, channel_shift: int) -> np.ndarray:
    """A smooth image (gradient plus a moving square) that a video codec reproduces closely."""
    yy, xx = np.mgrid[0:H, 0:W]
    image = np.stack(
        [xx * 255 // W, yy * 255 // H, np.full_like(xx, (40 * episode + channel_shift) % 256)], axis=-1
    )
    x0 = (4 * t + 3 * episode) % (W - 8)
    image[6:14, x0 : x0 + 8] = (250, 250, 250)
    return image.astype(np.uint8)


def _episode(rng: np.random.Generator, episode: int, variant: str) -> dict:
    steps_n = STEPS[episode % len(STEPS)]
    instruction = INSTRUCTIONS[episode % len(INSTRUCTIONS)]
    left_key = "tactile_l" if variant == "full" else "digit_0"
    background = {
        f"{left_key}_background": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        "digit_1_background": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
    }
    steps = []
    for t in range(steps_n):
        observation = {
            "image_0": _camera(t, episode, 0),
            left_key: rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
            "digit_1": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
            **background,
            "mel_spectro": rng.standard_normal((128, 128)).astype(np.float32),
            "state": rng.standard_normal(7).astype(np.float32),
        }
        if variant == "standard":
            observation["image_1"] = _camera(t, episode, 100)
        else:
            observation["mic"] = rng.standard_normal(MIC_SAMPLES).astype(np.float32)
            observation["imu"] = rng.standard_normal(9).astype(np.float32)
            observation["thermal"] = rng.standard_normal(4).astype(np.float32)
        step = {
            "observation": observation,
            "action": rng.standard_normal(7).astype(np.float32),
            "language_instruction": instruction,
            "is_first": t == 0,
            "is_last": t == steps_n - 1,
            "is_terminal": t == steps_n - 1,
            "reward": np.float32(t == steps_n - 1),
            "discount": np.float32(1.0),
        }
        if variant == "full":
            commands = FULL_LANG.get(instruction, [instruction] + [""] * 8)
            for i, command in enumerate(commands):
                step[f"all_lang_{i}"] = command
                for j in range(2):
                    step[f"rephrased_{i}_{j}"] = f"Variant {j} of: {command}" if command else ""
        steps.append(step)
    return {
        "steps": steps,
        "episode_metadata": {"has_mic": bool(episode % 2 == 0), "file_path": f"episode_{episode:03d}"},
    }


def _features(variant: str):
    import tensorflow_datasets as tfds

    image = dict(shape=(H, W, 3), dtype=np.uint8)
    left_key = "tactile_l" if variant == "full" else "digit_0"
    observation = {
        "image_0": tfds.features.Image(**image, encoding_format="jpeg"),
        left_key: tfds.features.Image(**image, encoding_format="png"),
        "digit_1": tfds.features.Image(**image, encoding_format="png"),
        f"{left_key}_background": tfds.features.Image(**image, encoding_format="png"),
        "digit_1_background": tfds.features.Image(**image, encoding_format="png"),
        "mel_spectro": tfds.features.Tensor(shape=(128, 128), dtype=np.float32),
        "state": tfds.features.Tensor(shape=(7,), dtype=np.float32),
    }
    if variant == "standard":
        observation["image_1"] = tfds.features.Image(**image, encoding_format="jpeg")
    else:
        observation["mic"] = tfds.features.Tensor(shape=(MIC_SAMPLES,), dtype=np.float32)
        observation["imu"] = tfds.features.Tensor(shape=(9,), dtype=np.float32)
        observation["thermal"] = tfds.features.Tensor(shape=(4,), dtype=np.float32)
    step = {
        "observation": tfds.features.FeaturesDict(observation),
        "action": tfds.features.Tensor(shape=(7,), dtype=np.float32),
        "language_instruction": tfds.features.Text(),
        "is_first": tfds.features.Scalar(dtype=np.bool_),
        "is_last": tfds.features.Scalar(dtype=np.bool_),
        "is_terminal": tfds.features.Scalar(dtype=np.bool_),
        "reward": tfds.features.Scalar(dtype=np.float32),
        "discount": tfds.features.Scalar(dtype=np.float32),
    }
    if variant == "full":
        for i in range(9):
            step[f"all_lang_{i}"] = tfds.features.Text()
            for j in range(2):
                step[f"rephrased_{i}_{j}"] = tfds.features.Text()
    return tfds.features.FeaturesDict(
        {
            "steps": tfds.features.Dataset(step),
            "episode_metadata": tfds.features.FeaturesDict(
                {"has_mic": tfds.features.Scalar(dtype=np.bool_), "file_path": tfds.features.Text()}
            ),
        }
    )


def build(out: Path, variant: str) -> Path:
    """Writes a `digit_dataset` build with TFDS and a reference dump decoded by TFDS; returns the build dir."""
    import tensorflow_datasets as tfds

    counts = {"train": 3, "val": 2} if variant == "standard" else {"train": 2, "val": 1}

    class DigitDataset(tfds.core.GeneratorBasedBuilder, skip_registration=True):
        VERSION = tfds.core.Version("1.0.0")

        def _info(self):
            return tfds.core.DatasetInfo(builder=self, features=_features(variant))

        def _split_generators(self, dl_manager):
            return {split: self._generate_examples(split, n) for split, n in counts.items()}

        def _generate_examples(self, split, n):
            offset = 0 if split == "train" else 10
            rng = np.random.default_rng(offset + (0 if variant == "standard" else 100))
            for e in range(n):
                yield f"{split}_{e}", _episode(rng, offset + e, variant)

    builder = DigitDataset(data_dir=str(out))
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(num_shards=2 if variant == "standard" else 1)
    )
    build_dir = Path(builder.data_dir)
    reference = {}
    read_config = tfds.ReadConfig(interleave_cycle_length=1)
    for split in counts:
        episodes = builder.as_dataset(split=split, shuffle_files=False, read_config=read_config)
        for index, episode in enumerate(tfds.as_numpy(episodes)):
            file_path = episode["episode_metadata"]["file_path"].decode()
            reference[f"{split}/{index}/episode_metadata/file_path"] = np.array(file_path)
            reference[f"{split}/{index}/episode_metadata/has_mic"] = np.array(
                episode["episode_metadata"]["has_mic"]
            )
            steps = [_flatten(step, "steps") for step in episode["steps"]]
            for key in steps[0]:
                reference[f"{split}/{index}/{key}"] = np.stack([step[key] for step in steps])
    np.savez(out / "reference.npz", **reference)
    (out / "build_dir.txt").write_text(str(build_dir))
    return build_dir


def _flatten(tree: dict, prefix: str) -> dict:
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}/{key}"))
        else:
            flat[f"{prefix}/{key}"] = value
    return flat


def make_build(out: Path, variant: str) -> tuple[Path, dict[str, np.ndarray]]:
    """Builds `variant` under `out` in a TFDS subprocess; returns the build dir and the TFDS reference."""
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", "CUDA_VISIBLE_DEVICES": ""}
    proc = subprocess.run(
        [sys.executable, __file__, "build", str(out), variant], env=env, capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise RuntimeError(f"TFDS fixture build failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}")
    with np.load(out / "reference.npz") as data:
        reference = {key: data[key] for key in data.files}
    return Path((out / "build_dir.txt").read_text()), reference


def rewrite_record(shard: Path, record_index: int, edit) -> None:
    """Rewrites one record of a TFRecord shard with TensorFlow's own reader and writer.

    `edit(example)` receives the parsed ``tf.train.Example`` and changes it in place. Runs in a
    subprocess for the same reason as the builds.
    """
    code = (
        "import sys, pickle, tensorflow as tf\n"
        "shard, index, edit = sys.argv[1], int(sys.argv[2]), pickle.loads(bytes.fromhex(sys.argv[3]))\n"
        "records = [r.numpy() for r in tf.data.TFRecordDataset(shard)]\n"
        "example = tf.train.Example.FromString(records[index])\n"
        "for key, field, value in edit:\n"
        "    feature = example.features.feature[key]\n"
        "    getattr(feature, field).value[:] = value\n"
        "records[index] = example.SerializeToString()\n"
        "with tf.io.TFRecordWriter(shard) as writer:\n"
        "    [writer.write(r) for r in records]\n"
    )
    import pickle

    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", "CUDA_VISIBLE_DEVICES": ""}
    proc = subprocess.run(
        [sys.executable, "-c", code, str(shard), str(record_index), pickle.dumps(edit).hex()],
        env=env,
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"rewriting {shard} failed:\n{proc.stderr[-5000:]}")


# Runs `lerobot-fuse ARGS...` and kills the process (SIGKILL: no finalizer, no flush) right after the
# N-th episode's sensor files are written, i.e. when LeRobot has saved the episode but the converter
# has not committed it. The fault is injected here, in the test's subprocess, not in the converter.
_KILL_AFTER_EPISODES = """
import os, signal, sys
from lerobot_fuse.sensor_files import SensorFiles
limit, args = int(sys.argv[1]), sys.argv[2:]
written = SensorFiles.write_episode
calls = []
def write_then_die(self, episode, values):
    written(self, episode, values)
    calls.append(episode)
    if len(calls) >= limit:
        os.kill(os.getpid(), signal.SIGKILL)
SensorFiles.write_episode = write_then_die
from lerobot_fuse.cli import main
sys.exit(main(args))
"""


def run_cli(args: list[str], kill_after_episodes: int | None = None) -> subprocess.CompletedProcess:
    """Runs the project's command line in a subprocess, optionally killed after N written episodes.

    The command runs in its own session; once it has exited, whatever it left behind in that session
    (a killed run orphans datatrove's multiprocessing manager) is killed too, by the session's id.
    """
    import signal
    import tempfile

    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    if kill_after_episodes is None:
        command = [sys.executable, "-m", "lerobot_fuse.cli", *args]
    else:
        command = [sys.executable, "-c", _KILL_AFTER_EPISODES, str(kill_after_episodes), *args]
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(command, env=env, stdout=out, stderr=err, text=True, start_new_session=True)
        try:
            returncode = proc.wait(timeout=300)
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:  # nothing left in the session
                pass
        out.seek(0)
        err.seek(0)
        return subprocess.CompletedProcess(command, returncode, out.read(), err.read())


def features_json(build_dir: Path) -> dict:
    return json.loads((build_dir / "features.json").read_text())


if __name__ == "__main__":
    if len(sys.argv) != 4 or sys.argv[1] != "build":
        sys.exit("usage: convert_fixtures.py build OUT VARIANT")
    print(build(Path(sys.argv[2]), sys.argv[3]))
