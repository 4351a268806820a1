"""The sensor-file layout: the same tensors as the row layout, conversion, errors, statistics, same loss."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_fuse.sensor_files import (
    SENSORS_META_PATH,
    FuseSensorFilesProcessorStep,
    SensorFileError,
    SensorFiles,
    convert_to_sensor_files,
    load_frame,
)
from lerobot_fuse.sim.recorder import record_dataset

REPO = "sim/tabletop"
SIM = dict(camera_height=32, camera_width=32, tactile_height=16, tactile_width=16)
CHUNK = {"action": [i / 5 for i in range(4)]}  # FuSe's delta timestamps: action chunk, no history


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> dict[str, Path]:
    """The same two sim episodes (same seed) in both layouts."""
    base = tmp_path_factory.mktemp("layouts")
    roots = {"rows": base / "rows", "files": base / "files"}
    for layout, root in roots.items():
        name = "rows" if layout == "rows" else "sensor_files"
        record_dataset("tabletop", 2, root, repo_id=REPO, seed=1, progress=False, layout=name, **SIM)
    return roots


def _added(step: FuseSensorFilesProcessorStep, item: dict) -> dict:
    """What the preprocessor's sensor-file step adds to a batch of one item."""
    from lerobot.processor.converters import batch_to_transition, transition_to_batch

    batch = {k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()}
    out = transition_to_batch(step(batch_to_transition(batch)))
    return {k: v[0] for k, v in out.items() if isinstance(v, torch.Tensor) and k.startswith("observation.")}


def test_sensor_files_layout_keeps_wide_sensors_out_of_the_parquet(recorded):
    meta = LeRobotDataset(REPO, root=recorded["files"]).meta
    assert "observation.audio.valid" in meta.features
    assert not [k for k in meta.features if k.startswith("observation.tactile") or k.endswith("waveform")]
    files = SensorFiles(recorded["files"])
    assert set(files.features) == {
        "observation.tactile.left",
        "observation.tactile.right",
        "observation.tactile.left_background",
        "observation.tactile.right_background",
        "observation.audio.waveform",
    }
    # Backgrounds are stored once per episode, the audio as its sample stream.
    assert np.load(files.path("observation.tactile.left_background", 0)).shape == (1, 16, 16, 3)
    length = files.episode_length(0)
    stream = np.load(files.path("observation.audio.waveform", 0))
    assert stream.shape in ((8000 + (length - 1) * 1600,), (1, 8000))


def test_every_key_and_frame_equals_the_row_layout_including_episode_edges(recorded):
    rows = LeRobotDataset(REPO, root=recorded["rows"], delta_timestamps=CHUNK)
    files = LeRobotDataset(REPO, root=recorded["files"], delta_timestamps=CHUNK)
    step = FuseSensorFilesProcessorStep(root=str(recorded["files"]))
    assert len(rows) == len(files)
    # The layout leaves the camera videos alone: the recorder must write them byte for byte the same.
    videos = sorted(p.relative_to(recorded["rows"]) for p in recorded["rows"].rglob("*.mp4"))
    assert videos == sorted(p.relative_to(recorded["files"]) for p in recorded["files"].rglob("*.mp4"))
    for video in videos:
        assert (recorded["rows"] / video).read_bytes() == (recorded["files"] / video).read_bytes(), video
    padded = 0
    for index in range(len(rows)):
        expected, item = rows[index], files[index]
        item.update(_added(step, item))
        tensor_keys = {k for k, v in expected.items() if isinstance(v, torch.Tensor)}
        assert tensor_keys == {k for k, v in item.items() if isinstance(v, torch.Tensor)}, index
        for key in tensor_keys:
            if key in rows.meta.video_keys:
                # Identical files, but LeRobot's pyav decoder once returned a slightly different first
                # frame of episode 1 (CI, 2026-12-15; not reproduced in 1000+ decodes since), so decoded
                # camera frames are compared to within video noise; every layout-dependent key is exact.
                torch.testing.assert_close(item[key], expected[key], atol=0.1, rtol=0, msg=str((index, key)))
                assert (item[key] - expected[key]).abs().mean() < 0.01, (index, key)
            else:
                assert torch.equal(expected[key], item[key]), (index, key)
        assert expected["task"] == item["task"]
        padded += int(item["action_is_pad"].any())
    assert padded == 2 * 3  # the last 3 frames of each episode pad the action chunk


def test_row_layout_data_set_converts_with_one_command(dataset_root, tmp_path):
    from lerobot_fuse.cli import main

    out = tmp_path / "converted"
    assert main(["convert-layout", str(dataset_root), str(out), "--repo-id", "local/fuse_tiny"]) == 0
    old, new = (
        LeRobotDataset("local/fuse_tiny", root=dataset_root),
        LeRobotDataset("local/fuse_tiny", root=out),
    )
    assert (out / "meta" / "fuse_language.json").is_file() and (out / SENSORS_META_PATH).is_file()
    assert "observation.tactile.left" not in new.meta.features
    for index in range(len(old)):
        expected, item = old[index], load_frame(new, index)
        for key, value in expected.items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(value, item[key]), (index, key)
    # The fixture's random audio windows do not overlap: stored per frame, not as a stream.
    assert np.load(SensorFiles(out).path("observation.audio.waveform", 0)).ndim == 2
    with pytest.raises(ValueError, match="already in the sensor-file layout"):
        convert_to_sensor_files(out, tmp_path / "again")


