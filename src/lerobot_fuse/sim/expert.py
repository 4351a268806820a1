"""Scripted policies: the multisensory expert that records demonstrations, and a camera-only baseline.

The expert is privileged about *where* things are (it reads the scene) but decides the things the
benchmark is about the way a policy would have to: in the bag it finds the target by touch (it
classifies the tactile image it is given), in the two-stage button task it presses the reference button
and recognises the sound in the microphone window; for sound-only button commands it uses the
colour-to-sound mapping of the scene, i.e. it "has heard the buttons". The camera-only baseline for the
bag may use everything the cameras show (the bag and its pockets) and nothing else, so it has to guess.

Both are driven by a plan: a generator of waypoints (fingertip position, gripper command, extra
steps to wait there) that may look at the latest observation between waypoints.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from lerobot_fuse.sim.audio import band_energies, sound_bank
from lerobot_fuse.sim.env import MAX_TRANSLATION, FuseSimEnv
from lerobot_fuse.sim.objects import BUTTON_SOUNDS, COLORS, MATERIAL_NAMES, SOUND_NAMES
from lerobot_fuse.sim.tactile import TactileRenderer
from lerobot_fuse.sim.tasks import Scene
from lerobot_fuse.vocabulary import COMMAND_ORDER, MODALITIES

APPROACH_HEIGHT = 0.12
BAG_APPROACH_HEIGHT = 0.14
BAG_PROBE_HEIGHT = 0.015
LIFT_TARGET = 0.2
PRESS_HEIGHT = 0.008
OPEN, CLOSED = 1.0, 0.0
REACHED = 0.003  # metres: how close `PlanPolicy` must come to a waypoint before taking the next


@dataclass
class Waypoint:
    """Go to `position` with the gripper at `gripper`, then stay `wait` more steps."""

    position: np.ndarray
    gripper: float
    wait: int = 0


def _tactile_features(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Shift-invariant fingerprint of a contact: per-channel 2-D spectrum magnitude plus channel means."""
    diff = image.astype(np.float32) - background.astype(np.float32)
    spectrum = np.abs(np.fft.fft2(diff, axes=(0, 1)))
    spectrum = np.fft.fftshift(spectrum, axes=(0, 1))
    features = np.concatenate([np.log1p(spectrum).ravel(), diff.mean(axis=(0, 1)) / 10.0])
    return features / (np.linalg.norm(features) + 1e-6)


class TactileMaterialClassifier:
    """Nearest-centroid material classifier fitted on the simulator's own tactile renders.

    Args:
        height: Tactile image height.
        width: Tactile image width.
    """

    def __init__(self, height: int, width: int) -> None:
        self.size = (height, width)
        renderer = TactileRenderer(height, width)
        background = renderer.backgrounds[0]
        centroids = []
        for material in MATERIAL_NAMES:
            samples = [
                _tactile_features(renderer.render(material, force, u, v)[0], background)
                for force in (0.5, 0.8, 1.0)
                for u in (-0.6, 0.0, 0.6)
                for v in (-0.6, 0.0, 0.6)
            ]
            mean = np.mean(samples, axis=0)
            centroids.append(mean / np.linalg.norm(mean))
        self.centroids = np.stack(centroids)

    def predict(self, image: np.ndarray, background: np.ndarray) -> str | None:
        """The material in contact, or None when the image is its background (no contact)."""
        if np.array_equal(image, background):
            return None
        scores = self.centroids @ _tactile_features(image, background)
        return MATERIAL_NAMES[int(np.argmax(scores))]


