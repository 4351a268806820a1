"""Where the package's Hydra configs (recipes and the converter's mapping) are found, installed or not.

The top-level `configs/` folder of the repository is the one source users read and edit. It is the
Python package `lerobot_fuse.configs`: `src/lerobot_fuse/configs` is a symbolic link to it, so a source
checkout (editable install or ``PYTHONPATH=src``) imports it in place, and setuptools follows the link
when it builds a wheel, which therefore carries real copies of the YAML files (package data). Hydra
reads them through its ``pkg://`` search path (`initialize_config_module`), which needs no path on disk
and works the same from a checkout and from site-packages; nothing here looks outside the package.
"""

from __future__ import annotations

import contextlib
from importlib import resources
from pathlib import Path

CONFIG_PACKAGE = "lerobot_fuse.configs"


def config_dir(group: str = "") -> Path:
    """The folder of the shipped configs (`group`: a sub-folder such as ``"convert"``).

    Raises:
        FileNotFoundError: The package was installed without its configs (a broken build).
    """
    package = f"{CONFIG_PACKAGE}.{group}" if group else CONFIG_PACKAGE
    try:
        path = Path(str(resources.files(package)))
    except ModuleNotFoundError as err:
        raise FileNotFoundError(
            f"'{package}': expected the configs shipped with lerobot_policy_fuse, found no such package "
            f"(reinstall the package; in a checkout src/lerobot_fuse/configs links to configs/)"
        ) from err
    return path


@contextlib.contextmanager
def hydra_context(config_dir: str | Path | None = None, group: str = "", version_base: str | None = "1.3"):
    """Initialises Hydra's compose API on the shipped configs, or on a user's folder.

    Args:
        config_dir: A folder of the user's configs (searched as ``file://``); None: the shipped
            package `lerobot_fuse.configs[.group]` (searched as ``pkg://``).
        group: Sub-package of the shipped configs (``"convert"``); ignored with `config_dir`.
        version_base: Hydra's version base.
    """
    from hydra import initialize_config_dir, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    if config_dir is None:
        module = f"{CONFIG_PACKAGE}.{group}" if group else CONFIG_PACKAGE
        context = initialize_config_module(config_module=module, version_base=version_base)
    else:
        context = initialize_config_dir(config_dir=str(Path(config_dir).resolve()), version_base=version_base)
    try:
        with context:
            yield
    finally:
        GlobalHydra.instance().clear()


CPU_PRESET = "model_size/tiny.yaml"
# Set by the simulator's recordings, not by the model size: a data set's own rate wins
# (`FuseConfig.set_dataset_feature_metadata`), so the package's CPU flags leave it out.
DATASET_SET_KEYS = ("audio_sample_rate",)


def cpu_preset() -> dict:
    """The CPU-sized FuSe encoders and heads: `configs/model_size/tiny.yaml`, the one definition.

    Returns:
        ``{policy field: value}`` (lists as tuples), without the keys a data set sets itself
        (`DATASET_SET_KEYS`).
    """
    import yaml

    values = yaml.safe_load((config_dir() / CPU_PRESET).read_text())
    return {
        key: tuple(value) if isinstance(value, list) else value
        for key, value in values.items()
        if key not in DATASET_SET_KEYS
    }
