"""Tests of `lerobot-fuse convert widowx` and `lerobot-fuse check` on builds written by TFDS itself."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from convert_fixtures import FULL_LANG, MIC_SAMPLES, make_build, rewrite_record, run_cli

from lerobot_fuse.backbones.tiny_backbone import cpu_policy_flags
from lerobot_fuse.cli import main as cli_main
from lerobot_fuse.convert.records import RecordError, decode_image, iter_records
from lerobot_fuse.convert.tfds_build import FeatureSpec, TfdsBuild
from lerobot_fuse.language import (
    InstructionEntry,
    LanguageTable,
    button_commands,
    rephrase,
    template_commands,
)
from lerobot_fuse.sensor_files import SensorFiles, load_frame

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

# Cameras go through AV1 at LeRobot's default CRF 30; on the fixture's smooth 32x24 frames the mean
# absolute error per frame stays below this (0-255 scale). Lossless features are compared exactly.
VIDEO_TOLERANCE = 8.0
ATTRIBUTES = {
    "Grab the silver keys.": {"visual": "silver, large", "tactile": "metallic, sharp", "audio": "jangly"},
    "Push the red button.": {"button": "red", "sound": "whistling"},
    "Grab the yellow block.": {"visual": "yellow, rectangle", "tactile": "wooden, matte"},
}
REPO = "test/fuse_widowx"


@pytest.fixture(scope="session")
def full(tmp_path_factory):
    return make_build(tmp_path_factory.mktemp("tfds_full"), "full")


@pytest.fixture(scope="session")
def attributes_file(tmp_path_factory):
    import yaml

    path = tmp_path_factory.mktemp("attr") / "attributes.yaml"
    path.write_text(yaml.safe_dump(ATTRIBUTES))
    return path


def convert(src: Path, out: Path, *extra: str) -> int:
    return cli_main(
        [
            "convert",
            "widowx",
            "--src",
            str(src),
            "--out",
            str(out),
            "--repo-id",
            REPO,
            "--no-progress",
            *extra,
        ]
    )


@pytest.fixture(scope="session")
def converted(standard, attributes_file, tmp_path_factory):
    build_dir, _ = standard
    out = tmp_path_factory.mktemp("converted") / "ds"
    status = convert(build_dir, out, "--attributes", str(attributes_file), "--commit-every", "2")
    assert status == 0
    return out


def state_of(root: Path) -> dict:
    return json.loads((root / "meta/fuse_convert.json").read_text())


def reference_index(reference: dict) -> dict[str, str]:
    """file_path -> "split/i" prefix of the TFDS reference."""
    return {
        str(value): key.rsplit("/", 2)[0]
        for key, value in reference.items()
        if key.endswith("episode_metadata/file_path")
    }


def as_uint8(image) -> np.ndarray:
    return np.clip(np.round(image.numpy().transpose(1, 2, 0) * 255), 0, 255).astype(np.uint8)


def test_features_come_from_features_json(standard):
    build_dir, reference = standard
    build = TfdsBuild(build_dir.parent.parent)  # the parent of the build is accepted too
    assert build.path == build_dir
    leaf_keys = {key.split("/", 2)[2] for key in reference}
    assert {s.path for s in build.specs} == leaf_keys
    image = build.spec_by_path["steps/observation/digit_0"]
    assert (image.kind, image.shape, image.encoding, image.per_step) == ("image", (24, 32, 3), "png", True)
    camera = build.spec_by_path["steps/observation/image_0"]
    assert camera.encoding == "jpeg"
    mel = build.spec_by_path["steps/observation/mel_spectro"]
    assert (mel.kind, mel.dtype, mel.shape) == ("tensor", "float32", (128, 128))
    has_mic = build.spec_by_path["episode_metadata/has_mic"]
    assert (has_mic.dtype, has_mic.per_step) == ("bool", False)
    assert [s.expected_records for s in build.shards("train")] == [2, 1]


def test_every_episode_and_value_arrives(standard, converted):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    _, reference = standard
    dataset = LeRobotDataset(REPO, root=converted)
    state = state_of(converted)
    assert dataset.meta.fps == 5
    assert dataset.meta.total_episodes == 5
    assert dataset.meta.info.splits == {"train": "0:3", "val": "3:5"}
    assert [e["split"] for e in state["episodes"]] == ["train"] * 3 + ["val"] * 2
    assert set(dataset.meta.video_keys) == {"observation.images.primary", "observation.images.wrist"}
    tactile = "observation.tactile.left"
    # Tactile frames and the spectrogram are written as sensor files beside the parquet rows.
    sensors = SensorFiles(converted).features
    assert tactile not in dataset.meta.features and sensors[tactile]["dtype"] == "image"
    assert "observation.audio.mel" in sensors
    assert "observation.audio.waveform" not in sensors  # the build has no raw microphone
    index = reference_index(reference)
    total_frames = 0
    all_actions = []
    worst = 0.0
    for entry in state["episodes"]:
        prefix = index[entry["metadata"]["episode_metadata/file_path"]]
        steps = reference[f"{prefix}/steps/action"].shape[0]
        meta = dataset.meta.episodes[entry["episode_index"]]
        assert meta["length"] == steps
        total_frames += steps
        for t in range(steps):
            item = load_frame(dataset, int(meta["dataset_from_index"]) + t)
            assert item["episode_index"].item() == entry["episode_index"]
            for key, source in [
                ("observation.tactile.left", "digit_0"),
                ("observation.tactile.right", "digit_1"),
                ("observation.tactile.left_background", "digit_0_background"),
                ("observation.tactile.right_background", "digit_1_background"),
            ]:
                np.testing.assert_array_equal(
                    as_uint8(item[key]), reference[f"{prefix}/steps/observation/{source}"][t]
                )
            for key, source in [
                ("observation.images.primary", "image_0"),
                ("observation.images.wrist", "image_1"),
            ]:
                error = np.abs(
                    as_uint8(item[key]).astype(float) - reference[f"{prefix}/steps/observation/{source}"][t]
                ).mean()
                worst = max(worst, error)
                assert error < VIDEO_TOLERANCE, (key, t, error)
            np.testing.assert_array_equal(
                item["observation.audio.mel"].numpy(), reference[f"{prefix}/steps/observation/mel_spectro"][t]
            )
            np.testing.assert_array_equal(
                item["observation.state"].numpy(), reference[f"{prefix}/steps/observation/state"][t]
            )
            np.testing.assert_array_equal(item["action"].numpy(), reference[f"{prefix}/steps/action"][t])
            assert bool(item["observation.audio.valid"]) == bool(
                reference[f"{prefix}/episode_metadata/has_mic"]
            )
            assert item["task"] == reference[f"{prefix}/steps/language_instruction"][t].decode()
        all_actions.append(reference[f"{prefix}/steps/action"])
    assert dataset.meta.total_frames == total_frames == len(dataset)
    assert worst > 0.0  # the cameras really went through a lossy codec
    # Statistics are LeRobot's own, over every converted frame.
    np.testing.assert_allclose(
        dataset.meta.stats["action"]["mean"], np.concatenate(all_actions).mean(0), rtol=1e-5, atol=1e-6
    )


def test_language_table_from_templates_and_attributes(converted):
    table = LanguageTable.load(converted / "meta/fuse_language.json")
    assert set(table.instructions) == {
        "Grab the silver keys.",
        "Push the red button.",
        "Grab the yellow block.",
        "Grab the blue duck.",
    }
    keys = table.entry("Grab the silver keys.")
    expected = template_commands("silver keys", "silver, large", "metallic, sharp", "jangly")
    assert keys.commands == expected
    assert keys.valid == [True, False] + [True] * 7
    assert keys.rephrasings == [rephrase(c) for c in expected]
    assert len(keys.rephrasings[8]) == 20
    button = table.entry("Push the red button.")
    assert button.commands == button_commands("red", "whistling")
    assert button.valid == [True, False, True, False, True, False, True, False, False]
    block = table.entry("Grab the yellow block.")
    assert block.valid == [True, False, True, True, False, True, False, False, False]
    duck = table.entry("Grab the blue duck.")  # not in the attribute file: only the simple command
    assert duck.commands == ["Grab the blue duck."] + [""] * 8
    assert duck.valid == [True] + [False] * 8
    assert table.extra["origin"]["Grab the blue duck."] == "simple-only"


def test_full_build_with_renamed_keys_mic_imu_and_source_language(full, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    build_dir, reference = full
    out = tmp_path / "full"
    status = convert(
        build_dir,
        out,
        "features.tactile_left.source=steps/observation/tactile_l",
        "features.tactile_left_background.source=steps/observation/tactile_l_background",
        "audio.sample_rate=1000",
    )
    summary = capsys.readouterr().out
    assert status == 0
    assert "source features NOT converted (no mapping entry): steps/observation/thermal" in summary
    assert "wrist (steps/observation/image_1)" in summary
    dataset = LeRobotDataset(REPO, root=out)
    sensors = SensorFiles(out)
    features = {**dataset.meta.features, **sensors.features}
    assert "observation.images.wrist" not in features
    # The trailing windows are written as the episode's 200-sample-per-step stream.
    assert features["observation.audio.waveform"]["stream_hop"] == 200
    assert np.load(sensors.path("observation.audio.waveform", 0)).ndim == 1
    assert tuple(features["observation.audio.waveform"]["shape"]) == (1000,)
    assert features["observation.audio.waveform"]["info"]["sample_rate"] == 1000.0
    assert features["observation.imu"]["shape"] == (9,)
    index = reference_index(reference)
    for entry in state_of(out)["episodes"]:
        prefix = index[entry["metadata"]["episode_metadata/file_path"]]
        start = int(dataset.meta.episodes[entry["episode_index"]]["dataset_from_index"])
        mic = reference[f"{prefix}/steps/observation/mic"]
        for t in range(entry["frames"]):
            item = load_frame(dataset, start + t)
            # The trailing 1 s window (1000 samples) of the per-step 200-sample chunks, zero-padded in front.
            history = mic[: t + 1].reshape(-1)[-1000:]
            expected = np.concatenate([np.zeros(1000 - len(history), np.float32), history])
            assert MIC_SAMPLES * (t + 1) == len(mic[: t + 1].reshape(-1))
            np.testing.assert_array_equal(item["observation.audio.waveform"].numpy(), expected)
            np.testing.assert_array_equal(
                item["observation.imu"].numpy(), reference[f"{prefix}/steps/observation/imu"][t]
            )
            np.testing.assert_array_equal(
                as_uint8(item["observation.tactile.left"]),
                reference[f"{prefix}/steps/observation/tactile_l"][t],
            )
    table = LanguageTable.load(out / "meta/fuse_language.json")
    keys = table.entry("Grab the silver keys.")
    assert keys.commands == FULL_LANG["Grab the silver keys."]
    assert keys.rephrasings[3] == [
        f"Variant {j} of: {FULL_LANG['Grab the silver keys.'][3]}" for j in range(2)
    ]
    assert keys.rephrasings[1] == []
    assert table.extra["origin"]["Grab the silver keys."] == "source"


def test_corrupt_shards_are_reported_and_good_episodes_kept(standard, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    build_dir, reference = standard
    broken = tmp_path / "broken"
    shutil.copytree(build_dir, broken)
    train0, train1 = (broken / f"digit_dataset-train.tfrecord-0000{i}-of-00002" for i in range(2))
    val1 = broken / "digit_dataset-val.tfrecord-00001-of-00002"
    # Wrong shape, written by TensorFlow's own writer (valid CRCs): 6 state values for a 3-step episode.
    rewrite_record(train1, 0, [("steps/observation/state", "float_list", [0.5] * 6)])
    # Bad CRC: flip one byte inside the payload of record 1.
    records = list(iter_records(train0))
    offset = 12 + len(records[0].payload) + 4 + 12 + 1000
    data = bytearray(train0.read_bytes())
    data[offset] ^= 0xFF
    train0.write_bytes(bytes(data))
    # Truncated shard: cut the file in the middle of its only record.
    val1.write_bytes(val1.read_bytes()[: val1.stat().st_size // 2])

    out = tmp_path / "out"
    assert convert(broken, out) == 3  # skips without --allow-skips: non-zero exit
    summary = capsys.readouterr().out
    assert "SKIPPED 3 record(s)" in summary
    assert "digit_dataset-train.tfrecord-00000-of-00002 record 1: data CRC mismatch" in summary
    assert (
        "digit_dataset-train.tfrecord-00001-of-00002 record 0: 'steps/observation/state': 6 values is not a multiple of shape (7,)"
        in summary
    )
    assert "digit_dataset-val.tfrecord-00001-of-00002 record 0: truncated shard" in summary
    dataset = LeRobotDataset(REPO, root=out)
    sources = [e["source"] for e in state_of(out)["episodes"]]
    assert sources == [
        "train/digit_dataset-train.tfrecord-00000-of-00002#0",
        "val/digit_dataset-val.tfrecord-00000-of-00002#0",
    ]
    index = reference_index(reference)
    for entry in state_of(out)["episodes"]:
        prefix = index[entry["metadata"]["episode_metadata/file_path"]]
        start = int(dataset.meta.episodes[entry["episode_index"]]["dataset_from_index"])
        for t in range(entry["frames"]):
            np.testing.assert_array_equal(
                dataset[start + t]["action"].numpy(), reference[f"{prefix}/steps/action"][t]
            )
    # Rerun accepting the skips: the complete conversion is kept, the skips reported again, exit 0.
    assert convert(broken, out, "--allow-skips") == 0
    assert "SKIPPED 3 record(s)" in capsys.readouterr().out
    assert LeRobotDataset(REPO, root=out).meta.total_episodes == 2


def test_image_decoding_errors_name_key_expected_and_found():
    import cv2

    spec = FeatureSpec("steps/observation/digit_0", "image", "uint8", (24, 32, 3), "png", True, "Image")
    with pytest.raises(RecordError, match=r"'steps/observation/digit_0' step 2: undecodable png image"):
        decode_image(b"not an image at all", spec, 2)
    ok, encoded = cv2.imencode(".png", np.zeros((10, 32, 3), np.uint8))
    assert ok
    with pytest.raises(RecordError, match=r"expected \(24, 32, 3\) \(features.json\), found \(10, 32, 3\)"):
        decode_image(encoded.tobytes(), spec, 0)


def test_bad_mapping_names_the_key(standard, tmp_path, capsys):
    build_dir, _ = standard
    assert convert(build_dir, tmp_path / "a", "features.action.source=steps/nope") == 2
    err = capsys.readouterr().err
    assert "required source 'steps/nope' is not in" in err and "features.json" in err
    assert convert(build_dir, tmp_path / "b", "features.primary.source=steps/observation/state") == 2
    assert "source 'steps/observation/state' expected an Image feature" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_interrupted_then_resumed_equals_uninterrupted(standard, attributes_file, converted, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    build_dir, _ = standard
    out = tmp_path / "resumed"
    args = [
        "convert",
        "widowx",
        "--src",
        str(build_dir),
        "--out",
        str(out),
        "--repo-id",
        REPO,
        "--no-progress",
    ]
    args += ["--attributes", str(attributes_file), "--commit-every", "2"]
    # Killed (SIGKILL) after the 3rd episode is written: episodes 0-1 committed, episode 2 half-written.
    crashed = run_cli(args, kill_after_episodes=3)
    assert crashed.returncode == -9, crashed.stderr[-3000:]
    assert len(state_of(out)["episodes"]) == 2
    half = out / "data/chunk-000/file-001.parquet"
    assert half.is_file()
    with pytest.raises(Exception):  # noqa: B017 - the open parquet writer never wrote its footer
        pq.read_table(half)
    resumed = run_cli(args)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resumed after 2 episodes" in resumed.stdout

    a, b = LeRobotDataset(REPO, root=converted), LeRobotDataset(REPO, root=out)
    files = lambda root: sorted(  # noqa: E731
        p.relative_to(root).as_posix()
        for p in root.rglob("*")
        if p.is_file() and "fuse_convert/" not in p.as_posix()
    )
    assert files(converted) == files(out)
    for rel in files(out):
        if rel.endswith(".parquet") and rel.startswith("data/"):
            assert pq.read_table(converted / rel).equals(pq.read_table(out / rel)), rel
    assert json.loads((converted / "meta/info.json").read_text()) == json.loads(
        (out / "meta/info.json").read_text()
    )
    assert (converted / "meta/fuse_language.json").read_text() == (
        out / "meta/fuse_language.json"
    ).read_text()
    strip = lambda s: [{k: v for k, v in e.items()} for e in s["episodes"]]  # noqa: E731
    assert strip(state_of(converted)) == strip(state_of(out))
    assert len(a) == len(b) == 19
    for i in range(len(a)):
        x, y = load_frame(a, i), load_frame(b, i)
        np.testing.assert_array_equal(
            x["observation.tactile.left"].numpy(), y["observation.tactile.left"].numpy()
        )
        np.testing.assert_array_equal(x["action"].numpy(), y["action"].numpy())
        assert x["task"] == y["task"]
        assert (
            np.abs(x["observation.images.primary"].numpy() - y["observation.images.primary"].numpy()).max()
            <= 1 / 255
        )
    for key in ("action", "observation.state", "observation.images.primary"):
        np.testing.assert_allclose(a.meta.stats[key]["mean"], b.meta.stats[key]["mean"], rtol=1e-6)


def test_check_passes_then_catches_a_changed_value(standard, converted, tmp_path, capsys):
    build_dir, _ = standard
    assert cli_main(["check", str(converted), "--src", str(build_dir), "--samples", "5"]) == 0
    report = capsys.readouterr().out
    assert "train: source 3 episodes (3 readable), output 3, skipped 0" in report
    assert "values: 19 frames of 5 sampled episodes compared" in report
    tampered = tmp_path / "tampered"
    shutil.copytree(converted, tampered)
    path = tampered / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    actions = table.column("action").to_pylist()
    actions[1] = [a + 1.0 for a in actions[1]]
    import pyarrow as pa

    table = table.set_column(
        table.schema.get_field_index("action"), "action", pa.array(actions, table.schema.field("action").type)
    )
    pq.write_table(table, path)
    assert cli_main(["check", str(tampered), "--src", str(build_dir), "--samples", "5"]) == 1
    assert "frame 1 action: values differ from the source" in capsys.readouterr().out


def test_instruction_entries_are_valid_language_entries(converted):
    raw = json.loads((converted / "meta/fuse_language.json").read_text())
    assert raw["format"] == "fuse-language/1"
    for task, entry in raw["instructions"].items():
        InstructionEntry(entry["commands"], entry["valid"], entry["rephrasings"])  # raises on a bad shape
        assert entry["commands"][0] == task


# The converted data carry the source's 128 x 128 spectrogram, so the mel size stays the paper's.
TINY_POLICY_ARGS = cpu_policy_flags(audio_n_fft=2048, audio_n_mels=128, audio_frames=128)


def test_one_lerobot_train_step_on_the_converted_data(converted, tmp_path):
    import re

    from lerobot_fuse.backbones.tiny_backbone import make_tiny_backbone

    backbone = make_tiny_backbone(tmp_path / "backbone")
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    command = [
        str(Path(sys.executable).parent / "lerobot-train"),
        "--policy.type=fuse",
        f"--policy.backbone_path={backbone}",
        f"--dataset.repo_id={REPO}",
        f"--dataset.root={converted}",
        "--steps=1",
        "--log_freq=1",
        "--batch_size=2",
        "--num_workers=0",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--wandb.enable=false",
        "--save_checkpoint=false",
        f"--output_dir={tmp_path / 'train'}",
        *TINY_POLICY_ARGS,
    ]
    proc = subprocess.run(command, env=env, capture_output=True, text=True, timeout=400)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-4000:]
    assert "dataset.num_episodes=5" in output
    losses = re.findall(r"loss:(\S+)", output)
    assert losses and np.isfinite(float(losses[0])), output[-2000:]