class SoundClassifier:
    """Nearest-centroid sound classifier on band energies, fitted on the simulator's sound bank.

    Args:
        sample_rate: The microphone's sample rate.
        sounds: The candidate sounds.
    """

    def __init__(self, sample_rate: int, sounds: tuple[str, ...] = SOUND_NAMES) -> None:
        self.sample_rate, self.sounds = sample_rate, tuple(sounds)
        bank = sound_bank(sample_rate)
        centroids = []
        for sound in self.sounds:
            features = []
            for wave in bank[sound]:
                for start in (0.1, 0.4):
                    window = np.zeros(sample_rate, np.float32)
                    i = int(start * sample_rate)
                    n = min(len(wave), sample_rate - i)
                    window[i : i + n] = wave[:n]
                    features.append(self._features(window))
            centroids.append(np.mean(features, axis=0))
        self.centroids = np.stack(centroids)

    def _features(self, waveform: np.ndarray) -> np.ndarray:
        energies = band_energies(waveform, self.sample_rate)
        energies = energies - energies.max()
        return np.maximum(energies, -12.0)

    def predict(self, waveform: np.ndarray) -> str | None:
        """The sound in the window, or None for silence."""
        if not np.any(waveform):
            return None
        distances = np.linalg.norm(self.centroids - self._features(waveform)[None], axis=1)
        return self.sounds[int(np.argmin(distances))]


