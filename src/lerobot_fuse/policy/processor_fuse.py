"""Pre- and post-processing pipelines of the FuSe policy, and FuSe's own processor steps.

Preprocessing: rename, batch dim, sensor files (tactile and audio of a data set in the sensor-file
layout), input checks (`input_checks.py`), FuSe language (instruction sampling and the modal commands),
the backbone's text steps (SmolVLA, pi0: newline and tokenisation of the instruction), device,
normalisation of state and action only, the state's window set aside (observation history), the
backbone's post-normalisation steps (pi05: the state written
into the prompt, then tokenisation), tactile background subtraction and resize, audio waveform to
log-mel. Postprocessing: unnormalise, to CPU.
"""

from __future__ import annotations

import logging
import random
from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
    TransitionKey,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from torch import Tensor

from lerobot_fuse.encoders import LogMelSpectrogram, background_subtract
from lerobot_fuse.history import FuseHistoryProcessorStep
from lerobot_fuse.language import TARGET_COMMANDS_PATH, LanguageTable, TargetCommands, sample_instruction
from lerobot_fuse.policy.configuration_fuse import FuseConfig
from lerobot_fuse.policy.input_checks import check_finite as _check_finite
from lerobot_fuse.policy.input_checks import input_check_step
from lerobot_fuse.sensor_files import FuseSensorFilesProcessorStep
from lerobot_fuse.training_dataset import (
    set_training_dataset_root,
    take_training_dataset_root,
    training_commands_at_inference,
)
from lerobot_fuse.vocabulary import (
    AUDIO_MEL,
    AUDIO_WAVEFORM,
    COMMAND_INDEX_KEY,
    COMMAND_MASK,
    COMMAND_TOKENS,
    COMMAND_VALID,
)


def _last_frame(x: Tensor, ndim: int) -> Tensor:
    """Brings a sensor tensor to `ndim` dimensions, batch first.

    Drops a leading observation-history axis (LeRobot adds one of length n_obs_steps) and adds the batch
    axis to a single unbatched frame (LeRobot's batch step only knows cameras and state).
    """
    if x.ndim == ndim + 1:
        return x[:, -1]
    return x.unsqueeze(0) if x.ndim == ndim - 1 else x


