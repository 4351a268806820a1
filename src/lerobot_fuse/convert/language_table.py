"""Building `meta/fuse_language.json` from a build's own commands or from templates and attributes."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_fuse.language import (
    NUM_COMMANDS,
    InstructionEntry,
    LanguageTable,
    button_commands,
    rephrase,
    template_commands,
)

ATTRIBUTE_KEYS = {"name", "visual", "tactile", "audio", "button", "sound"}


def load_attributes(path: str | Path) -> dict[str, dict]:
    """Reads an attribute file: simple instruction -> {name, visual, tactile, audio} or {button, sound}.

    Raises:
        ValueError: Unreadable file, not a mapping, or an entry with unknown keys.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"attribute file {path} does not exist")
    text = path.read_text()
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as err:
        raise ValueError(f"attribute file {path}: cannot parse ({err})") from err
    if not isinstance(data, dict):
        raise ValueError(
            f"attribute file {path}: expected a mapping instruction -> attributes, found {type(data).__name__}"
        )
    for instruction, attributes in data.items():
        if not isinstance(attributes, dict):
            raise ValueError(
                f"attribute file {path}: {instruction!r}: expected a mapping, found {attributes!r}"
            )
        unknown = set(attributes) - ATTRIBUTE_KEYS
        if unknown:
            raise ValueError(
                f"attribute file {path}: {instruction!r}: unknown key(s) {sorted(unknown)}; "
                f"expected some of {sorted(ATTRIBUTE_KEYS)}"
            )
    return data


def _object_name(instruction: str) -> str:
    text = instruction.strip().rstrip(".")
    for prefix in ("Grab the ", "grab the ", "Pick up the ", "pick up the "):
        if text.startswith(prefix):
            return text[len(prefix) :]
    return text


def entry_from_attributes(
    instruction: str, attributes: dict | None, with_rephrasings: bool
) -> InstructionEntry:
    """The 9 commands of `instruction` from its attributes (None: only the simple command is valid)."""
    if attributes is None:
        commands = [instruction] + [""] * (NUM_COMMANDS - 1)
    elif "button" in attributes:
        commands = button_commands(attributes["button"], attributes.get("sound"))
    else:
        commands = template_commands(
            attributes.get("name") or _object_name(instruction),
            attributes.get("visual"),
            attributes.get("tactile"),
            attributes.get("audio"),
        )
    # The simple command is the instruction as the data set says it (the `task` key of the table).
    if commands[2] == commands[0]:
        commands[2] = instruction
    commands[0] = instruction
    return InstructionEntry(
        commands=commands,
        valid=[bool(c) for c in commands],
        rephrasings=[rephrase(c) if with_rephrasings else [] for c in commands],
    )


def entry_from_source(
    commands: list[str], rephrasings: list[list[str]], with_rephrasings: bool
) -> InstructionEntry:
    """The entry given by the build's own `all_lang_{i}` / `rephrased_{i}_{j}` texts."""
    commands = [c.strip() for c in commands]
    filled = []
    for command, own in zip(commands, rephrasings, strict=True):
        own = [r.strip() for r in own if r.strip()] if command else []
        filled.append(own or (rephrase(command) if with_rephrasings and command else []))
    return InstructionEntry(commands=commands, valid=[bool(c) for c in commands], rephrasings=filled)


class LanguageTableBuilder:
    """Collects one entry per simple instruction while episodes are converted.

    Args:
        attributes: Parsed attribute file (used for instructions the build gives no commands for).
        with_rephrasings: Generate rephrasings where the source has none.
        table: An existing table to extend (a resumed conversion).
    """

    def __init__(
        self, attributes: dict[str, dict] | None, with_rephrasings: bool, table: LanguageTable | None = None
    ):
        self.attributes = attributes or {}
        self.with_rephrasings = with_rephrasings
        self.table = table or LanguageTable()
        self.origin: dict[str, str] = dict(self.table.extra.get("origin", {}))

    def add(self, instruction: str, commands: list[str] | None, rephrasings: list[list[str]] | None) -> None:
        """Adds `instruction` once (the first episode that carries it decides its entry)."""
        if instruction in self.table.instructions:
            return
        if commands is not None:
            if not commands[0].strip():
                commands = [instruction, *commands[1:]]
            entry = entry_from_source(commands, rephrasings or [[] for _ in commands], self.with_rephrasings)
            origin = "source"
        elif instruction in self.attributes:
            entry = entry_from_attributes(instruction, self.attributes[instruction], self.with_rephrasings)
            origin = "attributes"
        else:
            entry = entry_from_attributes(instruction, None, self.with_rephrasings)
            origin = "simple-only"
        self.table.add(instruction, entry)
        self.origin[instruction] = origin

    def save(self, path: str | Path) -> Path:
        self.table.extra["origin"] = dict(sorted(self.origin.items()))
        return self.table.save(path)

    def counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for origin in self.origin.values():
            counts[origin] = counts.get(origin, 0) + 1
        return counts