class PlanPolicy:
    """A scripted policy: follows the waypoints of `_make_plan` with a proportional controller.

    Subclasses implement `_make_plan(scene)`, a generator of `Waypoint`s that may read
    `self.observation` (the latest observation) between waypoints.

    Args:
        seed: Seed of the policy's own generator.
        noise: Standard deviation (metres) of the noise added to long moves.
    """

    def __init__(self, seed: int = 0, noise: float = 0.0) -> None:
        self.rng = np.random.default_rng(seed)
        self.noise = float(noise)
        self.env: FuseSimEnv | None = None
        self.observation: dict | None = None
        self._plan: Iterator[Waypoint] | None = None
        self._waypoint: Waypoint | None = None

    def reset(self, env, seed: int | None = None) -> None:
        """Starts a new episode on `env` (a `FuseSimEnv`, wrapped or not) that has just been reset."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.env = env.unwrapped
        if not isinstance(self.env, FuseSimEnv):
            raise TypeError(
                f"{type(self).__name__}.reset: expected a FuseSimEnv, found {type(self.env).__name__}"
            )
        self._plan = self._make_plan(self.env.scene)
        self._waypoint = None

    def _make_plan(self, scene: Scene) -> Iterator[Waypoint]:
        raise NotImplementedError

    def act(self, observation: dict) -> np.ndarray:
        """The next action (float32 (7,)) given the latest observation."""
        if self.env is None:
            raise RuntimeError(f"{type(self).__name__}.act called before reset")
        self.observation = observation
        env = self.env
        for _ in range(100):
            if self._waypoint is None:
                self._waypoint = next(self._plan, None)
                if self._waypoint is None:  # plan finished: hold still
                    return np.array([0, 0, 0, 0, 0, 0, env.opening], np.float32)
            waypoint = self._waypoint
            error = waypoint.position - env.position
            reached = np.linalg.norm(error) < REACHED and abs(env.opening - waypoint.gripper) < 0.05
            if reached and waypoint.wait <= 0:
                self._waypoint = None
                continue
            if reached:
                waypoint.wait -= 1
            translation = np.clip(error, -MAX_TRANSLATION, MAX_TRANSLATION)
            if self.noise > 0 and np.linalg.norm(error) > 0.03:
                translation = translation + self.rng.normal(0.0, self.noise, 3)
            rotation = np.clip(-env.rpy, -0.3, 0.3)
            return np.concatenate([translation, rotation, [waypoint.gripper]]).astype(np.float32)
        raise RuntimeError("scripted plan produced 100 waypoints without moving")

    # Building blocks ------------------------------------------------------------------------------

    def _grasp_and_lift(self, xy: np.ndarray, grasp_z: float, approach: float) -> Iterator[Waypoint]:
        yield Waypoint(np.array([xy[0], xy[1], approach], np.float32), OPEN)
        yield Waypoint(np.array([xy[0], xy[1], grasp_z], np.float32), OPEN)
        yield Waypoint(np.array([xy[0], xy[1], grasp_z], np.float32), CLOSED, wait=1)
        yield Waypoint(np.array([xy[0], xy[1], LIFT_TARGET], np.float32), CLOSED, wait=5)

    def _press(self, xy: np.ndarray) -> Iterator[Waypoint]:
        yield Waypoint(np.array([xy[0], xy[1], 0.08], np.float32), CLOSED)
        yield Waypoint(np.array([xy[0], xy[1], PRESS_HEIGHT], np.float32), CLOSED)
        yield Waypoint(np.array([xy[0], xy[1], 0.08], np.float32), CLOSED)


def _grasp_height(placed) -> float:
    return float(max(0.01, placed.position[2] + placed.spec.height * 0.5))


TABLETOP_SEARCHES = ("direct", "by_touch")
TOUCH_LEAVE_RADIUS = 0.02  # metres: this close (x, y) and low over an object felt wrong, leave it


def touch_search_candidates(scene: Scene, command_index: int | None = None) -> list[int]:
    """The objects a tabletop search by touch feels in turn, left to right (by x).

    The command's other descriptions (colour, sound) narrow the scene down to the objects that fit them;
    when the command also names a material and objects of another material are left, only touch tells
    them from the target ("the red object that feels soft" with a red duck and red paper). Objects of the
    target's own material are left out, touch could not rule them out either. Otherwise: the target.

    Args:
        scene: A tabletop scene.
        command_index: The command searched for (index into `COMMAND_ORDER`); default the scene's own.
    """
    command = COMMAND_ORDER[scene.command_index if command_index is None else command_index]
    modalities = set(command.split(",")) & set(MODALITIES)  # the simple command names the object: none
    target = scene.objects[scene.target_index].spec
    if "tactile" not in modalities:
        return [scene.target_index]
    others = [
        i
        for i, placed in enumerate(scene.objects)
        if i != scene.target_index
        and placed.spec.material != target.material
        and all(placed.spec.description(m) == target.description(m) for m in modalities - {"tactile"})
    ]
    return sorted([scene.target_index, *others], key=lambda i: float(scene.objects[i].position[0]))


def touch_search_commands(scene: Scene) -> list[bool]:
    """Which of the scene's commands single out the target and lead a search by touch the same way.

    A demonstration recorded under the scene's command feels the candidates before the target in
    `touch_search_candidates`' order; under another command the expert would feel others (or none), so
    the demonstration shows that command's instruction doing the wrong thing. Per command of
    `scene.commands`: `scene.unique_commands`, and the same objects felt before the target.
    """

    def felt_before(command_index: int) -> list[int]:
        candidates = touch_search_candidates(scene, command_index)
        return candidates[: candidates.index(scene.target_index)]

    searched = felt_before(scene.command_index)
    return [bool(unique) and felt_before(i) == searched for i, unique in enumerate(scene.unique_commands)]


def tabletop_expert_action(env: FuseSimEnv, search: str = "direct") -> np.ndarray:
    """What the tabletop expert does from the simulator's current state, whatever led there.

    `ScriptedExpert` follows a plan it made at reset, so it can only act along its own path. This
    reads the phase from the state instead (holding the target: lift; holding another object: let go
    and rise; at the grasp pose: close; above the target or already below the approach height: head
    for the grasp pose open; otherwise: go above the target), with the plan's waypoints, controller and
    `REACHED` tolerance.
    From the expert's own start it makes the same moves as the plan; from the states a policy
    visits it labels the way back (DAgger, Ross et al. 2011; `record_dataset(policy=...)`).

    With `search="by_touch"` it does not go straight for the target where sight cannot single it out
    (`touch_search_candidates`): it grasps the candidates left to right, as a policy that sees and feels
    would have to, and lifts the first that is the target. One felt wrong is let go where it stands (no
    lift, no drag: a move while holding it would carry it towards the next) and left at once, rising,
    for the next candidate; `FuseSimEnv.felt` is its memory of which candidates it ruled out. The frame
    right after the let-go (open, touching nothing, over that object) looks like the arrival there, so a
    policy needs the frame before too (`--policy.n_obs_steps=2`). Where sight suffices it acts as "direct".

    Args:
        env: A `FuseSimEnv` (wrapped or not) on a tabletop scene.
        search: "direct" (the default) or "by_touch".

    Returns:
        The action, float32 (7,).

    Raises:
        ValueError: The scene is not a tabletop scene, or `search` is unknown.
    """
    if search not in TABLETOP_SEARCHES:
        raise ValueError(f"tabletop expert: 'search' must be one of {TABLETOP_SEARCHES}, found {search!r}")
    env = _unwrapped_on(env, "tabletop", "tabletop_expert_action")
    scene = env.scene
    position = np.asarray(env.position, np.float32)
    candidates = touch_search_candidates(scene) if search == "by_touch" else [scene.target_index]
    ruled_out = [i for i in candidates if i != scene.target_index and i in env.felt]
    if env.held == scene.target_index:
        return _action_towards(env, np.array([position[0], position[1], LIFT_TARGET], np.float32), CLOSED)
    if env.held is not None:
        # A candidate felt wrong is let go in place; anything else, on the way up.
        height = position[2] if env.held in candidates else APPROACH_HEIGHT
        return _action_towards(env, np.array([position[0], position[1], height], np.float32), OPEN)
    unfelt = [i for i in candidates if i not in env.felt]
    following = scene.target_index if scene.target_index in env.felt or not unfelt else unfelt[0]
    placed = scene.objects[following]
    goal_xy = np.asarray(placed.position[:2], np.float32)
    grasp_pose = np.array([goal_xy[0], goal_xy[1], _grasp_height(placed)], np.float32)
    approach = np.array([goal_xy[0], goal_xy[1], APPROACH_HEIGHT], np.float32)
    low = position[2] < APPROACH_HEIGHT - REACHED
    leaving = env.contact_object in ruled_out or (
        low
        and any(
            float(np.linalg.norm(position[:2] - scene.objects[i].position[:2])) < TOUCH_LEAVE_RADIUS
            for i in ruled_out
        )
    )
    if leaving:
        return _action_towards(env, approach, OPEN)
    above_goal = float(np.linalg.norm(position[:2] - goal_xy)) < REACHED
    if float(np.linalg.norm(position - grasp_pose)) < REACHED:
        return _action_towards(env, grasp_pose, CLOSED)
    if above_goal or low:  # once low, correct on the way down rather than rise again
        return _action_towards(env, grasp_pose, OPEN)
    return _action_towards(env, approach, OPEN)


BAG_ABOVE_POCKET = 0.01  # metres: within this of a pocket's centre (x, y), descend into it


BAG_AIMS = ("exact", "layout")


def bag_pocket_aims(scene: Scene, aim: str) -> np.ndarray:
    """Where a bag expert aims for each pocket of `scene.bag_slots()`.

    "exact": at the object itself, which no observation of the closed bag shows (the scene turns the
    pockets' layout by a hidden angle), so behaviour cloning from it learns a spread of aims for one
    observation. "layout": at the pocket's place in the bag's fixed layout (`Scene.bag_layout_slots`),
    a function of what the policy can observe, and always within the fingers' reach of the object.
    """
    if aim not in BAG_AIMS:
        raise ValueError(f"bag expert: 'aim' must be one of {BAG_AIMS}, found {aim!r}")
    return scene.bag_slots() if aim == "exact" else scene.bag_layout_slots()


def bag_expert_action(env: FuseSimEnv, aim: str = "exact") -> np.ndarray:
    """What the in-order bag expert does from the simulator's current state, whatever led there.

    The counterpart of `tabletop_expert_action` for `ScriptedExpert(bag_search="in_order")`, whose plan
    can only act along its own path: holding or squeezing the named object, close and lift; squeezing
    or holding another, open and leave for the next pocket at the approach height; otherwise head for
    the leftmost pocket not felt yet (`FuseSimEnv.felt`, the search's memory; all of them again once
    every one is felt), descend into it once above it and close at the probe height. It knows what it
    squeezes from the simulator's contact, where the plan classifies the tactile image (the same answer
    on every search the plan completes). From the expert's own start it feels the pockets in the plan's
    order; from the states a policy visits it labels the way on (DAgger, `record_dataset(policy=...)`).

    Args:
        env: A `FuseSimEnv` (wrapped or not) on a bag scene.
        aim: Where it aims for a pocket (`bag_pocket_aims`): "exact" or "layout".

    Returns:
        The action, float32 (7,).

    Raises:
        ValueError: The scene is not a bag scene, or `aim` is unknown.
    """
    env = _unwrapped_on(env, "bag", "bag_expert_action")
    scene = env.scene
    aims = bag_pocket_aims(scene, aim)
    in_bag = [i for i, placed in enumerate(scene.objects) if placed.in_bag]
    position = np.asarray(env.position, np.float32)
    touching = env.held if env.held is not None else env.contact_object
    if touching == scene.target_index:
        height = LIFT_TARGET if env.held is not None else position[2]
        goal, gripper = np.array([position[0], position[1], height], np.float32), CLOSED
    else:
        pockets = [i for i, placed in enumerate(scene.objects) if placed.in_bag and i != touching]
        unfelt = [i for i in pockets if i not in env.felt] or pockets
        following = min(unfelt, key=lambda i: float(aims[in_bag.index(i)][0]))
        xy = aims[in_bag.index(following)]
        probe = np.array([xy[0], xy[1], BAG_PROBE_HEIGHT], np.float32)
        approach = np.array([xy[0], xy[1], BAG_APPROACH_HEIGHT], np.float32)
        if touching is not None:  # another object between the fingers: let go on the way to the next
            goal, gripper = approach, OPEN
        elif float(np.linalg.norm(position - probe)) < REACHED:
            goal, gripper = probe, CLOSED
        elif float(np.linalg.norm(position[:2] - xy)) < BAG_ABOVE_POCKET:
            goal, gripper = probe, OPEN
        else:
            goal, gripper = approach, OPEN
    return _action_towards(env, goal, gripper)


def _unwrapped_on(env, task: str, caller: str) -> FuseSimEnv:
    """The bare `FuseSimEnv` of `env`, checked to be on a `task` scene."""
    env = env.unwrapped
    if env.scene.task != task:
        raise ValueError(f"{caller}: expected a {task!r} scene, found {env.scene.task!r}")
    return env


def _action_towards(env: FuseSimEnv, goal: np.ndarray, gripper: float) -> np.ndarray:
    """The plan controller's action from the current pose towards `goal` (no motion noise)."""
    translation = np.clip(goal - np.asarray(env.position, np.float32), -MAX_TRANSLATION, MAX_TRANSLATION)
    rotation = np.clip(-env.rpy, -0.3, 0.3)
    return np.concatenate([translation, rotation, [gripper]]).astype(np.float32)


