"""Discovery shim: LeRobot imports installed distributions named ``lerobot_policy_*`` by that exact name."""

import lerobot_fuse  # noqa: F401  (registers the ``fuse`` policy and the ``fuse_sim`` environment)
