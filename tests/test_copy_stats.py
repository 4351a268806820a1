"""`lerobot-fuse edit-dataset copy-stats`: a data set normalised with another's or a checkpoint's statistics."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.processor import NormalizerProcessorStep, PolicyProcessorPipeline

from lerobot_fuse.cli import main
from lerobot_fuse.edit_dataset import STATS_BACKUP, read_stats
from lerobot_fuse.sim.recorder import record_dataset

SIM = dict(camera_height=32, camera_width=32, tactile_height=16, tactile_width=16)
COPIED = ("observation.state", "action")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, Path]:
    """A tabletop and a bag recording: same features, different statistics."""
    base = tmp_path_factory.mktemp("stats")
    record_dataset("tabletop", 1, base / "tabletop", repo_id="sim/tabletop", seed=3, progress=False, **SIM)
    record_dataset("bag", 1, base / "bag", repo_id="sim/bag", seed=4, progress=False, **SIM)
    return base / "tabletop", base / "bag"


def _stats(root: Path) -> dict:
    return json.loads((root / "meta" / "stats.json").read_text())


def test_copy_from_a_data_set_replaces_only_the_named_features_and_keeps_the_originals(recorded, tmp_path):
    source, pristine = recorded
    target = tmp_path / "bag"
    shutil.copytree(pristine, target)
    before, theirs = _stats(target), _stats(source)
    assert before["observation.state"]["mean"] != theirs["observation.state"]["mean"]  # else nothing to see
    assert main(["edit-dataset", "copy-stats", "--root", str(target), "--from", str(source)]) == 0
    after = _stats(target)
    for feature in COPIED:
        assert after[feature] == theirs[feature]
    assert {k: v for k, v in after.items() if k not in COPIED} == {
        k: v for k, v in before.items() if k not in COPIED
    }
    assert json.loads((target / STATS_BACKUP).read_text()) == before
    # What lerobot-train normalises with is the copied statistics.
    meta_stats = LeRobotDataset("sim/bag", root=target).meta.stats
    np.testing.assert_allclose(meta_stats["action"]["std"], theirs["action"]["std"])
    # A second copy leaves the backup of the data set's own statistics alone.
    assert main(["edit-dataset", "copy-stats", "--root", str(target), "--from", str(pristine)]) == 0
    assert _stats(target) == before
    assert json.loads((target / STATS_BACKUP).read_text()) == before


def test_copy_from_a_policy_checkpoint_reads_its_saved_normaliser(recorded, tmp_path):
    source, pristine = recorded
    theirs = _stats(source)
    features = {
        "observation.state": PolicyFeature(FeatureType.STATE, (7,)),
        "action": PolicyFeature(FeatureType.ACTION, (7,)),
    }
    step = NormalizerProcessorStep(
        features=features,
        norm_map={
            FeatureType.STATE: NormalizationMode.MEAN_STD,
            FeatureType.ACTION: NormalizationMode.MEAN_STD,
        },
        stats={k: {s: np.array(v) for s, v in theirs[k].items()} for k in COPIED},
    )
    checkpoint = tmp_path / "checkpoint"
    PolicyProcessorPipeline(steps=[step], name="policy_preprocessor").save_pretrained(checkpoint)
    read = read_stats(checkpoint)
    for feature in COPIED:
        for stat, value in theirs[feature].items():
            np.testing.assert_allclose(read[feature][stat], value, rtol=1e-6, err_msg=f"{feature}.{stat}")
    target = tmp_path / "bag"
    shutil.copytree(pristine, target)
    assert main(["edit-dataset", "copy-stats", "--root", str(target), "--from", str(checkpoint)]) == 0
    np.testing.assert_allclose(_stats(target)["action"]["mean"], theirs["action"]["mean"], rtol=1e-6)


def test_copy_stats_names_what_is_missing_or_misshapen(recorded, tmp_path):
    source, pristine = recorded
    target = tmp_path / "bag"
    shutil.copytree(pristine, target)
    before = _stats(target)
    with pytest.raises(SystemExit, match="no statistics for 'observation.joints'"):
        main(
            [
                "edit-dataset",
                "copy-stats",
                "--root",
                str(target),
                "--from",
                str(source),
                "--features",
                "observation.joints",
            ]
        )
    with pytest.raises(
        SystemExit, match=f"{tmp_path / 'nothing'}: expected a data set root .* found neither"
    ):
        main(["edit-dataset", "copy-stats", "--root", str(target), "--from", str(tmp_path / "nothing")])
    narrow = tmp_path / "narrow"
    shutil.copytree(source, narrow)
    stats = _stats(narrow)
    stats["action"]["mean"] = stats["action"]["mean"][:3]
    (narrow / "meta" / "stats.json").write_text(json.dumps(stats))
    with pytest.raises(SystemExit, match=r"action.mean has shape \(3,\), expected the data set's \(7,\)"):
        main(["edit-dataset", "copy-stats", "--root", str(target), "--from", str(narrow)])
    assert _stats(target) == before and not (target / STATS_BACKUP).exists()  # nothing written
