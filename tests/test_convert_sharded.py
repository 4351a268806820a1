"""Sharded conversion through datatrove: equal to the unsharded one, resumable, skips reported, Slurm jobs.

The `standard` build (conftest) has two shard files per split; `--tasks 3` cuts the four files into
the blocks [train 0, train 1], [val 0], [val 1].
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from convert_fixtures import run_cli

from lerobot_fuse.cli import main as cli_main
from lerobot_fuse.convert.records import iter_records
from lerobot_fuse.sensor_files import SensorFiles, load_frame

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

REPO = "test/fuse_widowx_sharded"
ATTRIBUTES = {
    "Grab the silver keys.": {"visual": "silver, large", "tactile": "metallic, sharp", "audio": "jangly"},
    "Push the red button.": {"button": "red", "sound": "whistling"},
}
TRAIN0 = "digit_dataset-train.tfrecord-00000-of-00002"


def convert_args(src: Path, out: Path, attributes: Path, *extra: str) -> list[str]:
    return [
        "convert",
        "widowx",
        "--src",
        str(src),
        "--out",
        str(out),
        "--repo-id",
        REPO,
        "--no-progress",
        "--commit-every",
        "2",
        "--attributes",
        str(attributes),
        *extra,
    ]


def sharded(tasks: int, workers: int = 1) -> list[str]:
    return ["--executor", "local", "--tasks", str(tasks), "--workers", str(workers)]


def state_of(root: Path) -> dict:
    return json.loads((root / "meta/fuse_convert.json").read_text())


@pytest.fixture(scope="module")
def attributes(tmp_path_factory) -> Path:
    import yaml

    path = tmp_path_factory.mktemp("attributes") / "attributes.yaml"
    path.write_text(yaml.safe_dump(ATTRIBUTES))
    return path


@pytest.fixture(scope="module")
def unsharded(standard, attributes, tmp_path_factory) -> Path:
    build_dir, _ = standard
    out = tmp_path_factory.mktemp("unsharded") / "ds"
    assert cli_main(convert_args(build_dir, out, attributes)) == 0
    return out


def assert_same_conversion(expected: Path, found: Path) -> None:
    """Same episodes in the same order, every value, statistics within float tolerance, language table."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    a, b = LeRobotDataset(REPO, root=expected), LeRobotDataset(REPO, root=found)
    assert b.meta.total_episodes == a.meta.total_episodes
    assert b.meta.total_frames == a.meta.total_frames == len(b)
    assert b.meta.info.splits == a.meta.info.splits
    assert b.meta.features == a.meta.features
    assert SensorFiles(found).features == SensorFiles(expected).features
    keep = ("episode_index", "source", "split", "shard", "record", "frames", "metadata")
    strip = lambda state: [{k: e[k] for k in keep} for e in state["episodes"]]  # noqa: E731
    assert strip(state_of(found)) == strip(state_of(expected))
    assert state_of(found)["options"] == state_of(expected)["options"]
    for i in range(len(a)):
        x, y = load_frame(a, i), load_frame(b, i)
        assert set(x) == set(y)
        for key in x:
            if key in a.meta.video_keys:  # same encoder, same frames; allow one level of rounding
                assert np.abs(x[key].numpy() - y[key].numpy()).max() <= 1 / 255 + 1e-6, (key, i)
            elif key == "task":
                assert x[key] == y[key]
            else:
                np.testing.assert_array_equal(
                    np.asarray(x[key]), np.asarray(y[key]), err_msg=f"{key} frame {i}"
                )
    # LeRobot's aggregate_datasets keeps the inputs' statistics of the bookkeeping columns (global
    # frame/episode/task indices, which nothing normalises); every recorded feature must agree.
    bookkeeping = {"index", "episode_index", "task_index"}
    assert set(b.meta.stats) == set(a.meta.stats)
    for key, stats in a.meta.stats.items():
        if key in bookkeeping:
            continue
        for name, value in stats.items():
            np.testing.assert_allclose(
                np.asarray(b.meta.stats[key][name], dtype=float),
                np.asarray(value, dtype=float),
                rtol=1e-5,
                atol=1e-6,
                err_msg=f"stats {key}/{name}",
            )
    language = lambda root: json.loads((root / "meta/fuse_language.json").read_text())  # noqa: E731
    assert language(found) == language(expected)


