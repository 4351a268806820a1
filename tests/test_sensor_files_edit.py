"""`delete_episodes_with_sensor_files` / `split_with_sensor_files`: LeRobot's edits, sensor files carried."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets import dataset_tools
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_fuse.cli import main
from lerobot_fuse.edit_dataset import parse_split
from lerobot_fuse.sensor_files import (
    SENSORS_META_PATH,
    SensorFiles,
    aggregate_with_sensor_files,
    delete_episodes_with_sensor_files,
    load_frame,
    split_with_sensor_files,
)
from lerobot_fuse.sim.recorder import record_dataset

SIM = dict(camera_height=32, camera_width=32, tactile_height=16, tactile_width=16)
# Renumbered by the edit; everything else must be the source's.
RENUMBERED = {"index", "episode_index", "task_index"}
REPO = "sim/source"
# Mean absolute difference allowed on camera frames LeRobot re-encoded (values in [0, 1]).
VIDEO_TOLERANCE = 0.03


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """3 episodes: 0 and 1 of the tabletop task, 2 of the bag task (so a shifted mapping changes tasks)."""
    base = tmp_path_factory.mktemp("source")
    parts = []
    for task, episodes, seed in (("tabletop", 2, 3), ("bag", 1, 4)):
        record_dataset(task, episodes, base / task, repo_id=f"sim/{task}", seed=seed, progress=False, **SIM)
        parts.append((f"sim/{task}", base / task))
    return aggregate_with_sensor_files([r for r, _ in parts], [p for _, p in parts], REPO, base / "all")


def assert_frames_match(source: LeRobotDataset, kept: list[int], edited: LeRobotDataset) -> None:
    """Every frame of `edited` is, in order, the frame of source episode ``kept[new episode]``."""
    sensor_keys = set(SensorFiles(edited.root).features)
    assert {"observation.audio.waveform", "observation.tactile.left"} <= sensor_keys
    assert edited.num_episodes == len(kept)
    index = 0
    for new_episode, old_episode in enumerate(kept):
        start = source.meta.episodes[old_episode]["dataset_from_index"]
        for frame in range(source.meta.episodes[old_episode]["length"]):
            expected, item = load_frame(source, start + frame), load_frame(edited, index)
            assert sensor_keys <= set(item), index
            keys = {k for k, v in expected.items() if isinstance(v, torch.Tensor)} - RENUMBERED
            assert keys == {k for k, v in item.items() if isinstance(v, torch.Tensor)} - RENUMBERED
            for key in keys - set(source.meta.video_keys):
                assert torch.equal(expected[key], item[key]), (index, key)
            # LeRobot re-encodes a video file that mixes kept and dropped episodes (lossy), so cameras
            # are only close; the sensor keys and the rest must be bit-exact.
            for key in source.meta.video_keys:
                error = (expected[key] - item[key]).abs().mean().item()
                assert error < VIDEO_TOLERANCE, (index, key, error)
            assert expected["task"] == item["task"]
            assert int(item["episode_index"]) == new_episode
            index += 1
    assert index == len(edited)


def test_source_episodes_differ_in_their_sensor_files(source):
    # Otherwise a shifted mapping would copy equal files and the frame comparisons could not see it.
    # (The audio is silence, one stored row, in episodes without a sound.)
    files = SensorFiles(source)
    for key in ("observation.tactile.left", "observation.tactile.right"):
        arrays = [np.load(files.path(key, episode)) for episode in range(3)]
        for a, b in ((0, 1), (1, 2), (0, 2)):
            assert not np.array_equal(arrays[a], arrays[b]), (key, a, b)


def test_delete_episodes_command_renumbers_the_sensor_files(source, tmp_path):
    out = tmp_path / "deleted"
    args = ["edit-dataset", "delete-episodes", "--root", str(source), "--repo-id", REPO, "--episodes", "0"]
    assert main([*args, "--out", str(out), "--new-repo-id", "sim/deleted"]) == 0
    assert_frames_match(LeRobotDataset(REPO, root=source), [1, 2], LeRobotDataset("sim/deleted", root=out))
    assert (out / SENSORS_META_PATH).read_text() == (source / SENSORS_META_PATH).read_text()
    assert sorted(p.name for p in (out / "sensors" / "observation.tactile.left").glob("*/*.npy")) == [
        "episode_000000.npy",
        "episode_000001.npy",
    ]
    from lerobot_fuse.language import TargetCommands

    before, after = TargetCommands.from_dataset_root(source), TargetCommands.from_dataset_root(out)
    assert before.episodes[1] != before.episodes[2]  # otherwise a shifted mapping could not show
    assert after.episodes == {0: before.episodes[1], 1: before.episodes[2]}


def test_split_by_episode_lists_and_by_fractions(source, tmp_path):
    dataset = LeRobotDataset(REPO, root=source)
    splits = split_with_sensor_files(dataset, {"a": [2, 0], "b": [1]}, output_dir=tmp_path / "lists")
    assert_frames_match(dataset, [0, 2], splits["a"])
    assert_frames_match(dataset, [1], splits["b"])
    out = tmp_path / "fractions"
    args = ["edit-dataset", "split", "--root", str(source), "--repo-id", REPO, "--out", str(out)]
    # LeRobot's rounding: int(3 * 0.34) = 1 episode for train, the last split takes the rest.
    assert main([*args, "--splits", "train=0.34", "val=0.66"]) == 0
    assert_frames_match(dataset, [0], LeRobotDataset(f"{REPO}_train", root=out / "train"))
    assert_frames_match(dataset, [1, 2], LeRobotDataset(f"{REPO}_val", root=out / "val"))


def test_a_new_episode_that_is_not_its_source_episode_is_refused(source, tmp_path, monkeypatch):
    # LeRobot's function deleting other episodes than asked stands in for a changed numbering upstream.
    real = dataset_tools.delete_episodes
    monkeypatch.setattr(
        dataset_tools, "delete_episodes", lambda dataset, _indices, **kwargs: real(dataset, [2], **kwargs)
    )
    out = tmp_path / "wrong"
    with pytest.raises(
        ValueError,
        match=rf"episode 1 of .*wrong \(\d+ frames, tasks .*\) does not match episode 2 of .*{source.name} \(",
    ):
        delete_episodes_with_sensor_files(LeRobotDataset(REPO, root=source), [1], output_dir=out)
    assert not (out / SENSORS_META_PATH).exists()


def test_a_set_without_sensor_files_gives_lerobots_result(source, tmp_path):
    plain = tmp_path / "plain"
    shutil.copytree(source, plain, ignore=shutil.ignore_patterns("sensors", "fuse_sensors.json"))
    dataset = LeRobotDataset(REPO, root=plain)
    new = delete_episodes_with_sensor_files(dataset, [1], output_dir=tmp_path / "out", repo_id="sim/out")
    assert not (tmp_path / "out" / SENSORS_META_PATH).exists() and not (tmp_path / "out" / "sensors").exists()
    assert new.num_episodes == 2 and len(new) == len(dataset) - dataset.meta.episodes[1]["length"]
    item = load_frame(new, len(new) - 1)
    assert "observation.audio.waveform" not in item and int(item["episode_index"]) == 1


def test_parse_split():
    assert parse_split("train=0.8") == ("train", 0.8)
    assert parse_split("val=3,1") == ("val", [3, 1])
    for bad in ("train", "=0.5", "train=a,b"):
        with pytest.raises(Exception, match=r"split '.*': expected"):
            parse_split(bad)


def test_merge_command_carries_sensor_files_and_language_tables(source, tmp_path):
    # The fixture's own parts, merged by the command, must give the fixture's aggregated set.
    from lerobot_fuse.language import LANGUAGE_TABLE_PATH, LanguageTable

    parts = [source.parent / "tabletop", source.parent / "bag"]
    out = tmp_path / "merged"
    args = ["edit-dataset", "merge", "--roots", *map(str, parts), "--out", str(out), "--new-repo-id", "sim/m"]
    assert main([*args, "--repo-ids", "sim/tabletop", "sim/bag"]) == 0
    assert_frames_match(LeRobotDataset(REPO, root=source), [0, 1, 2], LeRobotDataset("sim/m", root=out))
    merged = LanguageTable.load(out / LANGUAGE_TABLE_PATH).instructions
    for part in parts:
        part_table = LanguageTable.load(part / LANGUAGE_TABLE_PATH).instructions
        assert part_table and all(merged[task] == entry for task, entry in part_table.items())
    assert len(merged) == len(
        {task for part in parts for task in LanguageTable.load(part / LANGUAGE_TABLE_PATH).instructions}
    )


def test_merge_command_refuses_bad_arguments_before_writing(source, tmp_path):
    parts = [str(source.parent / "tabletop"), str(source.parent / "bag")]
    out = tmp_path / "merged"
    common = ["edit-dataset", "merge", "--out", str(out), "--new-repo-id", "sim/m"]
    with pytest.raises(
        SystemExit, match=r"--repo-ids: expected one repo id per --roots entry \(2\), found 1"
    ):
        main([*common, "--roots", *parts, "--repo-ids", "sim/tabletop"])
    with pytest.raises(SystemExit, match=r"--roots: no LeRobot data set \(meta/info.json\) in .*nowhere"):
        main([*common, "--roots", parts[0], str(tmp_path / "nowhere"), "--repo-ids", "a/b", "c/d"])
    assert not out.exists()
    out.mkdir()
    with pytest.raises(SystemExit, match=r"--out .*merged exists"):
        main([*common, "--roots", *parts, "--repo-ids", "sim/tabletop", "sim/bag"])
