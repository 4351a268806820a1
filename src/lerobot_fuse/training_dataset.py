"""The data set `lerobot-train` trains on, for FuSe's processor steps rebuilt from a checkpoint.

`lerobot-train --policy.path=CKPT` (finetuning a FuSe checkpoint on another data set, as a DAgger round
does) rebuilds the preprocessor from CKPT's saved steps. LeRobot overrides the normaliser's statistics
with the new data set's, but it has no override for FuSe's steps, which would go on reading the sensor
files and the language table of the data set CKPT was trained on (a missing file, or another task's
instructions). LeRobot's `make_policy` hands the training data set's metadata to the policy just before
`make_pre_post_processors` loads the steps, so `FusePolicy`, when built from a checkpoint with a data set,
records its root here, and the next sensor-file step and the next language step built take it, once
each. The language step also takes whether the policy being trained reads the modal commands when acting
(`match_source='generative'`, which the run may have switched on over a checkpoint that had it off).
Any other `FusePolicy` (a fresh one, or one for `lerobot-eval` or acting) and FuSe's own processor
factory clear it, so later steps in the same process never see an earlier run's data set.
"""

from __future__ import annotations

from pathlib import Path

CONSUMERS = ("sensor_files", "language")
_root: str | None = None
_commands_at_inference: bool | None = None
_pending: set[str] = set()


def set_training_dataset_root(root: str | Path | None, commands_at_inference: bool | None = None) -> None:
    """Records the root of the data set the policy being built trains on (None: none).

    Args:
        root: The training data set's root; None clears what was recorded.
        commands_at_inference: Whether that policy reads the modal commands when acting (None: unknown).
    """
    global _root, _commands_at_inference
    _root = None if root is None else str(root)
    _commands_at_inference = None if root is None else commands_at_inference
    _pending.clear()
    if _root is not None:
        _pending.update(CONSUMERS)


def take_training_dataset_root(consumer: str) -> str | None:
    """The recorded root for `consumer` (one of `CONSUMERS`), once; None when none is pending for it."""
    if consumer not in CONSUMERS:
        raise ValueError(
            f"take_training_dataset_root: consumer must be one of {CONSUMERS}, found {consumer!r}"
        )
    if consumer not in _pending:
        return None
    _pending.discard(consumer)
    return _root


def training_commands_at_inference() -> bool | None:
    """The recorded `commands_at_inference` while the language step has yet to take the root, else None."""
    return _commands_at_inference if "language" in _pending else None


def training_dataset_root() -> str | None:
    """The recorded root while a step has yet to take it, else None."""
    return _root if _pending else None
