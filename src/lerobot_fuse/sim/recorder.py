"""Records scripted-expert demonstrations of `fuse_sim` as a LeRobotDataset v3 in the FuSe schema.

The multisensory variant carries every key of DESIGN section 3 that the simulator has (cameras as
video, tactile frames and their backgrounds lossless, the trailing audio window, the microphone bit,
state, action, the simple instruction as `task`) and writes `meta/fuse_language.json` and
`meta/fuse_target_commands.json` (which commands single out the target in each episode's scene). By
default the tactile frames, backgrounds and audio go to sensor files beside the parquet rows
(`lerobot_fuse.sensor_files`: one array per episode and key, the audio as its sample stream); the
`rows` layout keeps them as parquet columns, as earlier versions did.
The vision-only variant, for pretraining a backbone on the same scenes, keeps cameras, state, action
and the simple instruction only. Episode `i` is recorded from `env.reset(seed=seed + attempt)`, so a
seed fixes the whole data set. With a `policy`, the policy acts and the expert labels each state it
reaches (DAgger), for the tabletop task and the in-order bag search.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_fuse.language import (
    LANGUAGE_TABLE_PATH,
    NUM_COMMANDS,
    InstructionEntry,
    LanguageTable,
    TargetCommands,
    rephrase,
)
from lerobot_fuse.sensor_files import SensorFiles, default_sensor_keys, split_features
from lerobot_fuse.sim.env import ACTION_DIM, FPS, FuseSimEnv
from lerobot_fuse.sim.env_config import AUDIO_KEYS, TACTILE_KEYS
from lerobot_fuse.sim.expert import (
    ScriptedExpert,
    bag_expert_action,
    tabletop_expert_action,
    touch_search_commands,
)

STATE_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
ACTION_NAMES = ["delta_x", "delta_y", "delta_z", "delta_roll", "delta_pitch", "delta_yaw", "gripper"]
IMAGE_NAMES = ["height", "width", "channel"]
LAYOUTS = ("sensor_files", "rows")
MIN_TAKEOVER_FRAMES = 4  # shorter takeovers are dropped (LeRobot's video concatenation fails on 1 frame)
PERTURBED_MOVE = 0.02  # metres: only moves longer than this (transit, not the final approach) are pushed


# The experts that can act from any state (a policy's), by task: what DAgger labels need.
STATE_EXPERTS = {"tabletop": tabletop_expert_action, "bag": bag_expert_action}


def _state_expert(task: str, bag_aim: str, tabletop_search: str) -> Callable[[FuseSimEnv], np.ndarray]:
    """The state expert of `task`: the bag's aims as `bag_aim` says, the tabletop's search as its own."""
    if task == "bag":
        return functools.partial(bag_expert_action, aim=bag_aim)
    return functools.partial(STATE_EXPERTS[task], search=tabletop_search)


def _takeover(
    env: FuseSimEnv,
    observation: dict,
    steps: int,
    task: str,
    vision_only: bool,
    expert_action: Callable[[FuseSimEnv], np.ndarray],
) -> list[dict]:
    """Frames of the state-only `expert_action` driving a copy of `env` from its current state."""
    twin = copy.deepcopy(env)
    frames = []
    for _ in range(steps):
        action = expert_action(twin)
        frames.append(observation_to_frame(observation, action, task, vision_only))
        observation, _, terminated, truncated, _ = twin.step(action)
        if terminated or truncated:
            break
    return frames


class PolicyActor:
    """A policy checkpoint driving `fuse_sim`, observation in, simulator action out.

    Args:
        checkpoint: A checkpoint directory (``.../pretrained_model``) of any LeRobot policy type.
        task: The simulator task (sets the env processors, as `lerobot-eval --env.task` does).
        n_action_steps: Actions executed per drawn chunk, instead of the checkpoint's (as
            `lerobot-eval --policy.n_action_steps` overrides it; 1 draws a new chunk every step).
        env_options: Further `FuseSimEnvConfig` fields of the env processors (`lerobot-eval --env.*`:
            sensors, privileged probes).
    """

    def __init__(
        self,
        checkpoint: str | Path,
        task: str,
        n_action_steps: int | None = None,
        env_options: dict | None = None,
    ) -> None:
        from lerobot_fuse.policy.loading import load_policy_and_processors
        from lerobot_fuse.sim.env_config import FuseSimEnvConfig

        self.policy, self.preprocessor, self.postprocessor = load_policy_and_processors(checkpoint)
        env_config = FuseSimEnvConfig(task=task, **(env_options or {}))
        self.env_preprocessor, self.env_postprocessor = env_config.get_env_processors()
        if n_action_steps is not None:
            chunk_size = int(getattr(self.policy.config, "chunk_size", n_action_steps))
            if not 1 <= n_action_steps <= chunk_size:
                raise ValueError(
                    f"PolicyActor: 'n_action_steps' must be in [1, chunk_size={chunk_size}] of {checkpoint}, "
                    f"found {n_action_steps}"
                )
            # What `lerobot-eval --policy.n_action_steps` sets; the action queue is rebuilt by reset().
            self.policy.config.n_action_steps = n_action_steps
        # The policy draws a new action chunk every `n_action_steps` steps (LeRobot's action queue).
        self.replan_every = int(getattr(self.policy.config, "n_action_steps", 1) or 1)

    def reset(self) -> None:
        """Clears the policy's action queue (a new episode)."""
        self.policy.reset()

    def act(self, observation: dict, instruction: str) -> np.ndarray:
        """The policy's action (float32 (7,)) for one unbatched simulator observation."""
        import torch

        from lerobot_fuse.recipes.evaluation import _policy_input

        batch = _policy_input(observation, self.env_preprocessor, self.preprocessor, instruction)
        with torch.no_grad():
            action = self.postprocessor(self.policy.select_action(batch))
        action = self.env_postprocessor({"action": action})["action"]
        return action[0].cpu().numpy().astype(np.float32)


