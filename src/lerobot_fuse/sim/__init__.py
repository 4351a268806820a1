"""`fuse_sim`: a fast multisensory tabletop simulator (cameras, touch, sound) for FuSe.

Importing this package registers the gymnasium id `GYM_ID`; `lerobot_fuse.sim.env_config` registers
the LeRobot environment type `fuse_sim` (imported by `lerobot_fuse` itself).
"""

from gymnasium.envs.registration import register, registry

from lerobot_fuse.sim.env import FuseSimEnv
from lerobot_fuse.sim.tasks import TASKS

GYM_ID = "lerobot_fuse_sim/FuseSim-v0"

if GYM_ID not in registry:
    register(id=GYM_ID, entry_point="lerobot_fuse.sim.env:FuseSimEnv", disable_env_checker=True)

__all__ = ["GYM_ID", "TASKS", "FuseSimEnv"]
