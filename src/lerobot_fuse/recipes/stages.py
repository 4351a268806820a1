"""Stage names of `lerobot-fuse reproduce` (see `lerobot_fuse.recipes.reproduce`)."""

STAGE_NAMES: tuple[str, ...] = (
    "record_vision",
    "pretrain",
    "dagger",
    "record_multisensory",
    "train",
    "evaluate",
    "two_stage",
    "describe",
    "report",
)
