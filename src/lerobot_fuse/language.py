"""FuSe's language table: the 9 modal commands of each instruction, their validity bits and rephrasings.

The table is the one JSON file ``meta/fuse_language.json`` of a data set (DESIGN section 3). The converter
and the simulator write it, the policy's processor reads it and saves it with the checkpoint.

Command order (index: meaning): 0 simple, 1 unused, 2 visual, 3 tactile, 4 audio, 5 visual+tactile,
6 visual+audio, 7 tactile+audio, 8 visual+tactile+audio.
"""

from __future__ import annotations

import json
import logging
import random
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_fuse.vocabulary import COMMAND_INDEX, COMMAND_ORDER, NUM_COMMANDS  # noqa: F401  (re-exported)

FORMAT = "fuse-language/1"
LANGUAGE_TABLE_PATH = "meta/fuse_language.json"
TARGET_COMMANDS_FORMAT = "fuse-target-commands/1"
TARGET_COMMANDS_PATH = "meta/fuse_target_commands.json"
# The command order, its indices and the modality names live in `vocabulary.py` (re-exported here).
NUM_REPHRASINGS = 20

# The project's own rephrasing vocabulary: verb phrases that may replace the leading verb of a command
# and polite frames around it. Combined they give 20 distinct rephrasings per command.
_GRAB_VERBS = ("Pick up", "Grasp", "Take", "Get", "Lift", "Fetch", "Retrieve", "Seize", "Pick", "Collect")
_PUSH_VERBS = ("Press", "Hit", "Tap", "Push down", "Activate", "Poke", "Depress", "Strike", "Touch", "Punch")
_FRAMES = ("{}", "Please {}", "Now {}", "Could you {}", "I want you to {}")


def template_commands(
    name: str,
    visual: str | None = None,
    tactile: str | None = None,
    audio: str | None = None,
) -> list[str]:
    """Builds the 9 modal commands for a grasping instruction from an object's attributes.

    Args:
        name: The object's name as the simple instruction says it ("silver keys").
        visual: How it looks ("silver, large"), or None when the scene gives no visual cue.
        tactile: How it feels ("metallic, sharp"), or None.
        audio: How it sounds ("jangly"), or None for a silent object.

    Returns:
        Nine strings in `COMMAND_ORDER`; a command that needs a missing attribute is "".
    """
    attributes = {"visual": visual, "tactile": tactile, "audio": audio}
    phrase = {"visual": " looks {}", "tactile": " feels {}", "audio": " sounds {}"}
    commands = [f"Grab the {name}.", ""]
    for order_name in COMMAND_ORDER[2:]:
        modalities = order_name.split(",")
        if any(not attributes[m] for m in modalities):
            commands.append("")
            continue
        parts = [phrase[m].format(attributes[m]) for m in modalities]
        commands.append("Grab the object that" + " and".join(parts) + ".")
    return commands


def button_commands(color: str, sound: str | None) -> list[str]:
    """Builds the 9 modal commands for a button-pressing instruction.

    Args:
        color: The button's colour ("red").
        sound: What it plays when pressed ("whistling"), or None for a silent button.

    Returns:
        Nine strings in `COMMAND_ORDER`. Buttons carry no tactile information, so every command that
        involves touch is invalid ("").
    """
    commands = [""] * NUM_COMMANDS
    commands[0] = f"Push the {color} button."
    commands[2] = commands[0]
    if sound:
        commands[4] = f"Push the button that plays {sound}."
        commands[6] = f"Push the {color} button that plays {sound}."
    return commands


