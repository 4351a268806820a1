"""Tests of the fuse_sim simulator: schema, determinism, sensors, scoring, oracle checks, recording."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lerobot_fuse.language import COMMAND_ORDER, NUM_COMMANDS, LanguageTable
from lerobot_fuse.sensor_files import SensorFiles, load_frame
from lerobot_fuse.sim import FuseSimEnv
from lerobot_fuse.sim.audio import AudioStream, sound_bank
from lerobot_fuse.sim.expert import (
    CameraOnlyBagPolicy,
    PlanPolicy,
    ScriptedExpert,
    SoundClassifier,
    TactileMaterialClassifier,
    Waypoint,
    run_episode,
)
from lerobot_fuse.sim.objects import BUTTON_COLORS, MATERIAL_NAMES, SOUND_NAMES
from lerobot_fuse.sim.tactile import TactileRenderer
from lerobot_fuse.sim.tasks import BAG_RIM_HEIGHT, TASKS

ORACLE_EPISODES = 200


def sim_main(argv: list[str]) -> int:
    """Runs `lerobot-fuse sim ...` through the sim module's own `add_parser` (as the dispatcher does)."""
    import argparse

    from lerobot_fuse.sim.cli import add_parser

    parser = argparse.ArgumentParser(prog="lerobot-fuse")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


def _flatten(observation: dict) -> dict[str, np.ndarray]:
    flat = {f"pixels/{k}": v for k, v in observation["pixels"].items()}
    flat.update({k: v for k, v in observation.items() if k != "pixels"})
    return flat


def _expert_trajectory(env: FuseSimEnv, seed: int) -> list[dict[str, np.ndarray]]:
    expert = ScriptedExpert(seed=seed)
    observation, _ = env.reset(seed=seed)
    expert.reset(env, seed=seed)
    frames = [_flatten(observation)]
    done = False
    while not done:
        observation, _, terminated, truncated, _ = env.step(expert.act(observation))
        frames.append(_flatten(observation))
        done = terminated or truncated
    return frames


@pytest.mark.parametrize("task", TASKS)
def test_observations_match_the_declared_spaces_and_schema_layout(task):
    env = FuseSimEnv(task=task, camera_height=48, camera_width=40, tactile_height=24, tactile_width=20)
    observation, info = env.reset(seed=1)
    assert env.observation_space.contains(observation)
    flat = _flatten(observation)
    expected = {
        "pixels/primary": ((48, 40, 3), np.uint8),
        "pixels/wrist": ((48, 40, 3), np.uint8),
        "tactile_left": ((24, 20, 3), np.uint8),
        "tactile_right": ((24, 20, 3), np.uint8),
        "tactile_left_background": ((24, 20, 3), np.uint8),
        "tactile_right_background": ((24, 20, 3), np.uint8),
        "audio_waveform": ((8000,), np.float32),
        "audio_valid": ((1,), np.float32),
        "agent_pos": ((7,), np.float32),
    }
    assert {k: (v.shape, v.dtype) for k, v in flat.items()} == expected
    observation, reward, terminated, truncated, info = env.step(np.zeros(7, np.float32))
    assert env.observation_space.contains(observation)
    assert set(info) >= {"is_success", "is_partial_success", "is_wrong_target"}
    assert env.task_description and env.task == env.scene.commands[0]
    # Gymnasium's own API checker (spaces, seeding determinism, reset/step contract).
    from gymnasium.utils.env_checker import check_env

    check_env(FuseSimEnv(task=task), skip_render_check=True)


def test_vision_only_env_has_cameras_and_state_only():
    env = FuseSimEnv(task="bag", sensors="vision")
    observation, _ = env.reset(seed=0)
    assert set(observation) == {"pixels", "agent_pos"}
    assert set(env.observation_space.spaces) == {"pixels", "agent_pos"}


def test_same_seed_same_episode_different_seed_different_episode():
    env = FuseSimEnv(task="bag")
    first = _expert_trajectory(env, seed=5)
    again = _expert_trajectory(FuseSimEnv(task="bag"), seed=5)
    assert len(first) == len(again)
    for a, b in zip(first, again, strict=True):
        for key in a:
            assert np.array_equal(a[key], b[key]), key
    other = _expert_trajectory(env, seed=6)
    assert len(other) != len(first) or any(
        not np.array_equal(a[k], b[k]) for a, b in zip(first, other, strict=True) for k in a
    )


def test_tactile_is_exactly_background_without_contact_and_differs_with_contact():
    env = FuseSimEnv(task="tabletop")
    frames = _expert_trajectory(env, seed=2)
    contact = [not np.array_equal(f["tactile_left"], f["tactile_left_background"]) for f in frames]
    assert not contact[0]  # at reset the gripper is open in the air
    assert any(contact)  # the expert grasps
    for frame, touching in zip(frames, contact, strict=True):
        if not touching:
            assert np.array_equal(frame["tactile_left"], frame["tactile_left_background"])
            assert np.array_equal(frame["tactile_right"], frame["tactile_right_background"])
        else:
            assert np.abs(frame["tactile_left"].astype(int) - frame["tactile_left_background"]).max() > 20
    # The background is fixed within an episode and changes between episodes (illumination).
    assert all(
        np.array_equal(f["tactile_left_background"], frames[0]["tactile_left_background"]) for f in frames
    )
    env.reset(seed=3)
    assert not np.array_equal(env.tactile.backgrounds[0], frames[0]["tactile_left_background"])


def test_each_material_is_recognised_by_a_trivial_classifier_from_random_contacts():
    classifier = TactileMaterialClassifier(32, 32)
    renderer = TactileRenderer(32, 32)
    rng = np.random.default_rng(123)
    correct = total = 0
    for material in MATERIAL_NAMES:
        for _ in range(15):
            renderer.set_backgrounds(rng.uniform(-6, 6, 3), rng.uniform(-6, 6, 3))
            force, u, v = rng.uniform(0.3, 1.0), rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8)
            left, right = renderer.render(material, force, u, v)
            correct += classifier.predict(left, renderer.backgrounds[0]) == material
            total += 1
    assert correct / total >= 0.95, f"material accuracy {correct / total:.2f}"
    assert classifier.predict(renderer.backgrounds[0].copy(), renderer.backgrounds[0]) is None


def test_each_sound_is_recognised_by_a_trivial_classifier_and_silence_is_exact():
    stream = AudioStream(8000, 5)
    assert not np.any(stream.window_view())
    classifier = SoundClassifier(8000)
    rng = np.random.default_rng(9)
    correct = total = 0
    for sound in SOUND_NAMES:
        for _ in range(10):
            stream.reset()
            stream.play(sound, rng)
            for _ in range(int(rng.integers(1, 4))):  # heard 1-3 steps after the event
                stream.advance()
            window = stream.window_view()
            correct += classifier.predict(window) == sound
            total += 1
    assert correct / total >= 0.95, f"sound accuracy {correct / total:.2f}"
    for _ in range(6):  # sounds last under a second: the window falls silent again
        stream.advance()
    assert not np.any(stream.window_view())
    assert len({round(float(np.abs(np.fft.rfft(v[0])).argmax()), -1) for v in sound_bank(8000).values()}) > 5


