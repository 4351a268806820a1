"""FuSe's Hub model card, rendered the way LeRobot renders its own (`PreTrainedPolicy.generate_model_card`).

LeRobot's `push_model_to_hub` (called by ``lerobot-train --policy.push_to_hub=true`` and by
`policy.push_to_hub`) asks the policy for its card through `generate_model_card`; LeRobot's version maps
`base_model` only for its own policy types and knows nothing of FuSe's sensors or losses. `FusePolicy`
overrides that hook with `fuse_model_card`: the same `huggingface_hub.ModelCard.from_template` with a
`ModelCardData` header, from FuSe's own template (`lerobot_fuse/templates/fuse_modelcard_template.md`).
"""

from __future__ import annotations

import os
from importlib.resources import files
from typing import Any

TEMPLATE = "fuse_modelcard_template.md"
MAX_TASKS = 10


def _hub_id(path: str | None) -> str | None:
    """`path` when it names a Hub repository (``owner/name``), None for a local directory."""
    if not path or os.path.exists(path) or path.count("/") != 1 or path.startswith((".", "/", "~")):
        return None
    return path


def card_context(policy, cfg: Any | None = None, dataset_meta: Any | None = None) -> dict[str, Any]:
    """The values FuSe's template shows, from the policy's config, the train config and the data set."""
    from lerobot import __version__ as lerobot_version
    from lerobot.utils.constants import OBS_STATE

    config = policy.config
    features = {**config.input_features, **config.sensor_features}
    context: dict[str, Any] = {
        "lerobot_version": lerobot_version,
        "policy_repo_id": getattr(config, "repo_id", None),
        "base_model": _hub_id(config.backbone_path),
        "backbone": {
            "type": config.backbone_type,
            "path": config.backbone_path,
            "loaded": config.load_backbone_weights,
            "train_vlm": config.train_vlm,
        },
        "action": config.action_feature,
        "chunk_size": config.chunk_size,
        "n_action_steps": config.n_action_steps,
        "denoising_steps": config.num_denoising_steps,
        "cameras": [{"key": k, "shape": tuple(features[k].shape)} for k in config.camera_keys],
        "state": {"key": OBS_STATE, "shape": tuple(features[OBS_STATE].shape)},
        "optional_sensors": list(config.optional_sensors),
        "tactile": None,
        "audio": None,
        "losses": {
            "beta": config.beta,
            "lambda_": config.lambda_,
            "rephrase_prob": config.rephrase_prob if config.sample_instructions else 0,
            "readouts": config.num_readout_tokens,
            "contrastive_dim": config.contrastive_dim,
            "generative_layers": config.generative_layers,
            "generative_width": config.generative_width,
            "combinations": config.generative_combinations_per_step,
        },
        "robot_type": None,
        "dataset": None,
        "training": None,
    }
    if config.has_tactile:
        context["tactile"] = {
            "inputs": list(config.tactile_keys),
            "backgrounds": config.background_keys,
            "size": config.tactile_size,
            "encoder": config.tactile_encoder,
            "weights": f"initialised from `{config.tactile_checkpoint}`"
            if config.tactile_checkpoint
            else "random init",
            "tokens": config.tactile_tokens_per_sensor,
        }
    if config.has_audio:
        context["audio"] = {
            "waveform_key": config.audio_waveform_key,
            "mel_key": config.audio_mel_key,
            "valid_key": config.audio_valid_key,
            "sample_rate": config.audio_sample_rate,
            "n_mels": config.audio_n_mels,
            "frames": config.audio_frames,
            "n_fft": config.audio_n_fft,
            "layers": tuple(config.audio_encoder_layers),
            "tokens": config.audio_tokens,
        }
    if cfg is not None:
        optimizer = getattr(cfg, "optimizer", None)
        context["training"] = {
            "steps": cfg.steps,
            "batch_size": cfg.batch_size,
            "optimizer": getattr(optimizer, "type", None),
            "lr": getattr(optimizer, "lr", None),
        }
    if dataset_meta is not None:
        tasks = [str(task) for task in dataset_meta.tasks.index]
        context["dataset"] = {
            "repo_id": dataset_meta.repo_id,
            "episodes": dataset_meta.total_episodes,
            "frames": dataset_meta.total_frames,
            "fps": dataset_meta.fps,
            "tasks": tasks[:MAX_TASKS]
            + ([f"... {len(tasks) - MAX_TASKS} more"] if len(tasks) > MAX_TASKS else []),
        }
        context["robot_type"] = dataset_meta.robot_type
    return context


def fuse_model_card(
    policy,
    dataset_repo_id: str | None,
    license: str | None,
    tags: list[str] | None,
    cfg: Any | None = None,
    dataset_meta: Any | None = None,
):
    """FuSe's `huggingface_hub.ModelCard` (the arguments of `PreTrainedPolicy.generate_model_card`)."""
    from huggingface_hub import ModelCard, ModelCardData

    context = card_context(policy, cfg, dataset_meta)
    sensors = [name for name in ("tactile", "audio") if context[name]]
    card_data = ModelCardData(
        license=license or "apache-2.0",
        library_name="lerobot",
        pipeline_tag="robotics",
        tags=sorted(set(tags or []) | {"robotics", "lerobot", "fuse", "multimodal", *sensors}),
        model_name="fuse",
        datasets=[dataset_repo_id] if dataset_repo_id else None,
        base_model=context["base_model"],
    )
    template = files("lerobot_fuse.templates").joinpath(TEMPLATE).read_text(encoding="utf-8")
    return ModelCard.from_template(card_data, template_str=template, license=card_data.license, **context)
