"""The multi_task_dit backbone: tiny checkpoint, FuSe at initialisation is the bare LeRobot policy, training.

LeRobot's `MultiTaskDiTPolicy` draws its own noise and time (its `forward` takes none), so the bare policy
and FuSe are compared under the same seed; FuSe's adapter must then draw them in LeRobot's order. The
pooled fusion vector enters the DiT through new adaLN input columns that start at zero, which is what
makes the two agree exactly at initialisation; the tests also check that those columns and the
conditioning do change the output once they are not zero.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from fuse_fixtures import TACTILE, VALID, WAVEFORM, open_fused_conditioning, raw_batch, tiny_config
from lerobot.configs import PreTrainedConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from safetensors.torch import load_file

from lerobot_fuse.backbones.multi_task_dit import (
    ADALN_WEIGHT,
    CLIP_SUBDIR,
    MULTI_TASK_DIT_SIZES,
    MultiTaskDiTBackbone,
    clip_config,
    make_tiny_multi_task_dit,
)
from lerobot_fuse.backbones.tiny_backbone import cpu_policy_flags
from lerobot_fuse.policy.modeling_fuse import FusePolicy
from lerobot_fuse.policy.processor_fuse import make_fuse_pre_post_processors

LEROBOT_TRAIN = str(Path(sys.executable).with_name("lerobot-train"))
# Small cameras and tactile images keep recording and training to seconds.
SIM = dict(camera_height=32, camera_width=32, tactile_height=16, tactile_width=16)


# The DiT's objectives: diffusion with DDIM (the tiny checkpoint's default) or DDPM (LeRobot's), flow matching.
VARIANTS = {
    "DDIM": dict(objective="diffusion", noise_scheduler="DDIM"),
    "DDPM": dict(objective="diffusion", noise_scheduler="DDPM"),
    "flow_matching": dict(objective="flow_matching"),
}


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> dict[str, Path]:
    """A tiny checkpoint per objective variant."""
    base = tmp_path_factory.mktemp("multi_task_dit")
    return {name: make_tiny_multi_task_dit(base / name, **options) for name, options in VARIANTS.items()}


def _fuse(directory: Path, seed: int = 0, **overrides) -> tuple[FusePolicy, object]:
    torch.manual_seed(seed)
    config = tiny_config(directory, backbone_type="multi_task_dit", **overrides)
    policy = FusePolicy(config)
    return policy, make_fuse_pre_post_processors(config, dataset_stats=None)[0]


def _bare_batch(bare, batch: dict) -> dict:
    """A FuSe batch as LeRobot's data loader gives it to the DiT policy: one observation step axis."""
    batch = {k: v for k, v in batch.items() if k not in (ACTION, "action_is_pad")} | (
        {ACTION: batch[ACTION]} if ACTION in batch else {}
    )
    batch[OBS_STATE] = batch[OBS_STATE][:, None]
    batch = bare._prepare_batch(batch)  # stacks the cameras
    batch[OBS_IMAGES] = batch[OBS_IMAGES][:, None]
    return batch


def _without_new_sensors(batch: dict) -> dict:
    drop = {*TACTILE, *(f"{k}_background" for k in TACTILE), WAVEFORM, VALID}
    return {k: v for k, v in batch.items() if k not in drop}


