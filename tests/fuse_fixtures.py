"""Tiny fixtures for the policy tests: a FuSe config on the tiny backbone, raw batches, a tiny data set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_fuse.backbones.tiny_backbone import CPU_FUSE_OVERRIDES
from lerobot_fuse.language import InstructionEntry, LanguageTable, button_commands, template_commands

# Every registered backbone; tests parameterised over `backbone_type` run once per entry.
BACKBONE_TYPES = ("smolvla", "pi0", "pi05", "multi_task_dit")
CAMERA = "observation.images.primary"
TACTILE = ("observation.tactile.left", "observation.tactile.right")
WAVEFORM = "observation.audio.waveform"
VALID = "observation.audio.valid"
STATE = "observation.state"
SAMPLE_RATE = 4000
IMAGE_HW = (32, 32)
TACTILE_HW = (24, 24)

TASKS = {
    "Grab the silver keys.": template_commands("silver keys", "silver, large", "metallic, sharp", "jangly"),
    "Grab the yellow block.": template_commands(
        "yellow block", "yellow, rectangle", "wooden, matte", "solid"
    ),
    "Push the red button.": button_commands("red", "whistling"),
}

# Small encoders and heads so a training step takes well under a second on a CPU.
TINY_OVERRIDES = dict(CPU_FUSE_OVERRIDES, audio_sample_rate=SAMPLE_RATE)


def open_fused_conditioning(policy, seed: int = 0) -> None:
    """multi_task_dit: draws the DiT's adaLN columns that read the pooled fusion vector, as training would.

    They start at zero (so that FuSe starts as the bare policy), which keeps FuSe's new tokens away from
    the actions at initialisation; a test that checks that a token reaches the actions opens them first.
    The other backbones read the new tokens from the start: nothing to do.
    """
    backbone = policy.model.backbone
    if backbone.module_name != "dit":
        return
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for block in backbone.dit.noise_predictor.transformer_blocks:
            weight = block.adaLN_modulation[-1].weight
            weight[:, -backbone.width :] = (
                torch.randn(weight.shape[0], backbone.width, generator=generator) * 0.5
            )


def input_features() -> dict[str, PolicyFeature]:
    visual, state = FeatureType.VISUAL, FeatureType.STATE
    features = {CAMERA: PolicyFeature(visual, (3, *IMAGE_HW))}
    for key in TACTILE:
        features[key] = PolicyFeature(visual, (3, *TACTILE_HW))
        features[f"{key}_background"] = PolicyFeature(visual, (3, *TACTILE_HW))
    features[WAVEFORM] = PolicyFeature(state, (SAMPLE_RATE,))
    features[VALID] = PolicyFeature(state, (1,))
    features[STATE] = PolicyFeature(state, (8,))
    return features


def language_table() -> LanguageTable:
    table = LanguageTable()
    for task, commands in TASKS.items():
        table.add(task, InstructionEntry.from_commands(commands))
    return table


def tiny_config(backbone_dir: Path, **overrides):
    from lerobot_fuse.policy import FuseConfig

    values = dict(
        backbone_path=str(backbone_dir),
        device="cpu",
        push_to_hub=False,
        input_features=input_features(),
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        **TINY_OVERRIDES,
    )
    values.update(overrides)
    return FuseConfig(**values)


def raw_batch(batch_size: int = 4, seed: int = 0, tasks: list[str] | None = None) -> dict:
    """A batch as LeRobot's data loader gives it (float images in [0, 1], actions, task strings)."""
    generator = torch.Generator().manual_seed(seed)
    batch = {}
    for key, feature in input_features().items():
        batch[key] = torch.rand(batch_size, *feature.shape, generator=generator)
    batch[WAVEFORM] = batch[WAVEFORM] * 2 - 1
    batch[VALID] = torch.ones(batch_size, 1)
    batch["action"] = torch.randn(batch_size, 4, 7, generator=generator)
    batch["action_is_pad"] = torch.zeros(batch_size, 4, dtype=torch.bool)
    names = list(TASKS)
    batch["task"] = tasks or [names[i % len(names)] for i in range(batch_size)]
    return batch


def write_tiny_dataset(
    root: Path, repo_id: str = "local/fuse_tiny", episodes: int = 3, frames: int = 6
) -> Path:
    """A LeRobotDataset v3 in the project's schema (DESIGN section 3) with its language table."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        CAMERA: {"dtype": "image", "shape": (*IMAGE_HW, 3), "names": ["height", "width", "channels"]},
        STATE: {"dtype": "float32", "shape": (8,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
        WAVEFORM: {
            "dtype": "float32",
            "shape": (SAMPLE_RATE,),
            "names": None,
            "info": {"sample_rate": SAMPLE_RATE},
        },
        VALID: {"dtype": "float32", "shape": (1,), "names": None},
        "observation.imu": {"dtype": "float32", "shape": (9,), "names": None},
    }
    for key in TACTILE:
        for suffix in ("", "_background"):
            features[key + suffix] = {
                "dtype": "image",
                "shape": (*TACTILE_HW, 3),
                "names": ["height", "width", "channels"],
            }
    dataset = LeRobotDataset.create(repo_id=repo_id, fps=5, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    names = list(TASKS)
    for episode in range(episodes):
        backgrounds = {key: rng.integers(0, 255, (*TACTILE_HW, 3), dtype=np.uint8) for key in TACTILE}
        for _ in range(frames):
            frame = {
                CAMERA: rng.integers(0, 255, (*IMAGE_HW, 3), dtype=np.uint8),
                STATE: rng.standard_normal(8).astype(np.float32),
                "action": rng.standard_normal(7).astype(np.float32),
                WAVEFORM: (rng.standard_normal(SAMPLE_RATE) * 0.1).astype(np.float32),
                VALID: np.array([float(episode % 2 == 0)], dtype=np.float32),
                "observation.imu": rng.standard_normal(9).astype(np.float32),
                "task": names[episode % len(names)],
            }
            for key in TACTILE:
                frame[key] = rng.integers(0, 255, (*TACTILE_HW, 3), dtype=np.uint8)
                frame[f"{key}_background"] = backgrounds[key]
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    language_table().save(Path(root) / "meta" / "fuse_language.json")
    return Path(root)
