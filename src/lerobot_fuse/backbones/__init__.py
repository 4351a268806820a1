"""Backbone adapters: what FuSe needs of a pretrained policy, one file per backbone family.

`BACKBONES` is the registry: one `BackboneSpec` per ``--policy.backbone_type``. Its plain fields are what
`FuseConfig` needs before any model exists (normalisation defaults, default checkpoint, token budget); the
adapter class (imported on first use) supplies the rest: the LeRobot module and checkpoint prefix of the
weights (`Backbone.module_name`, `Backbone.checkpoint_prefix`), the tokenizer and processor steps
(`processor_steps`), where new tokens enter the prefix (`Backbone.prefix`) and the attention rule of the
action part (the block starts it hands to `attention.with_action_suffix`). Adding a backbone is one
adapter file and one entry here.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode

from lerobot_fuse.backbones.base import Backbone, Observation

__all__ = ["BACKBONES", "Backbone", "BackboneSpec", "Observation", "backbone_spec", "make_backbone"]


def _modes(state: NormalizationMode, action: NormalizationMode) -> dict[str, NormalizationMode]:
    return {"VISUAL": NormalizationMode.IDENTITY, "STATE": state, "ACTION": action}


@dataclass(frozen=True)
class BackboneSpec:
    """One registered backbone.

    Attributes:
        name: The ``backbone_type`` value.
        adapter: ``module:Class`` of its `Backbone` adapter.
        policy_type: LeRobot policy type of its checkpoints (``config.json``'s ``type``).
        default_path: Hub id of the published checkpoint (FuSe's default ``backbone_path``); None where
            there is none (multi_task_dit: ``backbone_path`` must then be given).
        normalization_mapping: Normalisation of state and action that the backbone was trained with.
        tokenizer_max_length: Token budget of the action instruction (pi05 also writes the state there).
    """

    name: str
    adapter: str
    policy_type: str
    default_path: str | None
    normalization_mapping: dict[str, NormalizationMode] = field(hash=False)
    tokenizer_max_length: int = 48

    def adapter_class(self) -> type[Backbone]:
        module, name = self.adapter.split(":")
        return getattr(importlib.import_module(module), name)


BACKBONES: dict[str, BackboneSpec] = {
    spec.name: spec
    for spec in (
        BackboneSpec(
            name="smolvla",
            adapter="lerobot_fuse.backbones.smolvla:SmolVLABackbone",
            policy_type="smolvla",
            default_path="lerobot/smolvla_base",
            normalization_mapping=_modes(NormalizationMode.MEAN_STD, NormalizationMode.MEAN_STD),
        ),
        BackboneSpec(
            name="pi0",
            adapter="lerobot_fuse.backbones.pi0:PI0Backbone",
            policy_type="pi0",
            default_path="lerobot/pi0_base",
            normalization_mapping=_modes(NormalizationMode.MEAN_STD, NormalizationMode.MEAN_STD),
        ),
        BackboneSpec(
            name="pi05",
            adapter="lerobot_fuse.backbones.pi05:PI05Backbone",
            policy_type="pi05",
            default_path="lerobot/pi05_base",
            normalization_mapping=_modes(NormalizationMode.QUANTILES, NormalizationMode.QUANTILES),
            tokenizer_max_length=200,
        ),
        # LeRobot's own normalisation of this policy (cameras by the data set's mean/std, state and
        # action to [-1, 1]); its CLIP tokenizer step pads to 77 tokens. LeRobot publishes no base
        # checkpoint of it.
        BackboneSpec(
            name="multi_task_dit",
            adapter="lerobot_fuse.backbones.multi_task_dit:MultiTaskDiTBackbone",
            policy_type="multi_task_dit",
            default_path=None,
            normalization_mapping={
                "VISUAL": NormalizationMode.MEAN_STD,
                "STATE": NormalizationMode.MIN_MAX,
                "ACTION": NormalizationMode.MIN_MAX,
            },
            tokenizer_max_length=77,
        ),
    )
}


def backbone_spec(backbone_type: str) -> BackboneSpec:
    """The registry entry of `backbone_type`, or a clear error listing the known ones."""
    if backbone_type not in BACKBONES:
        raise ValueError(f"backbone_type: expected one of {sorted(BACKBONES)}, found {backbone_type!r}")
    return BACKBONES[backbone_type]


def make_backbone(config) -> Backbone:
    """Builds the adapter named by `config.backbone_type` (random weights; see `load_pretrained_weights`)."""
    return backbone_spec(config.backbone_type).adapter_class()(config)
