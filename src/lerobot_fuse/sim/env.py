"""`FuseSimEnv`: a kinematic arm-and-gripper tabletop with cameras, touch and sound, at 5 Hz.

Actions are 7-D: delta xyz (metres, clipped to `MAX_TRANSLATION` per step), delta roll/pitch/yaw
(radians, clipped to `MAX_ROTATION`), and the gripper command in [0, 1] (1 open, 0 closed; the opening
moves towards it by at most `GRIPPER_RATE` per step). The state (`agent_pos`) is the fingertip
position, the orientation and the gripper opening.

Observations (LeRobot's `preprocess_observation` turns `pixels` into `observation.images.*` and
`agent_pos` into `observation.state`; the env config's processor maps the rest onto the schema):

- `pixels/primary`, `pixels/wrist`: camera images, H x W x 3 uint8;
- `tactile_left`, `tactile_right` and their `*_background`: DIGIT-like images, h x w x 3 uint8;
- `audio_waveform`: the trailing 1 s of microphone samples, float32 (sample_rate,);
- `audio_valid`: float32 (1,), 1 when a microphone is present;
- `agent_pos`: float32 (7,).

Scoring (`info`): `is_success` (right object lifted / right button pressed), `is_partial_success`
(the right target touched, or the first stage of a two-stage task done, without success),
`is_wrong_target` (another object lifted / another button pressed). The reward is 1 while successful,
0.5 while only partially successful, else 0, so LeRobot's `avg_max_reward` reads as a partial score.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from lerobot_fuse.sim.audio import AudioStream
from lerobot_fuse.sim.objects import OBJECT_SETS, OBJECT_SPLITS, objects_for
from lerobot_fuse.sim.rendering import GRIPPER_MAX_OPENING, SceneRenderer, compose_frame
from lerobot_fuse.sim.tactile import TactileRenderer
from lerobot_fuse.sim.tasks import (
    BAG_CENTER,
    BAG_RADIUS,
    BAG_RIM_HEIGHT,
    BUTTON_HEIGHT,
    BUTTON_RADIUS,
    COMPOSITIONAL_VARIANTS,
    INSTRUCTION_CHOICES,
    TASKS,
    WORKSPACE_HIGH,
    WORKSPACE_LOW,
    Scene,
    sample_scene,
)

FPS = 5
ACTION_DIM = 7
STATE_DIM = 7
MAX_TRANSLATION = 0.05
MAX_ROTATION = 0.3
GRIPPER_RATE = 0.6
HOME = np.array([0.0, -0.12, 0.15], np.float32)
DEFAULT_START_SPREAD = 0.02
GRASP_FORCE = 0.5  # squeeze needed to hold an object
RELEASE_FORCE = 0.2
SOUND_FORCE = 0.3  # squeeze that makes a sounding object sound
SENSOR_SETS = ("all", "vision")
DEFAULT_EPISODE_STEPS = {"tabletop": 40, "bag": 70, "buttons": 30, "compositional": 60}
LIFT_HEIGHT = {"tabletop": 0.05, "bag": BAG_RIM_HEIGHT - 0.02, "compositional": 0.05}


class FuseSimEnv(gym.Env):
    """The `fuse_sim` multisensory tabletop (see the module docstring for spaces and scoring).

    Args:
        task: One of `TASKS`: "tabletop", "bag", "buttons", "compositional".
        camera_height: Camera image height.
        camera_width: Camera image width.
        tactile_height: Tactile image height.
        tactile_width: Tactile image width.
        sample_rate: Microphone sample rate in Hz (a multiple of 5).
        sensors: "all", or "vision" for cameras and state only (no tactile or audio keys).
        objects: Object split: "seen", "held_out" or "all".
        instruction: Which modal command the policy gets: a `COMMAND_ORDER` name or "random".
        ambiguous_prob: Tabletop: probability of a distractor with the target's colour.
        shuffle_button_sounds: Buttons: draw the colour-to-sound mapping per episode.
        compositional_variant: "object", "button" or "mixed".
        has_mic: Whether the microphone is present (else silent audio and `audio_valid` 0).
        linger_steps: Steps the episode goes on after its outcome is decided (so the data show it).
        episode_length: Truncation limit in steps; None for the task's default.
        render_mode: Only "rgb_array" (a composite of every sensor).
        privileged_target: A diagnostic probe, never for the recipes: append the target's x, y, z to
            the state (10 values), so a policy need not find the target by perception or language.
            If a policy learns with it and not without, perception and grounding are what fail.
        privileged_target_offset: With `privileged_target`: standard deviation (metres) of an error
            added to the target's x and y, drawn once per episode (an estimate that is wrong the same
            way all episode). 0: exact.
        privileged_target_jitter: With `privileged_target`: standard deviation (metres) of a further
            error on x and y drawn afresh at every observation (an estimate that jitters). 0: none.
            Both errors come from their own generator seeded by `reset`'s seed, so the scenes and the
            rest of the episode are exactly those of the exact probe.
        privileged_match: A diagnostic probe, never for the recipes: append one value to the state,
            +1 while the object between the fingers is the named one, -1 while it is another, 0 while
            they touch nothing, so a policy need not match touch to the instruction. If a bag policy
            learns with it and not without, feeling and grounding are what fail, not the action path.
        privileged_identity: A diagnostic probe, never for the recipes: append a one-hot of the
            target object among the task's whole catalogue (`objects_for(task, "all")`; zeros for a
            button), constant over the episode. It names the target without language: if a bag policy
            matches touch to it and not to the instruction, reading the instruction is what fails.
        start_spread: Half-width (metres) of the uniform box around `HOME` the fingertips start in,
            one number or one per axis (x, y, z). Wider starts make demonstrations arrive at each object
            from many directions; evaluation keeps the default.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(
        self,
        task: str = "tabletop",
        camera_height: int = 64,
        camera_width: int = 64,
        tactile_height: int = 32,
        tactile_width: int = 32,
        sample_rate: int = 8000,
        sensors: str = "all",
        objects: str = "seen",
        instruction: str = "simple",
        ambiguous_prob: float = 0.3,
        shuffle_button_sounds: bool = False,
        compositional_variant: str = "mixed",
        has_mic: bool = True,
        linger_steps: int = 2,
        episode_length: int | None = None,
        render_mode: str | None = "rgb_array",
        privileged_target: bool = False,
        privileged_target_offset: float = 0.0,
        privileged_target_jitter: float = 0.0,
        privileged_match: bool = False,
        privileged_identity: bool = False,
        start_spread: float | tuple[float, float, float] = DEFAULT_START_SPREAD,
    ) -> None:
        for key, value, choices in (
            ("task", task, TASKS),
            ("sensors", sensors, SENSOR_SETS),
            ("objects", objects, OBJECT_SPLITS),
            ("instruction", instruction, INSTRUCTION_CHOICES),
            ("compositional_variant", compositional_variant, COMPOSITIONAL_VARIANTS),
        ):
            if value not in choices:
                raise ValueError(f"FuseSimEnv: '{key}' must be one of {list(choices)}, found {value!r}")
        spread = np.asarray(start_spread, np.float64).reshape(-1)
        if spread.size == 1:
            spread = np.repeat(spread, 3)
        if spread.size != 3 or not np.all(np.isfinite(spread)) or np.any(spread < 0):
            raise ValueError(
                f"FuseSimEnv: 'start_spread' must be one or three finite numbers >= 0, found {start_spread!r}"
            )
        for key, value in (
            ("privileged_target_offset", privileged_target_offset),
            ("privileged_target_jitter", privileged_target_jitter),
        ):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(
                    f"FuseSimEnv: '{key}' must be a finite number >= 0 (metres), found {value!r}"
                )
            if value > 0 and not privileged_target:
                raise ValueError(f"FuseSimEnv: '{key}'={value} needs privileged_target=True")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"FuseSimEnv: 'render_mode' must be 'rgb_array' or None, found {render_mode!r}")
        if sample_rate % FPS:
            raise ValueError(f"FuseSimEnv: 'sample_rate' must be a multiple of {FPS}, found {sample_rate}")
        if task == "buttons" and "tactile" in instruction:
            raise ValueError(
                f"FuseSimEnv: buttons carry no tactile information, found instruction {instruction!r}"
            )
        if task == "compositional" and instruction not in ("simple", "random"):
            raise ValueError(f"FuseSimEnv: compositional has only simple instructions, found {instruction!r}")
        self.task_name = task
        self.sensors = sensors
        self.object_split = objects
        self.instruction_choice = instruction
        self.ambiguous_prob = float(ambiguous_prob)
        self.shuffle_button_sounds = bool(shuffle_button_sounds)
        self.compositional_variant = compositional_variant
        self.has_mic = bool(has_mic)
        self.linger_steps = int(linger_steps)
        self._max_episode_steps = int(episode_length or DEFAULT_EPISODE_STEPS[task])
        self.render_mode = render_mode
        self.sample_rate = int(sample_rate)
        self.privileged_target = bool(privileged_target)
        self.privileged_target_offset = float(privileged_target_offset)
        self.privileged_target_jitter = float(privileged_target_jitter)
        self.privileged_match = bool(privileged_match)
        self.privileged_identity = bool(privileged_identity)
        # The identity probe's vocabulary: every object the task can hold, whatever the split.
        self.catalogue = tuple(s.name for s in objects_for(task, "all")) if task in OBJECT_SETS else ()
        # Separate from `np_random`, so a noisy probe sees exactly the exact probe's scenes.
        self._target_error_rng = np.random.default_rng()
        self._target_offset = np.zeros(2, np.float32)
        self.start_spread = spread.copy()

        self.cameras = SceneRenderer(camera_height, camera_width)
        self.tactile = TactileRenderer(tactile_height, tactile_width) if sensors == "all" else None
        self.audio = AudioStream(sample_rate, FPS) if sensors == "all" else None

        camera_space = gym.spaces.Box(0, 255, (camera_height, camera_width, 3), np.uint8)
        spaces: dict[str, gym.Space] = {
            "pixels": gym.spaces.Dict({"primary": camera_space, "wrist": camera_space}),
            "agent_pos": gym.spaces.Box(
                np.concatenate(
                    [WORKSPACE_LOW, [-np.pi] * 3, [0.0]]
                    + ([WORKSPACE_LOW] if self.privileged_target else [])
                    + ([[-1.0]] if self.privileged_match else [])
                    + ([np.zeros(self.identity_dim)] if self.privileged_identity else [])
                ).astype(np.float32),
                np.concatenate(
                    [WORKSPACE_HIGH, [np.pi] * 3, [1.0]]
                    + ([WORKSPACE_HIGH] if self.privileged_target else [])
                    + ([[1.0]] if self.privileged_match else [])
                    + ([np.ones(self.identity_dim)] if self.privileged_identity else [])
                ).astype(np.float32),
                (self.state_dim,),
                np.float32,
            ),
        }
        if sensors == "all":
            tactile_space = gym.spaces.Box(0, 255, (tactile_height, tactile_width, 3), np.uint8)
            for name in (
                "tactile_left",
                "tactile_right",
                "tactile_left_background",
                "tactile_right_background",
            ):
                spaces[name] = tactile_space
            spaces["audio_waveform"] = gym.spaces.Box(-1.0, 1.0, (self.audio.window,), np.float32)
            spaces["audio_valid"] = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        low = np.array([-MAX_TRANSLATION] * 3 + [-MAX_ROTATION] * 3 + [0.0], np.float32)
        high = np.array([MAX_TRANSLATION] * 3 + [MAX_ROTATION] * 3 + [1.0], np.float32)
        self.action_space = gym.spaces.Box(low, high, (ACTION_DIM,), np.float32)

        self.scene: Scene | None = None
        self._last_observation: dict | None = None

    # ----------------------------------------------------------------------------------------------
    # What LeRobot's eval loop reads.

    @property
    def task_description(self) -> str:
        """The command given to the policy this episode (what `lerobot-eval` passes as `task`)."""
        return self.scene.instruction if self.scene is not None else ""

    @property
    def task(self) -> str:
        """The simple instruction of this episode (the data set's `task`)."""
        return self.scene.simple_instruction if self.scene is not None else ""

    # ----------------------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Samples a new scene from the seeded generator and returns (observation, info).

        Args:
            seed: Seeds the episode (scene, home jitter, tactile illumination, sound variants).
            options: Unused (LeRobot passes its new-rollout marker here).
        """
        super().reset(seed=seed)
        rng = self.np_random
        if seed is not None:
            self._target_error_rng = np.random.default_rng([seed, 0x7A26])
        self._target_offset = self._target_error_rng.normal(0.0, self.privileged_target_offset, 2).astype(
            np.float32
        )
        self.scene = sample_scene(
            self.task_name,
            rng,
            split=self.object_split,
            instruction=self.instruction_choice,
            ambiguous_prob=self.ambiguous_prob,
            shuffle_button_sounds=self.shuffle_button_sounds,
            compositional_variant=self.compositional_variant,
        )
        start = rng.uniform(-self.start_spread, self.start_spread, 3)
        self.position = np.clip(HOME + start.astype(np.float32), WORKSPACE_LOW, WORKSPACE_HIGH)
        self.rpy = np.zeros(3, np.float32)
        self.opening = 1.0
        self.held: int | None = None
        self.force = 0.0
        self.contact_object: int | None = None
        self.enclosed: int | None = None
        self.contact_uv = (0.0, 0.0)
        self.lit: set[int] = set()
        self.pressed: list[int] = []
        self.touched_target = False
        # Objects squeezed so far, however lightly (what a searching expert remembers having felt).
        self.felt: set[int] = set()
        self.outcome: str | None = None  # "success" or "wrong" once decided
        self.outcome_step: int | None = None
        self.steps = 0
        self.cameras.invalidate()
        if self.tactile is not None:
            self.tactile.set_backgrounds(rng.uniform(-6, 6, 3), rng.uniform(-6, 6, 3))
            self.audio.reset()
        observation = self._observe()
        return observation, self._info()

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        """Applies one 7-D action; returns (observation, reward, terminated, truncated, info).

        Raises:
            ValueError: When the action is not 7 finite numbers.
        """
        if self.scene is None:
            raise RuntimeError("FuseSimEnv.step called before reset")
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (ACTION_DIM,):
            raise ValueError(
                f"FuseSimEnv.step: 'action' must have shape ({ACTION_DIM},), found {action.shape}"
            )
        if not np.all(np.isfinite(action)):
            raise ValueError(f"FuseSimEnv.step: 'action' must be finite, found {action.tolist()}")
        self.steps += 1
        if self.audio is not None:
            self.audio.advance()
        previous_gap = self.opening * GRIPPER_MAX_OPENING
        self._move(action)
        self._update_contact(previous_gap)
        self._update_buttons()
        self._update_outcome()
        observation = self._observe()
        info = self._info()
        terminated = self.outcome_step is not None and self.steps - self.outcome_step >= self.linger_steps
        truncated = not terminated and self.steps >= self._max_episode_steps
        reward = 1.0 if info["is_success"] else 0.5 if info["is_partial_success"] else 0.0
        return observation, reward, bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray:
        """A composite of every sensor of the last observation (RGB uint8)."""
        if self._last_observation is None:
            raise RuntimeError("FuseSimEnv.render called before reset")
        return compose_frame(self._last_observation, self.task_description)

    # ----------------------------------------------------------------------------------------------
    # Kinematics and contact.

    def _move(self, action: np.ndarray) -> None:
        translation = np.clip(action[:3], -MAX_TRANSLATION, MAX_TRANSLATION)
        self.position = np.clip(self.position + translation, WORKSPACE_LOW, WORKSPACE_HIGH).astype(np.float32)
        rotation = np.clip(action[3:6], -MAX_ROTATION, MAX_ROTATION)
        self.rpy = self.rpy + rotation
        self.rpy[:2] = np.clip(self.rpy[:2], -0.5, 0.5)
        self.rpy[2] = (self.rpy[2] + np.pi) % (2 * np.pi) - np.pi
        target = float(np.clip(action[6], 0.0, 1.0))
        self.opening += float(np.clip(target - self.opening, -GRIPPER_RATE, GRIPPER_RATE))
        if self.held is not None:
            placed = self.scene.objects[self.held]
            placed.position[:] = (
                self.position[0],
                self.position[1],
                max(0.0, self.position[2] - placed.spec.height / 2),
            )

    def _squeeze(self, radius: float) -> float:
        """Normalised squeeze force on an object of half-width `radius` at the current opening."""
        gap = self.opening * GRIPPER_MAX_OPENING
        return float(np.clip(1.5 * (2 * radius - gap) / (2 * radius), 0.0, 1.0))

    def _update_contact(self, previous_gap: float) -> None:
        """Finds the object between the fingers, how hard it is squeezed, grasps and releases.

        An object is between the fingers only if they came down around it: it was already enclosed, or
        the gap was wider than the object on the previous step (closed fingers pushed onto an object do
        not grasp it).
        """
        previous_force, previous_object = self.force, self.contact_object
        x, y, z = (float(v) for v in self.position)
        candidate, best = None, np.inf
        if self.held is not None:
            candidate = self.held
        else:
            for i, placed in enumerate(self.scene.objects):
                distance = float(np.hypot(placed.position[0] - x, placed.position[1] - y))
                reach = placed.spec.radius + 0.012
                top = placed.position[2] + placed.spec.height + 0.005
                if distance < reach and z < top and distance < best:
                    candidate, best = i, distance
            if candidate is not None:
                width = 2 * self.scene.objects[candidate].spec.radius
                if candidate != self.enclosed and previous_gap < width:
                    candidate = None
        self.enclosed = candidate
        force = self._squeeze(self.scene.objects[candidate].spec.radius) if candidate is not None else 0.0
        if force <= 0.0:
            candidate = None
        self.force, self.contact_object = force, candidate
        if candidate is None:
            if self.held is not None:
                self._release()
            return
        placed = self.scene.objects[candidate]
        spec = placed.spec
        yaw = float(self.rpy[2])
        dx, dy = placed.position[0] - x, placed.position[1] - y
        across = -dx * np.sin(yaw) + dy * np.cos(yaw)
        u = float(np.clip(across / (spec.radius + 0.012), -1, 1))
        v = float(np.clip((z - placed.position[2] - spec.height / 2) / (spec.height / 2 + 0.01), -1, 1))
        self.contact_uv = (u, v)
        if self.scene.target_kind == "object" and candidate == self.scene.target_index:
            self.touched_target = True
        self.felt.add(candidate)
        if self.held is None and force >= GRASP_FORCE:
            self.held = candidate
            placed.in_bag = False
            self.cameras.invalidate()
        elif self.held is not None and force < RELEASE_FORCE:
            self._release()
        starts_squeeze = force >= SOUND_FORCE and (
            previous_force < SOUND_FORCE or previous_object != candidate
        )
        if starts_squeeze and spec.sound is not None and self.audio is not None and self.has_mic:
            self.audio.play(spec.sound, self.np_random)

    def _release(self) -> None:
        placed = self.scene.objects[self.held]
        placed.position[2] = 0.0
        if self.scene.has_bag:
            placed.in_bag = bool(
                np.hypot(placed.position[0] - BAG_CENTER[0], placed.position[1] - BAG_CENTER[1]) < BAG_RADIUS
            )
        self.held = None
        self.cameras.invalidate()

    def _update_buttons(self) -> None:
        x, y, z = (float(v) for v in self.position)
        for i, button in enumerate(self.scene.buttons):
            inside = np.hypot(button.position[0] - x, button.position[1] - y) < BUTTON_RADIUS
            if i in self.lit:
                if z > BUTTON_HEIGHT + 0.02 or not inside:
                    self.lit.discard(i)
                    self.cameras.invalidate()
            elif inside and z < BUTTON_HEIGHT + 0.005:
                self.lit.add(i)
                self.pressed.append(i)
                self.cameras.invalidate()
                if self.audio is not None and self.has_mic:
                    self.audio.play(button.sound, self.np_random)

    def _update_outcome(self) -> None:
        if self.outcome is not None:
            return
        scene = self.scene
        if self.held is not None and self.scene.objects[self.held].position[2] > LIFT_HEIGHT.get(
            scene.task, 0.05
        ):
            correct = scene.target_kind == "object" and self.held == scene.target_index
            self._decide("success" if correct else "wrong")
            return
        if scene.target_kind == "button" and self.pressed:
            coloured = [i for i in self.pressed if i != scene.first_button]
            if coloured:
                self._decide("success" if coloured[0] == scene.target_index else "wrong")

    def _decide(self, outcome: str) -> None:
        self.outcome, self.outcome_step = outcome, self.steps

    # ----------------------------------------------------------------------------------------------
    # Observations.

    @property
    def identity_dim(self) -> int:
        """Length of the `privileged_identity` one-hot (the task's catalogue of objects)."""
        return len(self.catalogue)

    @property
    def state_dim(self) -> int:
        """Length of `agent_pos`: 7, plus 3 with `privileged_target`, 1 with `privileged_match`, the
        catalogue's size with `privileged_identity`."""
        return (
            STATE_DIM
            + (3 if self.privileged_target else 0)
            + (1 if self.privileged_match else 0)
            + (self.identity_dim if self.privileged_identity else 0)
        )

    def target_position(self) -> np.ndarray:
        """x, y, z of the target object's base or the target button's top (float32 (3,))."""
        scene = self.scene
        if scene.target_kind == "button":
            xy = scene.buttons[scene.target_index].position[:2]
            return np.array([xy[0], xy[1], BUTTON_HEIGHT], np.float32)
        return np.asarray(scene.objects[scene.target_index].position, np.float32)

    def state(self) -> np.ndarray:
        """Proprioception: fingertip x, y, z, roll, pitch, yaw, gripper opening (float32 (7,)).

        With the `privileged_target` probe, the target's position follows (3 more values), with the
        probe's offset and jitter on x and y when they are set; with `privileged_match`, the match value
        (`match_value`); with `privileged_identity`, the target's one-hot (`target_identity`) last.
        """
        parts = [self.position, self.rpy, [self.opening]]
        if self.privileged_target:
            estimate = self.target_position().copy()
            estimate[:2] += self._target_offset
            if self.privileged_target_jitter > 0:
                estimate[:2] += self._target_error_rng.normal(0.0, self.privileged_target_jitter, 2)
            parts.append(estimate)
        if self.privileged_match:
            parts.append([self.match_value()])
        if self.privileged_identity:
            parts.append(self.target_identity())
        return np.concatenate(parts).astype(np.float32)

    def target_identity(self) -> np.ndarray:
        """One-hot (float32, `identity_dim`) of the target object in the catalogue; zeros for a button."""
        one_hot = np.zeros(self.identity_dim, np.float32)
        if self.scene.target_kind == "object":
            one_hot[self.catalogue.index(self.scene.objects[self.scene.target_index].spec.name)] = 1.0
        return one_hot

    def match_value(self) -> float:
        """+1 if the object between the fingers is the target, -1 if it is another, 0 if there is none."""
        if self.contact_object is None:
            return 0.0
        is_target = self.scene.target_kind == "object" and self.contact_object == self.scene.target_index
        return 1.0 if is_target else -1.0

    def _observe(self) -> dict[str, Any]:
        primary, wrist = self.cameras.render(
            self.scene, self.position, float(self.rpy[2]), self.opening, self.held, self.lit
        )
        observation: dict[str, Any] = {
            "pixels": {"primary": primary, "wrist": wrist},
            "agent_pos": self.state(),
        }
        if self.tactile is not None:
            if self.contact_object is not None:
                material = self.scene.objects[self.contact_object].spec.material
                left, right = self.tactile.render(material, self.force, *self.contact_uv)
            else:
                left, right = self.tactile.render(None, 0.0)
            observation["tactile_left"] = left
            observation["tactile_right"] = right
            observation["tactile_left_background"] = self.tactile.backgrounds[0].copy()
            observation["tactile_right_background"] = self.tactile.backgrounds[1].copy()
            window = self.audio.window_view() if self.has_mic else np.zeros(self.audio.window, np.float32)
            observation["audio_waveform"] = window
            observation["audio_valid"] = np.array([1.0 if self.has_mic else 0.0], np.float32)
        self._last_observation = observation
        return observation

    def _info(self) -> dict[str, Any]:
        scene = self.scene
        success = self.outcome == "success"
        first_stage = scene.first_button is not None and scene.first_button in self.pressed
        partial = not success and (self.touched_target or first_stage)
        return {
            "is_success": success,
            "is_partial_success": partial,
            "is_wrong_target": self.outcome == "wrong",
            "touched_target": self.touched_target,
            "command_index": scene.command_index,
        }
