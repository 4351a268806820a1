"""Loading a policy checkpoint with the processors saved beside it (local directory or Hub id)."""

from __future__ import annotations

from pathlib import Path


def load_policy_and_processors(pretrained: str | Path, device: str = "cpu"):
    """A policy (FuSe, or any LeRobot type) in eval mode on `device`, with its saved processors.

    The processors come from the checkpoint (`make_pre_post_processors(pretrained_path=...)`), so they
    hold the training data set's statistics and language table; the preprocessor's device step is set
    to `device`.

    Args:
        pretrained: A checkpoint directory (``.../pretrained_model``) or a Hub model id.
        device: Where the policy runs and the preprocessor puts the batch.

    Returns:
        (policy, preprocessor, postprocessor).
    """
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_fuse.policy  # noqa: F401  (registers `fuse` with LeRobot)

    policy = get_policy_class(PreTrainedConfig.from_pretrained(pretrained).type).from_pretrained(pretrained)
    policy.to(device)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        policy.config,
        pretrained_path=str(pretrained),
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, preprocessor, postprocessor
