"""Does a SmolVLA policy's action expert receive where the target is? Linear probes on new tabletop scenes.

For scenes with the gripper at random places above the table, this runs the policy's own inference
(`select_action`) and keeps, for the first denoising step, what the expert's last cross-attention layer
returns (mean over the action tokens), and, from the prefix cache, the VLM's last-layer values at the
target's third-person image token and their mean over that camera's tokens. A ridge regression fitted on
the first `--train` scenes then predicts the target's third-person pixel (and its offset from the
gripper's) on the rest. If the VLM's value at the target token holds the position and the expert's
attention output does not, the expert's attention is what loses it (docs/reproduce.md, "Learnability").

A diagnostic for plain SmolVLA checkpoints on `fuse_sim` (it wraps the expert's eager attention of that
instance); it is not run by the test suite.

Usage:
    python examples/smolvla_expert_readout.py CHECKPOINT [--scenes 450] [--train 300] [--black-wrist]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from lerobot_fuse.policy.loading import load_policy_and_processors
from lerobot_fuse.recipes.evaluation import _policy_input
from lerobot_fuse.sim.env import FuseSimEnv
from lerobot_fuse.sim.env_config import FuseSimEnvConfig
from lerobot_fuse.vlm_grounding import _move_open, target_token


def collect(checkpoint: str, scenes: int, black_wrist: bool) -> dict[str, np.ndarray]:
    """Per scene: the expert's attention output, VLM target-token value, VLM mean value, and targets."""
    torch.manual_seed(0)
    policy, preprocessor, postprocessor = load_policy_and_processors(checkpoint)
    expert = policy.model.vlm_with_expert
    attention, forward = expert.eager_attention_forward, expert.forward
    returned, prefix_cache = [], {}

    def keep_attention(mask, batch_size, head_dim, query, key, value):
        out = attention(mask, batch_size, head_dim, query, key, value)
        if query.shape[1] == policy.config.chunk_size:  # the action tokens' call, not the prefix's
            returned.append(out.detach())
        return out

    def keep_cache(*args, **kwargs):
        out = forward(*args, **kwargs)
        if kwargs.get("use_cache") and kwargs["inputs_embeds"][1] is None:  # the prefix prefill
            prefix_cache["cache"] = out[1]
        return out

    expert.eager_attention_forward, expert.forward = keep_attention, keep_cache
    env = FuseSimEnv(task="tabletop", ambiguous_prob=0.0, sensors="vision")
    env_pre, _ = FuseSimEnvConfig(task="tabletop", ambiguous_prob=0.0).get_env_processors()
    camera_size = env.cameras.width
    # Image tokens per camera, as the VLM embeds one camera image (they come first in the prefix).
    tokens = expert.embed_image(torch.zeros(1, 3, camera_size, camera_size)).shape[1]
    grid = round(tokens**0.5)
    rng = np.random.default_rng(0)
    rows: dict[str, list] = {"attention": [], "target_value": [], "mean_value": [], "target": []}
    for scene in range(scenes):
        observation, _ = env.reset(seed=5000 + scene)
        goal = np.array([*rng.uniform((-0.2, -0.22), (0.2, 0.2)), rng.uniform(0.05, 0.2)])
        for _ in range(int(rng.integers(9))):
            observation = _move_open(env, goal - env.position)
        if black_wrist:
            observation["pixels"]["wrist"] = observation["pixels"]["wrist"] * 0
        target = env.target_position()
        pixel = env.cameras.world_to_pixel(target[:2], camera_size, camera_size, float(target[2]))
        returned.clear()
        policy.reset()
        with torch.no_grad():
            policy.select_action(_policy_input(observation, env_pre, preprocessor, env.scene.instruction))
        layers = len(returned) // policy.config.num_steps
        rows["attention"].append(returned[layers - 1][0].mean(0).numpy())
        values = prefix_cache["cache"].layers[-1].values[0]  # (heads, sequence, head_dim)
        token = int(target_token(torch.from_numpy(pixel).clamp(0, camera_size - 1)[None], camera_size, grid))
        rows["target_value"].append(values[:, token].flatten().numpy())
        rows["mean_value"].append(values[:, :tokens].mean(1).flatten().numpy())
        shadow = env.cameras.world_to_pixel(env.position[:2], camera_size, camera_size)
        rows["target"].append(np.concatenate([pixel, pixel - shadow]))
    return {key: np.asarray(value) for key, value in rows.items()}


def ridge_error(features: np.ndarray, targets: np.ndarray, train: int, strength: float = 1e-2) -> float:
    """Mean test-set distance (pixels) of a ridge regression fitted on the first `train` rows."""
    mean, std = features[:train].mean(0), features[:train].std(0) + 1e-6
    design = np.concatenate([(features - mean) / std, np.ones((len(features), 1))], axis=1)
    gram = design[:train].T @ design[:train] + strength * train * np.eye(design.shape[1])
    weights = np.linalg.solve(gram, design[:train].T @ targets[:train])
    return float(np.linalg.norm(design[train:] @ weights - targets[train:], axis=1).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--scenes", type=int, default=450)
    parser.add_argument("--train", type=int, default=300)
    parser.add_argument("--black-wrist", action="store_true", help="for a policy trained without the wrist")
    args = parser.parse_args()
    rows = collect(args.checkpoint, args.scenes, args.black_wrist)
    target = rows["target"]
    print(f"{'read from':34s} {'target pixel':>13s} {'offset from gripper':>20s}")
    pixel_guess = np.linalg.norm(target[args.train :, :2] - target[: args.train, :2].mean(0), axis=1).mean()
    offset_guess = np.linalg.norm(target[args.train :, 2:] - target[: args.train, 2:].mean(0), axis=1).mean()
    print(f"{'(the training mean)':34s} {pixel_guess:10.1f} px {offset_guess:17.1f} px")
    for name, key in (
        ("expert's last cross-attention", "attention"),
        ("VLM value at the target token", "target_value"),
        ("VLM values, camera mean", "mean_value"),
    ):
        pixel = ridge_error(rows[key], target[:, :2], args.train)
        offset = ridge_error(rows[key], target[:, 2:], args.train)
        print(f"{name:34s} {pixel:10.1f} px {offset:17.1f} px")


if __name__ == "__main__":
    main()
