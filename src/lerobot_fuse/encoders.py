"""FuSe's tokenizers for the new sensors: a tactile ViT shared by all DIGIT sensors and an audio ResNet.

Each maps its sensor to a few tokens of the backbone's width, with a learned position embedding per
token (and per tactile sensor), ready to be appended to the backbone's observation tokens.
"""

from __future__ import annotations

import functools
import logging
import math
from pathlib import Path

import timm
import torch
import torch.nn.functional as F  # noqa: N812
import torchaudio
from timm.layers import GroupNormAct, StdConv2d
from timm.models.resnetv2 import ResNetV2
from torch import Tensor, nn

TVL_KEY_PREFIX = "tactile_encoder."


def background_subtract(image: Tensor, background: Tensor | None, size: int) -> Tensor:
    """Resizes a tactile frame and its no-contact background to `size` x `size`, then subtracts.

    Resizing comes first so the two are interpolated identically: without contact the result is exactly 0.

    Args:
        image: (B, 3, H, W) float frames in [0, 1].
        background: (B, 3, H, W) float no-contact frames in [0, 1], or None to skip subtraction.
        size: Output side.

    Returns:
        (B, 3, size, size) difference image.
    """

    def resize(x: Tensor) -> Tensor:
        if x.shape[-2:] == (size, size):
            return x
        return F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)

    image = resize(image)
    return image if background is None else image - resize(background)


class LogMelSpectrogram(nn.Module):
    """Waveform window -> log-mel spectrogram rescaled to [-1, 1], with the released code's parameters.

    Power spectrogram, decibels relative to the window's loudest bin (floored 80 dB below it), then
    mapped linearly from [-80, 0] dB to [-1, 1]. A silent window maps to -1 everywhere.
    """

    def __init__(self, sample_rate: int, n_fft: int, hop_length: int, n_mels: int, frames: int):
        super().__init__()
        self.frames = frames
        self.mel = torchaudio.transforms.MelSpectrogram(
            sample_rate=sample_rate, n_fft=n_fft, hop_length=hop_length, n_mels=n_mels, power=2.0
        )

    def forward(self, waveform: Tensor) -> Tensor:
        """(B, N) float waveform -> (B, n_mels, frames)."""
        power = self.mel(waveform.float())
        reference = power.amax(dim=(-2, -1), keepdim=True).clamp_min(1e-10)
        decibels = 10.0 * torch.log10(power.clamp_min(1e-10) / reference)
        decibels = torch.where(reference > 1e-10, decibels, torch.full_like(decibels, -80.0))
        mel = decibels.clamp_min(-80.0) / 40.0 + 1.0
        if mel.shape[-1] >= self.frames:
            return mel[..., -self.frames :]
        return F.pad(mel, (self.frames - mel.shape[-1], 0), value=-1.0)


def load_tvl_weights(model: nn.Module, checkpoint: str) -> tuple[list[str], list[str]]:
    """Loads TVL tactile-encoder weights into a timm ViT.

    Accepts TVL's layout (``{"model": state_dict}`` with keys under ``tactile_encoder.``, a ``logit_scale``
    beside them) and a bare timm state dict. `checkpoint` is a local file or ``repo_id/filename`` on the Hub.

    Returns:
        The missing and unexpected keys, which are also logged.
    """
    path = Path(checkpoint)
    if not path.is_file():
        from huggingface_hub import hf_hub_download

        repo_id, _, filename = checkpoint.rpartition("/")
        if not repo_id:
            raise FileNotFoundError(
                f"tactile_checkpoint: no file '{checkpoint}' and not a 'repo_id/filename'"
            )
        path = Path(hf_hub_download(repo_id=repo_id, filename=filename))
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        raw = load_file(str(path))
    else:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    state = raw.get("model", raw) if isinstance(raw, dict) else raw
    if any(k.startswith(TVL_KEY_PREFIX) for k in state):
        state = {k.removeprefix(TVL_KEY_PREFIX): v for k, v in state.items() if k.startswith(TVL_KEY_PREFIX)}
    result = model.load_state_dict(state, strict=False)
    logging.info(
        "Tactile encoder: loaded %d tensors from %s; missing %s; unexpected %s",
        len(state) - len(result.unexpected_keys),
        path,
        result.missing_keys or "none",
        result.unexpected_keys or "none",
    )
    return list(result.missing_keys), list(result.unexpected_keys)