def test_make_tiny_backbone_writes_a_checkpoint_lerobot_loads(tmp_path):
    from lerobot.policies.multi_task_dit.modeling_multi_task_dit import MultiTaskDiTPolicy

    from lerobot_fuse.cli import main

    out = tmp_path / "tiny"
    assert main(["make-tiny-backbone", str(out), "--backbone", "multi_task_dit", "--state-dim", "5"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["type"] == "multi_task_dit"
    # The CLIP folder sits inside the checkpoint, named relative to it; LeRobot requires "clip" in it.
    assert config["vision_encoder_name"] == config["text_encoder_name"] == CLIP_SUBDIR
    assert json.loads((out / CLIP_SUBDIR / "config.json").read_text())["model_type"] == "clip"
    assert (out / CLIP_SUBDIR / "tokenizer.json").is_file()
    bare = MultiTaskDiTBackbone.load_bare_policy(out, device="cpu")
    assert isinstance(bare, MultiTaskDiTPolicy) and bare.config.robot_state_feature.shape == (5,)
    assert sum(p.numel() for p in bare.parameters()) < 300_000
    # LeRobot's loader read the saved tensors (the DiT's adaLN layers are random, not LeRobot's zeros).
    saved = load_file(out / "model.safetensors")
    for name, tensor in bare.state_dict().items():
        if name in saved:
            assert torch.equal(tensor, saved[name]), name
    assert saved[ADALN_WEIGHT.format(0)].abs().sum() > 0
    with pytest.raises(
        ValueError, match=r"--size for multi_task_dit must be one of \['base', 'tiny'\], found 'cpu'"
    ):
        make_tiny_multi_task_dit(tmp_path / "cpu", size="cpu")


def test_base_size_is_clip_vit_b16_under_lerobots_default_dit():
    """The benchmark's base size: the CLIP the builder writes has openai/clip-vit-base-patch16's architecture
    (built on the meta device, no weights), under LeRobot's own DiT defaults."""
    from transformers import CLIPModel

    # The builder's tokenizer (about 1000 tokens) is smaller than CLIP's vocabulary, which is kept.
    with torch.device("meta"):
        model = CLIPModel(clip_config("base", tokenizer_size=1024))
    assert sum(p.numel() for p in model.parameters()) == 149_620_737  # the published model's count
    assert model.vision_model.embeddings.num_patches == 196
    assert MULTI_TASK_DIT_SIZES["base"]["dit"] == {}  # nothing overridden: LeRobot's horizon, width, depth


def test_backbone_path_is_required_and_one_observation_step(checkpoints, tmp_path):
    with pytest.raises(ValueError, match="backbone_path: backbone_type 'multi_task_dit' has no published"):
        tiny_config(checkpoints["DDIM"], backbone_type="multi_task_dit", backbone_path=None)
    config = tiny_config(checkpoints["DDIM"], backbone_type="multi_task_dit")
    assert config.normalization_mapping["STATE"].value == "MIN_MAX"
    assert config.normalization_mapping["VISUAL"].value == "MEAN_STD"
    assert config.tokenizer_max_length == 77
    two_steps = tmp_path / "two_steps"
    two_steps.mkdir()
    values = json.loads((checkpoints["DDIM"] / "config.json").read_text())
    (two_steps / "config.json").write_text(json.dumps({**values, "n_obs_steps": 2}))
    with pytest.raises(ValueError, match="n_obs_steps=1.*found n_obs_steps=2"):
        FusePolicy(tiny_config(two_steps, backbone_type="multi_task_dit"))


def test_backbone_weights_load_with_zero_columns_for_the_fusion_vector(checkpoints):
    policy, _ = _fuse(checkpoints["DDIM"])
    report = policy.backbone_load_report
    assert report["missing"] == report["unexpected"] == report["mismatched"] == []
    saved = load_file(checkpoints["DDIM"] / "model.safetensors")
    width = policy.config.fusion_width
    dit = policy.model.backbone.dit
    for index in range(len(dit.noise_predictor.transformer_blocks)):
        key = ADALN_WEIGHT.format(index)
        weight = dit.state_dict()[key]
        assert weight.shape[1] == saved[key].shape[1] + width
        assert torch.equal(weight[:, :-width], saved[key])
        assert torch.count_nonzero(weight[:, -width:]) == 0
    assert f"dit.{ADALN_WEIGHT.format(0)}" in report["loaded"]


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_fuse_without_new_sensors_is_the_bare_multi_task_dit(variant, checkpoints):
    directory = checkpoints[variant]
    policy, pre = _fuse(
        directory, beta=0.0, lambda_=0.0, optional_sensors=["tactile", "audio"], sample_instructions=False
    )
    policy.eval()
    bare = MultiTaskDiTBackbone.load_bare_policy(directory, device="cpu").eval()
    batch = pre(_without_new_sensors(raw_batch(3)))
    with torch.no_grad():
        torch.manual_seed(3)
        fuse_loss, info = policy.forward(batch)
        torch.manual_seed(3)
        bare_loss = bare.forward(_bare_batch(bare, batch))[0]
        # The same draws given explicitly (noise, then time, as LeRobot's `compute_loss` draws them).
        torch.manual_seed(3)
        noise = torch.randn(3, 4, 7)
        if variant != "flow_matching":
            time = torch.randint(0, 100, (3,))
        else:
            time = policy.model.backbone.dit.objective._sample_timesteps(3, "cpu")
        given_loss = policy.forward(batch, noise=noise, time=time)[0]
    assert info["loss_generative"] == info["loss_contrastive"] == 0.0
    assert fuse_loss.item() > 0
    # Exact: the new columns are zero, the rest is LeRobot's computation on the same inputs.
    assert torch.equal(fuse_loss, bare_loss)
    assert torch.equal(given_loss, bare_loss)
    observation = {k: v for k, v in batch.items() if k not in (ACTION, "action_is_pad")}
    torch.manual_seed(11)
    fuse_actions = policy.predict_action_chunk(observation)
    torch.manual_seed(11)
    bare_actions = bare._generate_actions(_bare_batch(bare, observation))
    assert fuse_actions.shape == bare_actions.shape == (3, 4, 7)
    assert torch.equal(fuse_actions, bare_actions)
    # The check has teeth: another seed, another camera image, or non-zero fusion columns change actions.
    torch.manual_seed(12)
    assert not torch.allclose(policy.predict_action_chunk(observation), fuse_actions)
    other_image = dict(observation, **{"observation.images.primary": torch.rand(3, 3, 32, 32)})
    torch.manual_seed(11)
    assert not torch.allclose(policy.predict_action_chunk(other_image), fuse_actions, atol=1e-4)
    open_fused_conditioning(policy)
    torch.manual_seed(11)
    assert not torch.allclose(policy.predict_action_chunk(observation), fuse_actions, atol=1e-4)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_given_noise_samples_as_lerobots_own_loop(variant, checkpoints):
    policy, pre = _fuse(checkpoints[variant], optional_sensors=["tactile", "audio"])
    policy.eval()
    observation = pre(_without_new_sensors({k: v for k, v in raw_batch(2).items() if k != ACTION}))
    torch.manual_seed(4)
    drawn = policy.predict_action_chunk(observation)
    torch.manual_seed(4)
    noise = torch.randn(2, 4, 7)  # what LeRobot's `conditional_sample` draws first
    assert torch.equal(policy.predict_action_chunk(observation, noise=noise), drawn)
    # Given noise fixes the actions, except with DDPM, whose steps draw noise of their own.
    again = policy.predict_action_chunk(observation, noise=noise)
    assert torch.equal(again, drawn) is (variant != "DDPM")


def test_save_and_load_are_bit_exact(checkpoints, tmp_path):
    policy, pre = _fuse(checkpoints["DDIM"], optional_sensors=["audio"])
    batch = pre(raw_batch(2))
    # One training step so that nothing is at its initial value (the fusion columns included).
    optimizer = torch.optim.SGD(policy.parameters(), lr=0.1)
    loss, info = policy.forward(batch)
    loss.backward()
    optimizer.step()
    assert info["loss_generative"] > 0 and info["loss_contrastive"] > 0
    policy.save_pretrained(tmp_path / "fuse")
    loaded = FusePolicy.from_pretrained(tmp_path / "fuse")
    saved, restored = policy.state_dict(), loaded.state_dict()
    assert saved.keys() == restored.keys()
    for name, tensor in saved.items():
        assert torch.equal(tensor, restored[name]), name
    width = policy.config.fusion_width
    assert torch.count_nonzero(restored[f"model.backbone.dit.{ADALN_WEIGHT.format(0)}"][:, -width:]) > 0
    observation = {k: v for k, v in batch.items() if k not in (ACTION, "action_is_pad")}
    policy.eval()
    actions = []
    for model in (policy, loaded):
        torch.manual_seed(9)
        actions.append(model.predict_action_chunk(observation))
    assert torch.equal(*actions)


def test_a_missing_sensor_or_camera_is_named(checkpoints):
    policy, pre = _fuse(checkpoints["DDIM"])
    batch = pre(raw_batch(2))
    without_touch = {k: v for k, v in batch.items() if k != TACTILE[0]}
    with pytest.raises(KeyError, match=rf"batch lacks '{TACTILE[0]}' \(a required tactile image"):
        policy.forward(without_touch)
    without_camera = {k: v for k, v in batch.items() if k != "observation.images.primary"}
    with pytest.raises(KeyError, match="batch lacks camera 'observation.images.primary'"):
        policy.forward(without_camera)


def test_lerobot_train_on_a_recorded_sim_data_set_then_act(tmp_path):
    from lerobot_fuse.sim.env import FuseSimEnv
    from lerobot_fuse.sim.recorder import PolicyActor, record_dataset

    data = tmp_path / "data"
    record_dataset("tabletop", 1, data, repo_id="sim/tabletop", progress=False, **SIM)
    # The checkpoint's cameras and state size are the recording's, so every DiT weight loads.
    backbone = make_tiny_multi_task_dit(tmp_path / "backbone", cameras=("primary", "wrist"), state_dim=7)
    out = tmp_path / "run"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "USE_TF": "0", "TOKENIZERS_PARALLELISM": "false"}
    command = [
        LEROBOT_TRAIN,
        "--policy.type=fuse",
        "--policy.backbone_type=multi_task_dit",
        f"--policy.backbone_path={backbone}",
        "--dataset.repo_id=sim/tabletop",
        f"--dataset.root={data}",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--steps=3",
        "--batch_size=4",
        "--save_freq=3",
        "--log_freq=1",
        "--num_workers=0",
        "--wandb.enable=false",
        f"--output_dir={out}",
        *cpu_policy_flags(),
    ]
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-4000:]
    for part in ("loss_bc:", "loss_generative:", "loss_contrastive:"):
        assert part in output, output[-4000:]
    assert "mismatch (left random): none" in output, output[-4000:]
    checkpoint = out / "checkpoints" / "last" / "pretrained_model"
    assert PreTrainedConfig.from_pretrained(checkpoint).backbone_type == "multi_task_dit"
    # Acting on a raw simulator observation through the saved processors (and LeRobot's env ones).
    actor = PolicyActor(checkpoint, "tabletop", env_options=SIM)
    env = FuseSimEnv(task="tabletop", **SIM)
    observation, _ = env.reset(seed=3)
    action = actor.act(observation, env.task)
    assert action.shape == (7,) and np.isfinite(action).all()
    assert len(actor.policy._action_queue) == actor.policy.config.n_action_steps - 1
    # The DDIM scheduler clips its sample to [-1, 1], which the min/max normalisation maps to the data range.
    stats = json.loads((data / "meta" / "stats.json").read_text())["action"]
    low, high = np.array(stats["min"]), np.array(stats["max"])
    assert np.all(action >= low - 1e-4) and np.all(action <= high + 1e-4)
    assert np.ptp(action) > 0