def test_sharded_conversion_equals_unsharded(standard, attributes, unsharded, tmp_path, capsys):
    build_dir, _ = standard
    out = tmp_path / "merged"
    assert cli_main(convert_args(build_dir, out, attributes, *sharded(3, workers=2))) == 0
    assert "merged 3 shard task(s)" in capsys.readouterr().out
    partials = sorted(p.name for p in (tmp_path / "merged.shards").glob("world_3_rank_*"))
    assert partials == ["world_3_rank_00000", "world_3_rank_00001", "world_3_rank_00002"]
    blocks = [state_of(tmp_path / "merged.shards" / name)["options"]["shards"] for name in partials]
    assert blocks == [
        [TRAIN0, "digit_dataset-train.tfrecord-00001-of-00002"],
        ["digit_dataset-val.tfrecord-00000-of-00002"],
        ["digit_dataset-val.tfrecord-00001-of-00002"],
    ]
    assert_same_conversion(unsharded, out)
    # The merged data set is a conversion like any other for `check`.
    assert cli_main(["check", str(out), "--src", str(build_dir), "--samples", "5"]) == 0
    assert "values: 19 frames of 5 sampled episodes compared" in capsys.readouterr().out


def test_killed_shard_task_is_redone_on_rerun(standard, attributes, unsharded, tmp_path):
    build_dir, _ = standard
    out = tmp_path / "merged"
    args = convert_args(build_dir, out, attributes, *sharded(3))
    # One task at a time: task 0 converts the 3 train episodes and finishes; the 4th episode written is
    # the first of task 1, and the process is killed right after it (task 1 never commits).
    killed = run_cli(args, kill_after_episodes=4)
    assert killed.returncode == -9, killed.stderr[-3000:]
    work = tmp_path / "merged.shards"
    completions = work / "logs/convert/completions"
    assert sorted(p.name for p in completions.iterdir()) == ["00000"]
    assert state_of(work / "world_3_rank_00000")["complete"]
    assert state_of(work / "world_3_rank_00001")["commit"] is None  # LeRobot wrote files, not committed
    assert not out.exists()
    finished_state = (work / "world_3_rank_00000/meta/fuse_convert.json").stat().st_mtime_ns

    rerun = run_cli(args)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert "Skipping 1 already completed tasks" in rerun.stderr
    # The finished task was not run again; the killed one was started over.
    assert (work / "world_3_rank_00000/meta/fuse_convert.json").stat().st_mtime_ns == finished_state
    assert sorted(p.name for p in completions.iterdir()) == ["00000", "00001", "00002"]
    assert_same_conversion(unsharded, out)


def test_corrupt_record_in_one_shard_is_reported_and_other_shards_arrive(
    standard, attributes, tmp_path, capsys
):
    build_dir, reference = standard
    broken = tmp_path / "broken"
    shutil.copytree(build_dir, broken)
    shard = broken / TRAIN0
    records = list(iter_records(shard))
    assert len(records) == 2
    offset = 12 + len(records[0].payload) + 4 + 12 + 1000  # inside the payload of record 1
    data = bytearray(shard.read_bytes())
    data[offset] ^= 0xFF
    shard.write_bytes(bytes(data))

    out = tmp_path / "merged"
    assert cli_main(convert_args(broken, out, attributes, *sharded(3))) == 3
    summary = capsys.readouterr().out
    assert "SKIPPED 1 record(s)" in summary
    assert f"{TRAIN0} record 1: data CRC mismatch" in summary
    state = state_of(out)
    assert state["skipped"][0] | {"error": None} == {
        "source": f"train/{TRAIN0}#1",
        "split": "train",
        "shard": TRAIN0,
        "record": 1,
        "error": None,
    }
    assert [e["source"] for e in state["episodes"]] == [
        f"train/{TRAIN0}#0",
        "train/digit_dataset-train.tfrecord-00001-of-00002#0",
        "val/digit_dataset-val.tfrecord-00000-of-00002#0",
        "val/digit_dataset-val.tfrecord-00001-of-00002#0",
    ]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(REPO, root=out)
    assert dataset.meta.info.splits == {"train": "0:2", "val": "2:4"}
    by_file = {
        str(v): k.rsplit("/", 2)[0] for k, v in reference.items() if k.endswith("episode_metadata/file_path")
    }
    for entry in state["episodes"]:
        prefix = by_file[entry["metadata"]["episode_metadata/file_path"]]
        start = int(dataset.meta.episodes[entry["episode_index"]]["dataset_from_index"])
        for t in range(entry["frames"]):
            np.testing.assert_array_equal(
                dataset[start + t]["action"].numpy(), reference[f"{prefix}/steps/action"][t]
            )


