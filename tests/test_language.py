"""The language table and per-frame instruction sampling."""

import collections
import json
import logging
import random

import pytest
import torch
from lerobot.processor import TransitionKey

from lerobot_fuse.language import (
    COMMAND_ORDER,
    NUM_REPHRASINGS,
    InstructionEntry,
    LanguageTable,
    TargetCommands,
    button_commands,
    rephrase,
    sample_instruction,
    template_commands,
)
from lerobot_fuse.policy.processor_fuse import FuseLanguageProcessorStep
from lerobot_fuse.vocabulary import COMMAND_INDEX_KEY, COMMAND_TOKENS, COMMAND_VALID


def test_templates_follow_the_grammar():
    commands = template_commands("silver keys", "silver, large", "metallic, sharp", "jangly")
    assert commands[0] == "Grab the silver keys."
    assert commands[1] == ""
    assert commands[COMMAND_ORDER.index("tactile")] == "Grab the object that feels metallic, sharp."
    assert (
        commands[8] == "Grab the object that looks silver, large and feels metallic, sharp and sounds jangly."
    )
    silent = template_commands("foam ball", "foam, pocked", "squishy", None)
    assert [bool(c) for c in silent] == [True, False, True, True, False, True, False, False, False]
    buttons = button_commands("red", "whistling")
    assert buttons[4] == "Push the button that plays whistling."
    assert not buttons[3]  # buttons carry no touch information


def test_rephrasings_are_distinct_and_differ_from_the_command():
    command = "Grab the object that feels metallic, sharp."
    variants = rephrase(command)
    assert len(variants) == NUM_REPHRASINGS == len(set(variants))
    assert command not in variants
    assert all("metallic, sharp" in v for v in variants)
    assert rephrase("") == []


def test_sampling_is_uniform_over_valid_commands_and_rephrases_half_the_time():
    entry = InstructionEntry.from_commands(template_commands("foam ball", "foam, pocked", "squishy", None))
    rng = random.Random(0)
    draws = [sample_instruction(entry, rng, rephrase_prob=0.5) for _ in range(8000)]
    counts = collections.Counter(i for i, _ in draws)
    valid = [i for i, ok in enumerate(entry.valid) if ok]
    assert set(counts) == set(valid)  # invalid commands are never drawn
    expected = len(draws) / len(valid)
    sigma = (len(draws) * (1 / len(valid)) * (1 - 1 / len(valid))) ** 0.5
    assert all(abs(counts[i] - expected) < 4 * sigma for i in valid)
    rephrased = sum(text != entry.commands[i] for i, text in draws) / len(draws)
    assert abs(rephrased - 0.5) < 4 * (0.25 / len(draws)) ** 0.5


def test_table_round_trip_and_schema_errors(tmp_path):
    table = LanguageTable()
    table.add(
        "Grab the silver keys.",
        InstructionEntry.from_commands(template_commands("silver keys", "silver", "sharp", "jangly")),
    )
    path = table.save(tmp_path / "meta" / "fuse_language.json")
    assert LanguageTable.load(path).to_dict() == table.to_dict()
    bad = table.to_dict()
    bad["instructions"]["Grab the silver keys."]["valid"] = [True] * 3
    with pytest.raises(ValueError, match="'valid' must have 9 entries, found 3"):
        LanguageTable.from_dict(bad)


def test_missing_task_falls_back_to_simple_with_one_warning(caplog):
    table = LanguageTable()
    with caplog.at_level(logging.WARNING):
        first = table.entry("Open the drawer.")
        table.entry("Close the drawer.")
    assert first.commands[0] == first.commands[8] == "Open the drawer."
    assert sum("falls back" in r.message for r in caplog.records) == 1


def test_a_modal_command_finds_its_entry_and_shared_ones_keep_what_their_entries_agree_on(caplog):
    table = LanguageTable()
    paper = template_commands("blue paper", "blue", "crinkly", "rustling")
    bag = template_commands("blue bag", "blue, round", "crinkly", "rattling")
    table.add("Grab the blue paper.", InstructionEntry.from_commands(paper))
    table.add("Grab the blue bag.", InstructionEntry.from_commands(bag))
    tactile, visual_tactile = COMMAND_ORDER.index("tactile"), COMMAND_ORDER.index("visual,tactile")
    with caplog.at_level(logging.WARNING):
        unique = table.entry("Grab the object that looks blue and feels crinkly.")
        rephrased = table.entry(table.entry("Grab the blue bag.").rephrasings[visual_tactile][0])
        shared = table.entry("Grab the object that feels crinkly.")
    assert unique is table.entry("Grab the blue paper.")
    assert rephrased is table.entry("Grab the blue bag.")
    # Both objects feel crinkly: the command says nothing of colour shape or sound, so only touch stays.
    assert shared.commands[tactile] == "Grab the object that feels crinkly."
    assert shared.valid == [i == tactile for i in range(len(COMMAND_ORDER))]
    assert not any("falls back" in r.message for r in caplog.records)
    table.add(
        "Grab the red duck.",
        InstructionEntry.from_commands(template_commands("red duck", "red", "rubbery", None)),
    )
    assert table.entry("Grab the object that looks red.").commands[0] == "Grab the red duck."  # index rebuilt


