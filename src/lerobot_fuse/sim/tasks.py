"""Scenes of the four tasks: what is where, which target, and what the instruction says.

A scene is sampled from the episode's generator at reset. It fixes the objects (position, whether
they are hidden in the bag), the buttons (colour, sound, position), the target, the 9 modal commands
of the simple instruction (DESIGN section 2's grammar, via `lerobot_fuse.language`) and the command
given to the policy this episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_fuse.language import COMMAND_ORDER, InstructionEntry, button_commands, template_commands
from lerobot_fuse.sim.objects import (
    BUTTON_COLORS,
    BUTTON_SOUND_OF,
    OBJECT_SPLITS,
    REFERENCE_BUTTON_COLOR,
    ObjectSpec,
    objects_for,
)

TASKS = ("tabletop", "bag", "buttons", "compositional")
# Instruction choices: a command name of COMMAND_ORDER (except the unused one), or "random" for a
# uniform draw among the scene's valid commands.
INSTRUCTION_CHOICES = tuple(name for name in COMMAND_ORDER if name) + ("random",)
COMPOSITIONAL_VARIANTS = ("object", "button", "mixed")

WORKSPACE_LOW = np.array([-0.25, -0.25, 0.0], np.float32)
WORKSPACE_HIGH = np.array([0.25, 0.25, 0.3], np.float32)
BUTTON_RADIUS = 0.025
BUTTON_HEIGHT = 0.02
BAG_CENTER = np.array([0.0, 0.04], np.float32)
BAG_RADIUS = 0.1
BAG_RIM_HEIGHT = 0.09
BAG_SLOT_RADIUS = 0.05
BAG_SLOT_ANGLES = np.deg2rad([90.0, 210.0, 330.0])  # the pockets' layout around the bag's centre
BAG_LAYOUT_TURN = 0.3  # radians: each scene turns the layout by up to this, hidden by the closed bag


@dataclass
class PlacedObject:
    """An object in the scene: its spec, position (x, y, z of its base) and whether it is in the bag."""

    spec: ObjectSpec
    position: np.ndarray
    in_bag: bool = False


@dataclass
class Button:
    """A button: its colour, the sound it plays and its centre (x, y)."""

    color: str
    sound: str
    position: np.ndarray


@dataclass
class Scene:
    """Everything a task's episode is about.

    Attributes:
        task: The task name.
        objects: Graspable objects.
        buttons: Pressable buttons.
        has_bag: Whether the opaque bag is on the table (objects with `in_bag` are inside it).
        target_kind: "object" or "button".
        target_index: Index of the target in `objects` or `buttons`.
        first_button: For two-stage tasks, the button that must be pressed first (else None).
        commands: The 9 modal commands of the simple instruction.
        command_index: Which of them the policy is given this episode.
        variant: Task variant ("object" / "button" for compositional, else "").
    """

    task: str
    objects: list[PlacedObject]
    buttons: list[Button]
    has_bag: bool
    target_kind: str
    target_index: int
    commands: list[str]
    command_index: int
    first_button: int | None = None
    variant: str = ""
    unique_commands: list[bool] = field(default_factory=list)

    @property
    def simple_instruction(self) -> str:
        """The simple instruction (the data set's `task`)."""
        return self.commands[0]

    @property
    def instruction(self) -> str:
        """The command given to the policy this episode."""
        return self.commands[self.command_index]

    def language_entry(self) -> InstructionEntry:
        """The language-table entry of this scene's simple instruction."""
        return InstructionEntry.from_commands(self.commands)

    def bag_slots(self) -> np.ndarray:
        """Centres (k x 2) of the bag's pockets, the places a camera-only policy can try."""
        return np.array([o.position[:2] for o in self.objects if o.in_bag], np.float32)

    def bag_layout_slots(self) -> np.ndarray:
        """Where the bag's fixed layout puts each pocket of `bag_slots`, before the scene's hidden turn.

        The closed bag shows neither its contents nor how far the scene turned the layout (up to
        `BAG_LAYOUT_TURN`), so these are the only pocket positions an observation can tell; each is within
        `BAG_SLOT_RADIUS * BAG_LAYOUT_TURN` (1.5 cm) of its object, inside the fingers' reach.
        """
        return np.array([bag_layout_position(xy) for xy in self.bag_slots()], np.float32).reshape(-1, 2)


def bag_layout_position(xy: np.ndarray) -> np.ndarray:
    """The layout position (un-turned) of the bag pocket at `xy`: the nearest of `BAG_SLOT_ANGLES`."""
    angle = np.arctan2(xy[1] - BAG_CENTER[1], xy[0] - BAG_CENTER[0])
    gaps = np.abs(np.angle(np.exp(1j * (BAG_SLOT_ANGLES - angle))))
    nearest = BAG_SLOT_ANGLES[int(np.argmin(gaps))]
    return (BAG_CENTER + BAG_SLOT_RADIUS * np.array([np.cos(nearest), np.sin(nearest)])).astype(np.float32)


def _place(rng: np.random.Generator, specs: list[ObjectSpec], low: np.ndarray, high: np.ndarray) -> list:
    """Rejection-samples non-overlapping positions for `specs` in the box [low, high]."""
    placed: list[PlacedObject] = []
    for spec in specs:
        for _ in range(200):
            xy = rng.uniform(low, high).astype(np.float32)
            if all(np.linalg.norm(xy - p.position[:2]) > spec.radius + p.spec.radius + 0.035 for p in placed):
                break
        else:
            raise RuntimeError(f"could not place {len(specs)} objects without overlap in {low}..{high}")
        placed.append(PlacedObject(spec, np.array([xy[0], xy[1], 0.0], np.float32)))
    return placed


def _command_index(instruction: str, valid: list[bool], rng: np.random.Generator) -> int:
    if instruction == "random":
        return int(rng.choice([i for i, ok in enumerate(valid) if ok]))
    return COMMAND_ORDER.index(instruction)


def _required_modalities(instruction: str) -> set[str]:
    if instruction in ("simple", "random"):
        return set()
    return set(instruction.split(","))


def _unique_commands(target: ObjectSpec, others: list[ObjectSpec]) -> list[bool]:
    """Which modal commands single out the target among the scene's objects."""
    unique = []
    for name in COMMAND_ORDER:
        if not name:
            unique.append(False)
            continue
        modalities = ["name"] if name == "simple" else name.split(",")

        def key(spec: ObjectSpec, modalities: list[str] = modalities) -> tuple:
            return tuple(spec.name if m == "name" else spec.description(m) for m in modalities)

        described = all(m == "name" or target.description(m) for m in modalities)
        unique.append(described and all(key(o) != key(target) for o in others))
    return unique


def _same_colour_partners(spec: ObjectSpec, pool: list[ObjectSpec]) -> list[ObjectSpec]:
    """The objects of `pool` that look like `spec` (same colour) but feel different (another material)."""
    return [o for o in pool if o.color == spec.color and o.material != spec.material]


def sample_tabletop(
    rng: np.random.Generator, split: str, instruction: str, ambiguous_prob: float, bag: bool = False
) -> Scene:
    """Samples a `tabletop` scene (or, with `bag=True`, a `bag` scene).

    Tabletop: 3-4 objects on the tray; with probability `ambiguous_prob` a distractor shares the
    target's colour but not its material, so the visual command is ambiguous and the tactile one is
    not. Below 1 that probability applies where the split holds such a distractor for the drawn target;
    at 1 the target is drawn among the objects that have one, so every scene is ambiguous. Bag: 3
    objects of distinct materials in the bag's pockets, invisible to the cameras.
    """
    pool = list(objects_for("bag" if bag else "tabletop", split))
    required = _required_modalities(instruction)
    candidates = [s for s in pool if all(s.description(m) for m in required)]
    if not candidates:
        raise ValueError(
            f"task {'bag' if bag else 'tabletop'} ({split}): no object has the attributes that "
            f"instruction {instruction!r} needs"
        )
    if not bag and ambiguous_prob >= 1.0:
        # Otherwise a quarter of the seen split's "ambiguous" scenes had no same-colour object at all.
        paired = [s for s in candidates if _same_colour_partners(s, pool)]
        if not paired:
            raise ValueError(
                f"task tabletop ({split}): ambiguous_prob=1 needs a target with a same-colour object of "
                f"another material, and no object of instruction {instruction!r}'s candidates has one"
            )
        candidates = paired
    target = candidates[int(rng.integers(len(candidates)))]
    if bag:
        others = [s for s in pool if s.material != target.material and s.name != target.name]
        chosen = [target]
        for i in rng.permutation(len(others)):
            if all(others[i].material != c.material for c in chosen):
                chosen.append(others[i])
            if len(chosen) == 3:
                break
        order = rng.permutation(len(chosen))
        specs = [chosen[i] for i in order]
        angles = BAG_SLOT_ANGLES[: len(specs)] + rng.uniform(-BAG_LAYOUT_TURN, BAG_LAYOUT_TURN)
        objects = [
            PlacedObject(
                spec,
                np.array(
                    [
                        BAG_CENTER[0] + BAG_SLOT_RADIUS * np.cos(a),
                        BAG_CENTER[1] + BAG_SLOT_RADIUS * np.sin(a),
                        0.0,
                    ],
                    np.float32,
                ),
                in_bag=True,
            )
            for spec, a in zip(specs, angles, strict=True)
        ]
    else:
        count = int(rng.integers(3, 5))
        others = [s for s in pool if s.name != target.name]
        chosen = [target]
        same_color = _same_colour_partners(target, others)
        if same_color and rng.random() < ambiguous_prob:
            chosen.append(same_color[int(rng.integers(len(same_color)))])
            # Ambiguous by sight only: the rest share neither the target's colour nor its material.
            others = [
                s
                for s in others
                if s in chosen or (s.color != target.color and s.material != target.material)
            ]
        for i in rng.permutation(len(others)):
            if len(chosen) == count:
                break
            if others[i] not in chosen:
                chosen.append(others[i])
        specs = [chosen[i] for i in rng.permutation(len(chosen))]
        objects = _place(rng, specs, np.array([-0.17, -0.15]), np.array([0.17, 0.12]))
    target_index = next(i for i, o in enumerate(objects) if o.spec is target)
    commands = template_commands(target.name, target.visual, target.tactile, target.audio)
    valid = [bool(c) for c in commands]
    return Scene(
        task="bag" if bag else "tabletop",
        objects=objects,
        buttons=[],
        has_bag=bag,
        target_kind="object",
        target_index=target_index,
        commands=commands,
        command_index=_command_index(instruction, valid, rng),
        unique_commands=_unique_commands(target, [o.spec for o in objects if o.spec is not target]),
    )


def _button_grid(rng: np.random.Generator, sound_of: dict[str, str], origin_y: float) -> list[Button]:
    colors = [BUTTON_COLORS[i] for i in rng.permutation(len(BUTTON_COLORS))]
    buttons = []
    for i, color in enumerate(colors):
        row, col = divmod(i, 3)
        xy = np.array([-0.1 + 0.1 * col, origin_y + 0.09 * row], np.float32)
        xy += rng.uniform(-0.01, 0.01, 2).astype(np.float32)
        buttons.append(Button(color, sound_of[color], xy))
    return buttons


def sample_buttons(
    rng: np.random.Generator, instruction: str, shuffle_sounds: bool, split: str = "seen"
) -> Scene:
    """Samples a `buttons` scene: six coloured buttons in a shuffled 2 x 3 grid.

    With `shuffle_sounds`, the colour-to-sound mapping is drawn per episode (so a sound-only command
    cannot be answered from colour memory); otherwise it is the paper's fixed mapping. The held-out
    split draws a mapping in which no colour keeps its seen sound (novel colour-sound pairs); "all"
    draws any mapping.
    """
    if "tactile" in _required_modalities(instruction):
        raise ValueError(f"task buttons: buttons carry no tactile information, instruction {instruction!r}")
    if split not in OBJECT_SPLITS:
        raise ValueError(f"sample_buttons: 'split' must be one of {OBJECT_SPLITS}, found {split!r}")
    sound_of = dict(BUTTON_SOUND_OF)
    if shuffle_sounds or split != "seen":
        sounds = [BUTTON_SOUND_OF[c] for c in BUTTON_COLORS]
        while True:
            order = rng.permutation(len(sounds))
            if split != "held_out" or all(i != j for i, j in enumerate(order)):
                break
        sound_of = dict(zip(BUTTON_COLORS, [sounds[i] for i in order], strict=True))
    buttons = _button_grid(rng, sound_of, origin_y=-0.02)
    target_index = int(rng.integers(len(buttons)))
    target = buttons[target_index]
    commands = button_commands(target.color, target.sound)
    valid = [bool(c) for c in commands]
    return Scene(
        task="buttons",
        objects=[],
        buttons=buttons,
        has_bag=False,
        target_kind="button",
        target_index=target_index,
        commands=commands,
        command_index=_command_index(instruction, valid, rng),
        unique_commands=valid,
    )


def same_sound_instruction() -> str:
    """The simple instruction of the two-stage button task."""
    return f"Push the button that plays the same sound as the {REFERENCE_BUTTON_COLOR} button."


def same_color_instruction(sound: str) -> str:
    """The simple instruction of the object-by-button-sound task."""
    return f"Grab the object that has the same color as the button that plays {sound}."


def sample_compositional(rng: np.random.Generator, split: str, instruction: str, variant: str) -> Scene:
    """Samples a `compositional` scene.

    Variant "object": six buttons and three objects of button colours; "grab the object that has the
    same colour as the button that plays X". Variant "button": the six buttons plus a blue reference
    button that plays a copy of one of their sounds, drawn per episode; "push the button that plays
    the same sound as the blue button" (press blue, listen, press the match). Only the simple command
    is valid: the other modal commands would give the answer away.
    """
    if instruction not in ("simple", "random"):
        raise ValueError(
            f"task compositional: only the simple instruction is defined, found instruction {instruction!r}"
        )
    if variant not in COMPOSITIONAL_VARIANTS:
        raise ValueError(
            f"compositional: 'variant' must be one of {COMPOSITIONAL_VARIANTS}, found {variant!r}"
        )
    if variant == "mixed":
        variant = "object" if rng.random() < 0.5 else "button"
    buttons = _button_grid(rng, dict(BUTTON_SOUND_OF), origin_y=0.08)
    objects: list[PlacedObject] = []
    first_button = None
    if variant == "object":
        pool = list(objects_for("compositional", split))
        picks: list[ObjectSpec] = []
        for i in rng.permutation(len(pool)):  # distinct colours: the colour names the object
            if len(picks) < 3 and all(pool[i].color != p.color for p in picks):
                picks.append(pool[i])
        objects = _place(rng, picks, np.array([-0.17, -0.2]), np.array([0.17, -0.05]))
        target_index = int(rng.integers(len(objects)))
        color = objects[target_index].spec.color
        first_button = next(i for i, b in enumerate(buttons) if b.color == color)
        simple = same_color_instruction(buttons[first_button].sound)
        target_kind = "object"
    else:
        match = int(rng.integers(len(buttons)))
        reference = Button(
            REFERENCE_BUTTON_COLOR,
            buttons[match].sound,
            np.array([rng.uniform(-0.12, 0.12), -0.08], np.float32),
        )
        buttons.append(reference)
        first_button = len(buttons) - 1
        target_index = match
        simple = same_sound_instruction()
        target_kind = "button"
    commands = [simple] + [""] * (len(COMMAND_ORDER) - 1)
    return Scene(
        task="compositional",
        objects=objects,
        buttons=buttons,
        has_bag=False,
        target_kind=target_kind,
        target_index=target_index,
        commands=commands,
        command_index=0,
        first_button=first_button,
        variant=variant,
        unique_commands=[i == 0 for i in range(len(COMMAND_ORDER))],
    )


def sample_scene(
    task: str,
    rng: np.random.Generator,
    split: str = "seen",
    instruction: str = "simple",
    ambiguous_prob: float = 0.3,
    shuffle_button_sounds: bool = False,
    compositional_variant: str = "mixed",
) -> Scene:
    """Samples a scene of `task` from `rng` (see the per-task samplers for the arguments)."""
    if task not in TASKS:
        raise ValueError(f"sample_scene: 'task' must be one of {TASKS}, found {task!r}")
    if instruction not in INSTRUCTION_CHOICES:
        raise ValueError(
            f"sample_scene: 'instruction' must be one of {INSTRUCTION_CHOICES}, found {instruction!r}"
        )
    if task == "tabletop":
        return sample_tabletop(rng, split, instruction, ambiguous_prob)
    if task == "bag":
        return sample_tabletop(rng, split, instruction, ambiguous_prob, bag=True)
    if task == "buttons":
        return sample_buttons(rng, instruction, shuffle_button_sounds, split)
    return sample_compositional(rng, split, instruction, compositional_variant)


def all_instruction_entries(task: str, split: str = "all") -> dict[str, InstructionEntry]:
    """The language-table entries of every simple instruction a task can produce (fixed button sounds)."""
    entries: dict[str, InstructionEntry] = {}
    if task in ("tabletop", "bag"):
        for spec in objects_for(task, split):
            commands = template_commands(spec.name, spec.visual, spec.tactile, spec.audio)
            entries[commands[0]] = InstructionEntry.from_commands(commands)
    elif task == "buttons":
        for color, sound in BUTTON_SOUND_OF.items():
            commands = button_commands(color, sound)
            entries[commands[0]] = InstructionEntry.from_commands(commands)
    elif task == "compositional":
        for sound in BUTTON_SOUND_OF.values():
            commands = [same_color_instruction(sound)] + [""] * (len(COMMAND_ORDER) - 1)
            entries[commands[0]] = InstructionEntry.from_commands(commands)
        commands = [same_sound_instruction()] + [""] * (len(COMMAND_ORDER) - 1)
        entries[commands[0]] = InstructionEntry.from_commands(commands)
    else:
        raise ValueError(f"all_instruction_entries: 'task' must be one of {TASKS}, found {task!r}")
    return entries
