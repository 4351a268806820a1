"""The data set `lerobot-train` trains on, for FuSe's processor steps rebuilt from a checkpoint.

`lerobot-train --policy.path=CKPT` (finetuning a FuSe checkpoint on another data set, as a DAgger round
does) rebuilds the preprocessor from CKPT's saved steps. LeRobot overrides the normaliser's statistics
with the new data set's, but it has no override for FuSe's steps, which would go on reading the sensor
files and the language table of the data set CKPT was trained on (a missing file, or another task's
instructions). LeRobot's `make_policy` hands the training data set's metadata to the policy just before
`make_pre_post_processors` loads the steps, so `FusePolicy` records its root here and the steps built
from a checkpoint take it. A policy built without a data set (`lerobot-eval`, acting) clears it, so a
later evaluation in the same process never sees an earlier training's data set.
"""

from __future__ import annotations

from pathlib import Path

_root: str | None = None


def set_training_dataset_root(root: str | Path | None) -> None:
    """Records the root of the data set the policy being built trains on (None: none)."""
    global _root
    _root = None if root is None else str(root)


def training_dataset_root() -> str | None:
    """The root recorded by the last `FusePolicy` built, or None when it was built without a data set."""
    return _root
