"""Stage names of `lerobot-fuse reproduce` (see `lerobot_fuse.recipes.reproduce`)."""

# Every experiment of the paper in fuse_sim, on a backbone pretrained by the run itself.
FULL_STAGES: tuple[str, ...] = (
    "record_vision",
    "pretrain",
    "dagger",
    "record_multisensory",
    "train",
    "evaluate",
    "two_stage",
    "describe",
)
# FuSe against vision-only on the bag alone, the claim sight cannot reach (docs/reproduce.md B67-B71).
BAG_STAGES: tuple[str, ...] = ("record_bag", "train_bag", "evaluate_bag", "describe_bag")

STAGE_NAMES: tuple[str, ...] = (*FULL_STAGES, *BAG_STAGES, "report")
