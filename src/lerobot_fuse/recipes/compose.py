"""Hydra recipes -> LeRobot's `TrainPipelineConfig`.

A recipe is `configs/train.yaml` composed with its config groups (`policy`, `dataset`, `backbone`,
`sensors`, `model_size`, `experiment`) and command-line overrides in Hydra syntax. Composition gives a
nested dict whose keys are `TrainPipelineConfig` fields (plus the recipe-only `recipe` node, dropped
here). That dict is flattened into the `--key=value` arguments `lerobot-train` takes, and those
arguments are decoded with draccus exactly as `lerobot-train` decodes its command line, so
`lerobot-fuse train ...` and the printed `lerobot-train ...` command are the same run.

Every key is checked against the dataclasses it lands in (the policy's own config class for
`policy.*`) before anything runs, so a typo is an error that names the key, where it came from, and
the closest valid names.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import json
import os
import shlex
import sys
import types
import typing
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from lerobot_fuse import resources

RECIPE_KEY = "recipe"
CONFIG_DIR_ENV = "LEROBOT_FUSE_CONFIGS"
PRIMARY_CONFIG = "train"


class RecipeError(ValueError):
    """A recipe or an override does not describe a valid LeRobot training run."""


def _user_config_dir(config_dir: str | Path | None) -> Path | None:
    """The user's recipes folder (the argument, else `$LEROBOT_FUSE_CONFIGS`); None: the shipped one."""
    chosen = config_dir or os.environ.get(CONFIG_DIR_ENV)
    return Path(chosen).resolve() if chosen else None


def default_config_dir() -> Path:
    """The recipes folder: `$LEROBOT_FUSE_CONFIGS`, else the configs shipped with the package."""
    return _user_config_dir(None) or resources.config_dir()


def config_groups(config_dir: str | Path | None = None) -> dict[str, list[str]]:
    """The recipe's config groups and their options, e.g. ``{"experiment": ["bag", ...], ...}``."""
    from omegaconf import OmegaConf

    root = Path(config_dir or default_config_dir())
    # The groups are those named in the primary config's defaults list (configs/convert/ is not one).
    defaults = OmegaConf.to_container(OmegaConf.load(root / f"{PRIMARY_CONFIG}.yaml")).get("defaults", [])
    names = [next(iter(d)) for d in defaults if isinstance(d, dict)]
    return {name: sorted(p.stem for p in (root / name).glob("*.yaml")) for name in names}


def _override_key(override: str) -> tuple[str, str, str]:
    """Splits a Hydra override into (prefix, key, value); prefix is "", "+", "++" or "~"."""
    prefix = ""
    for p in ("++", "+", "~"):
        if override.startswith(p):
            prefix, override = p, override[len(p) :]
            break
    key, sep, value = override.partition("=")
    if not sep and prefix != "~":
        raise RecipeError(f"override {override!r}: expected key=value (Hydra syntax, e.g. policy.beta=0)")
    return prefix, key.strip(), value


def _exists(cfg: Any, key: str) -> bool:
    from omegaconf import OmegaConf

    node = cfg
    for part in key.split("."):
        if not OmegaConf.is_dict(node) or part not in node:
            return False
        node = node[part]
    return True


def compose_recipe(overrides: Sequence[str] = (), config_dir: str | Path | None = None) -> dict[str, Any]:
    """Composes `configs/train.yaml` with Hydra overrides into a plain nested dict.

    Group choices (``experiment=bag``) select files; value overrides (``policy.beta=0``) set keys. A
    value override of a key the recipe does not spell out (any other field of LeRobot's configs, e.g.
    ``policy.tactile_size=32``) is added, after `validate_recipe` confirms the field exists.

    Args:
        overrides: Hydra overrides, e.g. ``["experiment=bag", "policy.beta=0", "steps=2000"]``.
        config_dir: The recipes folder (default: `default_config_dir()`).

    Returns:
        The composed, interpolation-resolved config, with the recipe-only ``recipe`` node still in.

    Raises:
        RecipeError: A malformed override, an unknown group option, or a failed interpolation.
    """
    from hydra import compose
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    user_dir = _user_config_dir(config_dir)
    folder = user_dir or resources.config_dir()
    if not (folder / f"{PRIMARY_CONFIG}.yaml").is_file():
        raise RecipeError(f"recipes folder {folder} has no {PRIMARY_CONFIG}.yaml (set ${CONFIG_DIR_ENV})")
    groups = config_groups(folder)
    group_overrides, value_overrides = [], []
    for override in overrides:
        prefix, key, value = _override_key(override)
        if key in groups and not prefix:
            if value not in groups[key] and value != "null":
                close = difflib.get_close_matches(value, groups[key], n=3)
                hint = f"; did you mean {' or '.join(close)}?" if close else ""
                raise RecipeError(
                    f"override {override!r}: config group '{key}' has no option '{value}'; "
                    f"expected one of {groups[key]}{hint}"
                )
            group_overrides.append(override)
        else:
            value_overrides.append((override, prefix, key, value))
    try:
        # The shipped recipes are searched as pkg://lerobot_fuse.configs, a user's folder as file://.
        with resources.hydra_context(user_dir):
            base = compose(config_name=PRIMARY_CONFIG, overrides=group_overrides)
            final = list(group_overrides)
            for override, prefix, key, value in value_overrides:
                # Keys the recipe does not spell out are added ("++"); validate_recipe checks the name.
                final.append(override if prefix or _exists(base, key) else f"++{key}={value}")
            cfg = compose(config_name=PRIMARY_CONFIG, overrides=final)
        return OmegaConf.to_container(cfg, resolve=True)
    except (HydraException, OmegaConfBaseException) as err:
        raise RecipeError(f"composing the recipe with overrides {list(overrides)} failed: {err}") from err