def test_missing_or_truncated_sensor_file_names_file_and_episode(recorded, tmp_path):
    root = tmp_path / "broken"
    shutil.copytree(recorded["files"], root)
    files = SensorFiles(root)
    tactile = files.path("observation.tactile.left", 1)
    tactile.unlink()
    with pytest.raises(
        SensorFileError, match=rf"{tactile.name}.*'observation.tactile.left' for episode 1 is missing"
    ):
        files.frame(1, 0)
    audio = files.path("observation.audio.waveform", 0)
    stream = np.load(audio)
    np.save(audio, stream[: len(stream) - 100] if stream.ndim == 1 else stream[:, :-100])
    with pytest.raises(SensorFileError, match=rf"{audio.name}.*'observation.audio.waveform'.* episode 0"):
        SensorFiles(root).frame(0, 0, keys=["observation.audio.waveform"])
    audio.write_bytes(audio.read_bytes()[:200])  # cut mid-array
    with pytest.raises(SensorFileError, match=rf"{audio.name}.*episode 0 is unreadable or truncated"):
        SensorFiles(root).frame(0, 0, keys=["observation.audio.waveform"])


def test_recorded_statistics_equal_lerobots_on_the_same_values(recorded):
    from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats

    dataset = LeRobotDataset(REPO, root=recorded["files"])
    keys = [k for k, f in dataset.meta.features.items() if f["dtype"] in ("float32", "float64")]
    keys = [k for k in keys if k.startswith(("observation.", "action"))]
    assert "observation.audio.valid" in keys and "observation.state" in keys
    per_episode = []
    for episode in range(dataset.num_episodes):
        start = int(dataset.meta.episodes[episode]["dataset_from_index"])
        end = int(dataset.meta.episodes[episode]["dataset_to_index"])
        values = {k: np.stack([dataset.hf_dataset[i][k].numpy() for i in range(start, end)]) for k in keys}
        per_episode.append(compute_episode_stats(values, {k: dataset.meta.features[k] for k in keys}))
    expected = aggregate_stats(per_episode)
    for key in keys:
        for stat, value in expected[key].items():
            np.testing.assert_allclose(
                dataset.meta.stats[key][stat], value, rtol=1e-6, err_msg=f"{key}/{stat}"
            )


def test_policy_loss_is_the_same_on_both_layouts(recorded, backbone_dir):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.policies.factory import make_policy

    from lerobot_fuse.backbones.tiny_backbone import CPU_FUSE_OVERRIDES
    from lerobot_fuse.policy import FuseConfig
    from lerobot_fuse.policy.processor_fuse import make_fuse_pre_post_processors

    losses = {}
    for layout, root in recorded.items():
        config = FuseConfig(
            backbone_path=str(backbone_dir), device="cpu", push_to_hub=False, **CPU_FUSE_OVERRIDES
        )
        meta = LeRobotDataset(REPO, root=root).meta
        dataset = LeRobotDataset(REPO, root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
        torch.manual_seed(0)
        policy = make_policy(config, ds_meta=meta)
        preprocessor, _ = make_fuse_pre_post_processors(config, dataset_stats=meta.stats)
        assert "observation.tactile.left" in config.sensor_features
        assert config.audio_sample_rate == 8000
        batch = torch.utils.data.default_collate([dataset[i] for i in (0, 5, len(dataset) - 1)])
        batch = preprocessor(batch)
        torch.manual_seed(1)
        losses[layout] = policy.forward(batch)[0].item()
    assert losses["rows"] == losses["files"]


def test_tactile_window_equals_the_row_layouts_history_at_episode_edges(recorded):
    """With observation history the sensor files give each tactile key's window as LeRobot gives a row's."""
    window = {**CHUNK, "observation.tactile.left": [-0.4, -0.2, 0.0]}
    rows = LeRobotDataset(REPO, root=recorded["rows"], delta_timestamps=window)
    files = LeRobotDataset(REPO, root=recorded["files"], delta_timestamps=CHUNK)
    step = FuseSensorFilesProcessorStep(
        root=str(recorded["files"]), window_keys=["observation.tactile.left"], window=3
    )
    starts = 0
    for index in range(len(rows)):
        expected, added = rows[index], _added(step, files[index])
        key = "observation.tactile.left"
        assert added[key].shape == expected[key].shape == (3, 3, 16, 16), index
        assert torch.equal(added[key], expected[key]), index
        assert torch.equal(load_frame(files, index, (key,), 3)[key], expected[key]), index
        # Only window keys get a time axis.
        assert torch.equal(added["observation.tactile.right"], expected["observation.tactile.right"]), index
        starts += int(expected["frame_index"]) == 0
        if int(expected["frame_index"]) == 0:  # before the start: the first frame repeated
            assert torch.equal(added[key][0], added[key][2]) and torch.equal(added[key][1], added[key][2])
    assert starts == 2
