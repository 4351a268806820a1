"""`lerobot-eval` runs a FuSe policy (each tiny backbone) on fuse_sim: record -> lerobot-train -> lerobot-eval."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import av
import pytest
import torch
from fuse_fixtures import BACKBONE_TYPES

from lerobot_fuse.backbones.tiny_backbone import cpu_policy_flags
from lerobot_fuse.sim.recorder import record_dataset

BIN = Path(sys.executable).parent
TINY_POLICY_ARGS = cpu_policy_flags()


def _run(command: list[str]) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run(command, env=env, capture_output=True, text=True, timeout=400)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-4000:]
    return output


def _train_two_steps(backbone_dir: Path, data: Path, out: Path, *flags: str) -> str:
    """lerobot-train of a FuSe policy for 2 steps (batch 2) on the recorded tabletop set, saved at step 2."""
    return _run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=fuse",
            f"--policy.backbone_path={backbone_dir}",
            *flags,
            "--dataset.repo_id=sim/tabletop",
            f"--dataset.root={data}",
            "--steps=2",
            "--save_freq=2",
            "--batch_size=2",
            "--num_workers=0",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--wandb.enable=false",
            f"--output_dir={out}",
            *TINY_POLICY_ARGS,
        ]
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    data = tmp_path_factory.mktemp("sim") / "data"
    record_dataset("tabletop", 2, data, repo_id="sim/tabletop", progress=False)
    return data


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_lerobot_eval_runs_a_fuse_policy_trained_on_recorded_sim_data(
    backbone_type, tiny_backbones, recorded, tmp_path
):
    train = tmp_path / "train"
    output = _train_two_steps(
        tiny_backbones(backbone_type),
        recorded,
        train,
        f"--policy.backbone_type={backbone_type}",
        "--log_freq=1",
    )
    for part in ("loss_bc:", "loss_generative:", "loss_contrastive:"):
        assert part in output
    checkpoint = train / "checkpoints" / "000002" / "pretrained_model"
    config = json.loads((checkpoint / "config.json").read_text())
    # The policy routed the simulator's tactile and audio keys to its sensor encoders.
    assert set(config["sensor_features"]) == {
        "observation.tactile.left",
        "observation.tactile.right",
        "observation.tactile.left_background",
        "observation.tactile.right_background",
        "observation.audio.waveform",
        "observation.audio.valid",
    }
    out = tmp_path / "eval"
    _run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={checkpoint}",
            "--env.type=fuse_sim",
            "--env.task=tabletop",
            "--eval.n_episodes=2",
            "--eval.batch_size=1",
            "--policy.device=cpu",
            f"--output_dir={out}",
        ]
    )
    info = json.loads((out / "eval_info.json").read_text())
    overall = info["overall"]
    assert overall["n_episodes"] == 2 and 0.0 <= overall["pc_success"] <= 100.0
    # The eval videos are fuse_sim's composite renders: cameras, two tactile images, spectrogram.
    with av.open(overall["video_paths"][0]) as video:
        stream = video.streams.video[0]
        assert (stream.width, stream.height) == (5 * 128, 128 + 22)


def test_observation_history_trains_and_acts_through_lerobot(tiny_backbones, recorded, tmp_path):
    """`--policy.n_obs_steps=2`: lerobot-train reads 2-frame windows, lerobot-eval acts with its queue."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.processor import PolicyProcessorPipeline

    from lerobot_fuse.history import STATE_WINDOW
    from lerobot_fuse.policy.modeling_fuse import FusePolicy

    train = tmp_path / "train"
    _train_two_steps(tiny_backbones("smolvla"), recorded, train, "--policy.n_obs_steps=2")
    checkpoint = train / "checkpoints" / "000002" / "pretrained_model"
    policy = FusePolicy.from_pretrained(checkpoint)
    assert policy.config.n_obs_steps == 2 and policy.model.history is not None
    preprocessor = PolicyProcessorPipeline.from_pretrained(
        checkpoint, config_filename="policy_preprocessor.json"
    )
    delta = {k: [i / 5 for i in policy.config.observation_delta_indices] for k in ("observation.state",)}
    dataset = LeRobotDataset("sim/tabletop", root=recorded, delta_timestamps=delta)
    previous, changed = None, 0
    for index in range(dataset.meta.episodes["length"][0]):  # episode 0, frame by frame
        item = dataset[index]
        batch = {k: v[None] for k, v in item.items() if torch.is_tensor(v)}
        batch = preprocessor({**batch, "task": [item["task"]]})
        windows = {k: batch[k][0] for k in (STATE_WINDOW, "observation.tactile.left")}
        assert windows[STATE_WINDOW].shape[0] == windows["observation.tactile.left"].shape[0] == 2
        assert torch.allclose(windows[STATE_WINDOW][1], batch["observation.state"][0])
        for key, window in windows.items():
            if previous is None:  # the episode's first frame: its past is itself
                assert torch.equal(window[0], window[1]), key
            else:  # each window's past is the previous window's present
                assert torch.equal(window[0], previous[key][1]), (index, key)
                changed += int(not torch.equal(window[0], window[1]))
        previous = windows
    assert changed > 0
    out = tmp_path / "eval"
    _run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={checkpoint}",
            "--env.type=fuse_sim",
            "--env.task=tabletop",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            "--eval.use_async_envs=false",
            "--policy.device=cpu",
            f"--output_dir={out}",
        ]
    )
    assert json.loads((out / "eval_info.json").read_text())["overall"]["n_episodes"] == 1
