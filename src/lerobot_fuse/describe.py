"""`lerobot-fuse describe`: what a trained FuSe policy says its sensors perceive, on data set frames."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from lerobot.utils.constants import ACTION


def describe_frames(
    policy_path: str | Path,
    dataset_root: str | Path,
    repo_id: str,
    frames: list[int],
    sensors: tuple[str, ...],
    device: str = "cpu",
) -> list[dict]:
    """Describes data set frames with a FuSe checkpoint.

    Args:
        policy_path: A FuSe checkpoint directory or hub id (``.../pretrained_model``).
        dataset_root: Root of a LeRobotDataset in the project's schema.
        repo_id: Its repo id.
        frames: Global frame indices to describe.
        sensors: A non-empty subset of ("visual", "tactile", "audio").
        device: Torch device.

    Returns:
        One record per frame: index, episode, task and the generated description.
    """
    import torch
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_fuse.policy.loading import load_policy_and_processors
    from lerobot_fuse.sensor_files import load_frame

    policy, preprocessor, _ = load_policy_and_processors(policy_path, device)
    # A policy with observation history describes the window ending at each frame.
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    dataset = LeRobotDataset(
        repo_id, root=dataset_root, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    window = (tuple(policy.config.tactile_keys), policy.config.n_obs_steps)
    records = []
    for index in frames:
        if not 0 <= index < len(dataset):
            raise IndexError(f"--frames: index {index} outside the data set's {len(dataset)} frames")
        item = load_frame(dataset, index, *window)  # with the tactile and audio of the sensor-file layout
        # Without an action the preprocessor keeps the instruction as is (no sampling), as when acting.
        observation = {k: v for k, v in item.items() if k.startswith("observation.") or k == "task"}
        observation = {
            k: (v.unsqueeze(0) if isinstance(v, torch.Tensor) else v) for k, v in observation.items()
        }
        observation["task"] = [item["task"]]
        batch = preprocessor(observation)
        batch.pop(ACTION, None)
        text = policy.describe(batch, sensors=sensors)[0]
        records.append(
            {"frame": index, "episode": int(item["episode_index"]), "task": item["task"], "description": text}
        )
    return records


def _run(args: argparse.Namespace) -> int:
    sensors = tuple(s.strip() for s in args.sensors.split(",") if s.strip())
    records = describe_frames(
        args.policy_path, args.dataset_root, args.repo_id, args.frames, sensors, args.device
    )
    for record in records:
        print(
            f"frame {record['frame']} (episode {record['episode']}, task {record['task']!r}): {record['description']}"
        )
    logging.info("Described %d frames with sensors %s", len(records), ",".join(sensors))
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "describe", help="describe what chosen sensors perceive, with a FuSe checkpoint"
    )
    parser.add_argument("--policy-path", required=True, help="FuSe checkpoint dir or hub id")
    parser.add_argument("--dataset-root", required=True, type=Path)
    parser.add_argument("--repo-id", required=True)
    parser.add_argument("--frames", type=int, nargs="+", default=[0], help="global frame indices")
    parser.add_argument("--sensors", default="tactile", help="comma-separated subset of visual,tactile,audio")
    parser.add_argument("--device", default="cpu")
    parser.set_defaults(func=_run)
