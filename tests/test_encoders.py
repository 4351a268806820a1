"""Sensor encoders: shapes, gradients, background subtraction, spectrograms, TVL weight loading."""

import math

import pytest
import timm
import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.processor import TransitionKey

from lerobot_fuse.encoders import (
    AudioEncoder,
    LogMelSpectrogram,
    TactileEncoder,
    background_subtract,
    load_tvl_weights,
)
from lerobot_fuse.policy.processor_fuse import FuseTactileProcessorStep


def tiny_tactile(**kwargs) -> TactileEncoder:
    defaults = dict(
        out_dim=24, num_sensors=2, model_name="vit_tiny_patch16_224", image_size=32, width=32, depth=1
    )
    return TactileEncoder(**{**defaults, **kwargs})


@pytest.mark.parametrize("tokens_per_sensor", [1, 3])
def test_tactile_encoder_shapes_and_gradients(tokens_per_sensor):
    encoder = tiny_tactile(tokens_per_sensor=tokens_per_sensor)
    images = torch.randn(5, 2, 3, 32, 32)
    tokens = encoder(images)
    assert tokens.shape == (5, 2 * tokens_per_sensor, 24)
    tokens.square().sum().backward()
    assert encoder.vit.patch_embed.proj.weight.grad.abs().sum() > 0
    assert encoder.proj.weight.grad.abs().sum() > 0
    assert encoder.pos_embedding.grad.abs().sum() > 0


def test_tactile_encoder_is_shared_across_sensors():
    encoder = tiny_tactile().eval()
    image = torch.randn(1, 1, 3, 32, 32)
    both = encoder(torch.cat([image, image], dim=1))
    # Same image on both sensors: the tokens differ only by each sensor's position embedding.
    torch.testing.assert_close(
        both[:, 0] - encoder.pos_embedding[:, 0], both[:, 1] - encoder.pos_embedding[:, 1]
    )


def test_audio_encoder_shapes_and_gradients():
    encoder = AudioEncoder(out_dim=24, num_tokens=4, layers=(1, 1, 1, 1), channels=(16, 16, 32, 32), groups=4)
    tokens = encoder(torch.randn(3, 32, 32))
    assert tokens.shape == (3, 4, 24)
    tokens.square().sum().backward()
    assert encoder.resnet.stem.conv.weight.grad.abs().sum() > 0
    assert encoder.proj.weight.grad.abs().sum() > 0


def test_default_audio_encoder_is_resnet26_with_16_tokens():
    encoder = AudioEncoder(out_dim=8)
    blocks = sum(len(stage.blocks) for stage in encoder.resnet.stages)
    assert blocks == 8  # 8 bottlenecks x 3 convs + stem + head = 26 layers
    assert encoder.resnet.num_features == 2048
    assert encoder(torch.randn(1, 128, 128)).shape == (1, 16, 8)


def test_background_subtraction_is_exact():
    image = torch.rand(2, 3, 24, 24)
    background = torch.rand(2, 3, 24, 24)
    assert torch.equal(background_subtract(background.clone(), background, 32), torch.zeros(2, 3, 32, 32))
    resize = lambda x: F.interpolate(x, size=(32, 32), mode="bilinear", align_corners=False, antialias=True)  # noqa: E731
    assert torch.equal(background_subtract(image, background, 32), resize(image) - resize(background))


def test_tactile_processor_step_normalises_the_difference():
    step = FuseTactileProcessorStep(
        tactile_keys=["t"], background_keys=["t_bg"], size=24, mean=(0.1, 0.2, 0.3), std=(0.5, 0.25, 2.0)
    )
    image, background = torch.rand(2, 3, 24, 24), torch.rand(2, 3, 24, 24)
    out = step({TransitionKey.OBSERVATION: {"t": image, "t_bg": background}})[TransitionKey.OBSERVATION]["t"]
    mean = torch.tensor([0.1, 0.2, 0.3]).view(1, 3, 1, 1)
    std = torch.tensor([0.5, 0.25, 2.0]).view(1, 3, 1, 1)
    torch.testing.assert_close(out, (image - background - mean) / std)


def test_tactile_processor_reports_missing_background():
    step = FuseTactileProcessorStep(tactile_keys=["t"], background_keys=["t_bg"], size=24)
    with pytest.raises(KeyError, match="'t_bg'"):
        step({TransitionKey.OBSERVATION: {"t": torch.rand(1, 3, 24, 24)}})


def test_log_mel_spectrogram_places_a_tone_and_silence():
    sample_rate = 8000
    mel = LogMelSpectrogram(sample_rate, n_fft=512, hop_length=sample_rate // 63, n_mels=64, frames=64)
    t = torch.arange(sample_rate) / sample_rate
    low = torch.sin(2 * math.pi * 300 * t)
    high = torch.sin(2 * math.pi * 3000 * t)
    out = mel(torch.stack([low, high, torch.zeros(sample_rate)]))
    assert out.shape == (3, 64, 64)
    assert out.min() >= -1 and out.max() <= 1
    peak = out.mean(dim=-1).argmax(dim=-1)
    assert peak[0] < peak[1]
    assert torch.equal(out[2], torch.full((64, 64), -1.0))


def test_default_spectrogram_parameters_give_128_by_128_at_44k():
    mel = LogMelSpectrogram(44_100, n_fft=2048, hop_length=44_100 // 127, n_mels=128, frames=128)
    assert mel.mel.spectrogram.hop_length == 347
    assert mel(torch.randn(1, 44_100)).shape == (1, 128, 128)


@pytest.mark.parametrize("layout", ["tvl", "bare"])
def test_tvl_checkpoint_layouts_load(tmp_path, layout):
    source = timm.create_model(
        "vit_tiny_patch16_224", num_classes=768, global_pool="avg", img_size=32, depth=1
    )
    state = source.state_dict()
    if layout == "tvl":
        payload = {
            "model": {**{f"tactile_encoder.{k}": v for k, v in state.items()}, "logit_scale": torch.ones(())}
        }
    else:
        payload = state
    path = tmp_path / "tvl.pth"
    torch.save(payload, path)
    encoder = tiny_tactile(width=None, depth=1)
    missing, unexpected = load_tvl_weights(encoder.vit, str(path))
    assert missing == []
    assert set(unexpected) == {"head.weight", "head.bias"}
    torch.testing.assert_close(encoder.vit.patch_embed.proj.weight, source.patch_embed.proj.weight)
    # Through the constructor, the same file gives the same weights.
    again = tiny_tactile(width=None, depth=1, checkpoint=str(path))
    torch.testing.assert_close(again.vit.blocks[0].attn.qkv.weight, source.blocks[0].attn.qkv.weight)


def test_tvl_checkpoint_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="tactile_checkpoint"):
        load_tvl_weights(tiny_tactile().vit, "no_such_file.pth")