@ProcessorStepRegistry.register(name="fuse_language_processor")
@dataclass
class FuseLanguageProcessorStep(ProcessorStep):
    """Looks each frame's task up in the language table; in training, samples its instruction.

    A transition that carries actions is a training (or offline evaluation) transition: its `task` is
    replaced by a command drawn uniformly from the task's valid modal commands (rephrased with
    probability `rephrase_prob`), and the 9 modal commands are tokenised for the auxiliary losses. Where
    the data set says which commands single out the target in each episode's scene
    (``meta/fuse_target_commands.json``, `TargetCommands`), only those are drawn; the auxiliary losses
    keep every valid command (a true description stays a positive even where it is ambiguous). A
    transition without actions (acting in an environment) keeps its instruction as given, and gets its
    modal commands only with `commands_at_inference` (what `match_source='generative'` reads).

    Attributes:
        language_table: The `fuse_language.json` contents (saved with the checkpoint).
        tokenizer_name: The backbone tokenizer used for the modal commands.
        max_length: Token budget of a command.
        rephrase_prob: Probability of replacing the sampled command by a rephrasing.
        sample_instructions: Whether to sample at all (False keeps the simple instruction).
        seed: Seed of the sampler.
        commands_at_inference: Also tokenise the modal commands of a transition without actions.
        dataset_root: The training data set's root, read for its target commands (not saved: a
            checkpoint finetuned elsewhere gets its new data set's, `lerobot_fuse.training_dataset`).
    """

    language_table: dict = field(default_factory=dict)
    tokenizer_name: str | None = None
    max_length: int = 24
    rephrase_prob: float = 0.5
    sample_instructions: bool = True
    seed: int = 0
    commands_at_inference: bool = False
    dataset_root: str | None = None
    _table: LanguageTable = field(init=False, repr=False)
    _target_commands: TargetCommands | None = field(default=None, init=False, repr=False)
    _tokenizer: Any = field(default=None, init=False, repr=False)
    _rng: random.Random = field(init=False, repr=False)
    _encoded: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self._table = LanguageTable.from_dict(self.language_table) if self.language_table else LanguageTable()
        # Rebuilt from a checkpoint for a run that switched `match_source='generative'` on (or off): the
        # saved flag is the old policy's.
        wanted = training_commands_at_inference()
        if wanted is not None and wanted != self.commands_at_inference:
            logging.info("language step: commands_at_inference %s, as the policy being trained reads", wanted)
            self.commands_at_inference = wanted
        # Rebuilt from a checkpoint by `lerobot-train --policy.path` on another data set: that data set's
        # tasks join the saved table (saved entries kept), so its frames keep their modal commands.
        added = 0
        training_root = take_training_dataset_root("language")
        if training_root is not None:
            self.dataset_root = training_root
        self._target_commands = TargetCommands.from_dataset_root(self.dataset_root)
        if self._target_commands is not None:
            logging.info(
                "language step: the action loss draws only commands that name the target (%d episodes of %s)",
                len(self._target_commands.episodes),
                self.dataset_root,
            )
        for task, entry in LanguageTable.from_dataset_root(training_root).instructions.items():
            if task not in self._table.instructions:
                self._table.add(task, entry)
                added += 1
        if added:
            logging.info("language table: %d tasks of the data set being trained on added", added)
            self.language_table = self._table.to_dict()
        self._rng = random.Random(self.seed)

    @property
    def tokenizer(self):
        if self._tokenizer is None:
            from transformers import AutoTokenizer

            self._tokenizer = AutoTokenizer.from_pretrained(self.tokenizer_name)
        return self._tokenizer

    def _encode_commands(self, task: str, entry) -> tuple[Tensor, Tensor]:
        """Token ids and mask (9, max_length) of a task's commands; cached, as a data set has few tasks."""
        if task not in self._encoded:
            encoded = self.tokenizer(
                entry.commands,
                padding="max_length",
                truncation=True,
                max_length=self.max_length,
                add_special_tokens=False,
                return_tensors="pt",
            )
            self._encoded[task] = (encoded["input_ids"], encoded["attention_mask"].bool())
        return self._encoded[task]

    def _allowed_commands(self, entries: list, episode_index: Any) -> list[list[bool] | None]:
        """Per frame, the valid commands that name the target in its episode (None: every valid one)."""
        if self._target_commands is None:
            return [None] * len(entries)
        if episode_index is None:
            raise KeyError(
                f"language step: {TARGET_COMMANDS_PATH} under {self.dataset_root} needs each training "
                "frame's 'episode_index', which the batch lacks"
            )
        episodes = torch.as_tensor(episode_index).reshape(-1).tolist()
        if len(episodes) != len(entries):
            raise ValueError(
                f"language step: {len(entries)} tasks but {len(episodes)} episode indices in the batch"
            )
        return [self._target_commands.allowed(ep, e.valid) for ep, e in zip(episodes, entries, strict=True)]

    def __call__(self, transition: dict) -> dict:
        complementary = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        task = complementary.get("task")
        training = transition.get(TransitionKey.ACTION) is not None
        if task is None or not (training or self.commands_at_inference):
            return transition
        simple_tasks = [t.rstrip("\n") for t in ([task] if isinstance(task, str) else task)]
        entries = [self._table.entry(t) for t in simple_tasks]
        indices, instructions = [0] * len(entries), list(simple_tasks)
        if training and self.sample_instructions:
            allowed = self._allowed_commands(entries, complementary.get("episode_index"))
            drawn = [
                sample_instruction(e, self._rng, self.rephrase_prob, a)
                for e, a in zip(entries, allowed, strict=True)
            ]
            indices = [i for i, _ in drawn]
            instructions = [text for _, text in drawn]
        if training:  # acting keeps the instruction exactly as given
            complementary["task"] = instructions[0] if isinstance(task, str) else instructions
        observation = dict(transition.get(TransitionKey.OBSERVATION) or {})
        encoded = [self._encode_commands(t, e) for t, e in zip(simple_tasks, entries, strict=True)]
        observation[COMMAND_TOKENS] = torch.stack([ids for ids, _ in encoded])
        observation[COMMAND_MASK] = torch.stack([mask for _, mask in encoded])
        observation[COMMAND_VALID] = torch.tensor([e.valid for e in entries], dtype=torch.bool)
        observation[COMMAND_INDEX_KEY] = torch.tensor(indices, dtype=torch.long)
        if isinstance(task, str):  # unbatched: keep the batch dimension out, as other steps do
            for key in (COMMAND_TOKENS, COMMAND_MASK, COMMAND_VALID, COMMAND_INDEX_KEY):
                observation[key] = observation[key][0]
        new = dict(transition)
        new[TransitionKey.COMPLEMENTARY_DATA] = complementary
        new[TransitionKey.OBSERVATION] = observation
        return new

    def get_config(self) -> dict[str, Any]:
        return {
            "language_table": self._table.to_dict() if len(self._table) else {},
            "tokenizer_name": self.tokenizer_name,
            "max_length": self.max_length,
            "rephrase_prob": self.rephrase_prob,
            "sample_instructions": self.sample_instructions,
            "seed": self.seed,
            "commands_at_inference": self.commands_at_inference,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@ProcessorStepRegistry.register(name="fuse_tactile_processor")
@dataclass
class FuseTactileProcessorStep(ProcessorStep):
    """Resizes each tactile frame and its background to `size`, subtracts, normalises per channel.

    The result replaces the tactile key: (B, 3, size, size), or (B, T, 3, size, size) for a window of T > 1
    frames (observation history; the background is the episode's one frame). Absent keys are left to the policy (which
    masks an optional sensor and rejects a missing required one).
    """

    tactile_keys: list[str] = field(default_factory=list)
    background_keys: list[str] = field(default_factory=list)
    size: int = 224
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (0.1, 0.1, 0.1)

    def __call__(self, transition: dict) -> dict:
        observation = transition.get(TransitionKey.OBSERVATION)
        if not observation:
            return transition
        observation = dict(observation)
        backgrounds = self.background_keys or [None] * len(self.tactile_keys)
        for key, background_key in zip(self.tactile_keys, backgrounds, strict=True):
            if key not in observation:
                continue
            image = observation[key]
            # A window of frames (observation history, `lerobot_fuse.history`) is processed frame by frame.
            window = image.shape[1] if image.ndim == 5 and image.shape[1] > 1 else None
            image = image.flatten(0, 1) if window else _last_frame(image, 4)
            if image.ndim != 4 or image.shape[1] != 3:
                raise ValueError(
                    f"'{key}': expected a (B, 3, H, W) tactile image or a (B, T, 3, H, W) window, found "
                    f"{tuple(observation[key].shape)}"
                )
            background = None
            if background_key is not None:
                if background_key not in observation:
                    raise KeyError(
                        f"'{background_key}' (the no-contact frame of '{key}') is missing from the batch; "
                        f"set tactile_background_keys=[] to train without background subtraction"
                    )
                background = _last_frame(observation[background_key], 4)
                if window:  # the no-contact frame of an episode is one frame
                    background = background.repeat_interleave(window, dim=0)
                if background.shape != image.shape:
                    raise ValueError(
                        f"'{background_key}': expected shape {tuple(image.shape)} like '{key}', "
                        f"found {tuple(background.shape)}"
                    )
            difference = background_subtract(
                image.float(), None if background is None else background.float(), self.size
            )
            mean = torch.tensor(self.mean, device=image.device).view(1, 3, 1, 1)
            std = torch.tensor(self.std, device=image.device).view(1, 3, 1, 1)
            normalised = (difference - mean) / std
            observation[key] = normalised.unflatten(0, (-1, window)) if window else normalised
        return {**transition, TransitionKey.OBSERVATION: observation}

    def get_config(self) -> dict[str, Any]:
        return {
            "tactile_keys": list(self.tactile_keys),
            "background_keys": list(self.background_keys),
            "size": self.size,
            "mean": list(self.mean),
            "std": list(self.std),
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@ProcessorStepRegistry.register(name="fuse_audio_processor")
@dataclass
class FuseAudioProcessorStep(ProcessorStep):
    """Turns the trailing waveform window into a log-mel spectrogram at `mel_key` (or checks a given one)."""

    waveform_key: str = AUDIO_WAVEFORM
    mel_key: str = AUDIO_MEL
    sample_rate: int = 44_100
    n_fft: int = 2048
    hop_length: int | None = None
    n_mels: int = 128
    frames: int = 128
    _transforms: dict = field(default_factory=dict, init=False, repr=False)

    def _spectrogram(self, waveform: Tensor) -> Tensor:
        samples = waveform.shape[-1]
        hop = self.hop_length or max(1, samples // (self.frames - 1))
        key = (samples, hop, str(waveform.device))
        if key not in self._transforms:
            transform = LogMelSpectrogram(self.sample_rate, self.n_fft, hop, self.n_mels, self.frames)
            self._transforms[key] = transform.to(waveform.device)
        return self._transforms[key](waveform)

    def __call__(self, transition: dict) -> dict:
        observation = transition.get(TransitionKey.OBSERVATION)
        if not observation:
            return transition
        observation = dict(observation)
        if self.waveform_key in observation:
            waveform = _last_frame(observation[self.waveform_key], 2)
            if waveform.ndim != 2:
                raise ValueError(
                    f"'{self.waveform_key}': expected (B, samples), found {tuple(waveform.shape)}"
                )
            _check_finite(self.waveform_key, waveform)
            observation[self.mel_key] = self._spectrogram(waveform)
        elif self.mel_key in observation:
            mel = _last_frame(observation[self.mel_key], 3)
            expected = (self.n_mels, self.frames)
            if mel.ndim != 3 or tuple(mel.shape[1:]) != expected:
                raise ValueError(
                    f"'{self.mel_key}': expected (B, {expected[0]}, {expected[1]}), found {tuple(mel.shape)}"
                )
            observation[self.mel_key] = mel.float()
        return {**transition, TransitionKey.OBSERVATION: observation}

    def get_config(self) -> dict[str, Any]:
        return {
            "waveform_key": self.waveform_key,
            "mel_key": self.mel_key,
            "sample_rate": self.sample_rate,
            "n_fft": self.n_fft,
            "hop_length": self.hop_length,
            "n_mels": self.n_mels,
            "frames": self.frames,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def _dataset_root(config: FuseConfig, dataset_meta: Any | None = None) -> str | None:
    """Root of the data set being trained on (None when acting or when no data set is known)."""
    meta = dataset_meta
    if meta is None:
        # lerobot-train 0.6.1 passes `dataset_meta` to a processor factory only when it trains a reward
        # model (lerobot_train.py: `if cfg.is_reward_model_training`); for a policy the one route to the
        # data set is the attribute `make_policy` sets on the config just before. LeRobot's own GR00T
        # factory falls back the same way. No public route exists; drop this once LeRobot passes it.
        meta = getattr(config, "_runtime_dataset_meta", None)
    root = getattr(meta, "root", None)
    return None if root is None else str(root)


def load_language_table(config: FuseConfig, dataset_meta: Any | None = None) -> LanguageTable:
    """The language table named by the config, else the one of the data set being trained on.

    Args:
        config: The FuSe config (`language_table_path` wins).
        dataset_meta: The training data set's `LeRobotDatasetMetadata`; its ``root`` holds
            ``meta/fuse_language.json``.
    """
    if config.language_table_path:
        return LanguageTable.load(config.language_table_path)
    table = LanguageTable.from_dataset_root(_dataset_root(config, dataset_meta))
    if not len(table):
        logging.warning(
            "No FuSe language table (meta/fuse_language.json) found: every modal command falls back to the "
            "simple task, so the contrastive and generative losses only see simple instructions."
        )
    return table


def make_fuse_pre_post_processors(
    config: FuseConfig,
    dataset_stats: dict[str, dict[str, Tensor]] | None = None,
    dataset_meta: Any | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Builds FuSe's preprocessor and postprocessor (LeRobot's default step names are kept).

    Args:
        config: The FuSe config (its features routed, see `FuseConfig.validate_features`).
        dataset_stats: Statistics for normalising state and action.
        dataset_meta: The training data set's metadata (LeRobot's factory passes it to factories that
            declare it); its language table is saved with the preprocessor.
    """
    from lerobot_fuse.backbones import backbone_spec

    dataset_root = _dataset_root(config, dataset_meta)
    # Steps built here name their data set themselves; a root recorded for steps loaded from a
    # checkpoint must not replace it (`lerobot_fuse.training_dataset`).
    set_training_dataset_root(None)
    config.add_sensor_file_features(dataset_root)
    if any(key in config.input_features for key in config.sensor_keys):
        config.validate_features()
    steps = make_default_policy_processor_steps(config, dataset_stats)
    adapter = backbone_spec(config.backbone_type).adapter_class()
    tokenizer = adapter.tokenizer_name(config)
    # The backbone's own text steps (SmolVLA, pi0: newline + tokenizer; pi05: state text + tokenizer).
    text_steps, after_normalize_steps = adapter.processor_steps(config, tokenizer)
    input_steps = [
        steps.rename_observations,
        steps.add_batch_dim,
        FuseSensorFilesProcessorStep(
            root=dataset_root, window_keys=list(config.tactile_keys), window=config.n_obs_steps
        ),
        input_check_step(config),  # non-finite values and a bad microphone flag, named by key
        FuseLanguageProcessorStep(
            language_table=load_language_table(config, dataset_meta).to_dict(),
            tokenizer_name=tokenizer,
            max_length=config.max_description_length,
            rephrase_prob=config.rephrase_prob,
            sample_instructions=config.sample_instructions,
            commands_at_inference=config.reads_commands_when_acting,
            dataset_root=dataset_root,
        ),
        *text_steps,
        steps.to_device,
        steps.normalize,
        FuseHistoryProcessorStep(camera_keys=config.camera_keys),
        *after_normalize_steps,
        FuseTactileProcessorStep(
            tactile_keys=list(config.tactile_keys),
            background_keys=config.background_keys,
            size=config.tactile_size,
            mean=tuple(config.tactile_mean),
            std=tuple(config.tactile_std),
        ),
        FuseAudioProcessorStep(
            waveform_key=config.audio_waveform_key,
            mel_key=config.audio_mel_key,
            sample_rate=config.audio_sample_rate,
            n_fft=config.audio_n_fft,
            hop_length=config.audio_hop_length,
            n_mels=config.audio_n_mels,
            frames=config.audio_frames,
        ),
    ]
    output_steps = [steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)