def test_bag_cameras_do_not_reveal_which_object_is_where():
    """Swapping the bagged objects changes nothing the cameras show until an object leaves the bag."""
    policy_a, policy_b = CameraOnlyBagPolicy(seed=0), CameraOnlyBagPolicy(seed=0)
    env_a, env_b = FuseSimEnv(task="bag"), FuseSimEnv(task="bag")
    obs_a, _ = env_a.reset(seed=11)
    obs_b, _ = env_b.reset(seed=11)
    specs = [o.spec for o in env_b.scene.objects]
    for placed, spec in zip(env_b.scene.objects, specs[1:] + specs[:1], strict=True):
        placed.spec = spec
    env_b.cameras.invalidate()
    obs_b = env_b._observe()
    policy_a.reset(env_a, seed=0)
    policy_b.reset(env_b, seed=0)
    compared = touched = 0
    for _ in range(30):
        if any(e.held is not None and e.position[2] > BAG_RIM_HEIGHT - 0.03 for e in (env_a, env_b)):
            break  # a held object is about to rise out of the bag into view
        for camera in ("primary", "wrist"):
            assert np.array_equal(obs_a["pixels"][camera], obs_b["pixels"][camera])
        compared += 1
        touched += env_a.contact_object is not None
        obs_a, *_ = env_a.step(policy_a.act(obs_a))
        obs_b, *_ = env_b.step(policy_b.act(obs_b))
    assert compared >= 6 and touched >= 1


def _success_rate(env: FuseSimEnv, policy, episodes: int) -> float:
    return float(np.mean([run_episode(env, policy, seed=s)["info"]["is_success"] for s in range(episodes)]))


def test_oracle_bag_camera_only_is_at_chance_and_touch_expert_succeeds():
    env = FuseSimEnv(task="bag", camera_height=32, camera_width=32)
    camera_only = _success_rate(env, CameraOnlyBagPolicy(seed=0), ORACLE_EPISODES)
    env.reset(seed=0)
    k = len(env.scene.bag_slots())
    assert k == 3
    # 1/k within three binomial standard deviations over 200 episodes.
    sigma = np.sqrt((1 / k) * (1 - 1 / k) / ORACLE_EPISODES)
    assert abs(camera_only - 1 / k) < 3 * sigma, f"camera-only {camera_only:.3f}, chance {1 / k:.3f}"
    expert = _success_rate(env, ScriptedExpert(seed=0), ORACLE_EPISODES)
    assert expert >= 0.95, f"touch expert {expert:.3f}"


def _bag_search_trace(bag_search: str, episodes: int) -> tuple[int, list[list[float]], int]:
    """Successes, the x of each squeeze per episode, and the frames open above a pocket already felt."""
    env = FuseSimEnv(task="bag", camera_height=32, camera_width=32)
    expert = ScriptedExpert(seed=0, bag_search=bag_search)
    successes, squeezes, revisits = 0, [], 0
    for seed in range(episodes):
        observation, _ = env.reset(seed=seed)
        expert.reset(env, seed=seed)
        slots, felt, xs, done = env.scene.bag_slots(), set(), [], False
        while not done:
            action = expert.act(observation)
            nearest = int(np.argmin(np.linalg.norm(slots - env.position[:2], axis=1)))
            if action[6] < 0.5 and env.opening > 0.99:  # a squeeze starts at this pocket
                xs.append(float(env.position[0]))
                felt.add(nearest)
            observation, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            # Fully open within 1 cm above a pocket already felt: what an arrival there looks like.
            here = np.linalg.norm(slots - env.position[:2], axis=1) < 0.01
            revisits += int(env.opening > 0.99 and any(here[k] for k in felt) and env.held is None)
        successes += bool(info["is_success"])
        squeezes.append(xs)
    return successes, squeezes, revisits


def test_in_order_bag_search_feels_left_to_right_and_never_looks_like_an_arrival_when_leaving():
    successes, squeezes, revisits = _bag_search_trace("in_order", 60)
    assert successes >= 57
    assert all(xs == sorted(xs) for xs in squeezes), squeezes
    assert sum(len(xs) > 1 for xs in squeezes) > 15  # many episodes felt a wrong pocket first
    assert revisits == 0
    # The random search rises open above each wrong pocket: the frames a one-frame policy cannot tell
    # from an arrival there.
    _, random_squeezes, random_revisits = _bag_search_trace("random", 60)
    assert random_revisits > 0 and any(xs != sorted(xs) for xs in random_squeezes)
    with pytest.raises(ValueError, match="'bag_search' must be one of"):
        ScriptedExpert(bag_search="spiral")


def test_oracle_buttons_sound_only_instructions_expert_succeeds():
    env = FuseSimEnv(
        task="buttons", instruction="audio", shuffle_button_sounds=True, camera_height=32, camera_width=32
    )
    env.reset(seed=0)
    assert "plays" in env.task_description
    assert not any(f" {c} " in env.task_description for c in BUTTON_COLORS)
    expert = _success_rate(env, ScriptedExpert(seed=0), ORACLE_EPISODES)
    assert expert >= 0.95, f"sound-only button expert {expert:.3f}"


@pytest.mark.parametrize(
    ("task", "variant"), [("tabletop", "mixed"), ("compositional", "object"), ("compositional", "button")]
)
def test_expert_solves_the_other_tasks(task, variant):
    env = FuseSimEnv(
        task=task, compositional_variant=variant, objects="all", camera_height=32, camera_width=32
    )
    assert _success_rate(env, ScriptedExpert(seed=1), 20) >= 0.95


class _GrabIndex(PlanPolicy):
    """Test policy: grasps object `index` and lifts it (or only touches it with `lift=False`)."""

    def __init__(self, index: int, lift: bool = True) -> None:
        super().__init__()
        self.index, self.lift = index, lift

    def _make_plan(self, scene):
        placed = scene.objects[self.index]
        xy, z = placed.position[:2], max(0.01, placed.spec.height / 2)
        yield Waypoint(np.array([xy[0], xy[1], 0.12], np.float32), 1.0)
        yield Waypoint(np.array([xy[0], xy[1], z], np.float32), 1.0)
        yield Waypoint(np.array([xy[0], xy[1], z], np.float32), 0.0, wait=1)
        if self.lift:
            yield Waypoint(np.array([xy[0], xy[1], 0.2], np.float32), 0.0, wait=3)
        else:
            yield Waypoint(np.array([xy[0], xy[1], z], np.float32), 1.0)
            yield Waypoint(np.array([xy[0], xy[1], 0.12], np.float32), 1.0, wait=50)


def test_scoring_success_partial_and_wrong_target():
    env = FuseSimEnv(task="tabletop")
    env.reset(seed=4)
    target = env.scene.target_index
    wrong = (target + 1) % len(env.scene.objects)
    result = run_episode(env, _GrabIndex(wrong), seed=4)
    assert result["info"]["is_wrong_target"] and not result["info"]["is_success"] and result["terminated"]
    result = run_episode(env, _GrabIndex(target, lift=False), seed=4)
    info = result["info"]
    assert info["is_partial_success"] and not info["is_success"] and not info["is_wrong_target"]
    assert not result["terminated"]  # truncated at the time limit
    result = run_episode(env, _GrabIndex(target), seed=4)
    assert result["info"]["is_success"] and not result["info"]["is_partial_success"]


