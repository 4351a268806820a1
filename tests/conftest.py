"""Shared test set-up: offline, no TensorFlow import through `datasets`, tiny fixtures built once."""

import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
# `datasets` and `transformers` import TensorFlow when it is installed (the converter's extra); the
# policy never needs it and the import costs seconds.
os.environ.setdefault("USE_TF", "0")
os.environ.setdefault("USE_TORCH", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))

from fuse_fixtures import tiny_config, write_tiny_dataset  # noqa: E402

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


@pytest.fixture(scope="session")
def backbone_dir(tmp_path_factory) -> Path:
    from lerobot_fuse.backbones.tiny_backbone import make_tiny_backbone

    return make_tiny_backbone(tmp_path_factory.mktemp("tiny_backbone"))


@pytest.fixture(scope="session")
def tiny_backbones(tmp_path_factory, backbone_dir):
    """Tiny checkpoint directory of a backbone type, written once per session on first use."""
    from lerobot_fuse.backbones.tiny_backbone import make_tiny_backbone

    directories = {"smolvla": backbone_dir}

    def get(backbone_type: str) -> Path:
        if backbone_type not in directories:
            out = tmp_path_factory.mktemp(f"tiny_{backbone_type}")
            directories[backbone_type] = make_tiny_backbone(out, backbone=backbone_type)
        return directories[backbone_type]

    return get


@pytest.fixture
def backbone_type() -> str:
    """The backbone of `make_policy`; a test parameterises it to run on every backbone."""
    return "smolvla"


@pytest.fixture(scope="session")
def dataset_root(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("data") / "fuse_tiny")


@pytest.fixture(scope="session")
def standard(tmp_path_factory):
    """A small TFDS `digit_dataset` build (the converter's input) and its TFDS-decoded reference."""
    from convert_fixtures import make_build

    return make_build(tmp_path_factory.mktemp("tfds_standard"), "standard")


@pytest.fixture
def make_policy(tiny_backbones, backbone_type):
    """Builds a tiny FusePolicy (and its processors) on `backbone_type` with config overrides."""
    from lerobot_fuse.policy.modeling_fuse import FusePolicy
    from lerobot_fuse.policy.processor_fuse import make_fuse_pre_post_processors

    def build(seed: int = 0, language_table_path: str | None = None, **overrides):
        torch.manual_seed(seed)
        overrides.setdefault("backbone_type", backbone_type)
        directory = tiny_backbones(overrides["backbone_type"])
        config = tiny_config(directory, language_table_path=language_table_path, **overrides)
        policy = FusePolicy(config)
        preprocessor, postprocessor = make_fuse_pre_post_processors(config, dataset_stats=None)
        return policy, preprocessor, postprocessor

    return build


@pytest.fixture
def table_path(tmp_path) -> str:
    from fuse_fixtures import language_table

    return str(language_table().save(tmp_path / "fuse_language.json"))


@pytest.fixture(scope="session")
def tabletop_fuse_checkpoint(backbone_dir, tmp_path_factory) -> Path:
    """A FuSe checkpoint of the tiny backbone, trained 2 steps by examples/finetune_smolvla_base.py on
    one recorded multisensory tabletop episode (64x64 cameras, the simulator's default sensors)."""
    import subprocess

    from lerobot_fuse.sim.recorder import record_dataset

    root = tmp_path_factory.mktemp("tabletop_checkpoint")
    record_dataset("tabletop", 1, root / "data", repo_id="sim/tabletop", progress=False)
    out = root / "train"
    command = [
        sys.executable,
        str(Path(__file__).resolve().parents[1] / "examples" / "finetune_smolvla_base.py"),
        "--dataset-repo-id=sim/tabletop",
        f"--dataset-root={root / 'data'}",
        f"--output-dir={out}",
        f"--tiny-backbone={backbone_dir}",
        "steps=2",
        "save_freq=2",
        "log_freq=1",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "USE_TF": "0", "TOKENIZERS_PARALLELISM": "false"}
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    assert "loss_generative:" in result.stdout + result.stderr
    return out / "checkpoints" / "last" / "pretrained_model"