def resolve_button(scene: Scene, instruction: str) -> int:
    """The button an instruction names, by colour and/or sound (the sound via the scene's mapping).

    Raises:
        ValueError: When no button, or more than one, fits.
    """
    text = instruction.lower()
    colors = [c for c in COLORS if f" {c} " in text]
    sounds = [s for s in SOUND_NAMES if f"plays {s}" in text]
    matches = [
        i
        for i, b in enumerate(scene.buttons)
        if (not colors or b.color in colors) and (not sounds or b.sound in sounds) and (colors or sounds)
    ]
    if len(matches) != 1:
        raise ValueError(f"resolve_button: instruction {instruction!r} fits buttons {matches}, expected one")
    return matches[0]


class ScriptedExpert(PlanPolicy):
    """The multisensory expert of every task (see the module docstring).

    Args:
        seed: Seed of the expert's own generator (probe order, motion noise).
        noise: Standard deviation (metres) of the noise added to long moves, for diverse demonstrations.
        bag_search: How the bag's pockets are searched. "random": in random order, rising to the
            approach height after each failed probe (the default). "in_order": left to right (by x),
            and a failed probe leaves diagonally for the next pocket while opening, so that no
            observation of a departure equals one of an arrival and what to do next follows from the
            current frame alone: a one-frame policy can imitate it, which it cannot for "random" (the
            pockets already felt are not in the frame).
        bag_aim: Where it aims for a pocket: "exact" (the object, the default) or "layout" (the pocket's
            place in the bag's fixed layout, which an observation can tell; see `bag_pocket_aims`).
        tabletop_search: "direct" (straight for the named object, the default) or "by_touch": where the
            command names a material and sight leaves several objects, feel them in turn
            (`tabletop_expert_action`, whose moves it makes, with this expert's motion noise).
    """

    BAG_SEARCHES = ("random", "in_order")

    def __init__(
        self,
        seed: int = 0,
        noise: float = 0.004,
        bag_search: str = "random",
        bag_aim: str = "exact",
        tabletop_search: str = "direct",
    ) -> None:
        if bag_search not in self.BAG_SEARCHES:
            raise ValueError(
                f"ScriptedExpert: 'bag_search' must be one of {self.BAG_SEARCHES}, found {bag_search!r}"
            )
        if bag_aim not in BAG_AIMS:
            raise ValueError(f"ScriptedExpert: 'bag_aim' must be one of {BAG_AIMS}, found {bag_aim!r}")
        if tabletop_search not in TABLETOP_SEARCHES:
            raise ValueError(
                f"ScriptedExpert: 'tabletop_search' must be one of {TABLETOP_SEARCHES}, "
                f"found {tabletop_search!r}"
            )
        super().__init__(seed, noise)
        self.bag_search = bag_search
        self.bag_aim = bag_aim
        self.tabletop_search = tabletop_search
        self._touch: TactileMaterialClassifier | None = None
        self._hearing: SoundClassifier | None = None
        self.probes = 0

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        tactile = self.env.tactile
        if tactile is not None and (
            self._touch is None or self._touch.size != (tactile.height, tactile.width)
        ):
            self._touch = TactileMaterialClassifier(tactile.height, tactile.width)
        if self.env.audio is not None and (
            self._hearing is None or self._hearing.sample_rate != self.env.sample_rate
        ):
            self._hearing = SoundClassifier(self.env.sample_rate, BUTTON_SOUNDS)
        self.probes = 0

    def act(self, observation: dict) -> np.ndarray:
        """The next action (float32 (7,)); a search by touch acts from the state, not from a plan."""
        if self.env is None or self.env.scene.task != "tabletop" or self.tabletop_search == "direct":
            return super().act(observation)
        self.observation = observation
        action = tabletop_expert_action(self.env, "by_touch")
        # The plan's noise on long moves (a translation this long is one: below the clip it is the error).
        if self.noise > 0 and np.linalg.norm(action[:3]) > 0.03:
            action[:3] += self.rng.normal(0.0, self.noise, 3).astype(np.float32)
        return action

    def _make_plan(self, scene: Scene) -> Iterator[Waypoint]:
        if scene.task == "tabletop":
            placed = scene.objects[scene.target_index]
            yield from self._grasp_and_lift(placed.position[:2], _grasp_height(placed), APPROACH_HEIGHT)
        elif scene.task == "bag":
            yield from self._bag_plan(scene)
        elif scene.task == "buttons":
            yield from self._press(scene.buttons[resolve_button(scene, scene.instruction)].position)
        elif scene.variant == "object":
            button = scene.buttons[resolve_button(scene, scene.instruction)]
            yield from self._press(button.position)
            placed = next(o for o in scene.objects if o.spec.color == button.color)
            yield from self._grasp_and_lift(placed.position[:2], _grasp_height(placed), APPROACH_HEIGHT)
        else:
            yield from self._same_sound_plan(scene)

    def _bag_plan(self, scene: Scene) -> Iterator[Waypoint]:
        if self._touch is None:
            raise RuntimeError("the bag expert finds the target by touch: the env must have sensors='all'")
        wanted = scene.objects[scene.target_index].spec.material  # what the named object feels like
        slots = bag_pocket_aims(scene, self.bag_aim)
        in_order = self.bag_search == "in_order"
        order = list(np.argsort(slots[:, 0], kind="stable") if in_order else self.rng.permutation(len(slots)))
        for position, slot in enumerate(order):
            xy = slots[slot]
            if not in_order or position == 0:  # in order, a failed probe already moved above this pocket
                yield Waypoint(np.array([xy[0], xy[1], BAG_APPROACH_HEIGHT], np.float32), OPEN)
            yield Waypoint(np.array([xy[0], xy[1], BAG_PROBE_HEIGHT], np.float32), OPEN)
            yield Waypoint(np.array([xy[0], xy[1], BAG_PROBE_HEIGHT], np.float32), CLOSED)
            self.probes += 1
            felt = self._touch.predict(
                self.observation["tactile_left"], self.observation["tactile_left_background"]
            )
            if felt == wanted:
                yield Waypoint(np.array([xy[0], xy[1], LIFT_TARGET], np.float32), CLOSED, wait=5)
                return
            if in_order and position + 1 < len(order):
                following = slots[order[position + 1]]
                yield Waypoint(np.array([following[0], following[1], BAG_APPROACH_HEIGHT], np.float32), OPEN)
                continue
            yield Waypoint(np.array([xy[0], xy[1], BAG_PROBE_HEIGHT], np.float32), OPEN)
            yield Waypoint(np.array([xy[0], xy[1], BAG_APPROACH_HEIGHT], np.float32), OPEN)

    def _same_sound_plan(self, scene: Scene) -> Iterator[Waypoint]:
        if self._hearing is None:
            raise RuntimeError("the two-stage button expert listens: the env must have sensors='all'")
        reference = scene.buttons[scene.first_button]
        yield from self._press(reference.position)
        heard = self._hearing.predict(self.observation["audio_waveform"])
        coloured = [i for i in range(len(scene.buttons)) if i != scene.first_button]
        matches = [i for i in coloured if scene.buttons[i].sound == heard] or coloured[:1]
        yield from self._press(scene.buttons[matches[0]].position)


