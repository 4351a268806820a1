"""`lerobot-eval` runs a FuSe policy (each tiny backbone) on fuse_sim: record -> lerobot-train -> lerobot-eval."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import av
import pytest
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


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    data = tmp_path_factory.mktemp("sim") / "data"
    record_dataset("tabletop", 2, data, repo_id="sim/tabletop", progress=False)
    return data


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_lerobot_eval_runs_a_fuse_policy_trained_on_recorded_sim_data(
    backbone_type, tiny_backbones, recorded, tmp_path
):
    data = recorded
    train = tmp_path / "train"
    output = _run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=fuse",
            f"--policy.backbone_type={backbone_type}",
            f"--policy.backbone_path={tiny_backbones(backbone_type)}",
            "--log_freq=1",
            "--dataset.repo_id=sim/tabletop",
            f"--dataset.root={data}",
            "--steps=2",
            "--save_freq=2",
            "--batch_size=2",
            "--num_workers=0",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--wandb.enable=false",
            f"--output_dir={train}",
            *TINY_POLICY_ARGS,
        ]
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
