"""Loading a FuSe checkpoint with the processors saved beside it (local directory or Hub id)."""

from __future__ import annotations

from pathlib import Path


def load_policy_and_processors(pretrained: str | Path, device: str = "cpu"):
    """A FuSe policy in eval mode on `device`, with its saved preprocessor and postprocessor.

    The processors come from the checkpoint (`make_pre_post_processors(pretrained_path=...)`), so they
    hold the training data set's statistics and language table; the preprocessor's device step is set
    to `device`.

    Args:
        pretrained: A checkpoint directory (``.../pretrained_model``) or a Hub model id.
        device: Where the policy runs and the preprocessor puts the batch.

    Returns:
        (policy, preprocessor, postprocessor).
    """
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_fuse.policy.modeling_fuse import FusePolicy

    policy = FusePolicy.from_pretrained(pretrained)
    policy.to(device)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        policy.config,
        pretrained_path=str(pretrained),
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, preprocessor, postprocessor
