"""Observation history: the state and touch of the last `n_obs_steps` frames (`--policy.n_obs_steps`).

The paper's policies see a window of 2 frames (0.4 s at 5 Hz). Here the window covers what a frame alone
cannot tell: where the arm was (rising from a pocket looks like arriving above it) and what the fingers
felt. Cameras stay at the current frame (a past frame would double the trunk's longest token group) and
audio is already a trailing 1 s window.

- Past tactile frames go through the same tactile encoder, get a learned embedding per step back and join
  the tactile group, so every pass that shows touch shows its history and masking touch masks it too.
- Past states become tokens of their own (group `HISTORY`, in the action pass only): a linear map of the
  normalised past state and of the change since then, plus an embedding per step back. The change is
  given explicitly because the trunk may be frozen and need not learn to subtract.

Training batches carry the window on a time axis (LeRobot's ``observation_delta_indices``; FuSe's sensor
files step for tactile frames in sensor files), oldest first, the episode's first frame repeated before
its start. `FuseHistoryProcessorStep` then moves the state's window to `STATE_WINDOW` and leaves the
current state and camera frames where every backbone reads them. When acting, `HistoryQueue` builds the
same windows from the frames seen since `reset`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ProcessorStep, ProcessorStepRegistry, TransitionKey
from lerobot.utils.constants import OBS_STATE
from torch import Tensor, nn

HISTORY = "history"  # the past-state token group (action pass only)
STATE_WINDOW = "observation.state_window"  # (B, n_obs_steps, S) normalised states, oldest first


def split_window(key: str, x: Tensor, frame_ndim: int, window: int) -> tuple[Tensor, Tensor]:
    """Splits a value into its past frames (B, window - 1, ...) and its current frame (B, ...).

    Args:
        key: The observation key (named in errors).
        x: (B, window, ...) with a time axis, oldest first, or (B, ...) for one frame, whose past is then
            that frame repeated (what a data set gives at an episode's start).
        frame_ndim: Dimensions of one frame, batch included (2 for the state, 4 for an image).
        window: Frames in the window (`n_obs_steps`).
    """
    if x.ndim == frame_ndim:
        return x[:, None].expand(-1, window - 1, *x.shape[1:]), x
    if x.ndim != frame_ndim + 1 or x.shape[1] != window:
        raise ValueError(
            f"'{key}': expected (B, ...) for one frame or (B, {window}, ...) for a window of n_obs_steps="
            f"{window} frames with {frame_ndim - 1} dimensions each, found {tuple(x.shape)}"
        )
    return x[:, :-1], x[:, -1]


class ObservationHistory(nn.Module):
    """Tokens of the past frames: past states as their own group, a step embedding for past touch.

    Args:
        window: Frames in the window, current included (>= 2).
        state_dim: Size of the (normalised) state vector.
        width: Width of the trunk's tokens.
    """

    def __init__(self, window: int, state_dim: int, width: int):
        super().__init__()
        if window < 2:
            raise ValueError(f"ObservationHistory needs a window of at least 2 frames, found {window}")
        self.window = window
        self.state_proj = nn.Linear(2 * state_dim, width)
        self.state_steps = nn.Parameter(torch.randn(window - 1, width) * 0.02)
        self.tactile_steps = nn.Parameter(torch.randn(window, 1, width) * 0.02)

    def state_tokens(self, past: Tensor, current: Tensor) -> Tensor:
        """(B, window - 1, D) tokens of the past states (B, window - 1, S) seen from the current (B, S)."""
        change = current[:, None] - past
        return self.state_proj(torch.cat([past, change], dim=-1)) + self.state_steps

    def tactile_tokens(self, encoder: nn.Module, frames: Tensor) -> Tensor:
        """Encodes (B, window, sensors, 3, H, W) tactile frames into (B, window * tokens, D), oldest first."""
        batch, window = frames.shape[:2]
        tokens = encoder(frames.flatten(0, 1))
        tokens = tokens.reshape(batch, window, *tokens.shape[1:]) + self.tactile_steps
        return tokens.flatten(1, 2)


@ProcessorStepRegistry.register(name="fuse_history_processor")
@dataclass
class FuseHistoryProcessorStep(ProcessorStep):
    """Moves the normalised state's window to `STATE_WINDOW`; state and cameras keep the current frame.

    Runs right after normalisation, before any backbone step that reads the state (pi05 writes it into
    the prompt). A transition without a time axis (acting) passes through: the policy's `HistoryQueue`
    adds the window there.

    Attributes:
        camera_keys: The backbone's cameras (reduced to the current frame).
    """

    camera_keys: list[str] = field(default_factory=list)

    def __call__(self, transition: dict) -> dict:
        observation = transition.get(TransitionKey.OBSERVATION)
        if not observation:
            return transition
        observation = dict(observation)
        state = observation.get(OBS_STATE)
        if state is not None and state.ndim == 3:
            observation[STATE_WINDOW] = state
            observation[OBS_STATE] = state[:, -1]
        for key in self.camera_keys:
            if key in observation and observation[key].ndim == 5:
                observation[key] = observation[key][:, -1]
        return {**transition, TransitionKey.OBSERVATION: observation}

    def get_config(self) -> dict[str, Any]:
        return {"camera_keys": list(self.camera_keys)}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


class HistoryQueue:
    """The last `window` frames of the state and tactile keys while acting, stacked as in training.

    Every `push` (one per environment step, also when the action comes from the queued chunk) adds the
    frame; before `window` frames are seen the first one fills the past, as a data set repeats an
    episode's first frame.
    """

    def __init__(self, window: int, tactile_keys: list[str]):
        self.window = window
        # Where each key's window goes: the state's beside it, a tactile key's in its place.
        self.targets = {OBS_STATE: STATE_WINDOW, **{key: key for key in tactile_keys}}
        self.frames: dict[str, deque[Tensor]] = {}

    def reset(self) -> None:
        self.frames = {}

    def push(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Adds one preprocessed frame; returns `batch` with the windows (B, window, ...) of its keys."""
        stacked = dict(batch)
        for key, target in self.targets.items():
            if key not in batch:
                continue
            queue = self.frames.get(key)
            if queue is None:
                queue = self.frames[key] = deque([batch[key]] * self.window, maxlen=self.window)
            else:
                queue.append(batch[key])
            stacked[target] = torch.stack(list(queue), dim=1)
        return stacked
