"""lerobot-fuse: FuSe multisensory finetuning as a LeRobot policy plugin.

Importing the package registers the ``fuse`` policy type and the ``fuse_sim`` environment type with
LeRobot, which is what its ``lerobot_policy_fuse`` discovery shim relies on.
"""

__version__ = "0.1.0"

from lerobot_fuse.video_backend import install_quiet_fallback  # noqa: E402

install_quiet_fallback()

from lerobot_fuse import policy  # noqa: E402,F401
from lerobot_fuse.sim import env_config  # noqa: E402,F401
