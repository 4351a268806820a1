"""The simulator's vocabulary: colours, materials, sounds, objects and buttons (DESIGN section 2).

Every object carries a visual attribute (its colour word), a tactile attribute (its material, which
selects the tactile pattern) and optionally an audio attribute (the sound it makes when squeezed).
Each task has a *seen* object set (the paper's evaluation objects) and a *held-out* set of new
combinations of the same attributes, for generalisation tests.
"""

from __future__ import annotations

from dataclasses import dataclass

# Colour words and their RGB values (as rendered by the cameras).
COLORS: dict[str, tuple[int, int, int]] = {
    "red": (210, 40, 40),
    "orange": (240, 140, 30),
    "yellow": (235, 215, 40),
    "green": (50, 170, 60),
    "blue": (40, 80, 210),
    "pink": (240, 130, 190),
    "purple": (140, 60, 190),
    "white": (235, 235, 235),
    "brown": (130, 85, 45),
    "silver": (175, 180, 190),
    "multicolored": (200, 120, 160),  # drawn striped; this is the mean colour
}

# Materials: the tactile attribute. `words` is the tactile description used in commands, `stiffness`
# scales how hard the contact presses into the gel for a given gripper closure.
MATERIALS: dict[str, dict] = {
    "squishy": {"words": "squishy", "stiffness": 0.45},
    "rubbery": {"words": "rubbery", "stiffness": 0.7},
    "crinkly": {"words": "crinkly", "stiffness": 0.6},
    "corded": {"words": "corded", "stiffness": 0.8},
    "slick": {"words": "slick, smooth", "stiffness": 0.9},
    "spiky": {"words": "spiky", "stiffness": 0.95},
    "fibrous": {"words": "fibrous", "stiffness": 0.55},
    "wooden": {"words": "wooden, hard", "stiffness": 1.0},
    "soft": {"words": "soft", "stiffness": 0.4},
    "spongey": {"words": "spongey", "stiffness": 0.5},
    "metallic": {"words": "metallic, sharp", "stiffness": 1.0},
}
MATERIAL_NAMES: tuple[str, ...] = tuple(MATERIALS)

# Sounds: object squeeze sounds and button sounds, each with its own spectral signature (audio.py).
OBJECT_SOUNDS: tuple[str, ...] = ("squeaky", "crinkly", "jangly")
BUTTON_SOUNDS: tuple[str, ...] = ("whistling", "rap", "barking", "piano", "metal", "squeaking")
SOUND_NAMES: tuple[str, ...] = OBJECT_SOUNDS + BUTTON_SOUNDS

# The buttons of the paper's button task and the sound each plays (the fixed, "seen" mapping).
BUTTON_COLORS: tuple[str, ...] = ("red", "orange", "yellow", "pink", "green", "purple")
BUTTON_SOUND_OF: dict[str, str] = dict(zip(BUTTON_COLORS, BUTTON_SOUNDS, strict=True))
# The extra button of the two-stage compositional task ("... the same sound as the blue button").
REFERENCE_BUTTON_COLOR = "blue"

SHAPES = ("disc", "ellipse", "box", "rope", "blob", "keys")


@dataclass(frozen=True)
class ObjectSpec:
    """One graspable object.

    Attributes:
        name: The name the simple instruction uses ("red duck").
        color: Colour word, a key of `COLORS`; also the visual description.
        shape: How the cameras draw it, one of `SHAPES`.
        radius: Half its width across the gripper, in metres.
        height: Its height above the table, in metres.
        material: The tactile attribute, a key of `MATERIALS`.
        sound: The sound it makes when squeezed (a key of `OBJECT_SOUNDS`), or None for a silent object.
    """

    name: str
    color: str
    shape: str
    radius: float
    height: float
    material: str
    sound: str | None = None

    def __post_init__(self) -> None:
        if self.color not in COLORS:
            raise ValueError(
                f"object {self.name!r}: 'color' must be one of {list(COLORS)}, found {self.color!r}"
            )
        if self.material not in MATERIALS:
            raise ValueError(
                f"object {self.name!r}: 'material' must be one of {list(MATERIALS)}, found {self.material!r}"
            )
        if self.sound is not None and self.sound not in OBJECT_SOUNDS:
            raise ValueError(
                f"object {self.name!r}: 'sound' must be None or one of {list(OBJECT_SOUNDS)}, found {self.sound!r}"
            )
        if self.shape not in SHAPES:
            raise ValueError(f"object {self.name!r}: 'shape' must be one of {SHAPES}, found {self.shape!r}")

    @property
    def visual(self) -> str:
        """The visual description used by the visual commands."""
        return self.color

    @property
    def tactile(self) -> str:
        """The tactile description used by the tactile commands."""
        return MATERIALS[self.material]["words"]

    @property
    def audio(self) -> str | None:
        """The audio description used by the audio commands (None when silent)."""
        return self.sound

    def description(self, modality: str) -> str | None:
        """The description of one modality ("visual", "tactile" or "audio")."""
        return {"visual": self.visual, "tactile": self.tactile, "audio": self.audio}[modality]


def _obj(name: str, shape: str, radius: float, height: float, material: str, sound: str | None = None):
    color = name.split(" ")[0]
    return ObjectSpec(name, color, shape, radius, height, material, sound)


