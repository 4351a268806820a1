"""The source-key -> schema-key mapping: composed with Hydra, resolved against a build's features.

`configs/convert/widowx.yaml` is the default mapping. `load_mapping` composes it (or a user's file)
with Hydra's compose API and command-line overrides; `resolve_plan` checks it against the build's
`features.json` and says, for every entry, where it comes from, what it becomes, or why it is absent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lerobot_fuse import resources
from lerobot_fuse.vocabulary import AUDIO_VALID, NUM_COMMANDS, OBS_AUDIO

from .tfds_build import FeatureSpec, TfdsBuild

DEFAULT_MAPPING = "widowx"

ENTRY_TYPES = ("camera", "tactile", "float", "waveform")
STORAGES = ("image", "video")


class MappingError(ValueError):
    """A mapping that does not fit the build (wrong feature kind or shape, bad value, missing required)."""


def default_config_dir() -> Path:
    """The shipped `configs/convert` folder (package data of `lerobot_fuse.configs.convert`)."""
    return resources.config_dir("convert")


def load_mapping(mapping_file: str | Path | None = None, overrides: list[str] | None = None) -> dict:
    """Composes the mapping config with Hydra.

    Args:
        mapping_file: A YAML file to use instead of `configs/convert/widowx.yaml`; other files of its
            directory can be composed from it through a Hydra `defaults` list.
        overrides: Hydra override strings ("features.wrist.source=steps/observation/cam1",
            "~features.imu", "+features.x={source: ..., target: ...}").

    Returns:
        The composed mapping as a plain dict.

    Raises:
        MappingError: When the file does not exist or an override does not apply.
    """
    from hydra import compose
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    path = Path(mapping_file) if mapping_file else default_config_dir() / f"{DEFAULT_MAPPING}.yaml"
    if not path.is_file():
        raise MappingError(f"mapping file {path} does not exist")
    # The default mapping is searched as pkg://lerobot_fuse.configs.convert, a user's file in its folder.
    folder = path.resolve().parent if mapping_file else None
    try:
        with resources.hydra_context(folder, group="convert", version_base=None):
            config = compose(config_name=path.stem, overrides=list(overrides or []))
    except (HydraException, OmegaConfBaseException) as err:
        raise MappingError(f"mapping {path} with overrides {list(overrides or [])}: {err}") from err
    return OmegaConf.to_container(config, resolve=True)


@dataclass
class Entry:
    """One resolved mapping entry."""

    name: str
    source: str
    target: str
    type: str
    spec: FeatureSpec | None  # None: absent from the build
    feature: dict | None = None  # the LeRobot feature description, when present
    fallback_of: str | None = None  # entry whose first frame fills this one (background fallback)
    window: int = 0  # waveform window length in samples


@dataclass
class Plan:
    """What the conversion reads and writes, resolved against one build."""

    fps: int
    robot_type: str
    entries: list[Entry]
    instruction: str
    valid_source: str | None
    valid_target: str
    command_keys: list[str] | None  # 9 source keys of the templated commands, when the build has them
    rephrasing_keys: list[list[str]]  # per command, the source keys of its rephrasings
    attributes: str | None
    generate_rephrasings: bool
    unmapped: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)
    absent: list[str] = field(default_factory=list)
    audio_always_valid: bool = False

    @property
    def present(self) -> list[Entry]:
        return [e for e in self.entries if e.feature is not None]

    def features(self) -> dict[str, dict]:
        """The LeRobot `features` dict of the output data set."""
        features = {e.target: e.feature for e in self.present}
        if self.valid_source or self.audio_always_valid:
            features[self.valid_target] = {"dtype": "bool", "shape": (1,), "names": None}
        return features

    def wanted(self) -> set[str]:
        """Source paths the converter decodes."""
        paths = {e.source for e in self.present if e.spec is not None} | {self.instruction}
        if self.valid_source:
            paths.add(self.valid_source)
        for key in self.command_keys or []:
            paths.add(key)
        for keys in self.rephrasing_keys:
            paths.update(keys)
        return paths


def _image_feature(entry_name: str, spec: FeatureSpec, storage: str) -> dict:
    if len(spec.shape) != 3 or min(spec.shape) <= 0:
        raise MappingError(
            f"mapping entry '{entry_name}': source '{spec.path}' needs a known HxWxC shape in features.json, "
            f"found {spec.shape}"
        )
    return {"dtype": storage, "shape": spec.shape, "names": ["height", "width", "channels"]}


def resolve_plan(mapping: dict, build: TfdsBuild) -> Plan:
    """Checks `mapping` against the build's features and decides every output feature.

    Raises:
        MappingError: A value of the mapping is invalid, a source has the wrong kind or shape, or a
            required entry (or the instruction) is absent from the build.
    """
    specs = build.spec_by_path
    storage = {
        "camera": mapping.get("camera_storage", "video"),
        "tactile": mapping.get("tactile_storage", "image"),
    }
    for key, value in storage.items():
        if value not in STORAGES:
            raise MappingError(f"mapping: '{key}_storage' must be one of {STORAGES}, found {value!r}")
    audio = mapping.get("audio", {}) or {}
    entries: list[Entry] = []
    absent: list[str] = []
    for name, raw in (mapping.get("features") or {}).items():
        for key in ("source", "target", "type"):
            if not raw or key not in raw:
                raise MappingError(
                    f"mapping entry '{name}': missing '{key}' (found keys {sorted(raw or {})})"
                )
        if raw["type"] not in ENTRY_TYPES:
            raise MappingError(
                f"mapping entry '{name}': 'type' must be one of {ENTRY_TYPES}, found {raw['type']!r}"
            )
        spec = specs.get(raw["source"])
        entry = Entry(
            name,
            raw["source"],
            raw["target"],
            raw["type"],
            spec,
            fallback_of=raw.get("fallback_first_frame_of"),
        )
        if spec is None:
            if raw.get("required"):
                raise MappingError(
                    f"mapping entry '{name}': required source '{raw['source']}' is not in {build.path}/features.json"
                )
            entries.append(entry)
            continue
        if not spec.per_step:
            raise MappingError(
                f"mapping entry '{name}': source '{spec.path}' must be a step feature (under steps/)"
            )
        if raw["type"] in ("camera", "tactile"):
            if spec.kind != "image":
                raise MappingError(
                    f"mapping entry '{name}': source '{spec.path}' expected an Image feature, found {spec.python_class}"
                )
            entry.feature = _image_feature(name, spec, storage[raw["type"]])
        else:
            if spec.kind != "tensor" or spec.dtype in ("string",):
                raise MappingError(
                    f"mapping entry '{name}': source '{spec.path}' expected a numeric Tensor, found {spec.python_class}"
                )
            if spec.size <= 0:
                raise MappingError(
                    f"mapping entry '{name}': source '{spec.path}' has no fixed shape ({spec.shape})"
                )
            if raw["type"] == "waveform":
                if len(spec.shape) != 1:
                    raise MappingError(
                        f"mapping entry '{name}': waveform source '{spec.path}' expected shape (N,), found {spec.shape}"
                    )
                rate = float(audio.get("sample_rate", 44100))
                entry.window = int(round(rate * float(audio.get("window_s", 1.0))))
                if entry.window <= 0:
                    raise MappingError(
                        f"mapping: audio window must be positive, found {entry.window} samples"
                    )
                entry.feature = {
                    "dtype": "float32",
                    "shape": (entry.window,),
                    "names": None,
                    "info": {"sample_rate": rate, "window_s": float(audio.get("window_s", 1.0))},
                }
            else:
                entry.feature = {"dtype": "float32", "shape": spec.shape or (1,), "names": None}
        entries.append(entry)

    by_name = {e.name: e for e in entries}
    for entry in entries:
        if entry.feature is None and entry.fallback_of:
            origin = by_name.get(entry.fallback_of)
            if origin is None:
                raise MappingError(
                    f"mapping entry '{entry.name}': fallback_first_frame_of names unknown entry '{entry.fallback_of}'"
                )
            if origin.feature is not None:
                entry.feature = dict(origin.feature)
                continue
        if entry.feature is None:
            absent.append(f"{entry.name} ({entry.source})")
    targets = [e.target for e in entries if e.feature is not None]
    duplicates = sorted({t for t in targets if targets.count(t) > 1})
    if duplicates:
        raise MappingError(f"mapping: several entries write the same target(s) {duplicates}")

    language = mapping.get("language", {}) or {}
    instruction = language.get("instruction", "steps/language_instruction")
    if instruction not in specs or specs[instruction].kind != "text":
        raise MappingError(
            f"mapping: language.instruction '{instruction}' expected a Text step feature in "
            f"{build.path}/features.json, found {specs[instruction].python_class if instruction in specs else 'nothing'}"
        )
    command_keys = None
    rephrasing_keys: list[list[str]] = [[] for _ in range(NUM_COMMANDS)]
    pattern = language.get("commands")
    if pattern:
        keys = [pattern.format(i=i) for i in range(NUM_COMMANDS)]
        if all(k in specs for k in keys):
            command_keys = keys
            rpattern = language.get("rephrasings")
            for i in range(NUM_COMMANDS):
                j = 0
                while rpattern and rpattern.format(i=i, j=j) in specs:
                    rephrasing_keys[i].append(rpattern.format(i=i, j=j))
                    j += 1
    valid_source = audio.get("valid_source")
    if valid_source and valid_source not in specs:
        absent.append(f"audio.valid_source ({valid_source})")
        valid_source = None
    has_audio = any(e.feature is not None and e.target.startswith(f"{OBS_AUDIO}.") for e in entries)

    used = {e.source for e in entries} | {instruction} | set(command_keys or [])
    used |= {k for keys in rephrasing_keys for k in keys}
    if valid_source:
        used.add(valid_source)
    ignore = set(mapping.get("ignore") or [])
    unmapped = [s.path for s in build.specs if s.path not in used and s.path not in ignore]
    ignored = [s.path for s in build.specs if s.path in ignore]
    return Plan(
        fps=int(mapping.get("fps", 5)),
        robot_type=str(mapping.get("robot_type", "widowx")),
        entries=entries,
        instruction=instruction,
        valid_source=valid_source,
        valid_target=audio.get("valid_target", AUDIO_VALID),
        command_keys=command_keys,
        rephrasing_keys=rephrasing_keys,
        attributes=language.get("attributes"),
        generate_rephrasings=bool(language.get("generate_rephrasings", True)),
        unmapped=unmapped,
        ignored=ignored,
        absent=absent,
        audio_always_valid=has_audio and not valid_source,
    )