# --------------------------------------------------------------------------------------------------
# Checking keys against LeRobot's dataclasses.


def _dataclass_of(annotation: Any) -> type | None:
    """The dataclass an annotation names (unwrapping `X | None`), else None."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _dataclass_of(arg)
            if found is not None:
                return found
        return None
    return annotation if isinstance(annotation, type) and dataclasses.is_dataclass(annotation) else None


def _policy_type_from_path(path: str) -> str | None:
    config = Path(path) / "config.json"
    if config.is_file():
        return json.loads(config.read_text()).get("type")
    return None


def _choice_class(base: type, node: dict, where: str) -> type | None:
    """The registered subclass a ``type`` (or a checkpoint ``path``) selects for a choice field.

    None when it cannot be known before the run (a hub checkpoint id): that node is not checked.
    """
    if not hasattr(base, "get_known_choices"):
        return base
    choice = node.get("type")
    if choice is None and node.get("path"):
        choice = _policy_type_from_path(str(node["path"]))
        if choice is None:
            return None  # A hub id: the checkpoint's class is only known once downloaded.
    if choice is None:
        default = base.get_default_choice_name() if hasattr(base, "get_default_choice_name") else None
        if default is None:
            return base
        choice = default
    known = base.get_known_choices()
    if choice not in known:
        close = difflib.get_close_matches(str(choice), list(known), n=3)
        hint = f"; did you mean {' or '.join(close)}?" if close else ""
        raise RecipeError(f"'{where}.type': expected one of {sorted(known)}, found {choice!r}{hint}")
    return base.get_choice_class(choice)


def _check_node(node: dict, cls: type, where: str, origin: dict[str, str]) -> None:
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls) if f.init}
    allowed = set(fields)
    if hasattr(cls, "get_known_choices") or hasattr(cls.__mro__[-2], "get_known_choices"):
        allowed |= {"type"}
    if "pretrained_path" in fields or where == "policy":
        allowed |= {"path"}
    for key, value in node.items():
        full = f"{where}.{key}" if where else key
        if key not in allowed:
            close = difflib.get_close_matches(key, sorted(allowed), n=3)
            hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            source = origin.get(full, "the recipe files")
            if not where and not close:
                hint = f"; config groups are {sorted(groups)}" if (groups := config_groups()) else ""
            raise RecipeError(
                f"unknown config key '{full}' (from {source}): {cls.__name__} has no field '{key}'{hint}"
            )
        if key in hints and isinstance(value, dict):
            sub = _dataclass_of(hints[key])
            target = _choice_class(sub, value, full) if sub is not None else None
            if target is not None:
                _check_node(value, target, full, origin)


def validate_recipe(config: dict[str, Any], overrides: Sequence[str] = ()) -> None:
    """Checks every key of a composed recipe against `TrainPipelineConfig` and the configs it holds.

    Args:
        config: The output of `compose_recipe` (the ``recipe`` node is skipped).
        overrides: The overrides it was composed with, to name the culprit in errors.

    Raises:
        RecipeError: A key that is no field of the dataclass it lands in, naming the key, the override
            it came from and the closest valid field names.
    """
    from lerobot.configs.train import TrainPipelineConfig

    _register_plugins()
    origin = {}
    for override in overrides:
        _, key, _ = _override_key(override)
        origin[key] = f"override {override!r}"
    _check_node({k: v for k, v in config.items() if k != RECIPE_KEY}, TrainPipelineConfig, "", origin)


# --------------------------------------------------------------------------------------------------
# Command line and decoding.


def _format(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def to_cli_args(config: dict[str, Any]) -> list[str]:
    """Flattens a composed recipe into `lerobot-train` arguments (``--policy.beta=0.0``, ...).

    Nested dicts that are dataclass fields become dotted keys; lists and dict-valued fields are written
    as JSON (which draccus reads as YAML). Keys set to None are left out (LeRobot's default applies:
    `output_dir: null` lets LeRobot pick a dated folder). The ``recipe`` node is left out.
    """
    from lerobot.configs.train import TrainPipelineConfig

    _register_plugins()
    args: list[str] = []

    def walk(node: dict, cls: type | None, prefix: str) -> None:
        hints = typing.get_type_hints(cls) if cls is not None else {}
        for key, value in node.items():
            name = f"{prefix}{key}"
            sub = _dataclass_of(hints[key]) if key in hints else None
            if isinstance(value, dict) and value and (sub is not None or cls is None):
                target = _choice_class(sub, value, name) if sub is not None else None
                walk(value, target, f"{name}.")
            elif (isinstance(value, dict) and not value and sub is not None) or value is None:
                continue  # an empty group contributes nothing; None leaves LeRobot's default
            else:
                args.append(f"--{name}={_format(value)}")

    walk({k: v for k, v in config.items() if k != RECIPE_KEY}, TrainPipelineConfig, "")
    return args


def format_command(args: Sequence[str], program: str = "lerobot-train") -> str:
    """The shell command line of `program` with `args`, quoted for a POSIX shell."""
    return " ".join([program, *(shlex.quote(a) for a in args)])


def _register_plugins() -> None:
    """Imports the installed `lerobot_*` plugins (this one included), as `lerobot-train` does first."""
    import lerobot.policies  # noqa: F401  (registers LeRobot's own policy types)
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()


@contextlib.contextmanager
def as_lerobot_train_argv(args: Sequence[str], program: str = "lerobot-train") -> Iterator[None]:
    """Makes `sys.argv` what `program` would see, for the LeRobot code that reads it.

    No public route exists in LeRobot 0.6.1: `TrainPipelineConfig.validate()` (called first by
    `train()`) and `EvalPipelineConfig.__post_init__` recover ``--policy.path``, ``--config_path`` and
    ``--output_dir`` with `lerobot.configs.parser.get_path_arg` / `parse_arg`, which read `sys.argv`
    and take no arguments from their callers there. Decoding itself (`decode_train_config`) does not
    need this. Used only around those calls and restored afterwards.
    """
    saved = sys.argv
    sys.argv = [program, *args]
    try:
        yield
    finally:
        sys.argv = saved


def decode_train_config(args: Sequence[str]):
    """Decodes `lerobot-train` arguments into a `TrainPipelineConfig` exactly as `lerobot-train` does.

    Path arguments (``--policy.path``) are set aside as LeRobot's `parser.wrap` does, the rest go
    through `draccus.parse`; the config's `validate()` (called by `train()`) resolves the path.

    Raises:
        RecipeError: draccus could not decode an argument (its message names it).
    """
    import draccus
    from draccus.utils import DecodingError
    from lerobot.configs import parser
    from lerobot.configs.train import TrainPipelineConfig

    _register_plugins()
    cli_args = parser.filter_path_args(TrainPipelineConfig.__get_path_fields__(), list(args))
    try:
        return draccus.parse(config_class=TrainPipelineConfig, args=cli_args)
    except (DecodingError, SystemExit) as err:
        raise RecipeError(f"draccus could not decode the recipe into TrainPipelineConfig: {err}") from err


def recipe_args(overrides: Sequence[str] = (), config_dir: str | Path | None = None) -> list[str]:
    """Composes, validates and flattens a recipe: the `lerobot-train` arguments of the run."""
    config = compose_recipe(overrides, config_dir)
    validate_recipe(config, overrides)
    return to_cli_args(config)


def load_recipe(overrides: Sequence[str] = (), config_dir: str | Path | None = None):
    """The `TrainPipelineConfig` of a recipe with overrides, before LeRobot's `validate()`.

    Returns:
        (config, args): the decoded config and the `lerobot-train` arguments it came from.
    """
    args = recipe_args(overrides, config_dir)
    return decode_train_config(args), args


def train_recipe(overrides: Sequence[str] = (), config_dir: str | Path | None = None) -> None:
    """Runs LeRobot's own `train()` on a recipe (the same run as the printed `lerobot-train` command)."""
    from lerobot.scripts.lerobot_train import train

    config, args = load_recipe(overrides, config_dir)
    with as_lerobot_train_argv(args):
        train(config)