def test_pressing_another_button_is_a_wrong_target():
    class PressFirstNonTarget(PlanPolicy):
        def _make_plan(self, scene):
            other = next(i for i in range(len(scene.buttons)) if i != scene.target_index)
            yield from self._press(scene.buttons[other].position)

    env = FuseSimEnv(task="buttons")
    info = run_episode(env, PressFirstNonTarget(), seed=0)["info"]
    assert info["is_wrong_target"] and not info["is_success"]


def test_bad_input_errors_name_key_expected_and_found():
    env = FuseSimEnv(task="tabletop")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"'action' must have shape \(7,\), found \(6,\)"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match="'action' must be finite"):
        env.step(np.full(7, np.nan))
    with pytest.raises(ValueError, match="'task' must be one of .*found 'kitchen'"):
        FuseSimEnv(task="kitchen")
    with pytest.raises(ValueError, match="no tactile information"):
        FuseSimEnv(task="buttons", instruction="tactile")


def test_instruction_choice_gives_the_modal_command_and_language_entry():
    env = FuseSimEnv(task="tabletop", instruction="tactile")
    env.reset(seed=0)
    entry = env.scene.language_entry()
    tactile = COMMAND_ORDER.index("tactile")
    assert env.task_description == entry.commands[tactile] and "feels" in env.task_description
    assert env.task == entry.commands[0] and env.task.startswith("Grab the ")
    assert len(entry.rephrasings[tactile]) == 20 and entry.valid[1] is False
    silent = FuseSimEnv(task="tabletop", instruction="audio")
    for seed in range(10):  # an audio command is only given for a target that makes a sound
        silent.reset(seed=seed)
        assert silent.scene.objects[silent.scene.target_index].spec.sound is not None


def test_env_config_processor_maps_observations_onto_the_schema():
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    from lerobot_fuse.sim.env_config import FuseSimEnvConfig

    config = FuseSimEnvConfig(task="buttons", tactile_height=16, tactile_width=24)
    features = env_to_policy_features(config)
    assert features["observation.tactile.left"].shape == (3, 16, 24)
    assert features["observation.audio.waveform"].shape == (8000,)
    vector_env = make_env(config, n_envs=2)["fuse_sim"][0]
    raw, _ = vector_env.reset(seed=[0, 1])
    observation = preprocess_observation(raw)
    observation["task"] = list(vector_env.call("task_description"))
    preprocessor, _ = config.get_env_processors()
    processed = preprocessor(observation)
    expected = {
        "observation.images.primary": (2, 3, 64, 64),
        "observation.images.wrist": (2, 3, 64, 64),
        "observation.state": (2, 7),
        "observation.tactile.left": (2, 3, 16, 24),
        "observation.tactile.right": (2, 3, 16, 24),
        "observation.tactile.left_background": (2, 3, 16, 24),
        "observation.tactile.right_background": (2, 3, 16, 24),
        "observation.audio.waveform": (2, 8000),
        "observation.audio.valid": (2, 1),
    }
    assert {k: tuple(v.shape) for k, v in processed.items() if k.startswith("observation.")} == expected
    tactile = torch.from_numpy(raw["tactile_left"]).permute(0, 3, 1, 2).float() / 255
    assert torch.equal(processed["observation.tactile.left"], tactile)
    assert processed["task"][0].startswith("Push the ")
    assert vector_env.call("_max_episode_steps")[0] == 30
    vector_env.close()
    with pytest.raises(ValueError, match="'sensors' must be one of"):
        FuseSimEnvConfig(sensors="smell")
    # The probes' extra state values reach the declared feature and the env (`--env.privileged_*`).
    probed = FuseSimEnvConfig(task="bag", privileged_target=True, privileged_match=True)
    assert env_to_policy_features(probed)["observation.state"].shape == (11,)
    assert probed.gym_kwargs["privileged_match"] is True


