"""The ``fuse`` policy: config, model and processors (importing this registers them with LeRobot)."""

from lerobot_fuse.policy.configuration_fuse import FuseConfig
from lerobot_fuse.policy.processor_fuse import make_fuse_pre_post_processors

__all__ = ["FuseConfig", "FusePolicy", "make_fuse_pre_post_processors"]


def __getattr__(name: str):
    # The model pulls in the backbone and encoders; import it only when asked for.
    if name == "FusePolicy":
        from lerobot_fuse.policy.modeling_fuse import FusePolicy

        return FusePolicy
    raise AttributeError(name)
