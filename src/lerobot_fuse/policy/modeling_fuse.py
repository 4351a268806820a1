"""FusePolicy: a pretrained backbone that also sees touch and sound, grounded by FuSe's auxiliary losses.

`FusePolicy` is LeRobot's glue (loss dict, action queue, checkpoint loading); `FuseModel` holds the
FuSe modules: the sensor encoders (`encoders.py`), the language readouts (`readouts.py`), the two
auxiliary heads (`contrastive.py`, `generative.py`) and the backbone adapter (`backbones/`), with the
attention rules of `attention.py`. One training step runs the action pass and the auxiliary passes:
the contrastive pass (all sensors, no language) and the generative passes (one per sampled sensor
combination, holding only that combination's tokens, no language), passes of similar length stacked
along the batch into one trunk call (`auxiliary_pass_layout` names the alternatives).
"""

from __future__ import annotations

import logging
import random
from collections import deque

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE
from torch import Tensor, nn

from lerobot_fuse.attention import Role, TokenGroup
from lerobot_fuse.backbones import Observation, make_backbone
from lerobot_fuse.contrastive import ContrastiveHead, text_identity
from lerobot_fuse.encoders import AudioEncoder, TactileEncoder
from lerobot_fuse.generative import DescriptionDecoder, combination_index
from lerobot_fuse.history import HISTORY, STATE_WINDOW, HistoryQueue, ObservationHistory, split_window
from lerobot_fuse.match_token import (
    GENERATIVE_MATCH_SENSORS,
    MATCH,
    MatchToken,
    contrastive_score,
    generative_score,
)
from lerobot_fuse.policy.configuration_fuse import FuseConfig
from lerobot_fuse.policy.input_checks import check_finite
from lerobot_fuse.readouts import AttentionPooling, LanguageReadouts
from lerobot_fuse.training_dataset import set_training_dataset_root
from lerobot_fuse.vocabulary import (
    AUDIO,
    COMBINATIONS,
    COMMAND_INDEX,
    COMMAND_MASK,
    COMMAND_TOKENS,
    COMMAND_VALID,
    CONTRASTIVE_COMMANDS,
    MODALITIES,
    TACTILE,
    VISUAL,
)


def _require(batch: dict[str, Tensor], key: str, what: str) -> Tensor:
    if key not in batch:
        raise KeyError(f"batch lacks '{key}' ({what}); keys present: {sorted(batch)}")
    return batch[key]


def _check_sensor(key: str, x: Tensor, expected: tuple[int, ...]) -> None:
    if tuple(x.shape[1:]) != expected:
        raise ValueError(
            f"'{key}': expected shape (B, {', '.join(map(str, expected))}), found {tuple(x.shape)}"
        )
    if not x.is_floating_point():
        raise ValueError(f"'{key}': expected a float tensor, found {x.dtype}")
    check_finite(key, x)  # the preprocessor checked the raw inputs; this guards batches built by hand