def rephrase(command: str, count: int = NUM_REPHRASINGS) -> list[str]:
    """Returns `count` distinct rephrasings of a templated command (empty for an empty command).

    The original rephrasings were generated with an LLM and are not public; these come from the
    project's own verb and frame vocabulary, deterministic, so a table can always be rebuilt.
    """
    if not command:
        return []
    first, _, rest = command.partition(" ")
    verbs = _GRAB_VERBS if first == "Grab" else _PUSH_VERBS if first == "Push" else (first,)
    variants = []
    for frame in _FRAMES:
        for verb in verbs:
            sentence = f"{verb} {rest}"
            if frame != "{}":
                sentence = frame.format(sentence[0].lower() + sentence[1:])
            if frame.startswith("Could"):
                sentence = sentence.rstrip(".") + "?"
            if sentence != command and sentence not in variants:
                variants.append(sentence)
    # Spread the picks over frames rather than taking the first frame's verbs only.
    stride = max(1, len(variants) // count)
    picked = variants[::stride][:count]
    return picked + [v for v in variants if v not in picked][: count - len(picked)]


@dataclass
class InstructionEntry:
    """The language annotations of one simple instruction."""

    commands: list[str]
    valid: list[bool]
    rephrasings: list[list[str]]

    def __post_init__(self) -> None:
        for key in ("commands", "valid", "rephrasings"):
            found = len(getattr(self, key))
            if found != NUM_COMMANDS:
                raise ValueError(
                    f"language table entry: '{key}' must have {NUM_COMMANDS} entries, found {found}"
                )
        self.valid = [bool(v) and bool(c) for v, c in zip(self.valid, self.commands, strict=True)]

    @classmethod
    def from_commands(cls, commands: list[str], with_rephrasings: bool = True) -> InstructionEntry:
        """Builds an entry whose validity bits follow from which commands are non-empty."""
        return cls(
            commands=list(commands),
            valid=[bool(c) for c in commands],
            rephrasings=[rephrase(c) if with_rephrasings else [] for c in commands],
        )

    @classmethod
    def simple_only(cls, task: str) -> InstructionEntry:
        """Fallback for a data set without a language table: every modal command is the simple task."""
        commands = [task if i != 1 else "" for i in range(NUM_COMMANDS)]
        return cls(commands=commands, valid=[bool(c) for c in commands], rephrasings=[[] for _ in commands])


def _agreed_entry(entries: list[InstructionEntry]) -> InstructionEntry:
    """One entry holding, per modal command, the command all `entries` share ("" where they differ)."""
    commands = [
        c if all(e.commands[i] == c for e in entries) else "" for i, c in enumerate(entries[0].commands)
    ]
    valid = [bool(c) and all(e.valid[i] for e in entries) for i, c in enumerate(commands)]
    rephrasings = [entries[0].rephrasings[i] if c else [] for i, c in enumerate(commands)]
    return InstructionEntry(commands=commands, valid=valid, rephrasings=rephrasings)


@dataclass
class LanguageTable:
    """All instructions of a data set, keyed by the simple instruction (the data set's `task`)."""

    instructions: dict[str, InstructionEntry] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    _warned: bool = field(default=False, repr=False, compare=False)
    _by_command: dict[str, InstructionEntry] | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.instructions)

    def add(self, task: str, entry: InstructionEntry) -> None:
        self.instructions[task] = entry
        self._by_command = None

    def entry(self, task: str) -> InstructionEntry:
        """The entry of `task`, a simple instruction or one of the table's modal commands or rephrasings.

        An environment may instruct with a modal command ("Grab the object that looks blue and feels
        crinkly.") rather than the simple instruction the table is keyed by; that command's entries give
        the other commands (what `match_source='generative'` scores touch against). Where it belongs to
        several entries, a command is kept only where they all agree. A task found nowhere falls back to
        simple-only, with one warning.
        """
        found = self.instructions.get(task)
        if found is not None:
            return found
        if self._by_command is None:
            self._by_command = self._index_commands()
        found = self._by_command.get(task)
        if found is not None:
            return found
        if not self._warned:
            logging.warning(
                "FuSe language table has no entry for task %r%s: every modal command falls back to the "
                "simple task (warned once).",
                task,
                "" if self.instructions else " (the data set has no meta/fuse_language.json)",
            )
            self._warned = True
        return InstructionEntry.simple_only(task)

    def _index_commands(self) -> dict[str, InstructionEntry]:
        """Each modal command and rephrasing, with the entry it belongs to (agreed, where several)."""
        owners: dict[str, list[InstructionEntry]] = {}
        for entry in self.instructions.values():
            texts = {c for c in entry.commands if c} | {r for rs in entry.rephrasings for r in rs}
            for text in texts:
                owners.setdefault(text, []).append(entry)
        return {text: es[0] if len(es) == 1 else _agreed_entry(es) for text, es in owners.items()}

    def to_dict(self) -> dict:
        return {
            **self.extra,
            "format": FORMAT,
            "order": list(COMMAND_ORDER),
            "instructions": {
                task: {"commands": e.commands, "valid": e.valid, "rephrasings": e.rephrasings}
                for task, e in self.instructions.items()
            },
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> LanguageTable:
        if data.get("format") != FORMAT:
            raise ValueError(f"{source}: 'format' must be {FORMAT!r}, found {data.get('format')!r}")
        if list(data.get("order", [])) != list(COMMAND_ORDER):
            raise ValueError(f"{source}: 'order' must be {list(COMMAND_ORDER)}, found {data.get('order')}")
        table = cls(extra={k: v for k, v in data.items() if k not in ("format", "order", "instructions")})
        for task, raw in data.get("instructions", {}).items():
            try:
                table.add(task, InstructionEntry(raw["commands"], raw["valid"], raw["rephrasings"]))
            except (KeyError, ValueError) as err:
                raise ValueError(f"{source}: instruction {task!r}: {err}") from err
        return table

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1, ensure_ascii=False))
        return path

    @classmethod
    def load(cls, path: str | Path) -> LanguageTable:
        path = Path(path)
        return cls.from_dict(json.loads(path.read_text()), source=str(path))

    @classmethod
    def from_dataset_root(cls, root: str | Path | None) -> LanguageTable:
        """Reads `meta/fuse_language.json` under a data set root; an empty table when there is none."""
        if root is None:
            return cls()
        path = Path(root) / LANGUAGE_TABLE_PATH
        return cls.load(path) if path.is_file() else cls()


