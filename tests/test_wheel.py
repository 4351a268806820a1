"""The built wheel works away from the source tree: configs ship inside it, the plugin is discovered.

The wheel is built from a copy of the working tree (`pip wheel --no-build-isolation`: no download) and
installed without dependencies into a fresh virtual environment whose only other path entry is the
site-packages of the environment running the tests (for LeRobot, torch, ...). Its `.pth` files are not
processed there, so an editable install of this project in that environment is not on the path. Every
command runs from an empty directory.
"""

import os
import re
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(args: list, cwd: Path, env: dict) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, (
        f"{args} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    )
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, bin dir, env, elsewhere) of a fresh environment holding the wheel of this tree."""
    root = tmp_path_factory.mktemp("wheel")
    tree = root / "tree"
    tree.mkdir()
    # symlinks=True keeps src/lerobot_fuse/configs a link to configs/, as in the repository.
    shutil.copytree(REPO / "src", tree / "src", symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(REPO / "configs", tree / "configs", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, tree / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "LEROBOT_FUSE_CONFIGS")}
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            root / "dist",
            tree,
        ],
        cwd=root,
        env=env,
    )
    (wheel,) = (root / "dist").glob("lerobot_policy_fuse-*.whl")
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=root, env=env)
    python = venv / "bin" / "python"
    site = Path(
        _run([python, "-c", "import site; print(site.getsitepackages()[0])"], root, env).stdout.strip()
    )
    (site / "outer_site_packages.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run(
        [sys.executable, "-m", "pip", "--python", python, "install", "-q", "--no-deps", "--no-index", wheel],
        cwd=root,
        env=env,
    )
    shutil.rmtree(tree)  # nothing of the source tree is left to fall back on
    elsewhere = root / "elsewhere"
    elsewhere.mkdir()
    env = {**env, "PATH": f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"}
    return python, venv / "bin", env, elsewhere


def test_wheel_ships_configs_and_commands_work_from_any_directory(installed, standard, tmp_path):
    python, bin_dir, env, elsewhere = installed
    where = _run(
        [
            python,
            "-c",
            "import lerobot_fuse, lerobot_fuse.resources as r; print(lerobot_fuse.__file__); "
            "print(r.config_dir()); print(r.config_dir('convert')); "
            "from lerobot_fuse.policy.model_card import TEMPLATE; from importlib.resources import files; "
            "print(files('lerobot_fuse.templates').joinpath(TEMPLATE))",
        ],
        elsewhere,
        env,
    ).stdout.split()
    package_dir = Path(where[0]).parent
    assert package_dir.is_relative_to(bin_dir.parent) and "site-packages" in package_dir.parts, where
    assert Path(where[1]) == package_dir / "configs" and not Path(where[1]).is_symlink()
    assert (Path(where[1]) / "experiment" / "bag.yaml").is_file()
    assert (Path(where[2]) / "widowx.yaml").is_file()
    assert Path(where[3]).is_file() and Path(where[3]).is_relative_to(package_dir)  # the Hub card template

    printed = _run(
        [bin_dir / "lerobot-fuse", "train", "experiment=bag", "--print-command"], elsewhere, env
    ).stdout
    assert printed.startswith("lerobot-train ") and "--policy.type=fuse" in printed

    usage = _run([bin_dir / "lerobot-fuse", "reproduce", "--help"], elsewhere, env).stdout
    assert "--scale" in usage

    # The default mapping (configs/convert/widowx.yaml, shipped in the wheel) drives a real conversion.
    build_dir, _ = standard
    out = tmp_path / "converted"
    convert = [bin_dir / "lerobot-fuse", "convert", "widowx", "--src", build_dir, "--out", out]
    _run([*convert, "--repo-id", "local/wheel", "--max-episodes", "1", "--no-progress"], elsewhere, env)
    assert (out / "meta" / "info.json").is_file() and (out / "meta" / "fuse_language.json").is_file()

    # LeRobot's own discovery of installed `lerobot_policy_*` distributions finds the wheel's plugin.
    train_help = _run([python, "-m", "lerobot.scripts.lerobot_train", "--help"], elsewhere, env).stdout
    choices = re.search(r"policy\.type \{([^}]*)\}", train_help)
    assert choices is not None and "fuse" in choices.group(1).split(","), train_help[-2000:]