class FuseModel(nn.Module):
    """The FuSe network around a backbone."""

    def __init__(self, config: FuseConfig):
        super().__init__()
        self.config = config
        self.backbone = make_backbone(config)
        width = self.backbone.width
        self.tactile_encoder = (
            TactileEncoder(
                out_dim=width,
                num_sensors=len(config.tactile_keys),
                model_name=config.tactile_encoder,
                image_size=config.tactile_size,
                tokens_per_sensor=config.tactile_tokens_per_sensor,
                width=config.tactile_encoder_width,
                depth=config.tactile_encoder_depth,
                checkpoint=config.tactile_checkpoint,
                freeze=config.freeze_tactile_encoder,
            )
            if config.has_tactile
            else None
        )
        self.audio_encoder = (
            AudioEncoder(
                out_dim=width,
                num_tokens=config.audio_tokens,
                layers=tuple(config.audio_encoder_layers),
                channels=tuple(config.audio_encoder_channels),
                groups=config.audio_encoder_groups,
            )
            if config.has_audio
            else None
        )
        self.readouts = LanguageReadouts(config.num_readout_tokens, width)
        pooling = AttentionPooling(width, config.pooling_heads)
        self.contrastive = ContrastiveHead(
            width, config.contrastive_dim, pooling, config.contrastive_temperature_init
        )
        tokenizer = self.backbone.tokenizer
        self.decoder = DescriptionDecoder(
            vocab_size=len(tokenizer),
            context_dim=width,
            width=config.generative_width,
            num_layers=config.generative_layers,
            num_heads=config.generative_heads,
            max_length=config.max_description_length,
            eos_token_id=tokenizer.eos_token_id
            if tokenizer.eos_token_id is not None
            else tokenizer.pad_token_id,
        )
        self.history = (
            ObservationHistory(config.n_obs_steps, config.input_features[OBS_STATE].shape[0], width)
            if config.n_obs_steps > 1
            else None
        )
        self.match_token = MatchToken(width) if config.match_token else None
        self._rng = random.Random(0)

    # --- observation tokens -------------------------------------------------------------------
    @property
    def sensor_role(self) -> Role:
        """The attention role of FuSe's tokens in the prefix (`FuseConfig.sensor_attention`)."""
        return Role.SENSOR if self.config.sensor_attention == "after_context" else Role.CONTEXT

    def sensor_groups(self, batch: dict[str, Tensor]) -> dict[str, TokenGroup]:
        """Tactile and audio token groups; absent optional sensors and invalid audio are masked."""
        config = self.config
        batch_size = batch[OBS_LANGUAGE_TOKENS].shape[0]
        device = batch[OBS_LANGUAGE_TOKENS].device
        groups = {}
        if self.tactile_encoder is not None:
            size = config.tactile_size
            window = config.n_obs_steps
            frames, present = [], []
            for key in config.tactile_keys:
                if key in batch:
                    image = batch[key]
                    if window > 1:  # (B, window, 3, s, s), oldest first
                        past, current = split_window(key, image, 4, window)
                        _check_sensor(key, current, (3, size, size))
                        image = torch.cat([past, current[:, None]], dim=1)
                    else:
                        image = image[:, -1] if image.ndim == 5 else image
                        _check_sensor(key, image, (3, size, size))
                    frames.append(image)
                    present.append(torch.ones(batch_size, dtype=torch.bool, device=device))
                elif TACTILE in config.optional_sensors:
                    shape = (batch_size, window, 3, size, size) if window > 1 else (batch_size, 3, size, size)
                    frames.append(torch.zeros(shape, device=device))
                    present.append(torch.zeros(batch_size, dtype=torch.bool, device=device))
                else:
                    _require(
                        batch, key, f"a required tactile image (B, 3, {size}, {size}) after preprocessing"
                    )
            mask = torch.stack(present, dim=1).repeat_interleave(config.tactile_tokens_per_sensor, dim=1)
            if window > 1:
                tokens = self.history.tactile_tokens(self.tactile_encoder, torch.stack(frames, dim=2))
                mask = mask[:, None].expand(-1, window, -1).flatten(1)
            else:
                tokens = self.tactile_encoder(torch.stack(frames, dim=1))
            groups[TACTILE] = TokenGroup(TACTILE, self.sensor_role, tokens, mask)
        if self.audio_encoder is not None:
            key = config.audio_mel_key
            expected = (config.audio_n_mels, config.audio_frames)
            if key in batch:
                mel = batch[key]
                _check_sensor(key, mel, expected)
                present = torch.ones(batch_size, dtype=torch.bool, device=device)
                if config.audio_valid_key in batch:
                    valid = batch[config.audio_valid_key].reshape(batch_size, -1)[:, -1]
                    present = present & (valid > 0.5)
            elif AUDIO in config.optional_sensors:
                mel = torch.full((batch_size, *expected), -1.0, device=device)
                present = torch.zeros(batch_size, dtype=torch.bool, device=device)
            else:
                _require(
                    batch,
                    key,
                    f"the required audio spectrogram (B, {expected[0]}, {expected[1]}), made by the preprocessor "
                    f"from '{config.audio_waveform_key}'",
                )
            tokens = self.audio_encoder(mel)
            groups[AUDIO] = TokenGroup(
                AUDIO, self.sensor_role, tokens, present[:, None].expand(-1, tokens.shape[1])
            )
        return groups

    def observation_groups(self, batch: dict[str, Tensor]) -> tuple[Observation, dict[str, TokenGroup]]:
        """The backbone's observation tokens (one adapter call) and FuSe's sensor groups.

        With observation history the past states join the sensor groups as `HISTORY` (no sensor of the
        auxiliary passes, so only the action pass shows them); with `match_token` so does the `MATCH`
        token, the score of this observation against the instruction (`config.match_source`).
        """
        _require(batch, OBS_LANGUAGE_TOKENS, "the tokenised instruction")
        _require(batch, OBS_LANGUAGE_ATTENTION_MASK, "the instruction's attention mask")
        observation, sensors = self.backbone.embed_observation(batch), self.sensor_groups(batch)
        if self.history is not None:
            state = _require(batch, OBS_STATE, "the state")
            window = batch.get(STATE_WINDOW, state)  # no window given: the current frame repeated
            past, _ = split_window(STATE_WINDOW, window, 2, self.config.n_obs_steps)
            tokens = self.history.state_tokens(past, state)
            mask = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)
            sensors[HISTORY] = TokenGroup(HISTORY, self.sensor_role, tokens, mask)
        if self.match_token is not None:
            with torch.no_grad():  # behaviour cloning never trains the auxiliary heads through the token
                score, present = self._match_score(batch, observation, sensors)
            sensors[MATCH] = self.match_token(score, present, self.sensor_role)
        return observation, sensors

    def _match_score(
        self, batch: dict[str, Tensor], observation: Observation, sensors: dict[str, TokenGroup]
    ) -> tuple[Tensor, Tensor | None]:
        """The match token's score (B,) and which samples have one (None: all)."""
        if self.config.match_source == "contrastive":
            readouts = self.readout_outputs(observation, sensors, [frozenset(MODALITIES)])[0]
            score = contrastive_score(
                self.contrastive,
                readouts,
                self.backbone.text_features(batch[OBS_LANGUAGE_TOKENS]),
                batch[OBS_LANGUAGE_ATTENTION_MASK].bool(),
            )
            return score, None
        needed = "the modal commands (the FuSe language step adds them when match_source='generative')"
        index = COMMAND_INDEX[GENERATIVE_MATCH_SENSORS]
        tokens = _require(batch, COMMAND_TOKENS, needed)[:, index]
        mask = _require(batch, COMMAND_MASK, needed)[:, index].bool()
        valid = _require(batch, COMMAND_VALID, needed)[:, index].bool()
        readouts = self.readout_outputs(observation, sensors, [GENERATIVE_MATCH_SENSORS])[0]
        score = generative_score(self.decoder, readouts, tokens, mask)
        return torch.where(valid, score, torch.zeros_like(score)), valid

    def action_prefix(self, observation: Observation, sensors: dict[str, TokenGroup]) -> list[TokenGroup]:
        return self.backbone.prefix(observation, list(sensors.values()), with_language=True)

    # --- auxiliary passes ---------------------------------------------------------------------
    def readout_outputs(
        self,
        observation: Observation,
        sensors: dict[str, TokenGroup],
        passes: list[frozenset[str]],
    ) -> Tensor:
        """Readout outputs (P, B, R, D) of one trunk call holding P no-language passes.

        Each pass shows only the sensors it names ("visual" = the cameras). With the "packed" layout the
        other sensors' tokens are left out of the pass and passes of similar length are stacked along
        the batch (`Backbone.encode_segments`); with "masked" every pass holds the whole prefix, the
        other sensors masked, and the passes are batched. Both give the same outputs
        (`lerobot_fuse.attention`: hidden tokens change nothing). "shared_cameras" computes the camera
        tokens once, attending to cameras only, and every pass that shows them reads them
        (`Backbone.encode_shared`): passes without cameras or with cameras alone are unchanged, the
        others differ in that their camera tokens do not see the pass's tactile or audio tokens.
        """
        batch_size = observation.batch_size
        readouts = self.readouts.group(batch_size)
        # The backbone's prefix without language (`Backbone.prefix`), each group tagged with its sensor.
        cameras = {id(g) for g in observation.cameras}
        sensor_of = {id(g): name for name, g in sensors.items()}
        prefix = self.backbone.prefix(observation, list(sensors.values()), with_language=False)
        named = [(VISUAL if id(g) in cameras else sensor_of.get(id(g)), g) for g in prefix]
        named.append((None, readouts))
        layout = self.config.auxiliary_pass_layout
        if layout == "shared_cameras" and any(VISUAL in shown for shown in passes):
            shared = [g for sensor, g in named if sensor == VISUAL]
            segments = [
                [g for sensor, g in named if sensor is None or (sensor != VISUAL and sensor in shown)]
                for shown in passes
            ]
            outputs = self.backbone.encode_shared(shared, segments, [VISUAL in shown for shown in passes])
            return torch.stack([out[:, -readouts.tokens.shape[1] :] for out in outputs])
        if layout != "masked":  # "packed", and "shared_cameras" when no pass shows the cameras
            segments = [[g for sensor, g in named if sensor is None or sensor in shown] for shown in passes]
            outputs = self.backbone.encode_segments(segments)
            return torch.stack([out[:, -readouts.tokens.shape[1] :] for out in outputs])
        merged = []
        for sensor, group in named:
            masks = [group.mask & (sensor is None or sensor in shown) for shown in passes]
            merged.append(
                TokenGroup(
                    group.name, group.role, group.tokens.repeat(len(passes), 1, 1), torch.cat(masks, dim=0)
                )
            )
        outputs = self.backbone.encode(merged)[:, -readouts.tokens.shape[1] :]
        return outputs.reshape(len(passes), batch_size, *outputs.shape[1:])

    def auxiliary_losses(
        self, batch: dict[str, Tensor], observation: Observation, sensors: dict[str, TokenGroup]
    ) -> tuple[Tensor, Tensor]:
        config = self.config
        tokens = _require(batch, COMMAND_TOKENS, "the modal commands, tokenised by the FuSe language step")
        token_mask = _require(batch, COMMAND_MASK, "the modal commands' attention mask")
        valid = _require(batch, COMMAND_VALID, "the modal commands' validity bits")
        combos = list(COMBINATIONS)
        if config.generative_combinations_per_step < len(combos):
            combos = self._rng.sample(combos, config.generative_combinations_per_step)
        everything = frozenset(MODALITIES)
        contrastive_passes = [everything] if config.lambda_ > 0 else []
        passes = contrastive_passes + (combos if config.beta > 0 else [])
        # The all-sensor generative pass is the contrastive pass: "packed" and "shared_cameras" run it once.
        generative_index = list(range(len(contrastive_passes), len(passes)))
        if config.auxiliary_pass_layout != "masked":
            passes = list(dict.fromkeys(passes))
            generative_index = [passes.index(c) for c in combos] if config.beta > 0 else []
        outputs = self.readout_outputs(observation, sensors, passes)
        zero = outputs.sum() * 0.0
        contrastive, generative = zero, zero
        if config.lambda_ > 0:
            observation = self.contrastive.embed_observation(outputs[0])
            command_tokens = tokens[:, list(CONTRASTIVE_COMMANDS)]
            features = self.backbone.text_features(command_tokens.flatten(0, 1))
            language = self.contrastive.embed_language(
                features, token_mask[:, list(CONTRASTIVE_COMMANDS)].flatten(0, 1)
            )
            language = language.reshape(*command_tokens.shape[:2], -1)
            text_ids = text_identity(command_tokens, token_mask[:, list(CONTRASTIVE_COMMANDS)])
            contrastive = self.contrastive.loss(
                observation, language, valid[:, list(CONTRASTIVE_COMMANDS)], text_ids
            )
        if config.beta > 0:
            generative_outputs = outputs[generative_index]
            command = [COMMAND_INDEX[c] for c in combos]
            batch_size = tokens.shape[0]
            modality = torch.tensor(
                [COMBINATIONS.index(c) for c in combos], device=tokens.device
            ).repeat_interleave(batch_size)
            generative = self.decoder.loss(
                generative_outputs.flatten(0, 1),
                modality,
                tokens[:, command].transpose(0, 1).flatten(0, 1),
                token_mask[:, command].transpose(0, 1).flatten(0, 1),
                valid[:, command].transpose(0, 1).flatten(),
            )
        return contrastive, generative

    def forward(
        self, batch: dict[str, Tensor], noise: Tensor | None = None, time: Tensor | None = None
    ) -> dict:
        """Training losses: the per-element action loss and the two auxiliary losses."""
        actions = _require(batch, ACTION, "the action chunk")
        observation, sensors = self.observation_groups(batch)
        action_losses = self.backbone.action_loss(
            self.action_prefix(observation, sensors), observation, actions, noise=noise, time=time
        )
        contrastive = generative = action_losses.sum() * 0.0
        if self.config.beta > 0 or self.config.lambda_ > 0:
            contrastive, generative = self.auxiliary_losses(batch, observation, sensors)
        return {"action_losses": action_losses, "contrastive": contrastive, "generative": generative}

    @torch.no_grad()
    def describe(
        self, batch: dict[str, Tensor], sensors: tuple[str, ...], max_length: int | None = None
    ) -> list[str]:
        observation, sensor_groups = self.observation_groups(batch)
        combo = COMBINATIONS[combination_index(sensors)]
        outputs = self.readout_outputs(observation, sensor_groups, [combo])[0]
        modality = torch.full((outputs.shape[0],), COMBINATIONS.index(combo), device=outputs.device)
        ids = self.decoder.generate(outputs, modality, max_length)
        return [self.backbone.tokenizer.decode(row, skip_special_tokens=True).strip() for row in ids]