class CameraOnlyBagPolicy(PlanPolicy):
    """Bag baseline that may only use what the cameras show: it picks a pocket at random and lifts.

    Args:
        seed: Seed of its guesses.
    """

    def _make_plan(self, scene: Scene) -> Iterator[Waypoint]:
        if scene.task != "bag":
            raise ValueError(f"CameraOnlyBagPolicy: 'task' must be 'bag', found {scene.task!r}")
        slots = scene.bag_slots()
        xy = slots[int(self.rng.integers(len(slots)))]
        yield from self._grasp_and_lift(xy, BAG_PROBE_HEIGHT, BAG_APPROACH_HEIGHT)


def run_episode(env, policy: PlanPolicy, seed: int, max_steps: int | None = None) -> dict:
    """Runs one episode of `policy` on `env` from `env.reset(seed=seed)`.

    Returns:
        A dict with the final `info`, the number of `steps`, and whether it `terminated`.
    """
    observation, info = env.reset(seed=seed)
    policy.reset(env, seed=seed)
    limit = max_steps or env.unwrapped._max_episode_steps
    terminated = truncated = False
    steps = 0
    while not (terminated or truncated) and steps < limit:
        observation, _, terminated, truncated, info = env.step(policy.act(observation))
        steps += 1
    return {"info": info, "steps": steps, "terminated": terminated}
