"""Backbone adapters: what FuSe needs of a pretrained policy, one file per backbone family."""

from __future__ import annotations

from lerobot_fuse.backbones.base import Backbone


def make_backbone(config) -> Backbone:
    """Builds the adapter named by `config.backbone_type`."""
    if config.backbone_type == "smolvla":
        from lerobot_fuse.backbones.smolvla import SmolVLABackbone

        return SmolVLABackbone(config)
    raise ValueError(f"backbone_type: expected one of ['smolvla'], found {config.backbone_type!r}")


def tokenizer_name(config) -> str:
    """Name or directory of the backbone's tokenizer, for the preprocessor (no model is built)."""
    if config.backbone_type == "smolvla":
        from lerobot_fuse.backbones.smolvla import load_smolvla_config

        return load_smolvla_config(config.backbone_path, config)[0].vlm_model_name
    raise ValueError(f"backbone_type: expected one of ['smolvla'], found {config.backbone_type!r}")