@dataclass
class TargetCommands:
    """Which modal commands single out the target in each episode's own scene.

    The language table is keyed by instruction, so a command valid for "Grab the blue paper." may still
    fit another object in one scene (a blue distractor makes "the object that looks blue" ambiguous).
    The simulator knows this per scene and writes it to ``meta/fuse_target_commands.json``; the action
    loss then only draws commands that name the target in that episode. Data without the file (WidowX)
    and episodes it does not list keep the table's validity.

    Attributes:
        episodes: Episode index -> one flag per command in `COMMAND_ORDER`.
        total_episodes: Episodes of the data set the file was written for (a stale file is refused).
    """

    episodes: dict[int, list[bool]] = field(default_factory=dict)
    total_episodes: int = 0

    def __post_init__(self) -> None:
        for episode, flags in self.episodes.items():
            if len(flags) != NUM_COMMANDS:
                raise ValueError(
                    f"target commands: episode {episode} must have {NUM_COMMANDS} flags, found {len(flags)}"
                )

    def allowed(self, episode: int, valid: list[bool]) -> list[bool]:
        """`valid` restricted to the commands that name the target in `episode` (`valid` if none would)."""
        flags = self.episodes.get(int(episode))
        if flags is None:
            return list(valid)
        allowed = [v and f for v, f in zip(valid, flags, strict=True)]
        return allowed if any(allowed) else list(valid)

    def renumbered(self, new_index: dict[int, int], total_episodes: int) -> TargetCommands:
        """The flags of the episodes in `new_index`, under their new indices (a merge or a deletion)."""
        return TargetCommands(
            episodes={new_index[e]: flags for e, flags in self.episodes.items() if e in new_index},
            total_episodes=total_episodes,
        )

    def to_dict(self) -> dict:
        return {
            "format": TARGET_COMMANDS_FORMAT,
            "order": list(COMMAND_ORDER),
            "total_episodes": self.total_episodes,
            # One string of 0/1 per episode keeps the file small and readable.
            "episodes": {
                str(e): "".join("1" if f else "0" for f in flags) for e, flags in self.episodes.items()
            },
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> TargetCommands:
        if data.get("format") != TARGET_COMMANDS_FORMAT:
            raise ValueError(
                f"{source}: 'format' must be {TARGET_COMMANDS_FORMAT!r}, found {data.get('format')!r}"
            )
        if list(data.get("order", [])) != list(COMMAND_ORDER):
            raise ValueError(f"{source}: 'order' must be {list(COMMAND_ORDER)}, found {data.get('order')}")
        episodes = {}
        for episode, flags in data.get("episodes", {}).items():
            if len(flags) != NUM_COMMANDS or set(flags) - {"0", "1"}:
                raise ValueError(
                    f"{source}: episode {episode}: expected {NUM_COMMANDS} characters 0 or 1, found {flags!r}"
                )
            episodes[int(episode)] = [f == "1" for f in flags]
        return cls(episodes=episodes, total_episodes=int(data.get("total_episodes", 0)))

    def save(self, root: str | Path) -> Path:
        """Writes ``meta/fuse_target_commands.json`` under the data set `root`."""
        path = Path(root) / TARGET_COMMANDS_PATH
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    @classmethod
    def from_dataset_root(cls, root: str | Path | None) -> TargetCommands | None:
        """The file under `root`, checked against the data set's episode count; None when there is none.

        Raises:
            ValueError: The file was written for another number of episodes than ``meta/info.json`` has
                (the data set was edited by a tool that does not carry it).
        """
        if root is None or not (Path(root) / TARGET_COMMANDS_PATH).is_file():
            return None
        path = Path(root) / TARGET_COMMANDS_PATH
        commands = cls.from_dict(json.loads(path.read_text()), source=str(path))
        info = Path(root) / "meta" / "info.json"
        if info.is_file():
            total = json.loads(info.read_text()).get("total_episodes")
            if total != commands.total_episodes:
                raise ValueError(
                    f"{path}: written for {commands.total_episodes} episodes, but {info} has {total}; the "
                    f"data set was edited without it (delete the file to sample from every valid command)"
                )
        return commands


def sample_instruction(
    entry: InstructionEntry,
    rng: random.Random,
    rephrase_prob: float = 0.5,
    allowed: list[bool] | None = None,
) -> tuple[int, str]:
    """Draws the action-loss instruction of one training frame.

    Uniform over the entry's valid modal commands (or over `allowed`, the valid ones that name the target
    in the frame's episode, `TargetCommands.allowed`); the chosen command is replaced by one of its
    rephrasings with probability `rephrase_prob` (when it has any).

    Returns:
        The command index (in `COMMAND_ORDER`) and the text.
    """
    choices = [i for i, ok in enumerate(entry.valid if allowed is None else allowed) if ok]
    index = rng.choice(choices)
    text = entry.commands[index]
    if entry.rephrasings[index] and rng.random() < rephrase_prob:
        text = rng.choice(entry.rephrasings[index])
    return index, text
