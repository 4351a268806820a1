"""Push to the Hub and pull back, offline: LeRobot's own push code runs; only the network calls are captured.

`HfApi.create_repo` and `HfApi.upload_folder` are replaced by stand-ins that copy what would be uploaded
(after LeRobot's allow/ignore patterns) into one local "repository" folder, each upload over the last, as
the Hub applies commits; `ModelCard.validate` (a POST to the Hub's YAML validator) is replaced by a local
parse of the card. The folder is then loaded as a user would load the Hub repository.
"""

import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from fuse_fixtures import raw_batch

REPO_ID = "someone/fuse_tiny_policy"


@pytest.fixture
def fake_hub(monkeypatch, tmp_path):
    from huggingface_hub import HfApi, ModelCard
    from huggingface_hub.hf_api import RepoUrl
    from huggingface_hub.utils import filter_repo_objects

    repo = tmp_path / "hub" / REPO_ID
    uploads, validated = [], []

    def create_repo(self, repo_id, **kwargs):
        return RepoUrl(f"https://huggingface.co/{repo_id}")

    def upload_folder(self, *, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kwargs):
        assert repo_id == REPO_ID
        root = Path(folder_path)
        files = [p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()]
        kept = list(
            filter_repo_objects(files, allow_patterns=allow_patterns, ignore_patterns=ignore_patterns)
        )
        for name in kept:
            (repo / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(root / name, repo / name)
        uploads.append(sorted(kept))
        return SimpleNamespace(repo_url=RepoUrl(f"https://huggingface.co/{repo_id}"))

    def validate(self, repo_type=None):
        validated.append(ModelCard(str(self)).data.to_dict())  # the YAML header parses as card data

    monkeypatch.setattr(HfApi, "create_repo", create_repo)
    monkeypatch.setattr(HfApi, "upload_folder", upload_folder)
    monkeypatch.setattr(ModelCard, "validate", validate)
    return SimpleNamespace(repo=repo, uploads=uploads, validated=validated)


def test_push_then_pull_gives_bit_identical_actions_and_fuse_card(fake_hub, backbone_dir, dataset_root):
    from fuse_fixtures import tiny_config
    from huggingface_hub import ModelCard, metadata_load
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_fuse.policy.loading import load_policy_and_processors
    from lerobot_fuse.policy.modeling_fuse import FusePolicy

    meta = LeRobotDatasetMetadata("local/fuse_tiny", root=dataset_root)
    torch.manual_seed(0)
    config = tiny_config(backbone_dir, repo_id=REPO_ID, push_to_hub=True, optional_sensors=["audio"])
    policy = FusePolicy(config).eval()
    pre, post = make_pre_post_processors(config, dataset_stats=meta.stats, dataset_meta=meta)
    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id=meta.repo_id, root=str(dataset_root)), policy=config
    )
    cfg.steps, cfg.batch_size = 123, 4

    # What lerobot-train does at the end of training with --policy.push_to_hub=true.
    policy.push_model_to_hub(cfg, dataset_meta=meta)
    pre.push_to_hub(REPO_ID)
    post.push_to_hub(REPO_ID)

    assert {"model.safetensors", "config.json", "train_config.json", "README.md"} <= set(fake_hub.uploads[0])
    assert any("policy_preprocessor.json" in names for names in fake_hub.uploads[1:])
    loaded, loaded_pre, loaded_post = load_policy_and_processors(str(fake_hub.repo))
    observation = {k: v for k, v in raw_batch(2).items() if not k.startswith("action")}
    noise = torch.randn(2, config.chunk_size, 7, generator=torch.Generator().manual_seed(3))
    expected = post(policy.predict_action_chunk(pre(dict(observation)), noise=noise))
    found = loaded_post(loaded.predict_action_chunk(loaded_pre(dict(observation)), noise=noise))
    assert torch.equal(expected, found)

    # The card: LeRobot validated it, its header is Hub card metadata, its body is FuSe's.
    assert len(fake_hub.validated) == 1
    assert all("README.md" not in names for names in fake_hub.uploads[1:]), fake_hub.uploads
    card = ModelCard.load(fake_hub.repo / "README.md")
    header = metadata_load(fake_hub.repo / "README.md")
    assert header == card.data.to_dict()
    assert header["library_name"] == "lerobot" and header["pipeline_tag"] == "robotics"
    assert header["datasets"] == ["local/fuse_tiny"] and header["model_name"] == "fuse"
    assert {"fuse", "tactile", "audio", "lerobot"} <= set(header["tags"])
    assert "base_model" not in header  # the tiny backbone is a local directory, not a Hub model
    text = card.text
    for expected_text in (
        f"# Model Card for {REPO_ID}",
        "`observation.tactile.left`, `observation.tactile.right` minus their no-contact frames",
        "`observation.audio.waveform` (4000 Hz)",
        "Optional sensors (masked through attention when absent): audio.",
        "`loss = bc + 1.0 * generative + 1.0 * contrastive`",
        "- **Episodes:** 3, **frames:** 18, **frame rate:** 5 FPS",
        "| Training steps | 123 |",
        'policy.describe(preprocessor(observation), sensors=("tactile", "audio"))',
        f'load_policy_and_processors("{REPO_ID}")',
    ):
        assert expected_text in text, expected_text


def test_a_hub_backbone_is_the_cards_base_model(make_policy):
    from huggingface_hub import ModelCard

    from lerobot_fuse.policy.model_card import fuse_model_card

    policy, _, _ = make_policy()
    policy.config.backbone_path = "lerobot/smolvla_base"  # as trained from the published SmolVLA
    card = ModelCard(str(fuse_model_card(policy, "me/data", None, None)))
    assert card.data.base_model == "lerobot/smolvla_base"
    assert (
        "[lerobot/smolvla_base](https://huggingface.co/lerobot/smolvla_base) (smolvla; finetuned" in card.text
    )