@dataclass
class RecordingSummary:
    """What `record_dataset` wrote."""

    root: Path
    episodes: int
    frames: int
    failed_attempts: int
    seconds: float
    policy_successes: int | None = None  # with a `policy`: how many of its rollouts succeeded

    @property
    def frames_per_second(self) -> float:
        """Frames written per wall-clock second (simulation, expert, encoding and writing)."""
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def dataset_features(env: FuseSimEnv, vision_only: bool = False) -> dict[str, dict]:
    """The LeRobotDataset feature specification of `env`'s recordings (the DESIGN section 3 schema).

    Args:
        env: The simulator.
        vision_only: Cameras, state and action only.
    """
    camera = env.observation_space["pixels"]["primary"].shape
    features: dict[str, dict] = {
        "observation.images.primary": {"dtype": "video", "shape": camera, "names": IMAGE_NAMES},
        "observation.images.wrist": {"dtype": "video", "shape": camera, "names": IMAGE_NAMES},
        "observation.state": {
            "dtype": "float32",
            "shape": (env.state_dim,),
            "names": STATE_NAMES
            + ([f"target_{axis}" for axis in "xyz"] if env.privileged_target else [])
            + (["touching_target"] if env.privileged_match else [])
            + (
                [f"target_is_{name.replace(' ', '_')}" for name in env.catalogue]
                if env.privileged_identity
                else []
            ),
        },
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": ACTION_NAMES},
    }
    if env.sensors == "all" and not vision_only:
        tactile = env.observation_space["tactile_left"].shape
        for schema_key in TACTILE_KEYS.values():
            features[schema_key] = {"dtype": "image", "shape": tactile, "names": IMAGE_NAMES}
        features[AUDIO_KEYS["audio_waveform"]] = {
            "dtype": "float32",
            "shape": (env.audio.window,),
            "names": None,
            "info": {"sample_rate": env.sample_rate, "window_seconds": 1.0},
            "stream_hop": env.audio.step,
        }
        features[AUDIO_KEYS["audio_valid"]] = {"dtype": "float32", "shape": (1,), "names": None}
    return features