class TactileEncoder(nn.Module):
    """One ViT shared by every tactile sensor; `tokens_per_sensor` tokens per sensor.

    The ViT is timm's, built as TVL builds it (``global_pool="avg"``) so TVL checkpoints load key for key.
    With one token per sensor the patch tokens are mean-pooled (and the ViT's own fc_norm applied), then
    LayerNorm and a linear map to the backbone width. With more, that many learned queries cross-attend to the patch tokens instead.
    """

    def __init__(
        self,
        out_dim: int,
        num_sensors: int,
        model_name: str = "vit_small_patch16_224",
        image_size: int = 224,
        tokens_per_sensor: int = 1,
        width: int | None = None,
        depth: int | None = None,
        checkpoint: str | None = None,
        freeze: bool = False,
    ):
        super().__init__()
        overrides = {k: v for k, v in {"embed_dim": width, "depth": depth}.items() if v is not None}
        if width is not None:
            overrides["num_heads"] = max(1, width // 64)
        self.vit = timm.create_model(
            model_name, pretrained=False, num_classes=0, global_pool="avg", img_size=image_size, **overrides
        )
        if checkpoint:
            load_tvl_weights(self.vit, checkpoint)
        if freeze:
            self.vit.requires_grad_(False)
        width = self.vit.num_features
        self.tokens_per_sensor = tokens_per_sensor
        if tokens_per_sensor > 1:
            self.queries = nn.Parameter(torch.randn(1, tokens_per_sensor, width) * 0.02)
            self.readout = nn.MultiheadAttention(width, max(1, width // 64), batch_first=True)
        self.norm = nn.LayerNorm(width)
        self.proj = nn.Linear(width, out_dim)
        self.pos_embedding = nn.Parameter(torch.randn(1, num_sensors * tokens_per_sensor, out_dim) * 0.02)

    @property
    def num_tokens(self) -> int:
        return self.pos_embedding.shape[1]

    def forward(self, images: Tensor) -> Tensor:
        """(B, S, 3, H, W) background-subtracted, normalised frames -> (B, S * tokens_per_sensor, out_dim)."""
        batch, sensors = images.shape[:2]
        features = self.vit.forward_features(images.flatten(0, 1))
        if self.tokens_per_sensor == 1:
            # timm's "avg" head: mean over patch tokens, then the fc_norm TVL's checkpoints carry.
            pooled = self.vit.forward_head(features, pre_logits=True)[:, None]
        else:
            patches = features[:, self.vit.num_prefix_tokens :]
            queries = self.queries.expand(patches.shape[0], -1, -1)
            pooled, _ = self.readout(queries, patches, patches, need_weights=False)
        tokens = self.proj(self.norm(pooled)).reshape(batch, sensors * self.tokens_per_sensor, -1)
        return tokens + self.pos_embedding


class AudioEncoder(nn.Module):
    """ResNet v2 (weight-standardised convolutions + GroupNorm) over a log-mel spectrogram.

    The default stages (2, 2, 2, 2) are ResNet-26; the final feature map is pooled to a square grid of
    `num_tokens` cells, each a token projected to the backbone width.
    """

    def __init__(
        self,
        out_dim: int,
        num_tokens: int = 16,
        layers: tuple[int, ...] = (2, 2, 2, 2),
        channels: tuple[int, ...] = (256, 512, 1024, 2048),
        groups: int = 32,
    ):
        super().__init__()
        self.resnet = ResNetV2(
            layers=list(layers),
            channels=tuple(channels),
            num_classes=0,
            in_chans=1,
            stem_chs=min(64, channels[0]),
            conv_layer=StdConv2d,
            norm_layer=functools.partial(GroupNormAct, num_groups=groups),
        )
        self.grid = math.isqrt(num_tokens)
        self.proj = nn.Linear(self.resnet.num_features, out_dim)
        self.pos_embedding = nn.Parameter(torch.randn(1, num_tokens, out_dim) * 0.02)

    @property
    def num_tokens(self) -> int:
        return self.pos_embedding.shape[1]

    def forward(self, mel: Tensor) -> Tensor:
        """(B, n_mels, frames) spectrogram in [-1, 1] -> (B, num_tokens, out_dim)."""
        features = self.resnet.forward_features(mel.unsqueeze(1))
        features = F.adaptive_avg_pool2d(features, self.grid)
        return self.proj(features.flatten(2).transpose(1, 2)) + self.pos_embedding