def test_slurm_jobs_request_the_given_resources_without_submitting(standard, tmp_path, monkeypatch, capsys):
    import dill
    from datatrove.executor import slurm

    build_dir, _ = standard
    submitted: list[tuple[str, tuple]] = []

    def fake_sbatch(script: str, job_id_retriever, *args) -> str:
        submitted.append((script, args))
        return str(100 + len(submitted))

    monkeypatch.setattr(slurm, "launch_slurm_job", fake_sbatch)
    logs = tmp_path / "logs"
    args = ["convert", "widowx", "--src", str(build_dir), "--out", str(tmp_path / "out"), "--repo-id", REPO]
    args += ["--executor", "slurm", "--tasks", "3", "--workers", "2", "--partition", "cpu-long"]
    args += ["--time", "04:30:00", "--cpus-per-task", "4", "--logs-dir", str(logs)]
    assert cli_main(args) == 0
    assert "submitted 3 shard task(s) and the merge" in capsys.readouterr().out
    # The shard array, its stats merge, the merge job (after the array), its stats merge.
    array, _, merge, _ = submitted
    for directive in ("--partition=cpu-long", "--time=04:30:00", "--cpus-per-task=4", "--array=0-2%2"):
        assert f"#SBATCH {directive}\n" in array[0]
    assert "launch_pickled_pipeline" in array[0]
    assert "#SBATCH --array=0-0\n" in merge[0] and "#SBATCH --partition=cpu-long\n" in merge[0]
    assert "--dependency=afterok:101" in merge[1]
    assert not (tmp_path / "out").exists()  # nothing ran here
    # What each array element runs: the pickled executor, with this conversion's shard plan.
    executor = dill.loads((logs / "convert/executor.pik").read_bytes())
    plan = executor.pipeline[0].plan
    assert (executor.tasks, executor.partition, executor.cpus_per_task) == (3, "cpu-long", 4)
    assert [len(block) for block in plan.blocks] == [2, 1, 1]
    assert plan.task_options(2).shards == ["digit_dataset-val.tfrecord-00001-of-00002"]


def test_sharding_flags_are_checked(standard, tmp_path, capsys):
    build_dir, _ = standard
    base = ["convert", "widowx", "--src", str(build_dir), "--out", str(tmp_path / "o"), "--repo-id", REPO]
    assert cli_main([*base, "--tasks", "2"]) == 2
    assert "--tasks and --workers need --executor" in capsys.readouterr().err
    assert cli_main([*base, "--executor", "local", "--tasks", "5"]) == 2
    assert "--tasks 5: expected between 1 and the number of shard files" in capsys.readouterr().err
    assert cli_main([*base, "--executor", "local", "--tasks", "2", "--overwrite"]) == 2
    assert "--overwrite cannot be combined with --executor" in capsys.readouterr().err
    assert cli_main([*base, "--executor", "slurm", "--tasks", "2"]) == 2
    assert "--executor slurm needs --partition and --time" in capsys.readouterr().err