def observation_to_frame(observation: dict, action: np.ndarray, task: str, vision_only: bool = False) -> dict:
    """One LeRobotDataset frame (schema keys) from an env observation and the action taken after it."""
    frame = {
        "observation.images.primary": observation["pixels"]["primary"],
        "observation.images.wrist": observation["pixels"]["wrist"],
        "observation.state": observation["agent_pos"],
        "action": np.asarray(action, np.float32),
        "task": task,
    }
    if vision_only:
        return frame
    for env_key, schema_key in {**TACTILE_KEYS, **AUDIO_KEYS}.items():
        if env_key in observation:
            frame[schema_key] = observation[env_key]
    return frame


def merge_entry(table: dict[str, InstructionEntry], entry: InstructionEntry, task: str) -> None:
    """Adds `entry` under `task`; commands that differ between scenes of one instruction become invalid.

    (With shuffled button sounds, "Push the red button." has no fixed sound command.)
    """
    known = table.get(task)
    if known is None:
        table[task] = entry
        return
    if known.commands == entry.commands:
        return
    commands = [a if a == b else "" for a, b in zip(known.commands, entry.commands, strict=True)]
    table[task] = InstructionEntry(
        commands=commands,
        valid=[bool(c) for c in commands],
        rephrasings=[rephrase(c) if c else [] for c in commands],
    )


