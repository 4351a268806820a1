"""Describe a grasped object: the expert grasps, the FuSe policy says what it feels and hears.

A scripted expert runs a fuse_sim tabletop episode until the gripper holds the target; the policy's
`describe` then generates a description from each sensor combination, printed beside the templated
command it was trained to produce:

    python examples/describe_grasp.py --policy outputs/train/fuse/checkpoints/last/pretrained_model
"""

from __future__ import annotations

import argparse
import sys

SENSORS = ("tactile", "audio", "tactile,audio", "visual,tactile,audio")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="a FuSe pretrained_model folder")
    parser.add_argument("--task", default="tabletop", choices=("tabletop", "bag"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from lerobot_fuse.policy.loading import load_policy_and_processors
    from lerobot_fuse.recipes.evaluation import _policy_input
    from lerobot_fuse.sim.env import FuseSimEnv
    from lerobot_fuse.sim.env_config import FuseSimEnvConfig
    from lerobot_fuse.sim.expert import ScriptedExpert
    from lerobot_fuse.vocabulary import COMMAND_INDEX

    policy, preprocessor, _ = load_policy_and_processors(args.policy)
    env = FuseSimEnv(task=args.task)
    env_preprocessor, _ = FuseSimEnvConfig(task=args.task).get_env_processors()
    expert = ScriptedExpert(seed=args.seed)
    observation, _ = env.reset(seed=args.seed)
    expert.reset(env, seed=args.seed)
    done = False
    while not done and env.held is None:
        observation, _, terminated, truncated, _ = env.step(expert.act(observation))
        done = terminated or truncated
    print(f"scene: {env.task} (holding: {env.held is not None}, step {env.steps})")
    batch = _policy_input(observation, env_preprocessor, preprocessor, "")
    for sensors in SENSORS:
        target = env.scene.commands[COMMAND_INDEX[frozenset(sensors.split(","))]] or "(no such command)"
        text = policy.describe(batch, sensors=tuple(sensors.split(",")))[0]
        print(f"{sensors:>22}: {text!r}  (trained target: {target!r})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
