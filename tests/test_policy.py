"""FusePolicy end to end in Python: training lowers every loss, checkpoints round-trip, bad input is clear."""

import pytest
import torch
from fuse_fixtures import BACKBONE_TYPES, CAMERA, TACTILE, TASKS, VALID, WAVEFORM, raw_batch

from lerobot_fuse.language import COMMAND_ORDER
from lerobot_fuse.policy.modeling_fuse import FusePolicy


def _fixed(batch_size: int, chunk: int = 4):
    generator = torch.Generator().manual_seed(7)
    return torch.randn(batch_size, chunk, 7, generator=generator), torch.rand(batch_size, generator=generator)


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_loss_has_three_reported_parts_that_add_up(make_policy, table_path):
    policy, pre, _ = make_policy(language_table_path=table_path, beta=0.5, lambda_=2.0)
    loss, info = policy.forward(pre(raw_batch(3)))
    expected = info["loss_bc"] + 0.5 * info["loss_generative"] + 2.0 * info["loss_contrastive"]
    assert abs(loss.item() - expected) < 1e-4
    assert min(info["loss_bc"], info["loss_generative"], info["loss_contrastive"]) > 0


def test_thirty_steps_on_one_batch_lower_each_loss(make_policy, table_path):
    policy, pre, _ = make_policy(language_table_path=table_path)
    batch = pre(raw_batch(4))
    noise, time = _fixed(4)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=2e-3)
    policy.train()
    _, first = policy.forward(batch, noise=noise, time=time)
    for _ in range(30):
        optimizer.zero_grad()
        loss, _ = policy.forward(batch, noise=noise, time=time)
        loss.backward()
        optimizer.step()
    _, last = policy.forward(batch, noise=noise, time=time)
    for part in ("loss_bc", "loss_generative", "loss_contrastive"):
        assert last[part] < 0.8 * first[part], (part, first[part], last[part])


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_describe_reproduces_memorised_descriptions(make_policy, table_path):
    tasks = ["Grab the silver keys.", "Grab the yellow block."]
    policy, pre, _ = make_policy(language_table_path=table_path, lambda_=0.0, sample_instructions=False)
    batch = pre(raw_batch(2, tasks=tasks))
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)
    policy.train()
    for _ in range(120):
        optimizer.zero_grad()
        loss, info = policy.forward(batch)
        loss.backward()
        optimizer.step()
    observation = {k: v for k, v in batch.items() if k != "action"}
    tactile = COMMAND_ORDER.index("tactile")
    assert policy.describe(observation, sensors=("tactile",)) == [TASKS[t][tactile] for t in tasks]
    both = COMMAND_ORDER.index("visual,tactile")
    assert policy.describe(observation, sensors=("visual", "tactile")) == [TASKS[t][both] for t in tasks]


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_save_load_round_trip_gives_same_loss_and_actions(make_policy, table_path, tmp_path):
    policy, pre, _ = make_policy(language_table_path=table_path)
    policy.eval()
    batch = pre(raw_batch(2))
    noise, time = _fixed(2)
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = FusePolicy.from_pretrained(tmp_path / "ckpt").eval()
    with torch.no_grad():
        loss_a, _ = policy.forward(batch, noise=noise, time=time)
        loss_b, _ = loaded.forward(batch, noise=noise, time=time)
    assert torch.equal(loss_a, loss_b)
    observation = {k: v for k, v in batch.items() if k != "action"}
    assert torch.equal(
        policy.predict_action_chunk(observation, noise=noise),
        loaded.predict_action_chunk(observation, noise=noise),
    )
    assert loaded.config.sensor_features.keys() == policy.config.sensor_features.keys()


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_backbone_weights_are_loaded_and_new_modules_are_reported(
    make_policy, backbone_type, tiny_backbones, caplog
):
    from safetensors.torch import load_file

    with caplog.at_level("INFO"):
        policy, _, _ = make_policy()
    saved = load_file(str(tiny_backbones(backbone_type) / "model.safetensors"))
    backbone = policy.model.backbone
    # The action output layer, under LeRobot's own module's key (the checkpoint's without its prefix).
    name = (
        "noise_predictor.output_proj.weight"
        if backbone_type == "multi_task_dit"
        else "action_out_proj.weight"
    )
    key = backbone.checkpoint_prefix + name
    module = getattr(backbone, backbone.module_name)  # LeRobot's own module, keys as in the checkpoint
    assert torch.equal(module.state_dict()[name], saved[key])
    assert len(policy.backbone_load_report["loaded"]) == len(saved)
    message = next(r.message for r in caplog.records if "backbone tensors loaded" in r.message)
    new_modules = message.split("new modules (random init): ")[1]
    # multi_task_dit's adapter owns new modules beside LeRobot's (docs/backbones.md).
    fusion = {
        f"backbone.{m}"
        for m in ("camera_projections", "language_projection", "state_projection", "text_projection")
    } | {"backbone.fusion", "backbone.pooling"}
    assert set(new_modules.split(", ")) == {
        "tactile_encoder",
        "audio_encoder",
        "readouts",
        "contrastive",
        "decoder",
    } | (fusion if backbone_type == "multi_task_dit" else set())
    scratch, _, _ = make_policy(seed=1, load_backbone_weights=False)
    module = getattr(scratch.model.backbone, scratch.model.backbone.module_name)
    assert not torch.equal(module.state_dict()[name], saved[key])


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_required_sensor_missing_is_named(make_policy, table_path):
    policy, pre, _ = make_policy(language_table_path=table_path)
    batch = pre(raw_batch(2))
    batch.pop(TACTILE[1])
    with pytest.raises(KeyError, match="observation.tactile.right"):
        policy.forward(batch)