class FusePolicy(PreTrainedPolicy):
    """LeRobot policy wrapper of `FuseModel` (``--policy.type=fuse``)."""

    config_class = FuseConfig
    name = "fuse"

    def __init__(self, config: FuseConfig, *, weights_from_checkpoint: bool = False, **kwargs):
        """Builds the model and, when `config.load_backbone_weights`, loads the backbone checkpoint.

        Args:
            config: The FuSe config.
            weights_from_checkpoint: The caller loads a FuSe checkpoint's weights next (set by
                `from_pretrained`), so the backbone checkpoint is not read.
            **kwargs: `dataset_stats` and `dataset_meta` passed by LeRobot's factory (the processors
                normalise and read the language table; `dataset_meta` only names the sensor-file features).
        """
        super().__init__(config)
        dataset_meta = kwargs.get("dataset_meta")
        # Built from a checkpoint for training: LeRobot loads that checkpoint's processor steps next, and
        # they must read this data set's files (otherwise nothing is recorded).
        root = getattr(dataset_meta, "root", None) if weights_from_checkpoint else None
        set_training_dataset_root(root, config.reads_commands_when_acting)
        if dataset_meta is not None:
            config.add_sensor_file_features(getattr(dataset_meta, "root", None))
        config.validate_features()
        self.config = config
        self.model = FuseModel(config)
        if config.load_backbone_weights and not weights_from_checkpoint:
            self._load_backbone()
        self.reset()

    def _load_backbone(self) -> None:
        report = self.model.backbone.load_pretrained_weights()
        backbone_names = {f"backbone.{k}" for k in report["loaded"]}
        # Modules the backbone adapter adds beside LeRobot's (multi_task_dit) are named one level deeper.
        new = sorted(
            {
                ".".join(n.split(".")[: 2 if n.startswith("backbone.") else 1])
                for n, _ in self.model.named_parameters()
                if n not in backbone_names
            }
        )
        logging.info(
            "FuSe: %d backbone tensors loaded from %s; missing in checkpoint: %s; unexpected: %s; shape "
            "mismatch (left random): %s; new modules (random init): %s",
            len(report["loaded"]),
            self.config.backbone_path,
            report["missing"] or "none",
            report["unexpected"] or "none",
            report["mismatched"] or "none",
            ", ".join(new),
        )
        self.backbone_load_report = report

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs):
        """Loads a FuSe checkpoint (see `PreTrainedPolicy.from_pretrained` for the arguments).

        The checkpoint's weights include the backbone's, so the backbone checkpoint is not read:
        LeRobot's `from_pretrained` hands keyword arguments it does not know to the constructor
        (``cls(config, **kwargs)``), and `PreTrainedConfig.from_pretrained` ignores them.
        """
        return super().from_pretrained(pretrained_name_or_path, weights_from_checkpoint=True, **kwargs)

    def generate_model_card(
        self,
        dataset_repo_id: str,
        model_type: str,
        license: str | None,
        tags: list[str] | None,
        cfg=None,
        dataset_meta=None,
    ):
        """FuSe's Hub card (backbone as `base_model`, sensors, losses, data set, how to describe).

        The hook LeRobot's `push_model_to_hub` calls; validated against the Hub's schema as LeRobot does.
        """
        from lerobot_fuse.policy.model_card import fuse_model_card

        card = fuse_model_card(self, dataset_repo_id, license, tags, cfg=cfg, dataset_meta=dataset_meta)
        card.validate()
        return card

    def get_optim_params(self):
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)
        window = self.config.n_obs_steps
        self._history = HistoryQueue(window, list(self.config.tactile_keys)) if window > 1 else None

    def forward(self, batch: dict[str, Tensor], noise: Tensor | None = None, time: Tensor | None = None):
        """Training loss: ``bc + beta * generative + lambda * contrastive``, each part logged."""
        out = self.model(batch, noise=noise, time=time)
        losses = out["action_losses"]
        is_pad = batch.get("action_is_pad")
        if is_pad is None:
            bc = losses.mean()
        else:
            keep = (~is_pad.bool()).unsqueeze(-1).float()
            bc = (losses * keep).sum() / (keep.sum() * losses.shape[-1]).clamp_min(1.0)
        loss = bc + self.config.beta * out["generative"] + self.config.lambda_ * out["contrastive"]
        info = {
            "loss_bc": bc.item(),
            "loss_generative": out["generative"].item(),
            "loss_contrastive": out["contrastive"].item(),
            "contrastive_temperature": self.model.contrastive.temperature.item(),
        }
        return loss, info

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        self.eval()
        observation, sensors = self.model.observation_groups(batch)
        prefix = self.model.action_prefix(observation, sensors)
        return self.model.backbone.sample_actions(prefix, observation, noise=noise)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        self.eval()
        if self._history is not None:  # every step's frame, also when the chunk still has actions
            batch = self._history.push(batch)
        if not self._action_queue:
            chunk = self.predict_action_chunk(batch, noise=noise)
            self._action_queue.extend(chunk.transpose(0, 1)[: self.config.n_action_steps])
        return self._action_queue.popleft()

    @torch.no_grad()
    def describe(
        self,
        observation: dict[str, Tensor],
        sensors: tuple[str, ...] = ("tactile",),
        max_length: int | None = None,
    ) -> list[str]:
        """Describes in words what the chosen sensors perceive (greedy decoding), one string per sample.

        Args:
            observation: A preprocessed batch (the output of the FuSe preprocessor), as for `select_action`.
            sensors: A non-empty subset of ("visual", "tactile", "audio"); the others are masked.
            max_length: Token limit (at most `max_description_length`).
        """
        self.eval()
        return self.model.describe(observation, tuple(sensors), max_length)