def record_dataset(
    task: str,
    episodes: int,
    root: str | Path,
    repo_id: str | None = None,
    vision_only: bool = False,
    seed: int = 0,
    keep_failures: bool = False,
    vcodec: str = "h264",
    progress: bool = True,
    layout: str = "sensor_files",
    perturbation: float = 0.0,
    bag_search: str = "random",
    bag_aim: str = "exact",
    tabletop_search: str = "direct",
    policy: str | Path | None = None,
    expert_share: float = 0.0,
    takeover_steps: int = 0,
    n_action_steps: int | None = None,
    **env_kwargs,
) -> RecordingSummary:
    """Records `episodes` expert episodes of `task` into a new LeRobotDataset at `root`.

    Args:
        task: The simulator task.
        episodes: How many episodes to write.
        root: Data set directory; must not exist yet (or be empty).
        repo_id: The data set's repo id (default `fuse_sim/<task>`).
        vision_only: Cameras, state, action and task only.
        seed: First episode seed; episode attempts use consecutive seeds.
        keep_failures: Also keep episodes the expert failed (default: retry with the next seed).
        vcodec: Camera video codec (LeRobot's `RGBEncoderConfig.vcodec`; "libsvtav1" is its default).
        progress: Show a tqdm progress bar.
        layout: "sensor_files" (tactile and audio in per-episode files, the fast default) or "rows"
            (every key a parquet column, the layout of earlier versions).
        perturbation: Standard deviation (metres) of a random push added to the *executed* translation
            of the expert's long moves (over `PERTURBED_MOVE` m); the recorded action stays the expert's
            own. So the data show how the expert gets back on course from states off its path, which a
            policy that drifts needs (DART, Laskey et al. 2017); 0 records the plain expert.
        bag_search: The expert's search of the bag's pockets, "random" or "in_order" (see
            `ScriptedExpert`).
        bag_aim: Where the bag's expert aims for a pocket, "exact" (the object, hidden by the bag) or
            "layout" (its place in the bag's fixed layout, which the observations tell; see
            `bag_pocket_aims`), in demonstrations and in DAgger labels alike.
        tabletop_search: The tabletop expert's, "direct" or "by_touch" (feel the objects that look like
            the target until the fingers find its material; see `tabletop_expert_action`), in
            demonstrations and DAgger labels alike.
        policy: A policy checkpoint (``.../pretrained_model``) that *acts* while the expert only labels:
            every frame records what the expert would do from the state the policy reached
            (`tabletop_expert_action`, `bag_expert_action`), so the data show the way back from a
            policy's own mistakes (DAgger, Ross et al. 2011). Every episode is kept, failures included.
            Tabletop, and the bag with `bag_search="in_order"` (its expert's memory, the pockets felt,
            is kept by the simulator); the random-order search and the button tasks' experts need their
            plan's memory.
        expert_share: With `policy`, the probability that a step executes the expert's action instead of
            the policy's (DAgger's beta; 0, the default, lets the policy drive every step).
        takeover_steps: With `policy`, instead of labelling each visited state: at every state where the
            policy draws a new action chunk, the expert drives a copy of the simulator from there for up
            to this many steps, and each such takeover is written as its own episode (shorter than
            `MIN_TAKEOVER_FRAMES` are dropped). A chunk-predicting policy needs this: the labels of
            consecutive visited states all point at the same goal from states the policy, not the
            expert, produced, so the chunk they form overshoots (docs/reproduce.md rows 61-63).
            0 (the default) labels every visited state.
        n_action_steps: With `policy`, the actions it executes per drawn chunk instead of the
            checkpoint's (`lerobot-eval --policy.n_action_steps`), so the rollouts are those of the policy
            as it will be evaluated; with takeovers, one starts wherever a chunk is drawn.
        **env_kwargs: Further `FuseSimEnv` arguments (resolutions, sample rate, objects, ...).

    Returns:
        A `RecordingSummary`.
    """
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    if layout not in LAYOUTS:
        raise ValueError(f"record_dataset: 'layout' must be one of {LAYOUTS}, found {layout!r}")
    if episodes < 1:
        raise ValueError(f"record_dataset: 'episodes' must be at least 1, found {episodes}")
    if not perturbation >= 0:
        raise ValueError(f"record_dataset: 'perturbation' must be >= 0 metres, found {perturbation}")
    if policy is not None and (task not in STATE_EXPERTS or (task == "bag" and bag_search != "in_order")):
        raise ValueError(
            f"record_dataset: 'policy' (expert labels of a policy's states) needs task 'tabletop', or 'bag' "
            f"with bag_search='in_order', found task {task!r} with bag_search={bag_search!r}: only those "
            f"experts can act from any state"
        )
    if takeover_steps < 0 or (takeover_steps and policy is None):
        raise ValueError(
            f"record_dataset: 'takeover_steps' must be >= 0 and needs a 'policy', found {takeover_steps} "
            f"with policy={policy!r}"
        )
    if n_action_steps is not None and policy is None:
        raise ValueError(f"record_dataset: 'n_action_steps' ({n_action_steps}) needs a 'policy'")
    if not 0.0 <= expert_share <= 1.0:
        raise ValueError(f"record_dataset: 'expert_share' must be in [0, 1], found {expert_share}")
    root = Path(root)
    if root.exists() and any(root.iterdir()):
        raise FileExistsError(f"record_dataset: output directory {root} exists and is not empty")
    if root.exists():
        root.rmdir()  # LeRobotDataset.create makes the directory itself
    env_kwargs.setdefault("instruction", "simple")
    # The expert may need touch and sound (the bag, the two-stage buttons) even when the data set
    # leaves them out, so the simulator always renders every sensor.
    env = FuseSimEnv(task=task, sensors="all", **env_kwargs)
    expert = ScriptedExpert(
        seed=seed, bag_search=bag_search, bag_aim=bag_aim, tabletop_search=tabletop_search
    )
    state_expert = _state_expert(task, bag_aim, tabletop_search) if task in STATE_EXPERTS else None
    actor = None if policy is None else PolicyActor(policy, task, n_action_steps)
    keep_failures = keep_failures or actor is not None
    features = dataset_features(env, vision_only)
    file_keys = set(default_sensor_keys(features)) if layout == "sensor_files" else set()
    row_features, file_features = split_features(features, file_keys)
    for spec in row_features.values():
        spec.pop("stream_hop", None)
    dataset = LeRobotDataset.create(
        repo_id=repo_id or f"fuse_sim/{task}{'_vision' if vision_only else ''}",
        fps=FPS,
        features=row_features,
        root=root,
        robot_type="fuse_sim_kinematic_gripper",
        use_videos=True,
        rgb_encoder=RGBEncoderConfig(vcodec=vcodec),
    )
    sensor_files = None
    if file_features:
        SensorFiles.write_meta(root, file_features, FPS)
        sensor_files = SensorFiles(root)
    language: dict[str, InstructionEntry] = {}
    target_commands: dict[int, list[bool]] = {}  # which commands name the target, per episode
    start = time.perf_counter()
    frames_written = failed = attempt = policy_successes = written = 0
    bar = tqdm(total=episodes, desc=f"recording fuse_sim/{task}", unit="episode", disable=not progress)
    with contextlib.ExitStack() as stack:
        stack.callback(dataset.finalize)
        stack.callback(bar.close)
        recorded = 0
        while recorded < episodes:
            if attempt >= 3 * episodes + 10:
                raise RuntimeError(
                    f"record_dataset: the expert failed {failed} of {attempt} attempts on {task!r}; giving up"
                )
            episode_seed = seed + attempt
            attempt += 1
            observation, _ = env.reset(seed=episode_seed)
            expert.reset(env, seed=episode_seed)
            pushes = np.random.default_rng([episode_seed, 1])
            simple = env.task
            # Which commands name the target; a search by touch keeps those it fits (from the scene as
            # it starts: the lift moves the target).
            flags = list(env.scene.unique_commands)
            if flags and task == "tabletop" and tabletop_search == "by_touch":
                flags = touch_search_commands(env.scene)
            if actor is not None:
                actor.reset()
            buffer: list[dict] = []
            takeovers: list[list[dict]] = []
            terminated = truncated = False
            info: dict = {}
            step = 0
            while not (terminated or truncated):
                if actor is None:
                    action = executed = expert.act(observation)
                else:
                    action = state_expert(env)
                    if takeover_steps and step % actor.replan_every == 0:
                        takeover = _takeover(
                            env, observation, takeover_steps, simple, vision_only, state_expert
                        )
                        if len(takeover) >= MIN_TAKEOVER_FRAMES:
                            takeovers.append(takeover)
                    policy_action = actor.act(observation, env.scene.instruction)
                    executed = action if pushes.random() < expert_share else policy_action
                if not takeover_steps:  # with takeovers, only they are written
                    buffer.append(observation_to_frame(observation, action, simple, vision_only))
                if perturbation > 0 and np.linalg.norm(executed[:3]) > PERTURBED_MOVE:
                    executed = executed.copy()
                    executed[:3] += pushes.normal(0.0, perturbation, 3).astype(np.float32)
                observation, _, terminated, truncated, info = env.step(executed)
                step += 1
            policy_successes += bool(info.get("is_success"))
            if not info.get("is_success") and not keep_failures:
                failed += 1
                continue
            for frames in takeovers if takeover_steps else [buffer]:
                for frame in frames:
                    dataset.add_frame({k: v for k, v in frame.items() if k not in file_keys})
                dataset.save_episode(parallel_encoding=False)
                if sensor_files is not None:
                    episode_index = dataset.meta.total_episodes - 1
                    sensor_files.write_episode(
                        episode_index, {key: np.stack([frame[key] for frame in frames]) for key in file_keys}
                    )
                frames_written += len(frames)
                written += 1
                if flags:
                    target_commands[dataset.meta.total_episodes - 1] = flags
            if not vision_only:
                merge_entry(language, env.scene.language_entry(), simple)
            recorded += 1
            bar.update(1)
            bar.set_postfix(frames=frames_written, failed=failed)
    if not vision_only:
        table = LanguageTable(instructions=language, extra={"generator": "fuse_sim", "sim_task": task})
        table.save(root / LANGUAGE_TABLE_PATH)
        TargetCommands(episodes=target_commands, total_episodes=written).save(root)
    seconds = time.perf_counter() - start
    logging.getLogger(__name__).info(
        "wrote %d episodes (%d frames, %d failed attempts skipped) to %s in %.1f s",
        written,
        frames_written,
        failed,
        root,
        seconds,
    )
    assert all(len(e.commands) == NUM_COMMANDS for e in language.values())
    return RecordingSummary(
        root, written, frames_written, failed, seconds, policy_successes if actor is not None else None
    )
