"""`lerobot-fuse reproduce --scale tiny`: every stage end to end, well-formed tables, resuming skips stages."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_fuse.edit_dataset import read_stats
from lerobot_fuse.language import TargetCommands
from lerobot_fuse.recipes.evaluation import two_stage_summary
from lerobot_fuse.recipes.reproduce import (
    CONDITIONS,
    EVAL_SETTINGS,
    FROZEN_VLM_CONDITIONS,
    FUSE_CONDITIONS,
    PRETRAINED_REFERENCE,
    PRETRAINED_SETTINGS,
    TRAIN_TASKS,
    Run,
    reproduce,
    stage_report,
)
from lerobot_fuse.recipes.results import (
    collect,
    episode_outcomes,
    fisher_exact_p,
    wilson_interval,
    write_markdown,
)
from lerobot_fuse.recipes.scales import SCALES
from lerobot_fuse.recipes.stages import STAGE_NAMES
from lerobot_fuse.sensor_files import SensorFiles

LEROBOT_FUSE = str(Path(sys.executable).with_name("lerobot-fuse"))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reproduce") / "tiny"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "USE_TF": "0", "TOKENIZERS_PARALLELISM": "false"}
    result = subprocess.run(
        [LEROBOT_FUSE, "reproduce", "--scale", "tiny", "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=1200,
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    (out.parent / "reproduce.log").write_text(result.stdout + result.stderr)
    return out


def test_every_stage_ran_and_left_its_outputs(tiny_run):
    assert json.loads((tiny_run / "reproduce_status.json").read_text()) == dict.fromkeys(STAGE_NAMES, "ran")
    # Stage 1: a plain SmolVLA pretrained with lerobot-train on vision-only demonstrations.
    pretrained = json.loads(
        (tiny_run / "train/pretrain/checkpoints/last/pretrained_model/config.json").read_text()
    )
    assert pretrained["type"] == "smolvla"
    assert not any("tactile" in k or "audio" in k for k in pretrained["input_features"])
    # Stage 2: six conditions, each what its recipe says.
    policies = {
        c: json.loads((tiny_run / f"train/{c}/checkpoints/last/pretrained_model/config.json").read_text())
        for c in CONDITIONS
    }
    assert policies["vision_only"]["type"] == "smolvla"
    assert (policies["no_aux"]["beta"], policies["no_aux"]["lambda_"]) == (0.0, 0.0)
    assert (policies["contrastive_only"]["beta"], policies["generative_only"]["lambda_"]) == (0.0, 0.0)
    assert policies["scratch"]["load_backbone_weights"] is False
    # The pretrained VLM stays frozen where its weights are finetuned; scratch trains its random one.
    assert FROZEN_VLM_CONDITIONS == ("fuse", "no_aux", "contrastive_only", "generative_only")
    assert [c for c in CONDITIONS if policies[c].get("train_vlm") is False] == list(FROZEN_VLM_CONDITIONS)
    assert policies["scratch"]["train_vlm"] is True
    # Every condition finetunes the last DAgger round's policy, not the pretraining's.
    assert policies["fuse"]["backbone_path"].endswith("train/dagger_round1/checkpoints/last/pretrained_model")
    assert "observation.tactile.left" in policies["fuse"]["sensor_features"]
    # The merged multisensory set keeps its tactile and audio files (aggregate_with_sensor_files).
    merged = SensorFiles(tiny_run / "data/multisensory")
    assert "observation.tactile.left" in merged.features and "observation.audio.waveform" in merged.features
    total = json.loads((tiny_run / "data/multisensory/meta/info.json").read_text())["total_episodes"]
    assert total >= len(TRAIN_TASKS)
    for episode in range(total):  # every episode's files exist with its renumbered length
        assert merged.frame(episode, merged.episode_length(episode) - 1)
    language = json.loads((tiny_run / "data/multisensory/meta/fuse_language.json").read_text())
    tasks = language["instructions"]
    assert any(t.startswith("Push the") for t in tasks) and any(t.startswith("Grab the") for t in tasks)
    # Which commands name the target, for every merged episode (renumbered with the files).
    assert sorted(TargetCommands.from_dataset_root(tiny_run / "data/multisensory").episodes) == list(
        range(total)
    )
    # Before any condition trains, the finetuning set gets the pretrained policy's state and action
    # statistics (its own are kept); the conditions that finetune it do so at the scale's finetune_lr.
    pretrained_model = tiny_run / "train/dagger_round1/checkpoints/last/pretrained_model"
    stats_dir = tiny_run / "data/multisensory/meta"
    copied, own = (
        json.loads((stats_dir / name).read_text()) for name in ("stats.json", "stats_before_copy.json")
    )
    saved = read_stats(pretrained_model)
    for feature in ("observation.state", "action"):
        np.testing.assert_allclose(copied[feature]["mean"], saved[feature]["mean"], rtol=1e-6)
    assert copied["action"]["mean"] != own["action"]["mean"]
    lines = (tiny_run / "commands.sh").read_text().splitlines()
    [copy_at] = [
        i for i, line in enumerate(lines) if line.startswith("lerobot-fuse edit-dataset copy-stats ")
    ]
    assert SCALES["tiny"].sensor_attention == "after_context"  # so the layout check below can fail
    for condition in CONDITIONS:
        [at] = [
            i for i, line in enumerate(lines) if f"--output_dir={tiny_run / 'train' / condition} " in line
        ]
        assert at > copy_at, condition
        lr = SCALES["tiny"].lr if condition == "scratch" else SCALES["tiny"].finetune_lr
        assert f"--policy.optimizer_lr={lr} " in lines[at], (condition, lines[at])
        # The frozen-VLM FuSe conditions put FuSe's tokens after the context; scratch keeps the paper's.
        attention = SCALES["tiny"].sensor_attention if condition in FROZEN_VLM_CONDITIONS else "bidirectional"
        if condition in FUSE_CONDITIONS:
            model = tiny_run / "train" / condition / "checkpoints/last/pretrained_model"
            assert json.loads((model / "config.json").read_text())["sensor_attention"] == attention, condition
    # Stage 3: one lerobot-eval per condition and setting, with the episodes asked for.
    for condition in CONDITIONS:
        for setting in EVAL_SETTINGS:
            info = json.loads((tiny_run / f"eval/{condition}/{setting}/eval_info.json").read_text())
            assert episode_outcomes(info)[0] == 1
    commands = (tiny_run / "commands.sh").read_text().splitlines()
    bag_evals = 3  # FuSe, FuSe masked and vision-only on one scene seed each
    evals = [line for line in commands if line.startswith("lerobot-eval ")]
    assert len(evals) == len(CONDITIONS) * len(EVAL_SETTINGS) + len(PRETRAINED_SETTINGS) + bag_evals
    # The reference: the policy the conditions finetune (the last DAgger round's), camera-only, as it is.
    for setting in PRETRAINED_SETTINGS:
        [line] = [e for e in evals if f"--output_dir={tiny_run / 'eval/pretrained' / setting} " in e + " "]
        assert f"--policy.path={tiny_run / 'train/dagger_round1/checkpoints/last/pretrained_model'} " in line
        assert "--env.sensors=vision" in line
    assert sum(line.startswith("lerobot-train ") for line in commands) == 2 + len(CONDITIONS) + 4
    # Every evaluation replans at each step (the scale's eval_action_steps).
    assert all("--policy.n_action_steps=1" in line for line in evals)
    # The pretraining and the DAgger round finetune the grounded backbone (VLM frozen) rather than
    # building SmolVLA anew; the round trains on the vision demonstrations plus its takeovers.
    pretrain = [line for line in commands if f"--policy.path={tiny_run / 'backbone'} " in line + " "]
    assert len(pretrain) == 2 and all("--policy.train_expert_only=true" in line for line in pretrain)
    assert f"--dataset.root={tiny_run / 'data/dagger_round1'}" in pretrain[1]
    info = {
        name: json.loads((tiny_run / f"data/{name}/meta/info.json").read_text())
        for name in ("vision", "parts/dagger_round1", "dagger_round1")
    }
    assert info["parts/dagger_round1"]["total_episodes"] >= 1
    for key in ("total_episodes", "total_frames"):
        assert info["dagger_round1"][key] == info["vision"][key] + info["parts/dagger_round1"][key]
    grounding = json.loads((tiny_run / "backbone/grounding.json").read_text())
    metrics = {"accuracy_before", "accuracy_after", "pixel_error_before", "pixel_error_after"}
    settings = {"commands": "visual", "rephrase_prob": 0.0, "ambiguous_share": 0.0}
    assert set(grounding) == metrics | {f"wrist_{m}" for m in metrics} | {"seconds", *settings}
    assert {key: grounding[key] for key in settings} == settings
    two_stage = json.loads((tiny_run / "two_stage/fuse.json").read_text())
    assert two_stage["n_episodes"] == 1 and len(two_stage["episodes"]) == 1
    # Stage 4: every description of the held-out frames was scored against a valid command.
    describe = json.loads((tiny_run / "describe/fuse.json").read_text())
    assert describe["records"] and all(r["target"] for r in describe["records"])
    assert sum(v["n"] for v in describe["per_combination"].values()) == len(describe["records"])


def test_every_recording_shows_its_progress(tiny_run):
    # A --scale cpu recording is minutes of work per task; each one draws a tqdm bar.
    log = (tiny_run.parent / "reproduce.log").read_text()
    for task in ("tabletop", "bag", "buttons"):
        assert f"recording fuse_sim/{task}:" in log, task


def test_bag_comparison_trains_both_policies_in_two_stages_and_scores_them(tiny_run):
    bag = tiny_run / "bag"

    def saved(name: str) -> tuple[dict, dict]:
        folder = bag / f"train/{name}/checkpoints/last/pretrained_model"
        return (
            json.loads((folder / "config.json").read_text()),
            json.loads((folder / "train_config.json").read_text()),
        )

    fuse_a, fuse, vision_a, vision = (saved(n) for n in ("fuse_a", "fuse", "vision_a", "vision"))
    # FuSe with the generative match token on the random backbone, then trained on with the next seed.
    assert fuse_a[0]["type"] == fuse[0]["type"] == "fuse"
    assert fuse[0]["match_token"] and fuse[0]["match_source"] == "generative" and not fuse[0]["train_vlm"]
    assert fuse[0]["auxiliary_pass_layout"] == "shared_cameras"
    assert fuse_a[0]["backbone_path"] == str(bag / "backbone")
    assert (fuse_a[1]["seed"], fuse[1]["seed"]) == (1000, 1001)
    assert fuse[1]["policy"]["pretrained_path"] == str(bag / "train/fuse_a/checkpoints/last/pretrained_model")
    # Vision-only SmolVLA from the same backbone's checkpoint, VLM frozen, on the same scenes without
    # touch and sound.
    assert vision[0]["type"] == "smolvla" and vision[0]["train_expert_only"]
    assert vision_a[1]["policy"]["pretrained_path"] == str(bag / "backbone")
    assert vision[1]["policy"]["pretrained_path"] == str(
        bag / "train/vision_a/checkpoints/last/pretrained_model"
    )
    assert "observation.tactile.left" in fuse[0]["sensor_features"]
    assert not any("tactile" in k or "audio" in k for k in vision[0]["input_features"])
    episodes = {
        kind: json.loads((bag / f"data/{kind}/meta/info.json").read_text())["total_frames"]
        for kind in ("fuse", "vision")
    }
    assert episodes["fuse"] == episodes["vision"]  # same seeds: the same expert episodes
    # The masked evaluation names the absent sensors optional (a cached unmasked policy would fail).
    commands = (tiny_run / "commands.sh").read_text().splitlines()
    masked = [line for line in commands if "fuse_masked_seed1000" in line]
    assert len(masked) == 1 and "--env.sensors=vision" in masked[0] and "optional_sensors" in masked[0]
    results = json.loads((tiny_run / "results.json").read_text())["bag"]
    assert set(results["policies"]) == {"fuse", "vision", "fuse_masked"}
    for name, r in results["policies"].items():
        info = json.loads((bag / f"eval/{name}_seed1000/eval_info.json").read_text())
        assert (r["n"], r["success"]) == episode_outcomes(info)[:2] and r["n"] == 1
    assert {"train_fuse_a", "train_vision", "eval_fuse_masked_seed1000"} <= set(results["job_seconds"])
    # describe on the held-out episodes' last frames: every scored combination has the scene's command.
    describe = json.loads((bag / "describe/fuse.json").read_text())
    tasks = {r["task"] for r in describe["records"]}
    assert tasks and all(t.startswith("Grab the") for t in tasks)
    assert {r["sensors"] for r in describe["records"]} >= {"tactile", "visual"}
    assert results["describe"]["tactile"]["n"] == sum(r["sensors"] == "tactile" for r in describe["records"])
    text = (tiny_run / "results.md").read_text()
    assert "## Bag: FuSe against vision-only" in text and "| FuSe, touch and sound masked | 1000: " in text
    tactile = results["describe"]["tactile"]
    assert f"| tactile | {tactile['exact']}/{tactile['n']} = " in text
    assert (bag / "bag_match.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_small_scale_reports_the_bag_comparison_alone(tiny_run, tmp_path):
    # --scale small runs only the bag stages: its report is their table, and its plot the bag plot.
    out = tmp_path / "small"
    shutil.copytree(tiny_run / "bag", out / "bag")
    stage_report(Run(SCALES["small"], out))
    text = (out / "results.md").read_text()
    assert text.startswith("# lerobot-fuse reproduce --scale small\n")
    assert "## Success rate per task" not in text and "## Bag: FuSe against vision-only" in text
    assert "400 in-order demonstrations" in text and "each trained 2000 + 2000 steps at batch 16" in text
    assert (out / "results.png").read_bytes() == (out / "bag/bag_match.png").read_bytes()
    assert json.loads((out / "results.json").read_text())["bag"]["policies"]["fuse"]["n"] == 1


def test_a_run_without_its_bag_stages_reports_the_rest_and_says_what_is_missing(tiny_run, tmp_path):
    # The `cpu` scale's bag stages take as long as the rest: a run may stop before them and report.
    out = tmp_path / "no_bag"
    shutil.copytree(tiny_run, out, ignore=shutil.ignore_patterns("bag"))
    stage_report(Run(SCALES["tiny"], out))
    text = (out / "results.md").read_text()
    assert "## Success rate per task" in text
    assert f"Not run yet: no bag evaluations under {out / 'bag' / 'eval'}" in text
    assert "--stages record_bag train_bag evaluate_bag describe_bag report` adds them" in text
    assert "bag" not in json.loads((out / "results.json").read_text())


def test_the_backbone_is_grounded_on_the_scales_commands(tmp_path):
    from dataclasses import replace

    from lerobot_fuse.recipes.reproduce import _make_backbone

    # A value the grounding does not know reaches it (and is refused there by name): the field is passed.
    with pytest.raises(ValueError, match="found 'audio'"):
        _make_backbone(Run(replace(SCALES["tiny"], grounding_commands="audio"), tmp_path / "audio"))
    with pytest.raises(ValueError, match="'ambiguous_share' must lie in"):
        _make_backbone(Run(replace(SCALES["tiny"], grounding_ambiguous_share=2.0), tmp_path / "share"))
    scale = replace(
        SCALES["tiny"],
        grounding_commands="visual_tactile",
        grounding_rephrase_prob=0.5,
        grounding_ambiguous_share=0.25,
    )
    run = Run(scale, tmp_path / "visual_tactile")
    _make_backbone(run)
    saved = json.loads((run.backbone / "grounding.json").read_text())
    assert saved["commands"] == "visual_tactile" and saved["rephrase_prob"] == 0.5
    assert saved["ambiguous_share"] == 0.25
    assert (run.backbone / ".complete").is_file()


def test_a_scale_refuses_stages_it_does_not_run(tmp_path):
    with pytest.raises(
        RuntimeError, match=r"--scale small runs the stages \['record_bag', .*found \['pretrain'\]"
    ):
        reproduce("small", tmp_path, stages=["pretrain"])


def test_results_tables_are_well_formed(tiny_run):
    text = (tiny_run / "results.md").read_text()
    table = [line for line in text.splitlines() if line.startswith("| ") and "---" not in line]
    header = table[0].split("|")[1:-1]
    assert [h.strip() for h in header[:2]] == ["task", "n"] and len(header) == 2 + len(CONDITIONS) + 1
    assert header[-1].strip() == "Pretrained, not finetuned"
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in table[1 : 1 + len(EVAL_SETTINGS)]}
    assert list(rows) == [spec["label"] for spec in EVAL_SETTINGS.values()]
    results = json.loads((tiny_run / "results.json").read_text())
    for setting, spec in EVAL_SETTINGS.items():
        cells = rows[spec["label"]]
        assert cells[0].strip() == "1"
        for condition, cell in zip([*CONDITIONS, PRETRAINED_REFERENCE], cells[1:], strict=True):
            if condition == PRETRAINED_REFERENCE and setting not in PRETRAINED_SETTINGS:
                assert cell.strip() == "-"
                continue
            r = results["evaluate"][setting][condition]
            low, high = wilson_interval(r["success"], r["n"])
            expected = f"{100 * r['success'] / r['n']:.0f}% [{100 * low:.0f}, {100 * high:.0f}]"
            assert cell.strip().startswith(expected), (cell, expected)
    assert "## Two-stage compositional task" in text and "## describe: exact attribute match" in text
    assert re.search(r"Stage wall times \(s\): record_vision \d+", text)
    png = (tiny_run / "results.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_rerun_skips_finished_stages_and_resumes_unfinished_ones(tiny_run):
    assert reproduce("tiny", tiny_run) == dict.fromkeys(STAGE_NAMES, "skipped")
    # An interrupted run: the report stage never finished, one evaluation never ran.
    (tiny_run / ".done" / "report").unlink()
    (tiny_run / ".done" / "evaluate").unlink()
    (tiny_run / "results.md").unlink()
    kept = tiny_run / "eval/fuse/buttons/eval_info.json"
    before = kept.stat().st_mtime_ns
    (tiny_run / "eval/scratch/bag_seen/eval_info.json").unlink()
    status = reproduce("tiny", tiny_run)
    assert status == {**dict.fromkeys(STAGE_NAMES, "skipped"), "evaluate": "ran", "report": "ran"}
    assert (tiny_run / "eval/scratch/bag_seen/eval_info.json").is_file()
    assert kept.stat().st_mtime_ns == before  # finished evaluations were kept, not rerun
    assert (tiny_run / "results.md").is_file()
    with pytest.raises(RuntimeError, match="holds a --scale tiny run"):
        reproduce("small", tiny_run)


def test_fisher_exact_p_matches_the_textbook_values():
    # Fisher's tea-tasting table (3 of 4 against 1 of 4): two-sided p = 34/70.
    assert fisher_exact_p(3, 4, 1, 4) == pytest.approx(34 / 70)
    assert fisher_exact_p(1, 4, 3, 4) == pytest.approx(34 / 70)
    assert fisher_exact_p(5, 10, 5, 10) == pytest.approx(1.0)
    # 10 of 10 against 0 of 10: only the observed table and its mirror are as unlikely, 2 / C(20, 10).
    assert fisher_exact_p(10, 10, 0, 10) == pytest.approx(2 / 184756)
    with pytest.raises(ValueError, match="successes_b must be within 0..n_b, found 5 of 4"):
        fisher_exact_p(1, 4, 5, 4)


def test_wilson_interval_matches_the_textbook_values():
    low, high = wilson_interval(5, 10)
    assert (round(low, 3), round(high, 3)) == (0.237, 0.763)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_two_stage_success_needs_the_first_stage(tmp_path):
    # Written by the earlier scorer, which counted the simulator's success alone: the policy pressed
    # the matching training button without ever pressing the blue one (seen in the --scale small run).
    def episode(first_stage: bool, success: bool) -> dict:
        return {"first_stage": first_stage, "success": success, "description_correct": first_stage}

    episodes = [episode(False, True), episode(True, True), episode(True, False), episode(False, False)]
    (tmp_path / "two_stage").mkdir()
    record = {"n_episodes": 4, "successes": 2, "partial_successes": 1, "descriptions_correct": 2}
    (tmp_path / "two_stage/fuse.json").write_text(json.dumps({**record, "episodes": episodes}))
    assert two_stage_summary(episodes) == {
        "n_episodes": 4,
        "successes": 1,
        "partial_successes": 1,
        "skipped_first_stage": 1,
        "descriptions_correct": 2,
    }
    results = collect(tmp_path, EVAL_SETTINGS, list(CONDITIONS))
    assert results["two_stage"]["fuse"] == {
        "n": 4,
        "success": 1,
        "partial": 1,
        "skipped_first_stage": 1,
        "descriptions_correct": 2,
    }
    write_markdown(results, EVAL_SETTINGS, tmp_path / "results.md", "# header")
    row = next(
        line for line in (tmp_path / "results.md").read_text().splitlines() if line.startswith("| FuSe |")
    )
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[2].startswith("25% ") and cells[3].startswith("50% ") and cells[5].startswith("25% ")
