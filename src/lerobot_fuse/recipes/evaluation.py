"""Evaluations `lerobot-eval` cannot express: the two-stage compositional task and `describe` scoring.

Two-stage task (the paper's multi-step compositional task): in the `compositional` scene's "button"
variant a blue reference button, never seen in training, plays a copy of one training button's sound.
The policy is prompted with the visual command "Push the blue button."; once it has pressed it, the
policy's own `describe` on the audio (the trailing microphone window) names the sound it heard, and
that description is the new prompt (a training-style audio command, "Push the button that plays
piano."). Success means the first stage was done and then the matching training button was pressed
(the simulator's `is_success`); pressing the matching button without pressing the blue one first is
counted apart (`skipped_first_stage`), since it is a guess, not the task. Partial success means the
first stage was done.

`describe` scoring: on held-out expert episodes of the training tasks, the last frame (the target
grasped or pressed, the microphone hearing it) is described once per sensor combination; a
description scores when it equals the combination's templated command (the attribute words of the
target for those sensors), compared case- and whitespace-insensitively.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import numpy as np

from lerobot_fuse.policy.loading import load_policy_and_processors
from lerobot_fuse.vocabulary import COMBINATIONS as SENSOR_COMBINATIONS
from lerobot_fuse.vocabulary import COMMAND_INDEX, COMMAND_ORDER

logger = logging.getLogger(__name__)
# The 7 non-empty sensor combinations, in command order.
COMBINATIONS: tuple[str, ...] = tuple(COMMAND_ORDER[COMMAND_INDEX[c]] for c in SENSOR_COMBINATIONS)
FIRST_STAGE_PROMPT = "Push the {color} button."


def normalise(text: str) -> str:
    """Lower case, single spaces, no trailing punctuation (for exact-match scoring)."""
    return re.sub(r"\s+", " ", text.strip().lower()).rstrip(".?! ")


def _batched(observation: dict) -> dict:
    """Adds the batch dimension a vector env would give to one env observation."""
    out = {}
    for key, value in observation.items():
        out[key] = _batched(value) if isinstance(value, dict) else np.asarray(value)[None]
    return out


def _policy_input(observation: dict, env_preprocessor, preprocessor, instruction: str) -> dict:
    from lerobot.envs.utils import preprocess_observation

    batch = preprocess_observation(_batched(observation))
    batch = env_preprocessor(batch)
    batch["task"] = [instruction]
    return preprocessor(batch)


def two_stage_summary(episodes: list[dict]) -> dict:
    """Counts the outcomes of two-stage episode records (as `two_stage_episodes` writes them).

    Args:
        episodes: Records with "first_stage", "success" (the simulator's final `is_success`) and
            "description_correct".

    Returns:
        ``{"n_episodes", "successes", "partial_successes", "skipped_first_stage",
        "descriptions_correct"}``: a success needs both stages; a partial success is the first stage
        alone; `skipped_first_stage` counts the matching button pressed without the first stage.
    """
    return {
        "n_episodes": len(episodes),
        "successes": sum(e["first_stage"] and e["success"] for e in episodes),
        "partial_successes": sum(e["first_stage"] and not e["success"] for e in episodes),
        "skipped_first_stage": sum(not e["first_stage"] and e["success"] for e in episodes),
        "descriptions_correct": sum(e["description_correct"] for e in episodes),
    }


def two_stage_episodes(
    policy_path: str | Path,
    n_episodes: int,
    seed: int = 5000,
    camera_size: int = 64,
    episode_length: int | None = None,
    out: str | Path | None = None,
) -> dict:
    """Runs the two-stage compositional task with a FuSe checkpoint.

    Args:
        policy_path: A FuSe `pretrained_model` directory.
        n_episodes: Episodes to run (seeds `seed`, `seed + 1`, ...).
        seed: First episode seed.
        camera_size: Simulator camera side (as in training).
        episode_length: Step limit of an episode (None: the task's default).
        out: Where to write the per-episode records as JSON (optional).

    Returns:
        `two_stage_summary`'s counts and ``"episodes"``: per episode the first-stage outcome, the
        description and the final outcome.
    """
    import torch

    from lerobot_fuse.sim.env import FuseSimEnv
    from lerobot_fuse.sim.env_config import FuseSimEnvConfig
    from lerobot_fuse.sim.objects import REFERENCE_BUTTON_COLOR

    policy, preprocessor, postprocessor = load_policy_and_processors(Path(policy_path))
    env_kwargs = dict(task="compositional", compositional_variant="button", camera_height=camera_size)
    env_kwargs.update(camera_width=camera_size, episode_length=episode_length)
    env = FuseSimEnv(**env_kwargs)
    env_preprocessor, env_postprocessor = FuseSimEnvConfig(
        task="compositional",
        compositional_variant="button",
        camera_height=camera_size,
        camera_width=camera_size,
    ).get_env_processors()
    first_prompt = FIRST_STAGE_PROMPT.format(color=REFERENCE_BUTTON_COLOR)
    episodes = []
    for episode in range(n_episodes):
        observation, info = env.reset(seed=seed + episode)
        scene = env.scene
        expected_sound = scene.buttons[scene.first_button].sound
        policy.reset()
        instruction, description, first_stage_step = first_prompt, None, None
        done = False
        while not done:
            batch = _policy_input(observation, env_preprocessor, preprocessor, instruction)
            with torch.no_grad():
                action = postprocessor(policy.select_action(batch))
            action = env_postprocessor({"action": action})["action"]
            observation, _, terminated, truncated, info = env.step(action[0].cpu().numpy().astype(np.float32))
            done = terminated or truncated
            if description is None and scene.first_button in env.pressed:
                # Stage 2: say what was heard, and ask for it.
                heard = _policy_input(observation, env_preprocessor, preprocessor, "")
                description = policy.describe(heard, sensors=("audio",))[0]
                instruction = (
                    description
                    if description.lower().startswith("push")
                    else (f"Push the button that plays {description}.")
                )
                first_stage_step = env.steps
                policy.reset()
        episodes.append(
            {
                "seed": seed + episode,
                "first_stage": first_stage_step is not None,
                "description": description,
                "description_correct": description is not None and expected_sound in description,
                "expected_sound": expected_sound,
                "success": bool(info["is_success"]),
                "wrong_target": bool(info["is_wrong_target"]),
                "steps": env.steps,
            }
        )
    result = {**two_stage_summary(episodes), "episodes": episodes}
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(result, indent=2))
    return result


def score_describe(
    policy_path: str | Path, dataset_root: str | Path, repo_id: str, out: str | Path | None = None
) -> dict:
    """Scores `describe` on the last frame of every episode of a multisensory data set.

    Args:
        policy_path: A FuSe `pretrained_model` directory.
        dataset_root: A LeRobotDataset recorded by `lerobot-fuse sim record` (with its language table).
        repo_id: Its repo id.
        out: Where to write the records as JSON (optional).

    Returns:
        ``{"per_combination": {combo: {"n", "exact"}}, "records": [...]}``; `n` counts the frames whose
        instruction has a valid command for that combination, `exact` how many descriptions equal it.
    """
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_fuse.language import LanguageTable
    from lerobot_fuse.sensor_files import load_frame

    policy, preprocessor, _ = load_policy_and_processors(Path(policy_path))
    dataset = LeRobotDataset(repo_id, root=dataset_root)
    table = LanguageTable.from_dataset_root(dataset_root)
    per = {combo: {"n": 0, "exact": 0} for combo in COMBINATIONS}
    records = []
    episodes = dataset.meta.episodes
    for episode in range(dataset.meta.total_episodes):
        last = int(episodes[episode]["dataset_to_index"]) - 1
        item = load_frame(dataset, last)  # with the tactile and audio of the sensor-file layout
        task = item["task"]
        entry = table.entry(task)
        observation = {
            k: v.unsqueeze(0)
            for k, v in item.items()
            if k.startswith("observation.") and isinstance(v, torch.Tensor)
        }
        observation["task"] = [""]
        batch = preprocessor(observation)
        for combo in COMBINATIONS:
            target = entry.commands[COMMAND_INDEX[frozenset(combo.split(","))]]
            if not target:
                continue
            text = policy.describe(batch, sensors=tuple(combo.split(",")))[0]
            exact = normalise(text) == normalise(target)
            per[combo]["n"] += 1
            per[combo]["exact"] += int(exact)
            records.append(
                {"episode": episode, "task": task, "sensors": combo, "target": target, "text": text}
            )
    result = {"per_combination": per, "records": records}
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(result, indent=2))
    return result