def test_acting_on_a_modal_command_tokenises_that_entrys_commands(backbone_dir):
    """An environment instructing "looks blue and feels crinkly" gets the match token's touch command
    "feels crinkly", as training did, not the whole instruction in its place."""
    table = LanguageTable()
    table.add(
        "Grab the blue paper.",
        InstructionEntry.from_commands(template_commands("blue paper", "blue", "crinkly", "rustling")),
    )
    step = FuseLanguageProcessorStep(
        language_table=table.to_dict(),
        tokenizer_name=str(backbone_dir / "vlm"),
        max_length=16,
        commands_at_inference=True,
    )

    def act(task: str) -> dict:
        return step({TransitionKey.OBSERVATION: {}, TransitionKey.COMPLEMENTARY_DATA: {"task": [task]}})

    by_command = act("Grab the object that looks blue and feels crinkly.")
    by_name = act("Grab the blue paper.")
    assert by_command[TransitionKey.COMPLEMENTARY_DATA]["task"] == [
        "Grab the object that looks blue and feels crinkly."
    ]  # acting keeps the instruction as given
    for key in (COMMAND_TOKENS, COMMAND_VALID):
        assert torch.equal(
            by_command[TransitionKey.OBSERVATION][key], by_name[TransitionKey.OBSERVATION][key]
        )


def test_language_step_samples_only_when_actions_are_present(backbone_dir):
    table = LanguageTable()
    commands = template_commands("silver keys", "silver, large", "metallic, sharp", "jangly")
    table.add("Grab the silver keys.", InstructionEntry.from_commands(commands))
    step = FuseLanguageProcessorStep(
        language_table=table.to_dict(), tokenizer_name=str(backbone_dir / "vlm"), max_length=16, seed=1
    )
    tasks = ["Grab the silver keys."] * 64
    acting = step({TransitionKey.OBSERVATION: {}, TransitionKey.COMPLEMENTARY_DATA: {"task": tasks}})
    assert acting[TransitionKey.COMPLEMENTARY_DATA]["task"] == tasks
    training = step(
        {
            TransitionKey.OBSERVATION: {},
            TransitionKey.ACTION: torch.zeros(64, 7),
            TransitionKey.COMPLEMENTARY_DATA: {"task": tasks},
        }
    )
    sampled = training[TransitionKey.COMPLEMENTARY_DATA]["task"]
    assert len(set(sampled)) > 8  # several commands and rephrasings were drawn
    observation = training[TransitionKey.OBSERVATION]
    # The recorded index names the command each instruction was drawn from (itself or a rephrasing).
    entry = table.entry("Grab the silver keys.")
    for index, text in zip(observation[COMMAND_INDEX_KEY].tolist(), sampled, strict=True):
        assert text in (entry.commands[index], *entry.rephrasings[index])
    assert observation[COMMAND_TOKENS].shape == (64, 9, 16)
    assert observation[COMMAND_VALID][0].tolist() == [True, False] + [True] * 7
    direct = step.tokenizer(
        commands, padding="max_length", truncation=True, max_length=16, add_special_tokens=False
    )
    assert observation[COMMAND_TOKENS][5].tolist() == direct["input_ids"]  # the per-task cache is exact
    # The saved config carries the table, so a reloaded step samples from the same commands.
    reloaded = FuseLanguageProcessorStep(**step.get_config())
    assert reloaded._table.to_dict() == table.to_dict()


