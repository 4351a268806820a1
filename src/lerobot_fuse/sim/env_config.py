"""LeRobot glue: the `fuse_sim` environment type and its observation processor.

`--env.type=fuse_sim` becomes available to `lerobot-eval` (and `lerobot-train`'s eval) once this module
is imported, which `lerobot_fuse` does, and LeRobot imports `lerobot_fuse` through the
`lerobot_policy_fuse` discovery shim.

LeRobot's `preprocess_observation` converts `pixels/<camera>` to `observation.images.<camera>`
(float CHW in [0, 1]) and `agent_pos` to `observation.state`, and passes every other array `k` through
unconverted as `observation.<k>`. `FuseSimObservationProcessorStep` then turns those into the schema of
DESIGN section 3, laid out as a `LeRobotDataset` returns them: tactile frames float32 CHW in [0, 1] under
`observation.tactile.{left,right}[_background]`, audio under `observation.audio.{waveform,valid}`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.processor import ObservationProcessorStep, PolicyProcessorPipeline, ProcessorStepRegistry
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE, OBS_STR

from lerobot_fuse import vocabulary
from lerobot_fuse.sim import GYM_ID
from lerobot_fuse.sim.env import ACTION_DIM, DEFAULT_START_SPREAD, FPS, FuseSimEnv

# Env observation key -> schema key, for the keys the processor step converts.
TACTILE_KEYS: dict[str, str] = {
    "tactile_left": vocabulary.TACTILE_LEFT,
    "tactile_right": vocabulary.TACTILE_RIGHT,
    "tactile_left_background": vocabulary.background_key(vocabulary.TACTILE_LEFT),
    "tactile_right_background": vocabulary.background_key(vocabulary.TACTILE_RIGHT),
}
AUDIO_KEYS: dict[str, str] = {
    "audio_waveform": vocabulary.AUDIO_WAVEFORM,
    "audio_valid": vocabulary.AUDIO_VALID,
}


@ProcessorStepRegistry.register(name="fuse_sim_observation_processor")
@dataclass
class FuseSimObservationProcessorStep(ObservationProcessorStep):
    """Maps `fuse_sim`'s pass-through observations onto the FuSe schema keys and layouts.

    Tactile `observation.tactile_<side>[_background]` (B x H x W x 3, float 0..255, as LeRobot passes
    uint8 arrays through) becomes `observation.tactile.<side>[_background]` (B x 3 x H x W in [0, 1]);
    `observation.audio_waveform` / `observation.audio_valid` are renamed to `observation.audio.*`.
    """

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        processed = dict(observation)
        for env_key, schema_key in TACTILE_KEYS.items():
            key = f"{OBS_STR}.{env_key}"
            if key not in processed:
                continue
            image = torch.as_tensor(processed.pop(key))
            if image.ndim == 3:
                image = image.unsqueeze(0)
            if image.ndim != 4 or image.shape[-1] != 3:
                raise ValueError(
                    f"{key}: expected a (batch, height, width, 3) tactile image, found shape {tuple(image.shape)}"
                )
            processed[schema_key] = image.permute(0, 3, 1, 2).contiguous().float() / 255.0
        for env_key, schema_key in AUDIO_KEYS.items():
            key = f"{OBS_STR}.{env_key}"
            if key in processed:
                processed[schema_key] = torch.as_tensor(processed.pop(key)).float()
        return processed

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        observation = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        for env_key, schema_key in TACTILE_KEYS.items():
            key = f"{OBS_STR}.{env_key}"
            if key in observation:
                height, width, channels = observation.pop(key).shape
                observation[schema_key] = PolicyFeature(
                    type=FeatureType.VISUAL, shape=(channels, height, width)
                )
        for env_key, schema_key in AUDIO_KEYS.items():
            key = f"{OBS_STR}.{env_key}"
            if key in observation:
                observation[schema_key] = observation.pop(key)
        return {**features, PipelineFeatureType.OBSERVATION: observation}


@EnvConfig.register_subclass("fuse_sim")
@dataclass
class FuseSimEnvConfig(EnvConfig):
    """`--env.type=fuse_sim`: the FuSe multisensory tabletop (see `lerobot_fuse.sim.env.FuseSimEnv`).

    Attributes:
        task: "tabletop", "bag", "buttons" or "compositional".
        fps: Control rate; fixed at 5 Hz (the WidowX data's rate).
        episode_length: Truncation limit in steps; 0 for the task's default.
        camera_height: Camera image height.
        camera_width: Camera image width.
        tactile_height: Tactile image height.
        tactile_width: Tactile image width.
        audio_sample_rate: Microphone sample rate (Hz); the waveform window holds one second.
        sensors: "all", or "vision" for cameras and state only.
        objects: Object split: "seen", "held_out" or "all".
        instruction: The modal command the policy gets: "simple", "visual", "tactile", "audio",
            "visual,tactile", "visual,audio", "tactile,audio", "visual,tactile,audio" or "random".
        ambiguous_prob: Tabletop: probability of a same-colour distractor.
        shuffle_button_sounds: Buttons: draw the colour-to-sound mapping per episode.
        compositional_variant: "object", "button" or "mixed".
        has_mic: Whether the microphone is present.
        linger_steps: Steps an episode continues after its outcome is decided.
        privileged_target: Diagnostic probe only: the state also holds the target's position.
        privileged_target_offset: Probe only: std (metres) of a per-episode error on the target's x, y.
        privileged_target_jitter: Probe only: std (metres) of a per-observation error on the target's x, y.
        privileged_match: Diagnostic probe only: the state ends with +1 / -1 / 0 while the fingers
            touch the target / another object / nothing.
        privileged_identity: Diagnostic probe only: the state ends with a one-hot of the target object.
        start_spread: Half-width (metres) of the box around home the fingertips start in, per axis.
    """

    task: str | None = "tabletop"
    fps: int = FPS
    episode_length: int = 0
    camera_height: int = 64
    camera_width: int = 64
    tactile_height: int = 32
    tactile_width: int = 32
    audio_sample_rate: int = 8000
    sensors: str = "all"
    objects: str = "seen"
    instruction: str = "simple"
    ambiguous_prob: float = 0.3
    shuffle_button_sounds: bool = False
    compositional_variant: str = "mixed"
    has_mic: bool = True
    linger_steps: int = 2
    privileged_target: bool = False
    privileged_target_offset: float = 0.0
    privileged_target_jitter: float = 0.0
    privileged_match: bool = False
    privileged_identity: bool = False
    start_spread: list[float] = field(default_factory=lambda: [DEFAULT_START_SPREAD] * 3)
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.fps != FPS:
            raise ValueError(f"fuse_sim: 'fps' is fixed at {FPS}, found {self.fps}")
        # Fail here, with the env's own message, rather than inside a vector-env worker; the env also
        # says how long its state is (the probes lengthen it).
        env = FuseSimEnv(**self.gym_kwargs)
        camera = (self.camera_height, self.camera_width, 3)
        tactile = (self.tactile_height, self.tactile_width, 3)
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(env.state_dim,)),
            "pixels/primary": PolicyFeature(type=FeatureType.VISUAL, shape=camera),
            "pixels/wrist": PolicyFeature(type=FeatureType.VISUAL, shape=camera),
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "pixels/primary": f"{OBS_IMAGES}.primary",
            "pixels/wrist": f"{OBS_IMAGES}.wrist",
        }
        if self.sensors == "all":
            for env_key, schema_key in TACTILE_KEYS.items():
                self.features[env_key] = PolicyFeature(type=FeatureType.VISUAL, shape=tactile)
                self.features_map[env_key] = schema_key
            self.features["audio_waveform"] = PolicyFeature(
                type=FeatureType.STATE, shape=(self.audio_sample_rate,)
            )
            self.features["audio_valid"] = PolicyFeature(type=FeatureType.STATE, shape=(1,))
            self.features_map.update(AUDIO_KEYS)

    @property
    def package_name(self) -> str:
        return "lerobot_fuse.sim"

    @property
    def gym_id(self) -> str:
        return GYM_ID

    @property
    def gym_kwargs(self) -> dict:
        return {
            "task": self.task,
            "camera_height": self.camera_height,
            "camera_width": self.camera_width,
            "tactile_height": self.tactile_height,
            "tactile_width": self.tactile_width,
            "sample_rate": self.audio_sample_rate,
            "sensors": self.sensors,
            "objects": self.objects,
            "instruction": self.instruction,
            "ambiguous_prob": self.ambiguous_prob,
            "shuffle_button_sounds": self.shuffle_button_sounds,
            "compositional_variant": self.compositional_variant,
            "has_mic": self.has_mic,
            "linger_steps": self.linger_steps,
            "privileged_target": self.privileged_target,
            "privileged_target_offset": self.privileged_target_offset,
            "privileged_target_jitter": self.privileged_target_jitter,
            "privileged_match": self.privileged_match,
            "privileged_identity": self.privileged_identity,
            "start_spread": tuple(self.start_spread),
            "episode_length": self.episode_length or None,
        }

    def get_env_processors(self):
        """(preprocessor, postprocessor): tactile and audio onto the schema; actions unchanged."""
        return (
            PolicyProcessorPipeline(steps=[FuseSimObservationProcessorStep()]),
            PolicyProcessorPipeline(steps=[]),
        )
