"""Resumable conversion: commit points recorded in `meta/fuse_convert.json`, rollback to the last one.

LeRobot's writer keeps a parquet writer open across episodes and buffers episode metadata, so a run
killed mid-way leaves files without footers and counters that disagree. The converter therefore works
in segments: it adds a few episodes, calls `finalize()` (every file closed, every counter written) and
then *commits*: it copies the small metadata files that later segments rewrite (info.json, stats.json,
tasks.parquet, the language table) into a snapshot folder, lists every file of the data set with its
size, and atomically replaces the state file. Later segments are opened with `LeRobotDataset.resume`,
which starts new data, video and episode-metadata files rather than appending to committed ones.

On a rerun the data set is rolled back to the last commit: the snapshot is restored, every file that
the commit does not list is deleted, and each listed file must still have its committed size. What is
left is exactly the committed data set, and the converter resumes after its last source episode.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

STATE_PATH = "meta/fuse_convert.json"
SNAPSHOT_DIR = "meta/fuse_convert"
SNAPSHOT_FILES = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/fuse_language.json")
FORMAT = "fuse-convert/1"


class ResumeError(RuntimeError):
    """An output directory that cannot be resumed (foreign content, options changed, files altered)."""


def read_state(root: Path) -> dict | None:
    path = root / STATE_PATH
    if not path.is_file():
        return None
    state = json.loads(path.read_text())
    if state.get("format") != FORMAT:
        raise ResumeError(f"{path}: 'format' must be {FORMAT!r}, found {state.get('format')!r}")
    return state


def write_state(root: Path, state: dict) -> None:
    """Writes the state file atomically (temporary file, fsync, rename)."""
    path = root / STATE_PATH
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    with open(tmp, "w") as f:
        json.dump(state, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _is_own(rel: str) -> bool:
    return rel == STATE_PATH or rel.startswith(SNAPSHOT_DIR + "/")


def dataset_files(root: Path) -> dict[str, int]:
    """Every file of the data set (not the converter's own) with its size."""
    files = {}
    for path in root.rglob("*"):
        if path.is_file():
            rel = path.relative_to(root).as_posix()
            if not _is_own(rel):
                files[rel] = path.stat().st_size
    return files


def commit(root: Path, state: dict) -> None:
    """Records the current (finalized) data set as the point to resume from."""
    number = (state.get("commit") or {}).get("number", 0) + 1
    snapshot = f"{SNAPSHOT_DIR}/snap-{number:06d}"
    (root / snapshot).mkdir(parents=True, exist_ok=True)
    saved = []
    for rel in SNAPSHOT_FILES:
        if (root / rel).is_file():
            shutil.copy2(root / rel, root / snapshot / Path(rel).name)
            saved.append(rel)
    state["commit"] = {
        "number": number,
        "snapshot": snapshot,
        "snapshot_files": saved,
        "files": dataset_files(root),
    }
    write_state(root, state)
    for old in (root / SNAPSHOT_DIR).iterdir():
        if old.name != Path(snapshot).name:
            shutil.rmtree(old, ignore_errors=True)


def rollback(root: Path, state: dict) -> bool:
    """Brings `root` back to its last commit.

    Returns:
        True when a commit was restored; False when there was none (the caller starts afresh, the
        directory having been removed).

    Raises:
        ResumeError: A committed file is missing or has changed size.
    """
    last = state.get("commit")
    if not last:
        shutil.rmtree(root)
        return False
    snapshot = root / last["snapshot"]
    for rel in last["snapshot_files"]:
        source = snapshot / Path(rel).name
        if not source.is_file():
            raise ResumeError(f"{root}: snapshot file {source} of commit {last['number']} is missing")
        shutil.copy2(source, root / rel)
    for rel in list(dataset_files(root)):
        if rel not in last["files"]:
            (root / rel).unlink()
    for path in sorted(root.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()
    found = dataset_files(root)
    for rel, size in last["files"].items():
        if found.get(rel) != size:
            raise ResumeError(
                f"{root}/{rel}: committed with {size} bytes, found {found.get(rel, 'no file')}; the data set "
                "was changed outside the converter, convert again with --overwrite"
            )
    return True
