"""Hydra recipes -> TrainPipelineConfig: composition, overrides, typos, the printed command, a real run."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from fuse_fixtures import SAMPLE_RATE

from lerobot_fuse.recipes.compose import (
    RecipeError,
    config_groups,
    decode_train_config,
    load_recipe,
    recipe_args,
)

LEROBOT_TRAIN = str(Path(sys.executable).with_name("lerobot-train"))


def test_bag_recipe_with_overrides_gives_the_expected_train_config():
    config, args = load_recipe(["experiment=bag", "policy.beta=0", "steps=2000"])
    policy = config.policy
    assert type(policy).__name__ == "FuseConfig"
    assert policy.beta == 0.0 and policy.lambda_ == 1.0
    assert config.steps == 2000 and config.batch_size == 1024
    assert config.dataset.repo_id == "fuse_sim/bag"
    # Paper defaults: AdamW (wd 0.01, clip 1), cosine decaying over the run's steps after a 2k warmup.
    assert (policy.optimizer_lr, policy.optimizer_weight_decay, policy.optimizer_grad_clip_norm) == (
        3e-4,
        0.01,
        1.0,
    )
    assert policy.scheduler_warmup_steps == 2000 and policy.scheduler_decay_steps == 2000
    assert policy.chunk_size == 4 and policy.backbone_path == "lerobot/smolvla_base"
    assert policy.audio_sample_rate == 8000  # the simulator's microphone
    assert "--policy.beta=0" in args and "--steps=2000" in args


def test_each_experiment_sets_what_it_is_about():
    no_aux, _ = load_recipe(["experiment=no_aux"])
    assert (no_aux.policy.beta, no_aux.policy.lambda_) == (0.0, 0.0)
    contrastive, _ = load_recipe(["experiment=contrastive_only"])
    assert (contrastive.policy.beta, contrastive.policy.lambda_) == (0.0, 1.0)
    generative, _ = load_recipe(["experiment=generative_only"])
    assert (generative.policy.beta, generative.policy.lambda_) == (1.0, 0.0)
    scratch, _ = load_recipe(["experiment=scratch"])
    assert scratch.policy.load_backbone_weights is False
    pretrain, _ = load_recipe(["experiment=pretrain_backbone", "backbone=tiny"])
    assert type(pretrain.policy).__name__ == "SmolVLAConfig"
    assert (
        pretrain.policy.vlm_model_name == "outputs/tiny_backbone/vlm" and pretrain.policy.num_vlm_layers == 4
    )
    assert pretrain.dataset.repo_id == "fuse_sim/vision"
    # Pretraining from a random VLM trains its camera encoder (SmolVLA freezes it by default).
    assert pretrain.policy.freeze_vision_encoder is False and pretrain.policy.train_expert_only is False
    # From a grounded backbone: finetune its checkpoint with the VLM frozen, the expert reading it.
    grounded = recipe_args(["experiment=pretrain_grounded", "backbone=cpu"])
    assert "--policy.path=outputs/cpu_backbone" in grounded
    assert "--policy.vlm_model_name=outputs/cpu_backbone/vlm" in grounded
    assert "--policy.train_expert_only=true" in grounded and "--policy.freeze_vision_encoder=true" in grounded
    # Vision-only finetuning continues from the backbone checkpoint: --policy.path, never --policy.type.
    vision = recipe_args(["experiment=vision_only"])
    assert "--policy.path=lerobot/smolvla_base" in vision
    assert not any(a.startswith("--policy.type") or "tactile" in a for a in vision)
    widowx, _ = load_recipe(["experiment=widowx"])
    assert widowx.policy.optional_sensors == ["audio"] and widowx.policy.audio_sample_rate == 44_100
    assert set(config_groups()) == {"policy", "dataset", "backbone", "sensors", "model_size", "experiment"}


def test_a_typo_in_an_override_is_an_error_naming_it():
    with pytest.raises(RecipeError, match=r"'policy\.bta'.*override 'policy\.bta=0'.*'beta'"):
        recipe_args(["experiment=bag", "policy.bta=0"])
    with pytest.raises(RecipeError, match=r"'dataset\.rot'.*'root'"):
        recipe_args(["dataset.rot=x"])
    with pytest.raises(RecipeError, match=r"group 'experiment' has no option 'bgg'.*did you mean bag"):
        recipe_args(["experiment=bgg"])
    with pytest.raises(RecipeError, match=r"'experimnt'.*config groups are"):
        recipe_args(["experimnt=bag"])
    with pytest.raises(RecipeError, match=r"steps"):
        load_recipe(["steps=many"])
    with pytest.raises(RecipeError, match=r"expected key=value"):
        recipe_args(["policy.beta"])


def test_print_command_is_the_same_config(capsys):
    from lerobot_fuse.cli import main

    overrides = ["experiment=tabletop", "policy.lambda_=0.5", "policy.tactile_size=112", "batch_size=8"]
    assert main(["train", *overrides, "--print-command"]) == 0
    command = shlex.split(capsys.readouterr().out.strip())
    assert command[0] == "lerobot-train"
    printed = decode_train_config(command[1:])
    config, _ = load_recipe(overrides)
    assert printed == config
    assert printed.policy.tactile_size == 112 and printed.policy.lambda_ == 0.5 and printed.batch_size == 8
    assert main(["train", "experiment=bag", "policy.betta=0", "--print-command"]) == 2
    assert "policy.betta" in capsys.readouterr().err


def test_lerobot_fuse_train_runs_the_same_as_the_printed_lerobot_train(backbone_dir, dataset_root, tmp_path):
    """`lerobot-fuse train` (LeRobot's train() in this process) and the printed command give one run."""
    from lerobot_fuse.cli import main

    overrides = [
        "experiment=bag",
        "backbone=tiny",
        f"recipe.backbone.path={backbone_dir}",
        "model_size=tiny",
        f"policy.audio_sample_rate={SAMPLE_RATE}",
        "policy.beta=0",
        "policy.device=cpu",
        "policy.scheduler_warmup_steps=1",
        "dataset.repo_id=local/fuse_tiny",
        f"dataset.root={dataset_root}",
        "steps=2",
        "batch_size=2",
        "num_workers=0",
        "save_freq=2",
        "log_freq=1",
    ]
    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    assert main(["train", *overrides, f"output_dir={ours}"]) == 0
    args = recipe_args([*overrides, f"output_dir={theirs}"])
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "USE_TF": "0", "TOKENIZERS_PARALLELISM": "false"}
    result = subprocess.run([LEROBOT_TRAIN, *args], capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    configs = []
    for run in (ours, theirs):
        checkpoint = run / "checkpoints" / "last" / "pretrained_model"
        saved = json.loads((checkpoint / "train_config.json").read_text())
        for key in ("output_dir", "job_name"):
            saved.pop(key)
        configs.append(saved)
    assert configs[0] == configs[1]
    assert configs[0]["policy"]["type"] == "fuse" and configs[0]["policy"]["beta"] == 0.0
    assert configs[0]["policy"]["backbone_path"] == str(backbone_dir)