@pytest.mark.parametrize("backbone_type", BACKBONE_TYPES)
def test_optional_sensor_missing_is_masked(make_policy, table_path):
    policy, pre, _ = make_policy(language_table_path=table_path, optional_sensors=["audio"])
    raw = raw_batch(2)
    raw.pop(WAVEFORM)
    raw.pop(VALID)
    loss, _ = policy.forward(pre(raw))
    assert torch.isfinite(loss)


def test_wrong_shape_names_key_expected_and_found(make_policy, table_path):
    policy, pre, _ = make_policy(language_table_path=table_path)
    batch = pre(raw_batch(2))
    batch["observation.audio.mel"] = batch["observation.audio.mel"][:, :10]
    with pytest.raises(
        ValueError, match=r"'observation.audio.mel': expected shape \(B, 32, 32\), found \(2, 10, 32\)"
    ):
        policy.forward(batch)


def test_features_are_routed_by_key(make_policy):
    policy, _, _ = make_policy()
    config = policy.config
    assert set(config.input_features) == {CAMERA, "observation.state"}
    assert set(config.sensor_features) >= {*TACTILE, WAVEFORM, VALID}
    assert policy.model.backbone.camera_keys == [CAMERA]


def test_tactile_frames_are_never_cameras(make_policy):
    # With touch switched off, the tactile images are ignored, not shown to the VLM as cameras.
    policy, _, _ = make_policy(tactile_keys=[])
    assert policy.model.backbone.camera_keys == [CAMERA]
    assert policy.model.tactile_encoder is None and policy.model.audio_encoder is not None


def test_sample_rate_is_adopted_from_the_data_set(backbone_dir):
    from fuse_fixtures import tiny_config

    config = tiny_config(backbone_dir, audio_sample_rate=44_100)
    config.set_dataset_feature_metadata({WAVEFORM: {"dtype": "float32", "info": {"sample_rate": 8000}}})
    assert config.audio_sample_rate == 8000
    config.set_dataset_feature_metadata({WAVEFORM: {"dtype": "float32"}})  # no info: unchanged
    assert config.audio_sample_rate == 8000


def test_processor_factory_reads_the_language_table_from_the_dataset_meta(backbone_dir, dataset_root):
    # The public route: LeRobot's factory passes `dataset_meta` to a processor factory that declares it.
    from fuse_fixtures import language_table, tiny_config
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_fuse.policy.processor_fuse import FuseLanguageProcessorStep

    meta = LeRobotDatasetMetadata("local/fuse_tiny", root=dataset_root)
    config = tiny_config(backbone_dir)
    pre, _ = make_pre_post_processors(config, dataset_stats=meta.stats, dataset_meta=meta)
    (step,) = [s for s in pre.steps if isinstance(s, FuseLanguageProcessorStep)]
    assert step.get_config()["language_table"] == language_table().to_dict()
    bare, _ = make_pre_post_processors(tiny_config(backbone_dir), dataset_stats=meta.stats)
    (step,) = [s for s in bare.steps if isinstance(s, FuseLanguageProcessorStep)]
    assert step.get_config()["language_table"] == {}
