"""Loading a pi0/pi05 backbone checkpoint: FuSe's core holds the checkpoint's tensors, in either key layout.

LeRobot-format checkpoints (``lerobot/pi0_base``: keys under ``model.``) and openpi's PyTorch layout (no
prefix, the tied token embeddings stored only as the LM head, pi0's time MLP under pi05's name) both go
through LeRobot's own remapping (`PI0Policy._fix_pytorch_state_dict_keys`); the loaded weights are
compared with the file's tensors and with what LeRobot's own `from_pretrained` loads from the same file.
"""

import shutil

import pytest
import torch
from fuse_fixtures import tiny_config
from safetensors.torch import load_file, save_file

from lerobot_fuse.backbones import backbone_spec
from lerobot_fuse.policy.modeling_fuse import FusePolicy

EMBED = "model.paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight"
LM_HEAD = "model.paligemma_with_expert.paligemma.lm_head.weight"
# One tensor of each part: PaliGemma's text layers, SigLIP, the action expert, the action projections.
NAMED = [
    "model.paligemma_with_expert.paligemma.model.language_model.layers.0.self_attn.q_proj.weight",
    "model.paligemma_with_expert.paligemma.model.vision_tower.vision_model.embeddings.patch_embedding.weight",
    "model.paligemma_with_expert.gemma_expert.model.layers.1.mlp.down_proj.weight",
    "model.action_in_proj.weight",
    "model.action_out_proj.bias",
]
# Each family's time-MLP prefix, and the other family's (which openpi-converted checkpoints may use).
TIME_MLP = {"pi0": "action_time_mlp_", "pi05": "time_mlp_"}
OTHER_TIME_MLP = {"pi0": "time_mlp_", "pi05": "action_time_mlp_"}


def _fuse(directory, backbone_type: str) -> FusePolicy:
    torch.manual_seed(1)  # any seed: the loaded tensors must not depend on it
    return FusePolicy(tiny_config(directory, backbone_type=backbone_type))


def _copy_without_weights(source, target):
    target.mkdir(parents=True)
    for item in source.iterdir():
        if item.name != "model.safetensors":
            (shutil.copytree if item.is_dir() else shutil.copy)(item, target / item.name)
    return target


def _assert_core_holds(policy: FusePolicy, expected: dict[str, torch.Tensor]) -> None:
    core = policy.model.backbone.core.state_dict()
    for key, value in expected.items():
        assert torch.equal(core[key.removeprefix("model.")], value), key


@pytest.mark.parametrize("backbone_type", ["pi0", "pi05"])
def test_a_lerobot_format_checkpoint_loads_its_own_tensors(backbone_type, tiny_backbones, tmp_path):
    source = tiny_backbones(backbone_type)
    checkpoint = load_file(str(source / "model.safetensors"))
    assert set(NAMED) | {f"model.{TIME_MLP[backbone_type]}in.weight", EMBED, LM_HEAD} <= set(checkpoint)
    directory = shutil.copytree(source, tmp_path / f"lerobot_{backbone_type}")
    policy = _fuse(directory, backbone_type)
    _assert_core_holds(policy, checkpoint)
    report = policy.backbone_load_report
    assert report["missing"] == [] and report["unexpected"] == [] and report["mismatched"] == []
    assert {f"core.{k.removeprefix('model.')}" for k in NAMED} <= set(report["loaded"])
    # The comparison has teeth: without loading, the same seed gives other tensors.
    torch.manual_seed(1)
    fresh = FusePolicy(tiny_config(directory, backbone_type=backbone_type, load_backbone_weights=False))
    fresh_core = fresh.model.backbone.core.state_dict()
    assert not any(torch.equal(fresh_core[k.removeprefix("model.")], checkpoint[k]) for k in NAMED)


@pytest.mark.parametrize("backbone_type", ["pi0", "pi05"])
def test_an_openpi_layout_checkpoint_loads_as_lerobot_loads_it(backbone_type, tiny_backbones, tmp_path):
    source = tiny_backbones(backbone_type)
    checkpoint = load_file(str(source / "model.safetensors"))
    # openpi's layout: no "model." prefix, tied embeddings saved once (as the LM head), and the time MLP
    # under the other family's name (LeRobot's remapping accepts both).
    openpi = {}
    for key, value in checkpoint.items():
        if key == EMBED:
            continue
        name = key.removeprefix("model.")
        if name.startswith(TIME_MLP[backbone_type]):
            name = OTHER_TIME_MLP[backbone_type] + name.removeprefix(TIME_MLP[backbone_type])
        openpi[name] = value
    assert f"{OTHER_TIME_MLP[backbone_type]}out.bias" in openpi
    assert not any(k.startswith("model.") for k in openpi)
    directory = _copy_without_weights(source, tmp_path / f"openpi_{backbone_type}")
    save_file(openpi, str(directory / "model.safetensors"))

    policy = _fuse(directory, backbone_type)
    _assert_core_holds(
        policy, {**{k: v for k, v in checkpoint.items() if k != EMBED}, EMBED: checkpoint[LM_HEAD]}
    )
    assert policy.backbone_load_report["missing"] == [] and policy.backbone_load_report["unexpected"] == []
    bare = backbone_spec(backbone_type).adapter_class().load_bare_policy(directory, device="cpu")
    _assert_core_holds(policy, {f"model.{k}": v for k, v in bare.model.state_dict().items()})