# Tabletop objects (DESIGN section 2) and held-out recombinations of the same attributes.
TABLETOP_SEEN: tuple[ObjectSpec, ...] = (
    _obj("yellow ball", "disc", 0.025, 0.05, "squishy"),
    _obj("red duck", "ellipse", 0.025, 0.045, "rubbery", "squeaky"),
    _obj("blue paper", "box", 0.028, 0.02, "crinkly", "crinkly"),
    _obj("white rope", "rope", 0.02, 0.02, "corded"),
    _obj("green pepper", "ellipse", 0.024, 0.05, "slick"),
    _obj("blue bottle", "ellipse", 0.022, 0.06, "slick"),
    _obj("brown shell", "blob", 0.025, 0.03, "spiky"),
    _obj("blue cloth", "box", 0.03, 0.015, "fibrous"),
    _obj("red paper", "box", 0.028, 0.02, "crinkly", "crinkly"),
    _obj("green ball", "disc", 0.025, 0.05, "squishy"),
)
TABLETOP_HELD_OUT: tuple[ObjectSpec, ...] = (
    _obj("red ball", "disc", 0.025, 0.05, "squishy"),
    _obj("yellow duck", "ellipse", 0.025, 0.045, "rubbery", "squeaky"),
    _obj("white paper", "box", 0.028, 0.02, "crinkly", "crinkly"),
    _obj("green cloth", "box", 0.03, 0.015, "fibrous"),
    _obj("brown rope", "rope", 0.02, 0.02, "corded"),
    _obj("white shell", "blob", 0.025, 0.03, "spiky"),
)
BAG_SEEN: tuple[ObjectSpec, ...] = (
    _obj("yellow block", "box", 0.022, 0.04, "wooden"),
    _obj("green cloth", "box", 0.026, 0.015, "fibrous"),
    _obj("brown animal", "blob", 0.026, 0.04, "soft"),
    _obj("green sponge", "box", 0.024, 0.03, "spongey"),
    _obj("blue duck", "ellipse", 0.025, 0.045, "rubbery", "squeaky"),
    _obj("blue block", "box", 0.022, 0.04, "wooden"),
    _obj("yellow sponge", "box", 0.024, 0.03, "spongey"),
    _obj("green animal", "blob", 0.026, 0.04, "soft"),
    _obj("multicolored rope", "rope", 0.02, 0.02, "corded"),
    _obj("silver keys", "keys", 0.02, 0.015, "metallic", "jangly"),
)
BAG_HELD_OUT: tuple[ObjectSpec, ...] = (
    _obj("red block", "box", 0.022, 0.04, "wooden"),
    _obj("pink sponge", "box", 0.024, 0.03, "spongey"),
    _obj("white animal", "blob", 0.026, 0.04, "soft"),
    _obj("orange duck", "ellipse", 0.025, 0.045, "rubbery", "squeaky"),
    _obj("purple cloth", "box", 0.026, 0.015, "fibrous"),
    _obj("silver chain", "keys", 0.02, 0.015, "metallic", "jangly"),
)
# Objects of the compositional task: one per button colour, so any button names an object colour.
COMPOSITIONAL_SEEN: tuple[ObjectSpec, ...] = (
    _obj("red duck", "ellipse", 0.025, 0.045, "rubbery", "squeaky"),
    _obj("orange block", "box", 0.022, 0.04, "wooden"),
    _obj("yellow ball", "disc", 0.025, 0.05, "squishy"),
    _obj("pink sponge", "box", 0.024, 0.03, "spongey"),
    _obj("green pepper", "ellipse", 0.024, 0.05, "slick"),
    _obj("purple cloth", "box", 0.03, 0.015, "fibrous"),
)
COMPOSITIONAL_HELD_OUT: tuple[ObjectSpec, ...] = (
    _obj("red paper", "box", 0.028, 0.02, "crinkly", "crinkly"),
    _obj("orange duck", "ellipse", 0.025, 0.045, "rubbery", "squeaky"),
    _obj("yellow block", "box", 0.022, 0.04, "wooden"),
    _obj("pink animal", "blob", 0.026, 0.04, "soft"),
    _obj("green ball", "disc", 0.025, 0.05, "squishy"),
    _obj("purple rope", "rope", 0.02, 0.02, "corded"),
)

OBJECT_SETS: dict[str, dict[str, tuple[ObjectSpec, ...]]] = {
    "tabletop": {"seen": TABLETOP_SEEN, "held_out": TABLETOP_HELD_OUT},
    "bag": {"seen": BAG_SEEN, "held_out": BAG_HELD_OUT},
    "compositional": {"seen": COMPOSITIONAL_SEEN, "held_out": COMPOSITIONAL_HELD_OUT},
}
OBJECT_SPLITS = ("seen", "held_out", "all")


def objects_for(task: str, split: str) -> tuple[ObjectSpec, ...]:
    """The object set of a task and split ("seen", "held_out" or "all").

    Raises:
        ValueError: For a task without objects or an unknown split.
    """
    if task not in OBJECT_SETS:
        raise ValueError(f"objects_for: 'task' must be one of {list(OBJECT_SETS)}, found {task!r}")
    if split not in OBJECT_SPLITS:
        raise ValueError(f"objects_for: 'split' must be one of {OBJECT_SPLITS}, found {split!r}")
    sets = OBJECT_SETS[task]
    return sets["seen"] + sets["held_out"] if split == "all" else sets[split]