def test_target_commands_round_trip_restrict_and_refuse_a_stale_file(tmp_path):
    commands = TargetCommands(
        episodes={0: [True] + [False] * 8, 3: [True, False] * 4 + [True]}, total_episodes=4
    )
    root = tmp_path / "data"
    commands.save(root)
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": 4}))
    loaded = TargetCommands.from_dataset_root(root)
    assert loaded == commands
    valid = [True, False] + [True] * 7
    assert loaded.allowed(3, valid) == [True, False, True, False, True, False, True, False, True]
    assert loaded.allowed(1, valid) == valid  # an episode the file does not list keeps the table's
    assert loaded.allowed(0, [False, False, True] + [False] * 6) == [False, False, True] + [False] * 6
    assert loaded.renumbered({3: 0}, 1).episodes == {0: commands.episodes[3]}
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": 5}))
    with pytest.raises(ValueError, match="written for 4 episodes, but .*info.json has 5"):
        TargetCommands.from_dataset_root(root)
    broken = commands.to_dict()
    broken["episodes"]["3"] = "10x"
    with pytest.raises(ValueError, match="episode 3: expected 9 characters 0 or 1, found '10x'"):
        TargetCommands.from_dict(broken)
    assert TargetCommands.from_dataset_root(tmp_path / "elsewhere") is None


def test_language_step_draws_only_the_commands_that_name_the_target_in_each_episode(backbone_dir, tmp_path):
    task = "Grab the silver keys."
    table = LanguageTable()
    table.add(
        task, InstructionEntry.from_commands(template_commands("silver keys", "silver", "sharp", "jangly"))
    )
    # Episode 0: a silver distractor, so only the commands that also say how it feels or sounds name it.
    names_target = [True, False, False, True, True, True, True, True, True]
    root = tmp_path / "data"
    TargetCommands(episodes={0: names_target}, total_episodes=2).save(root)
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": 2}))
    step = FuseLanguageProcessorStep(
        language_table=table.to_dict(),
        tokenizer_name=str(backbone_dir / "vlm"),
        max_length=16,
        dataset_root=str(root),
    )
    episodes = torch.tensor([0] * 200 + [1] * 200)
    training = step(
        {
            TransitionKey.OBSERVATION: {},
            TransitionKey.ACTION: torch.zeros(400, 7),
            TransitionKey.COMPLEMENTARY_DATA: {"task": [task] * 400, "episode_index": episodes},
        }
    )
    observation = training[TransitionKey.OBSERVATION]
    drawn = observation[COMMAND_INDEX_KEY]
    visual = COMMAND_ORDER.index("visual")
    assert visual not in drawn[:200].tolist()  # never the ambiguous command in episode 0
    assert set(drawn[:200].tolist()) == {i for i, ok in enumerate(names_target) if ok}
    assert visual in drawn[200:].tolist()  # episode 1 is not listed: every valid command
    # The auxiliary losses keep every valid command as a positive.
    assert observation[COMMAND_VALID][0].tolist() == [True, False] + [True] * 7
    assert "dataset_root" not in step.get_config()  # the training data set's, never the checkpoint's
    with pytest.raises(KeyError, match="needs each training frame's 'episode_index'"):
        step(
            {
                TransitionKey.OBSERVATION: {},
                TransitionKey.ACTION: torch.zeros(2, 7),
                TransitionKey.COMPLEMENTARY_DATA: {"task": [task] * 2},
            }
        )


def test_recorded_ambiguous_scenes_never_let_the_visual_command_name_the_target(tmp_path):
    from lerobot_fuse.sim.recorder import record_dataset

    sim = dict(camera_height=32, camera_width=32, tactile_height=16, tactile_width=16)
    record_dataset("tabletop", 2, tmp_path / "amb", seed=3, progress=False, ambiguous_prob=1.0, **sim)
    commands = TargetCommands.from_dataset_root(tmp_path / "amb")
    table = LanguageTable.load(tmp_path / "amb" / "meta" / "fuse_language.json")
    assert sorted(commands.episodes) == [0, 1]
    visual = COMMAND_ORDER.index("visual")
    assert all(entry.valid[visual] for entry in table.instructions.values())  # valid for the instruction
    assert not any(flags[visual] for flags in commands.episodes.values())  # but never unique in the scene
    assert all(flags[0] for flags in commands.episodes.values())  # the object's name always is


def test_vocabulary_commands_and_keys():
    from lerobot.utils.constants import OBS_LANGUAGE, OBS_PREFIX

    from lerobot_fuse import vocabulary as v

    assert v.COMMAND_ORDER[1] == "" and 1 not in v.CONTRASTIVE_COMMANDS and len(v.CONTRASTIVE_COMMANDS) == 8
    assert [v.COMMAND_INDEX[c] for c in v.COMBINATIONS] == list(range(2, 9))
    assert v.background_key(v.TACTILE_LEFT) == "observation.tactile.left_background"
    assert v.AUDIO_VALID.startswith(OBS_PREFIX) and COMMAND_TOKENS.startswith(OBS_LANGUAGE)
