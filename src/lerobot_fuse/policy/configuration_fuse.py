"""Configuration of the FuSe policy (``--policy.type=fuse``)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import AdamWConfig, CosineDecayWithWarmupSchedulerConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_fuse.vocabulary import (
    AUDIO,
    AUDIO_MEL,
    AUDIO_VALID,
    AUDIO_WAVEFORM,
    NUM_COMBINATIONS,
    SENSORS,
    TACTILE,
    TACTILE_KEYS,
    background_key,
)

SENSOR_NAMES = SENSORS
AUXILIARY_PASS_LAYOUTS = ("packed", "masked", "shared_cameras")
# How FuSe's new tokens join the prefix (lerobot_fuse.attention).
SENSOR_ATTENTIONS = ("bidirectional", "after_context")
# What may score `match_token` (lerobot_fuse.match_token).
MATCH_SOURCES = ("contrastive", "generative")


@PreTrainedConfig.register_subclass("fuse")
@dataclass
class FuseConfig(PreTrainedConfig):
    """FuSe: finetune a pretrained vision-language-action policy with touch and sound, grounded in language.

    Features are routed by key, not by LeRobot's feature type (which calls every image VISUAL and every
    float vector STATE): the tactile and audio keys below go to their encoders and are never normalised
    as state nor shown to the VLM as cameras; images under ``observation.images.`` are the backbone's
    cameras; ``observation.state`` is its proprioception; any other data set feature (an IMU, or tactile
    frames when ``tactile_keys`` is empty) is ignored with one log line.

    Backbone:
        backbone_type: Which backbone adapter wraps the pretrained policy (``smolvla``, ``pi0``,
            ``pi05``, ``multi_task_dit``: the registry `lerobot_fuse.backbones.BACKBONES`).
        backbone_path: Hub id or local directory of the pretrained backbone checkpoint (None: the
            backbone's published one, ``lerobot/smolvla_base``, ``lerobot/pi0_base``, ``lerobot/pi05_base``;
            ``multi_task_dit`` has none and needs this; or a directory written by ``lerobot-fuse
            make-tiny-backbone``). Its config always comes from here; a relative ``vlm_model_name``
            (SmolVLA) or CLIP folder (multi_task_dit) in it is resolved against it.
        fusion_width: multi_task_dit only: width of the fusion transformer that plays the VLM trunk's
            role over the CLIP camera and text tokens, the state and the new sensors (and of those tokens).
        fusion_layers: multi_task_dit only: its layers.
        fusion_heads: multi_task_dit only: its attention heads (also those of the pooling into the DiT's
            conditioning).
        load_backbone_weights: Load the backbone's weights from ``backbone_path`` (False: random init,
            the "FuSe from scratch" condition). Checkpoints of this policy carry all weights and never
            reload the backbone.
        train_vlm: Train the VLM trunk (the paper freezes only the text encoder). False trains only
            the action expert, the new encoders and the FuSe heads, as SmolVLA's default finetuning does.
        freeze_vision_encoder: Keep the VLM's camera encoder frozen.
        chunk_size: Actions predicted per model call (the paper: 4).
        n_action_steps: Actions executed per model call (<= chunk_size).
        num_denoising_steps: Flow-matching integration steps at inference.
        n_obs_steps: Frames of state and touch the policy sees: the current one and ``n_obs_steps - 1``
            before it, one data set frame apart (the paper: 2, i.e. 0.4 s at 5 Hz). Cameras and audio
            are always the current frame (`lerobot_fuse.history`). 1 (the default) is the backbone's own
            one-frame policy.
        tokenizer_max_length: Token budget of the action instruction (None: the backbone's, 48 for
            SmolVLA and pi0, 200 for pi05 whose prompt also holds the discretised state, 77 for
            multi_task_dit's CLIP).
        normalization_mapping: Normalisation per feature type (None: the backbone's; state and action
            mean/std for SmolVLA and pi0, quantiles for pi05; for multi_task_dit, as LeRobot's policy:
            cameras mean/std, state and action min/max).

    Sensors:
        tactile_keys: Keys of the tactile images; one shared encoder sees all of them.
        tactile_background_keys: The no-contact frame of each tactile key, subtracted after resizing.
            None means ``<key>_background``; an empty list disables background subtraction.
        tactile_size: Side the tactile frames (and backgrounds) are resized to before subtracting.
        tactile_mean: Per-channel mean of the background-subtracted tactile image (in [0, 1] units).
        tactile_std: Per-channel standard deviation of the background-subtracted tactile image.
        audio_waveform_key: Key of the raw microphone window (float (N,)); turned into a log-mel
            spectrogram by the preprocessor.
        audio_mel_key: Key of a precomputed spectrogram (float (n_mels, frames)); used as is when the
            data set has no waveform. The preprocessor always writes the spectrogram to this key.
        audio_valid_key: Key of the microphone-present flag; samples where it is 0 run with audio masked.
        audio_sample_rate: Sample rate of the waveform (the WidowX data: 44.1 kHz).
        audio_n_fft: FFT size of the spectrogram.
        audio_hop_length: Hop of the spectrogram; None picks ``samples // (audio_frames - 1)`` so one
            window gives ``audio_frames`` frames (347 at 44.1 kHz, as the released code).
        audio_n_mels: Mel bins.
        audio_frames: Time frames of the spectrogram (cropped or padded to this).
        optional_sensors: Sensors (``tactile``, ``audio``) that may be absent from a batch; an absent
            optional sensor is masked out through attention. A required sensor that is absent is an error.

    Encoders:
        tactile_encoder: timm model name of the tactile ViT (``vit_small_patch16_224``: TVL's ViT-S/16).
        tactile_encoder_width: Override of the ViT width (None keeps the model's), for small test models.
        tactile_encoder_depth: Override of the ViT depth (None keeps the model's).
        tactile_checkpoint: Path or ``hub_repo_id/filename`` of TVL tactile-encoder weights; None: random.
        freeze_tactile_encoder: Keep the tactile ViT's weights fixed.
        tactile_tokens_per_sensor: Tokens per tactile sensor: 1 is mean pooling (the Octo variant),
            more uses that many learned queries with cross-attention (the VLA variant used 64).
        audio_encoder_layers: Blocks per stage of the audio ResNet v2 ((2, 2, 2, 2): ResNet-26).
        audio_encoder_channels: Output channels per stage of the audio ResNet.
        audio_encoder_groups: GroupNorm groups of the audio ResNet.
        audio_tokens: Tokens of the audio encoder; a square number (the spectrogram's feature map is
            pooled to a sqrt x sqrt grid; 16 as in the paper).

    FuSe heads and losses:
        num_readout_tokens: Language readout tokens; they attend to the observation and are attended to
            by nothing but themselves. The auxiliary heads read them.
        pooling_heads: Heads of the attention-pooling block shared by both contrastive embeddings.
        contrastive_dim: Size of the contrastive embeddings.
        contrastive_temperature_init: Initial value of the learnable multiplicative temperature.
        generative_width: Width of the description decoder.
        generative_layers: Layers of the description decoder.
        generative_heads: Attention heads of the description decoder.
        max_description_length: Tokens of a description (targets are truncated to this).
        generative_combinations_per_step: How many of the 7 sensor combinations the generative loss
            samples per step, uniformly without replacement (7: all of them every step, the faithful
            mode of the released code; fewer trades signal for speed).
        auxiliary_pass_layout: How the auxiliary (contrastive and generative) passes run. "packed" (the
            default, faithful): each pass holds only the tokens it shows (a hidden sensor's tokens are
            left out, not masked), the all-sensor generative pass is the contrastive pass, and passes of
            similar length are stacked along the batch (one trunk call for those with cameras, one for
            those without); the readout outputs equal "masked"'s. "masked": every pass holds the whole
            prefix with the hidden sensors masked through attention, one pass per loss, batched (the
            released code's layout and the reference the tests compare with). "shared_cameras" (faster,
            not faithful): in the auxiliary passes the camera tokens attend to the cameras only, so they
            are computed once and read by every pass that shows them; the passes without cameras and the
            cameras-only pass are unchanged, in the others the camera tokens do not see the pass's tactile
            and audio tokens (the sensor tokens and readouts still see the cameras). The action pass is
            the same in every layout.
        sensor_attention: How FuSe's tokens (tactile, audio, and history and match tokens where on) join
            the prefix. "bidirectional" (the default, the paper's): they share the cameras' and language's
            block, every token attending to every other. "after_context": they attend to the cameras and
            language, which do not attend to them, and take no rotary position (`attention.position_ids`),
            so a frozen trunk computes the camera and language tokens exactly as the pretrained policy did
            and the state and action tokens keep their positions; the state and action expert read the new
            tokens as before.
        beta: Weight of the generative loss.
        lambda_: Weight of the contrastive loss (``lambda`` is a Python keyword).
        match_token: An extension, not in the paper (off by default): the contrastive head's score
            between the current observation (all sensors, no language) and the instruction joins the
            action pass as one token, so the actions can use FuSe's learned comparison of what the
            sensors show with what the command asks for (`lerobot_fuse.match_token`). The score is
            detached: behaviour cloning does not train the contrastive head. Needs ``lambda_ > 0``.
        match_source: What scores the match token: ``contrastive`` (the contrastive head, the
            instruction against all sensors) or ``generative`` (the generative head's log-likelihood of
            the instruction's tactile command, from the language table, given the tactile-only pass;
            masked where the instruction has none). ``generative`` needs ``beta > 0`` and touch.
        rephrase_prob: Probability that the sampled command is replaced by one of its rephrasings.
        sample_instructions: Draw each training frame's instruction from its valid modal commands;
            False keeps the simple instruction.
        language_table_path: The ``fuse_language.json`` to use; None reads ``meta/fuse_language.json``
            of the training data set.

    Optimisation (the paper's: AdamW, weight decay 0.01, clip 1.0, cosine with 2k warmup to 3e-4):
        optimizer_lr, optimizer_betas, optimizer_eps, optimizer_weight_decay, optimizer_grad_clip_norm,
        scheduler_warmup_steps, scheduler_decay_steps, scheduler_decay_lr.
    """

    n_obs_steps: int = 1
    # None: the backbone's own (`BackboneSpec.normalization_mapping`; pi05 uses quantiles).
    normalization_mapping: dict[str, NormalizationMode] | None = None

    backbone_type: str = "smolvla"
    backbone_path: str | None = None
    load_backbone_weights: bool = True
    train_vlm: bool = True
    freeze_vision_encoder: bool = True
    chunk_size: int = 4
    n_action_steps: int = 4
    num_denoising_steps: int = 10
    tokenizer_max_length: int | None = None
    fusion_width: int = 256
    fusion_layers: int = 2
    fusion_heads: int = 4

    tactile_keys: list[str] = field(default_factory=lambda: list(TACTILE_KEYS))
    tactile_background_keys: list[str] | None = None
    tactile_size: int = 224
    tactile_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tactile_std: tuple[float, float, float] = (0.1, 0.1, 0.1)
    audio_waveform_key: str = AUDIO_WAVEFORM
    audio_mel_key: str = AUDIO_MEL
    audio_valid_key: str = AUDIO_VALID
    audio_sample_rate: int = 44_100
    audio_n_fft: int = 2048
    audio_hop_length: int | None = None
    audio_n_mels: int = 128
    audio_frames: int = 128
    optional_sensors: list[str] = field(default_factory=list)

    tactile_encoder: str = "vit_small_patch16_224"
    tactile_encoder_width: int | None = None
    tactile_encoder_depth: int | None = None
    tactile_checkpoint: str | None = None
    freeze_tactile_encoder: bool = False
    tactile_tokens_per_sensor: int = 1
    audio_encoder_layers: tuple[int, ...] = (2, 2, 2, 2)
    audio_encoder_channels: tuple[int, ...] = (256, 512, 1024, 2048)
    audio_encoder_groups: int = 32
    audio_tokens: int = 16

    num_readout_tokens: int = 24
    pooling_heads: int = 8
    contrastive_dim: int = 512
    contrastive_temperature_init: float = 1.0
    generative_width: int = 256
    generative_layers: int = 2
    generative_heads: int = 4
    max_description_length: int = 24
    generative_combinations_per_step: int = 7
    auxiliary_pass_layout: str = "packed"
    sensor_attention: str = "bidirectional"
    beta: float = 1.0
    lambda_: float = 1.0
    match_token: bool = False
    match_source: str = "contrastive"
    rephrase_prob: float = 0.5
    sample_instructions: bool = True
    language_table_path: str | None = None

    optimizer_lr: float = 3e-4
    optimizer_betas: tuple[float, float] = (0.9, 0.95)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 0.01
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_steps: int = 2_000
    scheduler_decay_steps: int = 50_000
    scheduler_decay_lr: float = 3e-6

    # Features routed to the FuSe encoders, filled by `validate_features` from `input_features`.
    sensor_features: dict[str, PolicyFeature] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        from lerobot_fuse.backbones import backbone_spec

        spec = backbone_spec(self.backbone_type)
        if self.backbone_path is None:
            if spec.default_path is None:
                raise ValueError(
                    f"backbone_path: backbone_type '{self.backbone_type}' has no published base checkpoint; "
                    "give a LeRobot-format checkpoint directory (--policy.backbone_path=DIR, e.g. one written "
                    f"by `lerobot-fuse make-tiny-backbone DIR --backbone {self.backbone_type}`)"
                )
            self.backbone_path = spec.default_path
        if self.normalization_mapping is None:
            self.normalization_mapping = dict(spec.normalization_mapping)
        if self.tokenizer_max_length is None:
            self.tokenizer_max_length = spec.tokenizer_max_length
        if self.n_obs_steps < 1:
            raise ValueError(
                f"n_obs_steps must be >= 1 (frames of state and touch), found {self.n_obs_steps}"
            )
        if self.match_source not in MATCH_SOURCES:
            raise ValueError(f"match_source: expected one of {MATCH_SOURCES}, found {self.match_source!r}")
        if self.match_token and self.match_source == "contrastive" and self.lambda_ <= 0:
            raise ValueError(
                "match_token needs the contrastive loss that trains its score: expected lambda_ > 0, "
                f"found lambda_={self.lambda_}"
            )
        if self.reads_commands_when_acting and self.beta <= 0:
            raise ValueError(
                "match_source='generative' needs the generative loss that trains its score: expected "
                f"beta > 0, found beta={self.beta}"
            )
        if self.n_action_steps > self.chunk_size:
            raise ValueError(
                f"n_action_steps ({self.n_action_steps}) must be <= chunk_size ({self.chunk_size})"
            )
        unknown = set(self.optional_sensors) - set(SENSOR_NAMES)
        if unknown:
            raise ValueError(f"optional_sensors: expected names from {SENSOR_NAMES}, found {sorted(unknown)}")
        root = round(self.audio_tokens**0.5)
        if root * root != self.audio_tokens:
            raise ValueError(f"audio_tokens must be a square number, found {self.audio_tokens}")
        if (
            self.tactile_background_keys is not None
            and self.tactile_background_keys
            and len(self.tactile_background_keys) != len(self.tactile_keys)
        ):
            raise ValueError(
                f"tactile_background_keys: expected one per tactile key ({len(self.tactile_keys)}), "
                f"found {len(self.tactile_background_keys)}"
            )
        if self.auxiliary_pass_layout not in AUXILIARY_PASS_LAYOUTS:
            raise ValueError(
                f"auxiliary_pass_layout must be one of {AUXILIARY_PASS_LAYOUTS}, "
                f"found {self.auxiliary_pass_layout!r}"
            )
        if self.sensor_attention not in SENSOR_ATTENTIONS:
            raise ValueError(
                f"sensor_attention must be one of {SENSOR_ATTENTIONS}, found {self.sensor_attention!r}"
            )
        if not 1 <= self.generative_combinations_per_step <= NUM_COMBINATIONS:
            raise ValueError(
                f"generative_combinations_per_step must be in 1..{NUM_COMBINATIONS}, found {self.generative_combinations_per_step}"
            )

    @property
    def background_keys(self) -> list[str]:
        """The background key of each tactile key (empty when subtraction is disabled)."""
        if self.tactile_background_keys is None:
            return [background_key(key) for key in self.tactile_keys]
        return list(self.tactile_background_keys)

    @property
    def sensor_keys(self) -> set[str]:
        return {
            *self.tactile_keys,
            *self.background_keys,
            self.audio_waveform_key,
            self.audio_mel_key,
            self.audio_valid_key,
        }

    @property
    def camera_keys(self) -> list[str]:
        return [k for k, ft in self.input_features.items() if ft.type is FeatureType.VISUAL]

    @property
    def reads_commands_when_acting(self) -> bool:
        """Whether acting needs the instruction's modal commands (the generative match token reads them)."""
        return self.match_token and self.match_source == "generative"

    @property
    def has_tactile(self) -> bool:
        return any(k in self.sensor_features for k in self.tactile_keys) or TACTILE in self.optional_sensors

    @property
    def has_audio(self) -> bool:
        keys = (self.audio_waveform_key, self.audio_mel_key)
        return any(k in self.sensor_features for k in keys) or AUDIO in self.optional_sensors

    def validate_features(self) -> None:
        """Routes features by key: FuSe sensors out of `input_features` into `sensor_features`.

        After this, `input_features` holds only what the backbone and LeRobot's normaliser should see
        (cameras and state), so neither tactile frames nor audio are ever normalised as state.
        Idempotent: a loaded checkpoint has already been routed.
        """
        kept, ignored = {}, []
        for key, feature in self.input_features.items():
            if key in self.sensor_keys:
                self.sensor_features[key] = feature
            elif (
                feature.type is FeatureType.VISUAL and key.startswith(f"{OBS_IMAGES}.")
            ) or key == OBS_STATE:
                kept[key] = feature
            else:
                ignored.append(key)
        if ignored:
            logging.info("FuSe ignores data set features it has no encoder for: %s", ", ".join(ignored))
        self.input_features = kept
        if not self.camera_keys:
            raise ValueError(
                f"FuSe needs at least one camera (an image feature under '{OBS_IMAGES}.'); input features "
                f"after routing: {sorted(kept)}"
            )
        if OBS_STATE not in kept:
            raise ValueError(f"FuSe needs '{OBS_STATE}' among the input features, found {sorted(kept)}")
        if ACTION not in self.output_features:
            raise ValueError(
                f"FuSe needs '{ACTION}' among the output features, found {sorted(self.output_features)}"
            )
        if not (self.has_tactile or self.has_audio):
            raise ValueError(
                f"FuSe found none of its sensors among the features: expected some of "
                f"{sorted(self.sensor_keys)}; found {sorted(self.sensor_features) or 'none'}"
            )
        for key in self.tactile_keys:
            if key not in self.sensor_features and TACTILE not in self.optional_sensors:
                raise ValueError(
                    f"tactile key '{key}' is not among the data set features (add 'tactile' to "
                    f"optional_sensors if some data has no touch)"
                )
        if self.reads_commands_when_acting and not self.has_tactile:
            raise ValueError(
                "match_source='generative' scores the instruction's tactile command against touch: expected "
                f"the tactile keys {list(self.tactile_keys)} among the features, found "
                f"{sorted(self.sensor_features) or 'none'}"
            )

    def add_sensor_file_features(self, root: str | Path | None) -> None:
        """Adds the features a data set keeps in FuSe sensor files (``meta/fuse_sensors.json``).

        LeRobot types only the parquet and video features of a data set; tactile frames and audio in the
        sensor-file layout (`lerobot_fuse.sensor_files`) are typed here the same way, and the waveform's
        sample rate is adopted from them. Idempotent; a data set in the row layout changes nothing.
        """
        from lerobot_fuse.sensor_files import SensorFiles, is_sensor_files_dataset

        if not is_sensor_files_dataset(root):
            return
        files = SensorFiles(root)
        for key, feature in files.policy_features().items():
            if key not in self.sensor_features:
                self.input_features.setdefault(key, feature)
        self.set_dataset_feature_metadata(files.features)

    def set_dataset_feature_metadata(self, features: dict[str, dict]) -> None:
        """Adopts the waveform's sample rate from the data set's feature info (LeRobot calls this hook).

        The recorded rate is the truth: a different configured rate would give a wrong spectrogram.
        """
        info = (features.get(self.audio_waveform_key) or {}).get("info") or {}
        rate = info.get("sample_rate")
        if rate is not None and int(rate) != self.audio_sample_rate:
            logging.warning(
                "audio_sample_rate: the data set records '%s' at %s Hz; using it instead of the configured %s Hz",
                self.audio_waveform_key,
                rate,
                self.audio_sample_rate,
            )
            self.audio_sample_rate = int(rate)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
        )

    @property
    def observation_delta_indices(self) -> list[int] | None:
        # Without history, None: LeRobot then reads each observation from the sample's own row instead of
        # querying one more (fully decoded) row per observation key, and adds no time axis. With history
        # LeRobot decodes every observation key over the window (the cameras' past frames are dropped by
        # `FuseHistoryProcessorStep`: it has one list for all keys).
        if self.n_obs_steps == 1:
            return None
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
