"""Where a tabletop policy goes wrong: replays a checkpoint on `lerobot-eval`'s scenes and reads the simulator.

For each episode (seeds `--seed`, `--seed + 1`, ... as `lerobot-eval --seed` uses them) it records where
the gripper first closed (or, if it never closed, its lowest point), which object was nearest there,
how far that object and how far the target were. A policy that picks the wrong object and one that
reaches the right one imprecisely fail the same way in `lerobot-eval`'s success rate; this tells them
apart. The policy's own sampling noise differs from `lerobot-eval`'s, so its success rate differs by
run noise.

With `--replan` the policy draws a new action chunk at every step, and each step's xy move is compared
with the ideal one, clip(target - gripper, 5 cm), while the gripper is open: the median error with the
target inside and outside the wrist camera's view shows whether the policy loses its way where only the
third-person camera sees the target.

Usage:
    python examples/tabletop_failure_modes.py CHECKPOINT [--episodes 50] [--seed 1000] [--replan] [--json OUT]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from lerobot_fuse.policy.loading import load_policy_and_processors
from lerobot_fuse.recipes.evaluation import _policy_input
from lerobot_fuse.sim.env import MAX_TRANSLATION, FuseSimEnv
from lerobot_fuse.sim.env_config import FuseSimEnvConfig


def replay(checkpoint: str, episodes: int, seed: int, replan: bool = False) -> list[dict]:
    """One record per episode: success, whether it closed, nearest object and target distance there, and
    (with `replan`) the per-step move errors in metres with the target in and out of the wrist view."""
    policy, preprocessor, postprocessor = load_policy_and_processors(checkpoint)
    env = FuseSimEnv(task="tabletop", ambiguous_prob=0.0, sensors="vision")
    env_preprocessor, env_postprocessor = FuseSimEnvConfig(
        task="tabletop", ambiguous_prob=0.0
    ).get_env_processors()
    records = []
    for episode in range(episodes):
        observation, info = env.reset(seed=seed + episode)
        policy.reset()
        scene = env.scene
        objects = np.array([placed.position[:2] for placed in scene.objects])
        closed_at, lowest, done = None, (np.inf, None), False
        move_errors = {"in_view": [], "out_of_view": []}
        while not done:
            if replan:
                policy.reset()
            batch = _policy_input(observation, env_preprocessor, preprocessor, scene.instruction)
            with torch.no_grad():
                action = env_postprocessor({"action": postprocessor(policy.select_action(batch))})["action"]
            action = action[0].numpy().astype(np.float32)
            if replan and env.opening > 0.5 and env.held is None:
                target = objects[scene.target_index]
                ideal = np.clip(target - env.position[:2], -MAX_TRANSLATION, MAX_TRANSLATION)
                pixel = env.cameras.wrist_pixel(target, env.position, float(env.rpy[2]))
                in_view = bool(
                    np.all((pixel >= 0) & (pixel < observation["pixels"]["wrist"].shape[:2][::-1]))
                )
                error = float(np.linalg.norm(action[:2] - ideal))
                move_errors["in_view" if in_view else "out_of_view"].append(error)
            observation, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            if env.position[2] < lowest[0]:
                lowest = (float(env.position[2]), env.position[:2].copy())
            if closed_at is None and action[6] < 0.5:
                closed_at = env.position.copy()
        where = closed_at[:2] if closed_at is not None else lowest[1]
        distances = np.linalg.norm(objects - where, axis=1)
        records.append(
            {
                "seed": seed + episode,
                "success": bool(info["is_success"]),
                "closed": closed_at is not None,
                "nearest_is_target": int(distances.argmin()) == scene.target_index,
                "target_distance": float(distances[scene.target_index]),
                # Tells a grasp at the wrong object (small) from a close far from every object (large).
                "nearest_distance": float(distances.min()),
                **({"move_errors": move_errors} if replan else {}),
            }
        )
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="a policy checkpoint directory (.../pretrained_model)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--replan", action="store_true", help="new chunk every step; report move errors")
    parser.add_argument("--json", default=None, help="write the per-episode records here")
    args = parser.parse_args()
    records = replay(args.checkpoint, args.episodes, args.seed, args.replan)
    failures = [r for r in records if not r["success"]]
    print(f"success {len(records) - len(failures)} / {len(records)}")
    if failures:
        print(
            f"failures: {sum(r['closed'] for r in failures)} closed the gripper, nearest object was the "
            f"target in {sum(r['nearest_is_target'] for r in failures)}, target distance median "
            f"{np.median([r['target_distance'] for r in failures]):.3f} m"
        )
        elsewhere = [r for r in failures if r["closed"] and not r["nearest_is_target"]]
        if elsewhere:
            print(
                f"{len(elsewhere)} closed nearer another object than the target, at a median "
                f"{np.median([r['nearest_distance'] for r in elsewhere]):.3f} m from it"
            )
    if args.replan:
        for view in ("in_view", "out_of_view"):
            errors = [e for r in records for e in r["move_errors"][view]]
            if errors:
                print(
                    f"move error, target {view.replace('_', ' ')}: median {100 * np.median(errors):.1f} cm "
                    f"over {len(errors)} steps"
                )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(records, f, indent=1)


if __name__ == "__main__":
    main()