def test_record_writes_the_schema_losslessly_with_its_language_table(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "bag"
    args = ["sim", "record", "--task", "bag", "--episodes", "2", "--out", str(root), "--seed", "7"]
    assert sim_main(args + ["--camera-size", "32", "--tactile-size", "16", "--repo-id", "test/bag"]) == 0
    dataset = LeRobotDataset("test/bag", root=root)
    assert dataset.meta.fps == 5 and dataset.num_episodes == 2
    features = {**dataset.meta.features, **SensorFiles(root).features}
    assert features["observation.images.primary"]["dtype"] == "video"
    assert features["observation.tactile.left"]["dtype"] == "image"
    assert features["observation.audio.waveform"]["info"]["sample_rate"] == 8000
    frame = load_frame(dataset, 0)
    shapes = {k: tuple(v.shape) for k, v in frame.items() if k.startswith("observation.") or k == "action"}
    assert shapes == {
        "observation.images.primary": (3, 32, 32),
        "observation.images.wrist": (3, 32, 32),
        "observation.tactile.left": (3, 16, 16),
        "observation.tactile.right": (3, 16, 16),
        "observation.tactile.left_background": (3, 16, 16),
        "observation.tactile.right_background": (3, 16, 16),
        "observation.audio.waveform": (8000,),
        "observation.audio.valid": (),
        "observation.state": (7,),
        "action": (7,),
    }
    # Episode 0 is seed 7 (the expert succeeds first time): the stored tactile frames are the env's, exactly.
    env = FuseSimEnv(task="bag", camera_height=32, camera_width=32, tactile_height=16, tactile_width=16)
    trajectory = _expert_trajectory(env, seed=7)
    for index in range(len(trajectory) - 1):
        stored = (
            (load_frame(dataset, index)["observation.tactile.left"] * 255)
            .round()
            .to(torch.uint8)
            .permute(1, 2, 0)
        )
        assert np.array_equal(stored.numpy(), trajectory[index]["tactile_left"]), index
    assert dataset[0]["task"] == env.task
    table = LanguageTable.load(root / "meta" / "fuse_language.json")
    entry = table.instructions[env.task]
    assert len(entry.commands) == NUM_COMMANDS and entry.valid[COMMAND_ORDER.index("tactile")]
    assert set(table.instructions) == {dataset[i]["task"] for i in (0, len(dataset) - 1)}
    with pytest.raises(FileExistsError, match="not empty"):
        sim_main(args)


def test_record_vision_only_has_cameras_state_action_task(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_fuse.sim.recorder import record_dataset

    summary = record_dataset(
        "bag", 1, tmp_path / "v", vision_only=True, progress=False, camera_height=32, camera_width=32
    )
    dataset = LeRobotDataset("fuse_sim/bag_vision", root=tmp_path / "v")
    assert set(k for k in dataset.meta.features if k.startswith("observation.") or k == "action") == {
        "observation.images.primary",
        "observation.images.wrist",
        "observation.state",
        "action",
    }
    assert summary.frames == len(dataset) and dataset[0]["task"].startswith("Grab the ")
    assert not (tmp_path / "v" / "meta" / "fuse_language.json").exists()


def test_render_writes_a_gif_of_every_sensor(tmp_path):
    from PIL import Image

    out = tmp_path / "bag.gif"
    assert sim_main(["sim", "render", "--task", "bag", "--out", str(out), "--tile", "48"]) == 0
    gif = Image.open(out)
    assert gif.n_frames > 5
    assert gif.size[0] == 5 * 48  # primary, wrist, two tactile images, spectrogram
    with pytest.raises(ValueError, match="must end in one of"):
        from lerobot_fuse.sim.video import write_animation

        write_animation([np.zeros((8, 8, 3), np.uint8)], tmp_path / "x.avi")


def test_language_table_json_has_the_shared_shape(tmp_path):
    from lerobot_fuse.sim.recorder import merge_entry
    from lerobot_fuse.sim.tasks import sample_scene

    rng = np.random.default_rng(0)
    table: dict = {}
    for _ in range(30):  # shuffled sounds: the audio command of one colour is not fixed
        scene = sample_scene("buttons", rng, shuffle_button_sounds=True)
        merge_entry(table, scene.language_entry(), scene.simple_instruction)
    path = LanguageTable(instructions=table).save(tmp_path / "meta" / "fuse_language.json")
    data = json.loads(path.read_text())
    assert data["format"] == "fuse-language/1" and data["order"] == list(COMMAND_ORDER)
    audio = COMMAND_ORDER.index("audio")
    for entry in data["instructions"].values():
        assert len(entry["commands"]) == len(entry["valid"]) == len(entry["rephrasings"]) == NUM_COMMANDS
        assert entry["valid"][audio] is False and entry["commands"][audio] == ""
        assert entry["valid"][0] is True


def test_ambiguous_scenes_are_ambiguous_by_sight_and_unique_by_touch():
    from lerobot_fuse.sim.objects import OBJECT_SETS

    visual, tactile = COMMAND_ORDER.index("visual"), COMMAND_ORDER.index("tactile")
    for objects in ("seen", "held_out", "all"):
        env = FuseSimEnv(task="tabletop", ambiguous_prob=1.0, objects=objects)
        for seed in range(40):
            env.reset(seed=seed)
            scene = env.scene
            target = scene.objects[scene.target_index].spec
            same_colour = [
                o.spec for o in scene.objects if o.spec is not target and o.spec.color == target.color
            ]
            # At probability 1 every scene is ambiguous (seen objects: 28% of seeds 1000-1199 were not).
            assert same_colour, (objects, seed, target.name)
            assert not scene.unique_commands[visual] and scene.unique_commands[tactile]
            assert all(s.material != target.material for s in same_colour)
            assert scene.unique_commands[0]  # the simple instruction names the object
    for task, sets in OBJECT_SETS.items():
        assert not {s.name for s in sets["seen"]} & {s.name for s in sets["held_out"]}, task


def test_held_out_buttons_pair_every_colour_with_a_new_sound():
    from lerobot_fuse.sim.objects import BUTTON_SOUND_OF

    env = FuseSimEnv(task="buttons", objects="held_out", instruction="audio")
    mappings = set()
    for seed in range(20):
        env.reset(seed=seed)
        mapping = {b.color: b.sound for b in env.scene.buttons}
        assert all(mapping[c] != BUTTON_SOUND_OF[c] for c in BUTTON_COLORS)
        assert sorted(mapping.values()) == sorted(BUTTON_SOUND_OF.values())
        mappings.add(tuple(sorted(mapping.items())))
    assert len(mappings) > 10
    assert _success_rate(env, ScriptedExpert(seed=0), 20) >= 0.95


def test_recording_is_deterministic_under_a_seed(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_fuse.sim.recorder import record_dataset

    roots = [tmp_path / "a", tmp_path / "b"]
    for root in roots:
        record_dataset("buttons", 2, root, seed=3, progress=False, camera_height=32, camera_width=32)
    first, second = (LeRobotDataset("fuse_sim/buttons", root=root) for root in roots)
    assert len(first) == len(second)
    keys = ["observation.state", "action", "observation.audio.waveform", "observation.tactile.left"]
    for index in range(len(first)):
        a, b = load_frame(first, index), load_frame(second, index)
        assert a["task"] == b["task"]
        for key in keys:
            assert torch.equal(a[key], b[key]), (index, key)
    assert (roots[0] / "meta/fuse_language.json").read_text() == (
        roots[1] / "meta/fuse_language.json"
    ).read_text()


@pytest.mark.parametrize("task", ["tabletop", "buttons"])
def test_privileged_target_probe_appends_the_target_position_to_the_state(task):
    plain = FuseSimEnv(task=task, sensors="vision")
    probe = FuseSimEnv(task=task, sensors="vision", privileged_target=True)
    plain_obs, _ = plain.reset(seed=7)
    probe_obs, _ = probe.reset(seed=7)
    scene = probe.scene
    if scene.target_kind == "object":
        target = scene.objects[scene.target_index].position
    else:
        target = [*scene.buttons[scene.target_index].position[:2], probe_obs["agent_pos"][9]]
    assert probe.observation_space["agent_pos"].shape == (10,)
    assert probe.observation_space["agent_pos"].contains(probe_obs["agent_pos"])
    np.testing.assert_array_equal(probe_obs["agent_pos"][:7], plain_obs["agent_pos"])
    np.testing.assert_allclose(probe_obs["agent_pos"][7:], target)
    # The probe is off by default: the recipes never see the target.
    assert plain_obs["agent_pos"].shape == (7,)


def test_noisy_privileged_target_keeps_the_scene_and_errs_as_configured():
    exact = FuseSimEnv(task="tabletop", sensors="vision", privileged_target=True)
    held = FuseSimEnv(
        task="tabletop", sensors="vision", privileged_target=True, privileged_target_offset=0.04
    )
    jitter = FuseSimEnv(
        task="tabletop", sensors="vision", privileged_target=True, privileged_target_jitter=0.03
    )
    action = np.zeros(7, np.float32)
    action[0] = 0.02
    offsets, jitter_errors = [], []
    for seed in range(40):
        observations = [env.reset(seed=seed)[0] for env in (exact, held, jitter)]
        per_step_offsets = []
        for _ in range(3):
            # The same scene and motion; only the target's x, y differ.
            for obs in observations[1:]:
                np.testing.assert_array_equal(obs["agent_pos"][:7], observations[0]["agent_pos"][:7])
                assert obs["agent_pos"][9] == observations[0]["agent_pos"][9]
            per_step_offsets.append(observations[1]["agent_pos"][7:9] - observations[0]["agent_pos"][7:9])
            jitter_errors.append(observations[2]["agent_pos"][7:9] - observations[0]["agent_pos"][7:9])
            observations = [env.step(action)[0] for env in (exact, held, jitter)]
        # The offset is held for the whole episode.
        np.testing.assert_allclose(per_step_offsets[1], per_step_offsets[0], atol=1e-6)
        np.testing.assert_allclose(per_step_offsets[2], per_step_offsets[0], atol=1e-6)
        offsets.append(per_step_offsets[0])
    offsets, jitter_errors = np.array(offsets), np.array(jitter_errors)
    assert 0.025 < offsets.std() < 0.06, offsets.std()
    assert 0.02 < jitter_errors.std() < 0.04, jitter_errors.std()
    # Jitter is drawn afresh each frame: consecutive errors of one episode differ.
    assert np.abs(np.diff(jitter_errors.reshape(40, 3, 2), axis=1)).min() > 0
    # The same seed gives the same errors (evaluation scenes are repeatable).
    first = held.reset(seed=3)[0]["agent_pos"][7:9] - exact.reset(seed=3)[0]["agent_pos"][7:9]
    np.testing.assert_allclose(first, offsets[3], atol=1e-6)


def test_privileged_match_probe_tells_what_the_fingers_touch_in_the_bag():
    plain = FuseSimEnv(task="bag")
    probe = FuseSimEnv(task="bag", privileged_match=True)
    assert (
        probe.state_dim == 8
        and FuseSimEnv(task="bag", privileged_target=True, privileged_match=True).state_dim == 11
    )
    seen = set()
    for seed in range(6):
        plain_frames, probe_frames = _expert_trajectory(plain, seed), _expert_trajectory(probe, seed)
        assert len(plain_frames) == len(probe_frames)
        values = []
        for a, b in zip(plain_frames, probe_frames, strict=True):
            # The same episode: only the appended value is new.
            np.testing.assert_array_equal(b["agent_pos"][:7], a["agent_pos"])
            np.testing.assert_array_equal(b["tactile_left"], a["tactile_left"])
            assert probe.observation_space["agent_pos"].contains(b["agent_pos"])
            values.append(float(b["agent_pos"][7]))
        # Nothing is touched at the start; the expert succeeds, so it squeezed the target last.
        assert values[0] == 0.0 and values[-1] == 1.0
        # 0 only while nothing is touched: the tactile image is then exactly its no-contact background.
        for frame, value in zip(probe_frames, values, strict=True):
            if value == 0.0:
                np.testing.assert_array_equal(frame["tactile_left"], frame["tactile_left_background"])
        seen.update(values)
    # Over a few episodes the expert also squeezes a wrong pocket first.
    assert seen == {-1.0, 0.0, 1.0}
    assert FuseSimEnv(task="bag").reset(seed=0)[0]["agent_pos"].shape == (7,)


def test_privileged_identity_probe_names_the_target_in_the_catalogue():
    from lerobot_fuse.sim.objects import objects_for

    plain = FuseSimEnv(task="bag")
    probe = FuseSimEnv(task="bag", privileged_identity=True)
    catalogue = [spec.name for spec in objects_for("bag", "all")]
    assert probe.state_dim == 7 + len(catalogue)
    targets = set()
    for seed in range(6):
        plain_frames, probe_frames = _expert_trajectory(plain, seed), _expert_trajectory(probe, seed)
        assert len(plain_frames) == len(probe_frames)
        name = probe.scene.objects[probe.scene.target_index].spec.name
        for a, b in zip(plain_frames, probe_frames, strict=True):
            np.testing.assert_array_equal(b["agent_pos"][:7], a["agent_pos"])
            assert probe.observation_space["agent_pos"].contains(b["agent_pos"])
            one_hot = b["agent_pos"][7:]
            assert one_hot.sum() == 1.0 and catalogue[int(one_hot.argmax())] == name
        targets.add(name)
    assert len(targets) > 1  # the probe changes with the scene, not a constant
    assert FuseSimEnv(task="buttons", privileged_identity=True).state_dim == 7


@pytest.mark.parametrize("key", ["privileged_target_offset", "privileged_target_jitter"])
def test_privileged_target_error_needs_the_probe_and_a_non_negative_size(key):
    with pytest.raises(ValueError, match=f"{key}.*privileged_target=True"):
        FuseSimEnv(task="tabletop", sensors="vision", **{key: 0.01})
    with pytest.raises(ValueError, match=f"{key}.*>= 0.*-0.01"):
        FuseSimEnv(task="tabletop", sensors="vision", privileged_target=True, **{key: -0.01})


def test_wrist_pixel_of_an_object_shows_its_colour_and_moves_with_the_gripper():
    from lerobot_fuse.sim.objects import COLORS

    env = FuseSimEnv(task="tabletop", sensors="vision", ambiguous_prob=0.0)
    matched = checked = 0
    for seed in range(10):
        env.reset(seed=seed)
        target = env.target_position()
        for _ in range(5):  # low over the target, a little off to one side, turning
            action = np.zeros(7, np.float32)
            action[:3] = np.clip(
                np.array([target[0] + 0.03, target[1] - 0.02, 0.05]) - env.position, -0.05, 0.05
            )
            action[5], action[6] = 0.1, 1.0
            observation, *_ = env.step(action)
        for placed in env.scene.objects:
            column, row = env.cameras.wrist_pixel(placed.position[:2], env.position, float(env.rpy[2]))
            if 0 <= column < 64 and 0 <= row < 64:
                checked += 1
                seen = observation["pixels"]["wrist"][int(row), int(column)].astype(int)
                matched += np.abs(seen - np.array(COLORS[placed.spec.color])).sum() < 60
    # Fingers or a disc's highlight may cover a centre now and then; a wrong map would match by chance.
    assert checked >= 10 and matched >= 0.8 * checked
    # The gripper straight above a point sees it at the image centre.
    point = env.position[:2].copy()
    np.testing.assert_allclose(env.cameras.wrist_pixel(point, env.position, 0.7), [32, 32], atol=1e-3)


def test_record_perturbation_pushes_long_moves_and_keeps_the_experts_action(tmp_path):
    import pandas as pd

    from lerobot_fuse.sim.recorder import PERTURBED_MOVE, record_dataset

    def moves(root):
        """Per frame: recorded translation, and the translation the gripper actually made."""
        data = pd.concat(pd.read_parquet(f) for f in sorted((root / "data").rglob("*.parquet")))
        recorded, made = [], []
        for _, episode in data.groupby("episode_index"):
            state = np.stack(episode["observation.state"].to_numpy())[:, :3]
            action = np.stack(episode["action"].to_numpy())[:, :3]
            recorded.append(action[:-1])
            made.append(np.diff(state, axis=0))
        return np.concatenate(recorded), np.concatenate(made)

    kwargs = dict(vision_only=True, progress=False, camera_height=32, camera_width=32, seed=3)
    record_dataset("tabletop", 2, tmp_path / "plain", **kwargs)
    record_dataset("tabletop", 2, tmp_path / "pushed", perturbation=0.02, **kwargs)
    recorded, made = moves(tmp_path / "plain")
    np.testing.assert_allclose(made, np.clip(recorded, -0.05, 0.05), atol=1e-5)
    recorded, made = moves(tmp_path / "pushed")
    off = np.abs(made - np.clip(recorded, -0.05, 0.05)).max(axis=1) > 1e-3
    long_move = np.linalg.norm(recorded, axis=1) > PERTURBED_MOVE
    # The labels are not what was executed (a label holding the push would match the motion), and only
    # long moves were pushed, most of them.
    assert off.any() and not (off & ~long_move).any() and off[long_move].mean() > 0.5
    with pytest.raises(ValueError, match="'perturbation' must be >= 0"):
        record_dataset("tabletop", 1, tmp_path / "bad", perturbation=-1.0, **kwargs)


def test_tabletop_expert_action_makes_the_plans_moves_and_recovers_from_any_state():
    from lerobot_fuse.sim.expert import CLOSED, OPEN, tabletop_expert_action

    env = FuseSimEnv(task="tabletop", sensors="vision", camera_height=32, camera_width=32)
    pushes = np.random.default_rng(0)
    for seed in range(20):
        observation, _ = env.reset(seed=seed)
        expert = ScriptedExpert(seed=seed, noise=0.0)
        expert.reset(env, seed=seed)
        follows_plan, done, info = True, False, {}
        while not done:
            action = tabletop_expert_action(env)
            if follows_plan:  # along the plan's own path, up to its first close, the same moves
                np.testing.assert_allclose(action, expert.act(observation), atol=1e-6)
                follows_plan = action[6] != CLOSED
            if seed >= 10 and pushes.random() < 0.3:  # half the scenes: pushed and the gripper toggled
                action = action.copy()
                action[:3] += pushes.normal(0.0, 0.02, 3).astype(np.float32)
                action[6] = float(pushes.random() < 0.5)
                follows_plan = False
            observation, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        assert info["is_success"], f"seed {seed}: the state-only expert did not lift the target"
    # Holding another object low over the table: let go and rise.
    env.reset(seed=0)
    env.unwrapped.position = np.array([0.0, 0.0, 0.03], np.float32)
    env.unwrapped.held = next(i for i in range(len(env.scene.objects)) if i != env.scene.target_index)
    action = tabletop_expert_action(env)
    assert action[6] == OPEN and action[2] > 0
    env = FuseSimEnv(task="bag", sensors="all")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="expected a 'tabletop' scene, found 'bag'"):
        tabletop_expert_action(env)


def _ambiguous_tabletop_env() -> FuseSimEnv:
    """Every scene ambiguous by sight, named by colour and material (what a search by touch is for)."""
    return FuseSimEnv(
        task="tabletop",
        sensors="all",
        ambiguous_prob=1.0,
        instruction="visual,tactile",
        camera_height=32,
        camera_width=32,
    )


def _by_touch_episode(env: FuseSimEnv, seed: int, pushes: np.random.Generator | None = None) -> dict:
    """One episode of the by-touch expert: the objects in the order first squeezed, lifts, the moves."""
    expert = ScriptedExpert(seed=seed, tabletop_search="by_touch")
    observation, _ = env.reset(seed=seed)
    expert.reset(env, seed=seed)
    start = {i: placed.position[:2].copy() for i, placed in enumerate(env.scene.objects)}
    squeezed, released_at, frames, done, info = [], [], [], False, {}
    while not done:
        action = expert.act(observation)
        if pushes is not None and pushes.random() < 0.3:
            action = action.copy()
            action[:3] += pushes.normal(0.0, 0.02, 3).astype(np.float32)
        held_before = env.held
        frames.append((env.position.copy(), env.opening, action))
        observation, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        if env.contact_object is not None and env.contact_object not in squeezed:
            squeezed.append(env.contact_object)
        if held_before is not None and env.held is None:
            released_at.append(len(frames))
    return {"squeezed": squeezed, "released_at": released_at, "frames": frames, "info": info, "start": start}


def test_tabletop_search_by_touch_feels_the_look_alikes_left_to_right_and_lifts_the_named_one():
    from lerobot_fuse.sim.expert import tabletop_expert_action, touch_search_candidates, touch_search_commands

    env = _ambiguous_tabletop_env()
    orders = set()
    for seed in range(16):
        episode = _by_touch_episode(env, seed)
        scene = env.scene
        target = scene.target_index
        candidates = touch_search_candidates(scene)
        twin = next(i for i in candidates if i != target)
        assert len(candidates) == 2 and scene.objects[twin].spec.color == scene.objects[target].spec.color
        assert scene.objects[twin].spec.material != scene.objects[target].spec.material
        assert episode["info"]["is_success"], f"seed {seed}: the by-touch expert did not lift the target"
        # Left to right: the twin is felt first exactly when it stands left of the target, and let go where
        # it stood (not lifted, which would have failed the episode; not dragged).
        twin_first = scene.objects[twin].position[0] < scene.objects[target].position[0]
        assert episode["squeezed"] == ([twin, target] if twin_first else [target]), f"seed {seed}"
        np.testing.assert_allclose(scene.objects[twin].position[:2], episode["start"][twin], atol=1e-6)
        orders.add(twin_first)
        if twin_first:  # the first move after the let-go already rises and heads for the target
            position, _, action = episode["frames"][episode["released_at"][0]]
            to_target = scene.objects[target].position[:2] - position[:2]
            assert action[2] > 0 and float(np.dot(action[:2], to_target)) > 0 and action[6] == 1.0
        # Under this scene's commands, the demonstration fits the name only where the twin was not felt.
        flags = touch_search_commands(scene)
        assert flags[scene.command_index] and flags[0] == (not twin_first) and not flags[2]
    assert orders == {True, False}
    # Pushed about (DAgger's states), it still finds the target by touch.
    pushes = np.random.default_rng(0)
    for seed in range(16, 24):
        assert _by_touch_episode(env, seed, pushes)["info"]["is_success"], f"seed {seed}"
    # Where sight suffices (the name), the search by touch is the direct expert, move for move.
    named = FuseSimEnv(task="tabletop", sensors="all", ambiguous_prob=1.0, camera_height=32, camera_width=32)
    named.reset(seed=3)
    assert touch_search_candidates(named.scene) == [named.scene.target_index]
    done = False
    while not done:
        action = tabletop_expert_action(named, "by_touch")
        np.testing.assert_allclose(action, tabletop_expert_action(named), atol=1e-7)
        _, _, terminated, truncated, _ = named.step(action)
        done = terminated or truncated
    with pytest.raises(ValueError, match="'search' must be one of"):
        tabletop_expert_action(named, "by_sight")
    with pytest.raises(ValueError, match="'tabletop_search' must be one of"):
        ScriptedExpert(tabletop_search="feel")


def test_record_tabletop_search_by_touch_writes_the_searches_and_the_commands_they_fit(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_fuse.language import TargetCommands
    from lerobot_fuse.sim.expert import touch_search_commands

    root = tmp_path / "touch"
    args = ["sim", "record", "--task", "tabletop", "--episodes", "3", "--out", str(root), "--seed", "4"]
    args += ["--tabletop-search", "by_touch", "--camera-size", "32", "--repo-id", "t/touch"]
    args += ["--ambiguous-prob", "1", "--instruction", "visual,tactile"]
    assert sim_main(args) == 0
    dataset = LeRobotDataset("t/touch", root=root)
    recorded = torch.stack([frame["action"] for frame in dataset]).numpy()
    flags = TargetCommands.from_dataset_root(root).episodes
    env = _ambiguous_tabletop_env()
    actions, expected_flags = [], {}
    for episode in range(3):
        expert = ScriptedExpert(seed=4 + episode, tabletop_search="by_touch")
        observation, _ = env.reset(seed=4 + episode)
        expert.reset(env, seed=4 + episode)
        expected_flags[episode] = touch_search_commands(env.scene)
        done = False
        while not done:
            actions.append(expert.act(observation))
            observation, _, terminated, truncated, _ = env.step(actions[-1])
            done = terminated or truncated
    np.testing.assert_allclose(recorded, np.stack(actions), atol=1e-6)
    assert flags == expected_flags


def test_record_with_a_policy_executes_its_actions_and_records_the_experts_labels(
    tmp_path, tabletop_fuse_checkpoint
):
    import pandas as pd

    from lerobot_fuse.sim.expert import tabletop_expert_action
    from lerobot_fuse.sim.recorder import record_dataset

    def episodes(root):
        data = pd.concat(pd.read_parquet(f) for f in sorted((root / "data").rglob("*.parquet")))
        for _, episode in data.groupby("episode_index"):
            yield np.stack(episode["observation.state"].to_numpy()), np.stack(episode["action"].to_numpy())

    kwargs = dict(policy=tabletop_fuse_checkpoint, progress=False, seed=7, episode_length=6)
    summary = record_dataset("tabletop", 2, tmp_path / "policy", **kwargs)
    # An untrained policy fails, and its episodes are kept anyway: they are what DAgger needs.
    assert summary.episodes == 2 and summary.policy_successes == 0 and summary.failed_attempts == 0
    moved_off_label = []
    for state, action in episodes(tmp_path / "policy"):
        made = np.diff(state[:, :3], axis=0)
        moved_off_label.append(np.abs(made - np.clip(action[:-1, :3], -0.05, 0.05)).max(axis=1) > 1e-3)
    assert np.concatenate(moved_off_label).all()  # every step was the policy's, not the label's
    # With the expert executing every step, the labels are exactly the state-only expert's actions.
    record_dataset("tabletop", 2, tmp_path / "expert", expert_share=1.0, **kwargs)
    env = FuseSimEnv(task="tabletop", sensors="all", instruction="simple", episode_length=6)
    for episode, (_, action) in enumerate(episodes(tmp_path / "expert")):
        env.reset(seed=7 + episode)
        for label in action:
            np.testing.assert_allclose(label, tabletop_expert_action(env), atol=1e-6)
            env.step(label)
    # Takeovers: from every state where the policy draws a chunk, the expert drives a copy; inside each
    # takeover episode the motion is exactly its labels, and takeovers too short to keep are dropped.
    replan = json.loads((tabletop_fuse_checkpoint / "config.json").read_text())["n_action_steps"]
    length, takeover = 9, 4
    summary = record_dataset(
        "tabletop", 2, tmp_path / "takeover", takeover_steps=takeover, **{**kwargs, "episode_length": length}
    )
    kept_per_rollout = sum(min(takeover, length - start) >= 4 for start in range(0, length, replan))
    assert summary.episodes == 2 * kept_per_rollout > 0
    for state, action in episodes(tmp_path / "takeover"):
        assert len(action) == takeover
        np.testing.assert_allclose(
            np.diff(state[:, :3], axis=0), np.clip(action[:-1, :3], -0.05, 0.05), atol=1e-5
        )
    # Replanning every step (`n_action_steps=1`, as `lerobot-eval --policy.n_action_steps=1`): the policy
    # draws a chunk at every state, so a takeover starts from each one.
    assert replan > 1
    summary = record_dataset(
        "tabletop",
        2,
        tmp_path / "replan",
        takeover_steps=takeover,
        n_action_steps=1,
        **{**kwargs, "episode_length": length},
    )
    assert summary.episodes == 2 * sum(min(takeover, length - start) >= 4 for start in range(length))
    with pytest.raises(ValueError, match=r"'n_action_steps' must be in \[1, chunk_size=4\]"):
        record_dataset("tabletop", 1, tmp_path / "long_queue", n_action_steps=5, **kwargs)
    with pytest.raises(ValueError, match="'n_action_steps' \\(1\\) needs a 'policy'"):
        record_dataset("tabletop", 1, tmp_path / "no_policy_steps", n_action_steps=1)
    with pytest.raises(ValueError, match="'takeover_steps' must be >= 0 and needs a 'policy'"):
        record_dataset("tabletop", 1, tmp_path / "no_policy", takeover_steps=4)
    with pytest.raises(ValueError, match="found task 'bag' with bag_search='random'"):
        record_dataset("bag", 1, tmp_path / "bag", **kwargs)
    with pytest.raises(ValueError, match="found task 'buttons'"):
        record_dataset("buttons", 1, tmp_path / "buttons", **kwargs)
    with pytest.raises(ValueError, match="'expert_share' must be in"):
        record_dataset("tabletop", 1, tmp_path / "share", policy=tabletop_fuse_checkpoint, expert_share=2.0)


def _felt_order(env, act, observation: dict) -> tuple[list[int], dict]:
    """Runs one episode from a reset that gave `observation`; returns the objects in the order first felt."""
    order, done, info = [], False, {}
    while not done:
        observation, _, terminated, truncated, info = env.step(act(observation))
        order += [i for i in sorted(env.unwrapped.felt) if i not in order]
        done = terminated or truncated
    return order, info


def test_bag_expert_action_feels_the_pockets_in_the_plans_order_and_recovers_from_any_state():
    from lerobot_fuse.sim.expert import CLOSED, OPEN, bag_expert_action

    env = FuseSimEnv(task="bag", sensors="all", camera_height=32, camera_width=32)
    for seed in range(12):
        observation, _ = env.reset(seed=seed)
        plan = ScriptedExpert(seed=seed, noise=0.0, bag_search="in_order")
        plan.reset(env, seed=seed)
        planned, planned_info = _felt_order(env, plan.act, observation)
        observation, _ = env.reset(seed=seed)
        pocket_x = {i: float(o.position[0]) for i, o in enumerate(env.scene.objects) if o.in_bag}
        from_state, info = _felt_order(env, lambda _: bag_expert_action(env), observation)
        assert planned_info["is_success"] and info["is_success"], f"seed {seed}"
        # The same pockets felt in the same order (left to right, up to the named object's).
        assert from_state == planned, f"seed {seed}: {from_state} != {planned}"
        xs = [pocket_x[i] for i in from_state]
        assert xs == sorted(xs) and from_state[-1] == env.scene.target_index
    # Pushed off its path and the gripper toggled at random in 30% of the steps, it still finishes
    # most searches (a random close on another object's pocket can lift it: a "wrong" outcome).
    pushes, successes = np.random.default_rng(0), 0
    for seed in range(20):
        observation, _ = env.reset(seed=seed)

        def pushed(_):
            action = bag_expert_action(env)
            if pushes.random() < 0.3:
                action = action.copy()
                action[:3] += pushes.normal(0.0, 0.02, 3).astype(np.float32)
                action[6] = float(pushes.random() < 0.5)
            return action

        successes += bool(_felt_order(env, pushed, observation)[1]["is_success"])
    assert successes >= 15, successes
    # Holding another object: let go on the way to the next pocket not felt yet, at the approach height.
    env.reset(seed=0)
    scene, state = env.scene, env.unwrapped
    others = sorted(
        (i for i, o in enumerate(scene.objects) if o.in_bag and i != scene.target_index),
        key=lambda i: scene.objects[i].position[0],
    )
    state.held, state.felt = others[0], {others[0]}
    state.position = np.array([*scene.objects[others[0]].position[:2], 0.03], np.float32)
    following = min(
        (i for i, o in enumerate(scene.objects) if o.in_bag and i != others[0]),
        key=lambda i: scene.objects[i].position[0],
    )
    action = bag_expert_action(env)
    assert action[6] == OPEN and action[2] > 0
    towards = scene.objects[following].position[:2] - state.position[:2]
    assert float(np.dot(action[:2], towards)) > 0
    # Holding the named object: keep it closed and lift.
    state.held = scene.target_index
    action = bag_expert_action(env)
    assert action[6] == CLOSED and action[2] > 0
    env = FuseSimEnv(task="tabletop", sensors="vision")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="expected a 'bag' scene, found 'tabletop'"):
        bag_expert_action(env)


def _close_positions(env, act, observation: dict) -> tuple[list[np.ndarray], dict]:
    """Runs one episode; returns the gripper's (x, y) at every open-to-closed command, and the final info."""
    closes, was_open, done, info = [], True, False, {}
    while not done:
        action = act(observation)
        if was_open and action[6] < 0.5:
            closes.append(np.asarray(env.unwrapped.position[:2], np.float64).copy())
        was_open = action[6] >= 0.5
        observation, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    return closes, info


def test_bag_layout_aim_squeezes_where_the_layout_puts_each_pocket_and_still_finds_the_target():
    from lerobot_fuse.sim.expert import REACHED, bag_expert_action
    from lerobot_fuse.sim.tasks import BAG_LAYOUT_TURN, BAG_SLOT_RADIUS

    env = FuseSimEnv(task="bag", sensors="all", camera_height=32, camera_width=32)
    layouts, largest_offset = set(), 0.0
    for seed in range(10):
        observation, _ = env.reset(seed=seed)
        objects, layout = env.scene.bag_slots(), env.scene.bag_layout_slots()
        layouts.add(tuple(sorted(map(tuple, np.round(layout, 6)))))
        offsets = np.linalg.norm(objects - layout, axis=1)
        # The hidden turn moves each object at most its chord off the layout place, inside the reach.
        assert offsets.max() <= 2 * BAG_SLOT_RADIUS * np.sin(BAG_LAYOUT_TURN / 2) + 1e-6
        largest_offset = max(largest_offset, float(offsets.max()))
        plan = ScriptedExpert(seed=seed, noise=0.0, bag_search="in_order", bag_aim="layout")
        plan.reset(env, seed=seed)
        runs = {"plan": _close_positions(env, plan.act, observation)}
        observation, _ = env.reset(seed=seed)
        runs["state"] = _close_positions(env, lambda _: bag_expert_action(env, aim="layout"), observation)
        for name, (closes, info) in runs.items():
            assert info["is_success"], f"{name}, seed {seed}"
            # Every squeeze is at a layout place, whatever the object's own position.
            for xy in closes:
                assert np.linalg.norm(layout - xy, axis=1).min() < REACHED + 1e-6, f"{name}, seed {seed}"
    # One layout for every scene, while the objects move with each scene's turn.
    assert len(layouts) == 1 and largest_offset > 0.005
    with pytest.raises(ValueError, match="'bag_aim' must be one of"):
        ScriptedExpert(bag_aim="objects")
    with pytest.raises(ValueError, match="'aim' must be one of .* found 'objects'"):
        bag_expert_action(env, aim="objects")


def test_record_bag_aim_layout_writes_the_layout_experts_actions(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "bag"
    args = ["sim", "record", "--task", "bag", "--episodes", "1", "--out", str(root), "--seed", "7"]
    args += ["--bag-search", "in_order", "--bag-aim", "layout", "--camera-size", "32", "--repo-id", "t/bag"]
    assert sim_main(args + ["--vision-only"]) == 0
    recorded = torch.stack([frame["action"] for frame in LeRobotDataset("t/bag", root=root)]).numpy()
    env = FuseSimEnv(task="bag", sensors="all", camera_height=32, camera_width=32)
    actions = {}
    for aim in ("exact", "layout"):
        expert = ScriptedExpert(seed=7, bag_search="in_order", bag_aim=aim)
        observation, _ = env.reset(seed=7)
        expert.reset(env, seed=7)
        actions[aim], done = [], False
        while not done:
            actions[aim].append(expert.act(observation))
            observation, _, terminated, truncated, _ = env.step(actions[aim][-1])
            done = terminated or truncated
    assert np.allclose(recorded, np.stack(actions["layout"]), atol=1e-6)
    assert len(actions["exact"]) != len(actions["layout"]) or not np.allclose(
        np.stack(actions["exact"]), np.stack(actions["layout"]), atol=1e-3
    )


def test_record_bag_with_a_policy_writes_takeovers_of_the_in_order_expert(tmp_path, tabletop_fuse_checkpoint):
    import pandas as pd

    from lerobot_fuse.sim.recorder import record_dataset

    replan = json.loads((tabletop_fuse_checkpoint / "config.json").read_text())["n_action_steps"]
    length, takeover = 9, 4
    summary = record_dataset(
        "bag",
        2,
        tmp_path / "bag",
        policy=tabletop_fuse_checkpoint,
        bag_search="in_order",
        takeover_steps=takeover,
        progress=False,
        seed=7,
        episode_length=length,
    )
    kept_per_rollout = sum(min(takeover, length - start) >= 4 for start in range(0, length, replan))
    assert summary.episodes == 2 * kept_per_rollout > 0
    data = pd.concat(pd.read_parquet(f) for f in sorted((tmp_path / "bag" / "data").rglob("*.parquet")))
    sensors = SensorFiles(tmp_path / "bag")
    for episode, rows in data.groupby("episode_index"):
        state, action = np.stack(rows["observation.state"].to_numpy()), np.stack(rows["action"].to_numpy())
        assert len(action) == takeover
        # Inside a takeover the motion is exactly the expert's labels.
        np.testing.assert_allclose(
            np.diff(state[:, :3], axis=0), np.clip(action[:-1, :3], -0.05, 0.05), atol=1e-5
        )
        # Touch is recorded for every takeover frame (the sensor files of the multisensory layout: one
        # row per frame, or a single row when the frames are all the same, which reading checks).
        tactile = [key for key in sensors.features if "tactile" in key and "background" not in key]
        assert tactile
        for key in tactile:
            assert len(np.load(sensors.path(key, int(episode)))) in (1, takeover), key
            shape = tuple(sensors.features[key]["shape"])
            assert all(sensors.frame_array(key, int(episode), f).shape == shape for f in range(takeover))
    assert LanguageTable.load(tmp_path / "bag" / "meta" / "fuse_language.json").instructions


def test_start_spread_widens_the_start_box_and_keeps_the_default_stream():
    from lerobot_fuse.sim.env import HOME

    default = FuseSimEnv(task="tabletop", sensors="vision")
    same = FuseSimEnv(task="tabletop", sensors="vision", start_spread=0.02)
    wide = FuseSimEnv(task="tabletop", sensors="vision", start_spread=(0.15, 0.1, 0.0))
    starts = []
    for seed in range(60):
        default.reset(seed=seed)
        same.reset(seed=seed)
        wide.reset(seed=seed)
        np.testing.assert_array_equal(default.position, same.position)
        assert np.all(np.abs(default.position - HOME) <= 0.02 + 1e-6)
        # The scene does not depend on where the gripper starts.
        assert [o.position.tolist() for o in wide.scene.objects] == [
            o.position.tolist() for o in default.scene.objects
        ]
        starts.append(wide.position - HOME)
    offsets = np.abs(np.array(starts))
    assert offsets[:, 0].max() > 0.1 and offsets[:, 0].max() <= 0.15 + 1e-6
    assert offsets[:, 1].max() > 0.06 and offsets[:, 1].max() <= 0.1 + 1e-6
    np.testing.assert_array_equal(offsets[:, 2], 0.0)
    with pytest.raises(ValueError, match="start_spread"):
        FuseSimEnv(task="tabletop", start_spread=(0.1, 0.1))
    with pytest.raises(ValueError, match="start_spread"):
        FuseSimEnv(task="tabletop", start_spread=-0.1)
