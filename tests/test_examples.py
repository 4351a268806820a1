"""The examples in examples/, each run at tiny size on a FuSe checkpoint trained by the finetuning example."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def checkpoint(tabletop_fuse_checkpoint) -> Path:
    return tabletop_fuse_checkpoint


def test_finetune_example_prints_the_paper_run_from_smolvla_base(capsys):
    example = load_example("finetune_smolvla_base")
    argv = ["--dataset-repo-id=local/digit_dataset", "--dataset-root=d", "--output-dir=o", "--print-command"]
    assert example.main(argv) == 0
    command = capsys.readouterr().out
    for part in (
        "--policy.type=fuse",
        "--policy.backbone_path=lerobot/smolvla_base",
        "--batch_size=1024",
        "--steps=50000",
        "--policy.tactile_encoder=vit_small_patch16_224",
        "--dataset.root=d",
    ):
        assert part in command


def test_finetune_example_trains_a_fuse_checkpoint(checkpoint):
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["type"] == "fuse" and config["generative_width"] == 32
    assert (checkpoint / "model.safetensors").is_file()


def test_describe_grasp_prints_a_description_per_sensor_combination(checkpoint, capsys):
    assert load_example("describe_grasp").main(["--policy", str(checkpoint)]) == 0
    out = capsys.readouterr().out
    assert "holding: True" in out
    lines = [line for line in out.splitlines() if "trained target" in line]
    assert [line.split(":")[0].strip() for line in lines] == [
        "tactile",
        "audio",
        "tactile,audio",
        "visual,tactile,audio",
    ]
    assert re.search(r"tactile: '.*'  \(trained target: 'Grab the object that feels [a-z, ]+\.'\)", out)


def test_multimodal_prompting_evaluates_both_instructions(checkpoint, tmp_path, capsys):
    argv = ["--policy", str(checkpoint), "--episodes", "1", "--episode-length", "3", "--out", str(tmp_path)]
    assert load_example("multimodal_prompting").main(argv) == 0
    out = capsys.readouterr().out
    assert re.search(r"instruction=visual: success [01]/1", out)
    assert re.search(r"instruction=visual,tactile: success [01]/1", out)
    info = json.loads((tmp_path / "visual_tactile" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


def test_two_stage_example_writes_its_episode_records(checkpoint, tmp_path, capsys):
    out = tmp_path / "two_stage.json"
    argv = ["--policy", str(checkpoint), "--episodes", "1", "--episode-length", "3", "--out", str(out)]
    assert load_example("two_stage_compositional").main(argv) == 0
    result = json.loads(out.read_text())
    episode = result["episodes"][0]
    assert result["n_episodes"] == 1 and episode["steps"] == 3
    assert episode["expected_sound"] in {"whistling", "rap", "barking", "piano", "metal", "squeaking"}
    assert "full task" in capsys.readouterr().out


def test_bag_outcomes_counts_how_each_episode_ends(checkpoint, tmp_path):
    example = load_example("bag_outcomes")
    out = tmp_path / "bag.json"
    argv = [str(checkpoint), "--episodes", "2", "--episode-length", "4", "--json", str(out)]
    assert example.main(argv) == 0
    result = json.loads(out.read_text())
    records, summary = result["records"], result["summary"]
    assert [r["seed"] for r in records] == [1000, 1001]
    for record in records:
        assert record["steps"] <= 4 and 0 <= record["closes"] <= record["steps"]
        # An episode ends one way: success, a wrong lift, or the time limit.
        assert record["success"] + record["wrong_lift"] + record["timed_out"] <= 1
    assert summary["episodes"] == 2
    assert summary["timed_out"] == sum(r["timed_out"] for r in records)
    assert all(r["target_pocket"] in range(3) for r in records)
    assert sum(n for _, n in summary["success_by_pocket"]) == 2


def test_bag_outcomes_places_the_target_in_the_in_order_search():
    from types import SimpleNamespace

    target_pocket = load_example("bag_outcomes").target_pocket

    def scene(xs: list[float], target: int) -> SimpleNamespace:
        objects = [SimpleNamespace(position=np.array([x, 0.05 * i, 0.0])) for i, x in enumerate(xs)]
        return SimpleNamespace(
            objects=objects,
            target_index=target,
            bag_slots=lambda: np.array([o.position[:2] for o in objects]),
        )

    # The in-order expert squeezes the pockets left to right (by x): the target's rank in x is its place.
    assert target_pocket(scene([0.30, 0.10, 0.20], target=0)) == 2
    assert target_pocket(scene([0.30, 0.10, 0.20], target=1)) == 0
    assert target_pocket(scene([0.30, 0.10, 0.20], target=2)) == 1


def test_bag_outcomes_replans_as_often_as_asked(checkpoint, tmp_path, monkeypatch):
    # The replay must draw chunks as `lerobot-eval --policy.n_action_steps` would, not at the checkpoint's rate.
    from lerobot_fuse.policy.modeling_fuse import FusePolicy

    example = load_example("bag_outcomes")
    draws = []
    real = FusePolicy.predict_action_chunk

    def counted(self, batch, noise=None):
        draws.append(self.config.n_action_steps)
        return real(self, batch, noise)

    monkeypatch.setattr(FusePolicy, "predict_action_chunk", counted)
    chunk_size = json.loads((checkpoint / "config.json").read_text())["chunk_size"]
    assert chunk_size >= 2
    records = example.replay(str(checkpoint), 1, 1000, episode_length=4, n_action_steps=1)
    assert len(draws) == records[0]["steps"] == 4 and set(draws) == {1}
    draws.clear()
    records = example.replay(str(checkpoint), 1, 1000, episode_length=4, n_action_steps=2)
    assert len(draws) == 2 and set(draws) == {2}
    with pytest.raises(ValueError, match=rf"'n_action_steps' must be in \[1, chunk_size={chunk_size}\]"):
        example.replay(str(checkpoint), 1, 1000, episode_length=4, n_action_steps=chunk_size + 1)


def test_bag_outcomes_counts_closes_that_felt_nothing():
    count_closes = load_example("bag_outcomes").count_closes
    # Open, close on nothing, open, close and feel an object one step later, open, close to the end empty.
    opened = [True, False, False, True, False, False, True, False]
    touching = [False, False, False, False, False, True, False, False]
    assert count_closes(opened, touching) == (3, 2)
    # A close that holds an object to the end is not empty; no close, nothing counted.
    assert count_closes([True, False, False], [False, True, True]) == (1, 0)
    assert count_closes([True, True], [True, False]) == (0, 0)
    summarise = load_example("bag_outcomes").summarise
    record = {"success": False, "wrong_lift": False, "touched_target": False, "timed_out": True}
    summary = summarise(
        [{**record, "closes": 3, "empty_closes": 2}, {**record, "closes": 1, "empty_closes": 0}]
    )
    assert summary["empty_close_share"] == 0.5
    assert summarise([{**record, "closes": 0, "empty_closes": 0}])["empty_close_share"] is None


def test_bag_action_spread_separates_bias_from_spread(checkpoint):
    example = load_example("bag_action_spread")
    label = np.array([0.05, 0.0, -0.02])
    # Draws centred 3 cm off the label along y, spread +-1 cm along x only.
    draws = label + np.array([[0.01, 0.03, 0.0], [-0.01, 0.03, 0.0]])
    bias, spread = example.bias_and_spread(draws, label)
    assert bias == pytest.approx(0.03) and spread == pytest.approx(0.01)
    assert example.bias_and_spread(np.stack([label, label]), label) == (0.0, 0.0)
    with pytest.raises(ValueError, match=r"expected draws \(N, 3\)"):
        example.bias_and_spread(draws[:, :2], label)
    # On a checkpoint: one state per expert step, and a fresh chunk per draw (so the draws differ).
    result = example.measure(str(checkpoint), scenes=1, steps=2, samples=3, seed=1000)
    assert result["states"] == 2 and result["spread_mean_m"] > 0.0


def test_bag_outcomes_summary_counts_lifts_of_the_named_object():
    summarise = load_example("bag_outcomes").summarise
    record = {"success": False, "wrong_lift": False, "touched_target": False, "timed_out": True, "closes": 3}
    records = [
        {**record, "success": True, "timed_out": False, "touched_target": True},
        {**record, "wrong_lift": True, "timed_out": False},
        {**record, "wrong_lift": True, "timed_out": False},
        record,
    ]
    summary = summarise(records)
    assert (summary["successes"], summary["wrong_lifts"], summary["timed_out"]) == (1, 2, 1)
    assert summary["right_when_lifting"] == 1 / 3 and summary["closes_per_episode"] == 3.0
    assert summarise([record])["right_when_lifting"] is None
    # Success by the target's pocket: [successes, episodes] per place in the in-order search.
    placed = [{**r, "target_pocket": k} for r, k in zip(records, [0, 2, 0, 1], strict=True)]
    assert summarise(placed)["success_by_pocket"] == [[1, 2], [0, 1], [0, 1]]
    assert summarise(records)["success_by_pocket"] == []


def test_bag_contrastive_match_takes_the_first_two_frames_of_each_contact(tmp_path):
    example = load_example("bag_contrastive_match")
    import torch

    match = torch.tensor([0, 0, 1, 1, 1, 0, -1, -1, -1, 0, 1, -1])
    on_target, on_other = example.decision_frames(match)
    assert on_target == [2, 3, 10] and on_other == [6, 7, 11]
    scores = torch.tensor([0.9, 0.8, 0.1, 0.2])
    assert example.roc_auc(scores, torch.tensor([True, True, False, False])) == 1.0
    assert example.roc_auc(scores, torch.tensor([False, False, True, True])) == 0.0
    assert example.roc_auc(torch.ones(4), torch.tensor([True, False, True, False])) == 0.5
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        example.recorded_states(tmp_path)


def test_bag_match_summary_totals_the_scene_seeds_and_compares_with_the_first_policy(tmp_path, capsys):
    example = load_example("bag_match_summary")

    def write_eval(name: str, successes: list[bool]) -> None:
        directory = tmp_path / "eval" / name
        directory.mkdir(parents=True)
        metrics = {"successes": successes, "max_rewards": [1.0 if s else 0.0 for s in successes]}
        (directory / "eval_info.json").write_text(json.dumps({"per_task": [{"metrics": metrics}]}))

    write_eval("fuse_seed1000", [True] * 3 + [False])
    write_eval("fuse_seed2000", [True] * 4)
    write_eval("vision_seed1000", [True] + [False] * 3)
    write_eval("vision_seed2000", [False] * 4)
    assert example.main([str(tmp_path), "--policies", "fuse", "vision"]) == 0
    table = capsys.readouterr().out
    assert "| 1000: 3/4, 2000: 4/4 | 8 | 7/8 = 87.5% [53, 98] | - |" in table
    # 7 of 8 against 1 of 8: Fisher's two-sided p = 2 * (8 * 8 + 1) / C(16, 8) = 130 / 12870.
    saved = json.loads((tmp_path / "bag_match.json").read_text())
    assert saved["vision"]["success"] == 1 and saved["vision"]["p_against_first"] == pytest.approx(
        130 / 12870
    )
    assert "| 1000: 1/4, 2000: 0/4 | 8 | 1/8 = 12.5% [2, 47] | 0.01 |" in table
    assert (tmp_path / "bag_match.png").stat().st_size > 0
    with pytest.raises(FileNotFoundError, match="no evaluation of policy 'fuse_masked'"):
        example.main([str(tmp_path), "--policies", "fuse", "fuse_masked"])


def test_tabletop_pointing_scores_the_same_colour_twin_and_rephrased_commands():
    evaluation_scenes = load_example("tabletop_pointing").evaluation_scenes
    command = "visual,tactile"
    scenes, twins = evaluation_scenes(3, 1000, ambiguous_prob=1.0, instruction=command, objects="all")
    assert twins is not None and scenes["task"] == twins["task"]
    assert all("feels" in task for task in scenes["task"])
    # Same frames, a different object: the twin stands elsewhere on the table.
    np.testing.assert_array_equal(scenes["observation.images.primary"], twins["observation.images.primary"])
    assert np.all(np.abs(scenes["target_pixel.primary"] - twins["target_pixel.primary"]).sum(1) > 1.0)
    assert np.all(np.abs(scenes["target"] - twins["target"]).sum(1) > 0.01)
    # Rephrased: no simple instruction is kept verbatim, and each still names its button (buttons have no
    # same-colour twin to score).
    plain, no_twins = evaluation_scenes(3, 1000, task="buttons")
    assert no_twins is None
    rephrased, _ = evaluation_scenes(3, 1000, task="buttons", rephrased=True)
    for simple, variant in zip(plain["task"], rephrased["task"], strict=True):
        assert simple != variant and variant.rstrip("?.").split()[-2:] == simple.rstrip(".").split()[-2:]


def test_tabletop_touch_search_sorts_episodes_by_what_the_fingers_squeezed(checkpoint):
    example = load_example("tabletop_touch_search")
    target, twin = 2, 0
    assert example.outcome([target], True, False, target, twin) == "target first"
    assert example.outcome([twin, target], True, False, target, twin) == "searched: twin, then target"
    assert example.outcome([twin], False, True, target, twin) == "another object lifted"
    assert example.outcome([twin, target], False, False, target, twin) == "twin felt, nothing lifted"
    assert example.outcome([1], False, False, target, twin) == "twin never felt, nothing lifted"
    records = example.replay(str(checkpoint), 2, 1000, "visual,tactile")
    assert [r["seed"] for r in records] == [1000, 1001]
    for record in records:
        # Every scene has a twin, and the expert's first object is one of the two look-alikes.
        assert record["twin"] != record["target"] and record["leftmost"] in (record["target"], record["twin"])
        assert record["outcome"] in example.OUTCOMES
        assert not record["success"] or record["target"] in record["squeezed"]
