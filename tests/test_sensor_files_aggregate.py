"""`aggregate_with_sensor_files`: LeRobot's aggregation with the sensor files carried and renumbered."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_fuse.sensor_files import (
    SENSORS_META_PATH,
    FuseSensorFilesProcessorStep,
    SensorFiles,
    aggregate_with_sensor_files,
    load_frame,
)
from lerobot_fuse.sim.recorder import record_dataset

SIM = dict(camera_height=32, camera_width=32, tactile_height=16, tactile_width=16)
# (task, episodes, seed) of each input; different tasks so that task indices are relabelled.
INPUTS = (("tabletop", 2, 3), ("bag", 1, 4))
# Renumbered or relabelled by the aggregation; everything else must be the source's.
RENUMBERED = {"index", "episode_index", "task_index"}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> list[tuple[str, Path]]:
    base = tmp_path_factory.mktemp("parts")
    parts = []
    for task, episodes, seed in INPUTS:
        root, repo = base / task, f"sim/{task}"
        record_dataset(task, episodes, root, repo_id=repo, seed=seed, progress=False, **SIM)
        parts.append((repo, root))
    return parts


@pytest.fixture(scope="module")
def aggregated(inputs, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("merged") / "merged"
    return aggregate_with_sensor_files([r for r, _ in inputs], [p for _, p in inputs], "sim/merged", root)


def test_every_aggregated_frame_is_its_source_frame(inputs, aggregated):
    merged = LeRobotDataset("sim/merged", root=aggregated)
    sources = [LeRobotDataset(repo, root=root) for repo, root in inputs]
    assert merged.num_episodes == sum(s.num_episodes for s in sources) == 3
    assert len(merged) == sum(len(s) for s in sources)
    sensor_keys = set(SensorFiles(aggregated).features)
    assert "observation.audio.waveform" in sensor_keys and "observation.tactile.left" in sensor_keys
    index, episode_offset = 0, 0
    for source in sources:
        for frame in range(len(source)):
            expected, item = load_frame(source, frame), load_frame(merged, index)
            assert sensor_keys <= set(item), index
            keys = {k for k, v in expected.items() if isinstance(v, torch.Tensor)} - RENUMBERED
            assert keys == {k for k, v in item.items() if isinstance(v, torch.Tensor)} - RENUMBERED
            for key in keys:
                assert torch.equal(expected[key], item[key]), (index, key)
            assert expected["task"] == item["task"]
            assert int(item["episode_index"]) == int(expected["episode_index"]) + episode_offset
            index += 1
        episode_offset += source.num_episodes


def test_target_commands_follow_their_episodes_into_the_aggregate(inputs, aggregated):
    from lerobot_fuse.language import TargetCommands

    sources = [TargetCommands.from_dataset_root(root) for _, root in inputs]
    expected = [s.episodes[e] for s in sources for e in sorted(s.episodes)]
    assert len(set(map(tuple, expected))) > 1  # otherwise a shifted mapping could not show
    merged = TargetCommands.from_dataset_root(aggregated)  # also checks its episode count
    assert merged.total_episodes == 3
    assert [merged.episodes[e] for e in range(3)] == expected


def test_aggregated_set_passes_the_readers(inputs, aggregated):
    files = SensorFiles(aggregated)
    merged = LeRobotDataset("sim/merged", root=aggregated, delta_timestamps={"action": [0.0, 0.2]})
    # Every file has the length meta/episodes gives its (renumbered) episode.
    for episode in range(merged.num_episodes):
        for key in files.features:
            files.frame(episode, files.episode_length(episode) - 1, keys=[key])
    # The training path: LeRobot's DataLoader batch, then the preprocessor's sensor-file step.
    from lerobot.processor.converters import batch_to_transition, transition_to_batch

    step = FuseSensorFilesProcessorStep(root=str(aggregated))
    picks = [0, len(merged) - 1]
    batch = torch.utils.data.default_collate([merged[i] for i in picks])
    out = transition_to_batch(step(batch_to_transition(batch)))
    for row, index in enumerate(picks):
        expected = load_frame(merged, index)
        for key in files.features:
            assert torch.equal(out[key][row], expected[key]), (index, key)
    meta = json.loads((aggregated / SENSORS_META_PATH).read_text())
    assert meta["features"] == SensorFiles(inputs[0][1]).features


def test_mixed_layouts_are_refused_before_writing(inputs, tmp_path):
    (repo_a, root_a), (repo_b, root_b) = inputs
    rows = tmp_path / "no_sensor_files"
    shutil.copytree(root_b, rows)
    (rows / SENSORS_META_PATH).unlink()
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=rf"mix layouts.*{root_a.name}.*no_sensor_files.* have none"):
        aggregate_with_sensor_files([repo_a, repo_b], [root_a, rows], "sim/out", out)
    assert not out.exists()


def test_differing_sensor_features_name_the_key_and_both_specs(inputs, tmp_path):
    (repo_a, root_a), (repo_b, root_b) = inputs
    other = tmp_path / "other"
    shutil.copytree(root_b, other)
    meta = json.loads((other / SENSORS_META_PATH).read_text())
    meta["features"]["observation.audio.waveform"]["shape"] = [4000]
    (other / SENSORS_META_PATH).write_text(json.dumps(meta))
    with pytest.raises(
        ValueError, match=r"'observation.audio.waveform' differs: .*\[8000\].* in .*\[4000\].* in .*other"
    ):
        aggregate_with_sensor_files([repo_a, repo_b], [root_a, other], "sim/out", tmp_path / "out")
