"""The backbone registry, and per backbone: FuSe with no new sensors and no auxiliary losses is the bare policy.

The equivalence test is what catches an adapter drifting from LeRobot's own forward pass and sampling: the
bare policy is built by LeRobot's `from_pretrained` from the same checkpoint, fed the same preprocessed
batch, the same flow-matching noise and time (loss) and the same seed (actions).
"""

import pytest
import torch
from fuse_fixtures import BACKBONE_TYPES, TACTILE, VALID, WAVEFORM, raw_batch
from lerobot.utils.constants import ACTION, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

from lerobot_fuse.backbones import BACKBONES, backbone_spec


def test_registry_lists_every_backbone_with_its_defaults():
    assert set(BACKBONES) == set(BACKBONE_TYPES)
    assert backbone_spec("pi05").normalization_mapping["STATE"].value == "QUANTILES"
    with pytest.raises(
        ValueError, match=r"backbone_type: expected one of \['multi_task_dit', 'pi0', 'pi05', 'smolvla'\]"
    ):
        backbone_spec("octo")


def test_config_takes_the_backbones_defaults(backbone_dir):
    from fuse_fixtures import tiny_config

    config = tiny_config(backbone_dir, backbone_type="pi05", backbone_path=None)
    assert config.backbone_path == "lerobot/pi05_base"
    assert config.normalization_mapping["ACTION"].value == "QUANTILES"
    assert config.tokenizer_max_length == 200
    assert tiny_config(backbone_dir).normalization_mapping["STATE"].value == "MEAN_STD"


def _without_new_sensors(batch: dict) -> dict:
    drop = {*TACTILE, *(f"{k}_background" for k in TACTILE), WAVEFORM, VALID}
    return {k: v for k, v in batch.items() if k not in drop}


def _bare_loss(bare, backbone_type: str, batch: dict, noise, time):
    if backbone_type == "smolvla":
        return bare.forward(batch, noise=noise, time=time)[0]
    # LeRobot's pi0/pi05 `forward` draws its own noise and time; its core takes them as arguments.
    images, image_masks = bare._preprocess_images(batch)
    tokens, masks = batch[OBS_LANGUAGE_TOKENS], batch[OBS_LANGUAGE_ATTENTION_MASK]
    actions = bare.prepare_action(batch)
    if backbone_type == "pi0":
        losses = bare.model.forward(
            images, image_masks, tokens, masks, bare.prepare_state(batch), actions, noise, time
        )
    else:
        losses = bare.model.forward(images, image_masks, tokens, masks, actions, noise, time)
    return losses[:, :, : batch[ACTION].shape[-1]].mean()


# multi_task_dit's bare policy draws its own noise and time (no flow-matching core to hand them to): its
# equivalence test, under a shared seed, is in test_backbone_multi_task_dit.py.
@pytest.mark.parametrize("backbone_type", [b for b in BACKBONE_TYPES if b != "multi_task_dit"])
def test_fuse_without_new_sensors_is_the_bare_backbone(backbone_type, make_policy, tiny_backbones):
    policy, pre, _ = make_policy(
        beta=0.0, lambda_=0.0, optional_sensors=["tactile", "audio"], sample_instructions=False
    )
    policy.eval()
    spec = backbone_spec(backbone_type)
    bare = spec.adapter_class().load_bare_policy(tiny_backbones(backbone_type), device="cpu").eval()
    batch = pre(_without_new_sensors(raw_batch(3)))
    width = bare.config.max_action_dim
    generator = torch.Generator().manual_seed(5)
    noise = torch.randn(3, policy.config.chunk_size, width, generator=generator)
    time = torch.rand(3, generator=generator) * 0.9 + 0.05
    with torch.no_grad():
        fuse_loss, info = policy.forward(batch, noise=noise, time=time)
        bare_loss = _bare_loss(bare, backbone_type, batch, noise, time)
    assert info["loss_generative"] == info["loss_contrastive"] == 0.0
    # Masked sensor tokens add exact zeros to each softmax, but change the summation length: equal to
    # float32 rounding, not bit for bit.
    torch.testing.assert_close(fuse_loss, bare_loss, rtol=1e-5, atol=1e-6)
    observation = {k: v for k, v in batch.items() if k not in (ACTION, "action_is_pad")}
    torch.manual_seed(11)
    fuse_actions = policy.predict_action_chunk(observation)
    torch.manual_seed(11)
    bare_actions = bare.predict_action_chunk(dict(observation))
    assert fuse_actions.shape == bare_actions.shape == (3, policy.config.chunk_size, 7)
    torch.testing.assert_close(fuse_actions, bare_actions, rtol=1e-5, atol=1e-5)
    # The check has teeth: another seed gives other actions.
    torch.manual_seed(12)
    assert not torch.allclose(policy.predict_action_chunk(observation), fuse_actions)
