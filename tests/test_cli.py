"""Packaging: LeRobot discovers the plugin by its distribution name; `lerobot-fuse` has every subcommand."""

import os
import re
import subprocess
import sys
from pathlib import Path

from lerobot_fuse.cli import build_parser

BIN = Path(sys.executable).parent


def test_lerobot_train_lists_fuse_and_lerobot_eval_lists_fuse_sim():
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "USE_TF": "0"}
    train = subprocess.run(
        [str(BIN / "lerobot-train"), "--help"], capture_output=True, text=True, env=env, timeout=300
    )
    choices = re.search(r"policy\.type \{([^}]*)\}", train.stdout)
    assert choices is not None, train.stdout[-2000:]
    assert "fuse" in choices.group(1).split(",")
    evaluate = subprocess.run(
        [str(BIN / "lerobot-eval"), "--help"], capture_output=True, text=True, env=env, timeout=300
    )
    env_choices = re.search(r"env\.type \{([^}]*)\}", evaluate.stdout)
    assert env_choices is not None, evaluate.stdout[-2000:]
    assert "fuse_sim" in env_choices.group(1).split(",")


def test_every_subcommand_is_registered():
    parser = build_parser()
    subparsers = next(a for a in parser._actions if a.dest == "command")
    assert set(subparsers.choices) == {
        "make-tiny-backbone",
        "describe",
        "input-probe",
        "convert-layout",
        "edit-dataset",
        "convert",
        "check",
        "sim",
        "train",
        "reproduce",
    }


def test_recipe_tiny_model_size_and_the_package_cpu_flags_give_the_same_policy():
    # One definition (configs/model_size/tiny.yaml) reached two ways: the recipe and cpu_policy_flags().
    from lerobot_fuse.backbones.tiny_backbone import CPU_FUSE_OVERRIDES, cpu_policy_flags
    from lerobot_fuse.recipes.compose import recipe_args

    args = recipe_args(["model_size=tiny"])
    flags = cpu_policy_flags(audio_sample_rate=8000)
    assert len(flags) == len(CPU_FUSE_OVERRIDES) + 1 >= 10
    assert CPU_FUSE_OVERRIDES["audio_encoder_layers"] == (1, 1, 1, 1)
    assert [f for f in flags if f not in args] == []
