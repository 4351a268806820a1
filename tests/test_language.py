"""The language table and per-frame instruction sampling."""

import collections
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


def test_vocabulary_commands_and_keys():
    from lerobot.utils.constants import OBS_LANGUAGE, OBS_PREFIX

    from lerobot_fuse import vocabulary as v

    assert v.COMMAND_ORDER[1] == "" and 1 not in v.CONTRASTIVE_COMMANDS and len(v.CONTRASTIVE_COMMANDS) == 8
    assert [v.COMMAND_INDEX[c] for c in v.COMBINATIONS] == list(range(2, 9))
    assert v.background_key(v.TACTILE_LEFT) == "observation.tactile.left_background"
    assert v.AUDIO_VALID.startswith(OBS_PREFIX) and COMMAND_TOKENS.startswith(OBS_LANGUAGE)
