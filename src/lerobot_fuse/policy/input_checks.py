"""Refuses observations the policy must not act on: non-finite values, a microphone flag outside {0, 1}.

A NaN in one input spreads through attention to every action of the chunk, and a robot would execute
it. `FuseInputCheckProcessorStep` runs in the preprocessor right after the batch dimension is added,
before anything mixes keys (background subtraction, normalisation), so the error names the key that
holds the bad value: a NaN in a tactile background is reported under the background's key, not under
the live frame's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ProcessorStep, ProcessorStepRegistry, TransitionKey
from torch import Tensor


class InvalidInputError(ValueError):
    """An observation value the policy refuses to act on."""


def _describe_bad(x: Tensor, bad: Tensor) -> str:
    first = tuple(int(i) for i in torch.nonzero(bad)[0].tolist())
    nan, inf = int(torch.isnan(x).sum()), int(torch.isinf(x).sum())
    return f"{nan} NaN and {inf} inf among {x.numel()} values (first at index {first})"


def check_finite(key: str, value: Any) -> None:
    """Raises `InvalidInputError` naming `key` when `value` (tensor or array) holds NaN or inf."""
    x = torch.as_tensor(value)
    if not x.is_floating_point():
        return  # integer and bool tensors cannot hold NaN or inf
    finite = torch.isfinite(x)
    if not bool(finite.all()):
        raise InvalidInputError(f"'{key}': expected finite values, found {_describe_bad(x, ~finite)}")


def check_binary(key: str, value: Any) -> None:
    """Raises `InvalidInputError` naming `key` unless every element of `value` is 0 or 1 (or a bool)."""
    x = torch.as_tensor(value)
    if x.dtype == torch.bool:
        return
    ok = (x == 0) | (x == 1)
    if not bool(ok.all()):
        found = sorted({float(v) for v in x[~ok].flatten()[:5].tolist()})
        raise InvalidInputError(
            f"'{key}': expected 0 or 1 (microphone absent or present), found {found} "
            f"({int((~ok).sum())} of {x.numel()} values)"
        )


@ProcessorStepRegistry.register(name="fuse_input_check_processor")
@dataclass
class FuseInputCheckProcessorStep(ProcessorStep):
    """Checks every observation key the policy reads, before any step combines them.

    Attributes:
        finite_keys: Keys whose values must be finite (state, cameras, tactile frames and their
            backgrounds, audio waveform and spectrogram). Absent keys are skipped: whether a key may be
            absent is the policy's rule (optional sensors), not this step's.
        binary_keys: Keys whose values must be 0 or 1 (the microphone-present flag).
    """

    finite_keys: list[str] = field(default_factory=list)
    binary_keys: list[str] = field(default_factory=list)

    def __call__(self, transition: dict) -> dict:
        observation = transition.get(TransitionKey.OBSERVATION)
        if not observation:
            return transition
        for key in self.finite_keys:
            if key in observation:
                check_finite(key, observation[key])
        for key in self.binary_keys:
            if key in observation:
                check_finite(key, observation[key])
                check_binary(key, observation[key])
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"finite_keys": list(self.finite_keys), "binary_keys": list(self.binary_keys)}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def input_check_step(config) -> FuseInputCheckProcessorStep:
    """The check step for every key a `FuseConfig` reads (see `FuseConfig.validate_features`)."""
    finite = [*config.input_features, *config.tactile_keys, *config.background_keys]
    finite += [config.audio_waveform_key, config.audio_mel_key]
    return FuseInputCheckProcessorStep(
        finite_keys=list(dict.fromkeys(finite)), binary_keys=[config.audio_valid_key]
    )
