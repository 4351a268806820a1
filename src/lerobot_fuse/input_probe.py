"""`lerobot-fuse input-probe`: which inputs does a policy use? Swap one between frames, watch the loss.

For a batch of data set frames, the training loss is computed once as recorded and once per input group
with that group's values given to each frame from another frame (a derangement of the batch), with the
same seed for everything random (flow-matching noise and time, instruction sampling). A group the policy
relies on raises the loss when swapped; one it ignores leaves the loss unchanged. The `task` group is
the grounding signal: its gap stays near zero for a policy that does not read the instruction.

Works for any LeRobot policy whose `forward` returns the training loss (FuSe and plain SmolVLA alike).
By default the loss is the action (behaviour-cloning) loss: FuSe's auxiliary losses read the command by
construction, so with them in, a task gap would not say whether the actions depend on it.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
from pathlib import Path

# Input groups and the batch keys each one swaps (matched by prefix).
GROUP_PREFIXES: dict[str, tuple[str, ...]] = {
    "task": ("task",),
    "cameras": ("observation.images.",),
    "state": ("observation.state",),
    "tactile": ("observation.tactile.",),
    "audio": ("observation.audio.",),
}
CAMERA_PREFIX = "observation.images."
STATE_KEY = "observation.state"


# FuSe's forward logs its behaviour-cloning part under this key.
ACTION_LOSS_KEY = "loss_bc"
PROBE_LOSSES = ("action", "total")


def _seed_all(seed: int) -> None:
    import numpy as np
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _private_generators(objects: list) -> list[random.Random]:
    """The `random.Random` instances held as attributes of `objects` (processor steps, modules)."""
    return [value for obj in objects for value in vars(obj).values() if isinstance(value, random.Random)]


def swap_group(batch: dict, prefixes: tuple[str, ...], permutation: list[int]) -> dict:
    """A copy of `batch` whose keys starting with one of `prefixes` are reordered by `permutation`.

    Raises:
        KeyError: When no key of the batch matches (the group is absent, so swapping it means nothing).
    """
    import torch

    swapped = dict(batch)
    matched = [k for k in batch if k.startswith(prefixes)]
    if not matched:
        raise KeyError(f"input probe: no batch key starts with {prefixes}; keys: {sorted(batch)}")
    for key in matched:
        value = batch[key]
        if isinstance(value, torch.Tensor):
            swapped[key] = value[torch.as_tensor(permutation)]
        else:
            swapped[key] = [value[i] for i in permutation]
    return swapped


def parse_state_slice(name: str) -> tuple[int, int] | None:
    """(start, end) of a "state:START:END" group name, None for any other name.

    Raises:
        ValueError: When the name starts with "state:" but is not two integers with 0 <= START < END.
    """
    if not name.startswith("state:"):
        return None
    parts = name.split(":")[1:]
    try:
        start, end = (int(part) for part in parts)
    except ValueError:
        start = end = -1
    if len(parts) != 2 or not 0 <= start < end:
        raise ValueError(f"input probe: expected 'state:START:END' with 0 <= START < END, found {name!r}")
    return start, end


def swap_state_slice(batch: dict, start: int, end: int, permutation: list[int]) -> dict:
    """A copy of `batch` whose state dimensions [start, end) are reordered by `permutation`, the rest kept.

    Swapping a slice tells whether a policy reads some of its state (a probe's target position, say)
    apart from the rest (the gripper's own position).

    Raises:
        KeyError: When the batch has no state.
        ValueError: When the slice runs past the state's last dimension.
    """
    import torch

    if STATE_KEY not in batch:
        raise KeyError(f"input probe: no '{STATE_KEY}' in the batch; keys: {sorted(batch)}")
    state = batch[STATE_KEY]
    if end > state.shape[-1]:
        raise ValueError(
            f"input probe: 'state:{start}:{end}' runs past '{STATE_KEY}', "
            f"which has {state.shape[-1]} dimensions"
        )
    swapped = dict(batch)
    mixed = state.clone()
    mixed[..., start:end] = state[torch.as_tensor(permutation)][..., start:end]
    swapped[STATE_KEY] = mixed
    return swapped


def derangement(n: int, episodes: list[int], seed: int) -> list[int]:
    """A permutation of range(n) sending every frame to a frame of another episode where possible."""
    rng = random.Random(seed)
    order = list(range(n))
    for _ in range(100):
        rng.shuffle(order)
        if all(episodes[i] != episodes[j] for i, j in enumerate(order)):
            return order
    return [(i + 1) % n for i in range(n)]


def parse_episodes(text: str) -> list[int]:
    """Episode indices from "3,7,9", "200:300" (200 to 299) or a mix of both ("0:10,42").

    Raises:
        ValueError: When a part is neither an integer nor "START:END" with 0 <= START < END.
    """
    episodes: list[int] = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        bounds = part.split(":")
        try:
            numbers = [int(b) for b in bounds]
        except ValueError:
            numbers = []
        if len(numbers) == 1 and numbers[0] >= 0:
            episodes.append(numbers[0])
        elif len(numbers) == 2 and 0 <= numbers[0] < numbers[1]:
            episodes.extend(range(numbers[0], numbers[1]))
        else:
            raise ValueError(f"input probe: --episodes: expected 'I' or 'START:END' parts, found {part!r}")
    return episodes


def draw_frames(
    frame_episodes: list[int], num_frames: int, seed: int, episodes: list[int] | None
) -> list[int]:
    """Indices of `num_frames` frames drawn uniformly without replacement, from `episodes` only if given.

    Args:
        frame_episodes: The episode index of every frame of the data set, in frame order.
        num_frames: How many to draw (all of them when fewer are eligible).
        seed: Seed of the draw.
        episodes: The episodes to draw from (all when None), to probe one task's frames, say.

    Raises:
        ValueError: When an episode is not in the data set, or fewer than two are eligible (a swap
            between frames of one episode would say little).
    """
    if episodes is None:
        eligible = list(range(len(frame_episodes)))
    else:
        missing = sorted(set(episodes) - set(frame_episodes))
        if missing:
            raise ValueError(
                f"input probe: episodes {missing[:10]} are not in the data set "
                f"(it has episodes {min(frame_episodes)} to {max(frame_episodes)})"
            )
        wanted = set(episodes)
        eligible = [i for i, episode in enumerate(frame_episodes) if episode in wanted]
        if len(wanted) < 2:
            raise ValueError(f"input probe: expected frames of at least 2 episodes, found {sorted(wanted)}")
    return random.Random(seed).sample(eligible, min(num_frames, len(eligible)))


def probe_inputs(
    policy_path: str | Path,
    dataset_root: str | Path,
    repo_id: str,
    num_frames: int = 64,
    seed: int = 0,
    device: str = "cpu",
    groups: tuple[str, ...] | None = None,
    loss: str = "action",
    episodes: list[int] | None = None,
) -> dict[str, float]:
    """Loss of a checkpoint on data set frames as recorded and with each input group swapped.

    Args:
        policy_path: A LeRobot policy checkpoint (``.../pretrained_model``) or hub id.
        dataset_root: Root of the LeRobotDataset to take frames from (usually the training set).
        repo_id: Its repo id.
        num_frames: Frames in the batch, drawn uniformly without replacement.
        seed: Seed of the frame draw, the derangement and everything random in the loss.
        device: Torch device.
        groups: Input groups to swap (keys of `GROUP_PREFIXES`, "camera:<name>" for one camera, or
            "state:START:END" for the state's dimensions START to END - 1 alone); None: every group
            the batch has and, with several cameras, each camera alone; empty: none (the recorded loss
            alone).
        loss: "action": the behaviour-cloning loss alone (FuSe's ``loss_bc``; a policy without one
            reports its training loss, which for plain SmolVLA is that loss); "total": the training
            loss, auxiliary losses included. FuSe's contrastive and generative losses depend on the
            command by construction, so their share of a "total" task gap says nothing about what the
            actions read.

    Returns:
        {"recorded": loss, "<group>": loss with that group swapped, ...}.
    """
    import torch
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_fuse.policy.loading import load_policy_and_processors
    from lerobot_fuse.sensor_files import load_frame

    if loss not in PROBE_LOSSES:
        raise ValueError(f"loss: expected one of {PROBE_LOSSES}, found {loss!r}")

    # Eval mode: no dropout; the loss path is the one of training.
    policy, preprocessor, _ = load_policy_and_processors(policy_path, device)
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    dataset = LeRobotDataset(
        repo_id, root=dataset_root, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    frame_episodes = [int(e) for e in dataset.hf_dataset["episode_index"]]
    indices = draw_frames(frame_episodes, num_frames, seed, episodes)
    # With the sensor files, if any, and the tactile windows of a policy with observation history.
    window = (tuple(getattr(policy.config, "tactile_keys", ())), getattr(policy.config, "n_obs_steps", 1))
    items = [load_frame(dataset, i, *window) for i in indices]
    raw = torch.utils.data.default_collate(items)
    permutation = derangement(len(indices), [int(i["episode_index"]) for i in items], seed)

    # Private generators (the processor's instruction draw, FuSe's combination draw) advance with every
    # call; each loss starts them from the same state, so the swapped input is the only difference.
    generators = _private_generators([*preprocessor.steps, *policy.modules()])
    states = [generator.getstate() for generator in generators]

    def loss_of(batch: dict) -> float:
        _seed_all(seed)
        for generator, state in zip(generators, states, strict=True):
            generator.setstate(state)
        with torch.no_grad():
            total, info = policy.forward(preprocessor(dict(batch)))
        if loss == "action" and ACTION_LOSS_KEY in info:
            return float(info[ACTION_LOSS_KEY])
        return float(total)

    results = {"recorded": loss_of(raw)}
    names = list(GROUP_PREFIXES) if groups is None else list(groups)
    cameras = [
        k.removeprefix(CAMERA_PREFIX) for k in raw if k.startswith(CAMERA_PREFIX) and "_is_pad" not in k
    ]
    if groups is None and len(cameras) > 1:
        # Which camera the policy leans on (a wrist camera for the final approach, say).
        names += [f"camera:{camera}" for camera in cameras]
    for name in names:
        state_slice = parse_state_slice(name)
        if state_slice is not None:
            results[name] = loss_of(swap_state_slice(raw, *state_slice, permutation))
            continue
        prefixes = (
            (CAMERA_PREFIX + name[len("camera:") :],) if name.startswith("camera:") else GROUP_PREFIXES[name]
        )
        if groups is None and not any(k.startswith(prefixes) for k in raw):
            continue
        results[name] = loss_of(swap_group(raw, prefixes, permutation))
    return results


def _run(args: argparse.Namespace) -> int:
    groups = tuple(g for g in args.groups.split(",") if g) if args.groups else None
    unknown = {g for g in groups or () if g not in GROUP_PREFIXES and not g.startswith(("camera:", "state:"))}
    for group in groups or ():
        try:
            parse_state_slice(group)
        except ValueError as error:
            raise SystemExit(f"--groups: {error}") from None
    if unknown:
        raise SystemExit(f"--groups: expected names from {sorted(GROUP_PREFIXES)}, found {sorted(unknown)}")
    try:
        episodes = parse_episodes(args.episodes) if args.episodes else None
    except ValueError as error:
        raise SystemExit(str(error)) from None
    results = probe_inputs(
        args.policy_path,
        args.dataset_root,
        args.repo_id,
        args.frames,
        args.seed,
        args.device,
        groups,
        args.loss,
        episodes,
    )
    recorded = results["recorded"]
    print(f"{'input swapped':<16}{'loss':>10}{'gap':>10}")
    for name, loss in results.items():
        print(f"{name:<16}{loss:>10.4f}{loss - recorded:>+10.4f}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    logging.info("Probed %s on %d frames of %s", args.policy_path, args.frames, args.dataset_root)
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "input-probe", help="loss with each input swapped between frames: which inputs a policy uses"
    )
    parser.add_argument("--policy-path", required=True, help="policy checkpoint dir or hub id")
    parser.add_argument("--dataset-root", required=True, type=Path)
    parser.add_argument("--repo-id", required=True)
    parser.add_argument("--frames", type=int, default=64, help="frames in the probe batch (default 64)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--groups",
        default="",
        help=f"comma-separated subset of {','.join(GROUP_PREFIXES)}, camera:<name> or state:START:END",
    )
    parser.add_argument(
        "--episodes",
        default="",
        help="draw the frames from these episodes only, e.g. 200:300 or 3,7,9 (default: all)",
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--loss",
        choices=PROBE_LOSSES,
        default="action",
        help="action: the behaviour-cloning loss alone (default); total: with FuSe's auxiliary losses",
    )
    parser.add_argument("--json", default="", help="also write the results to this JSON file")
    parser.set_defaults(func=_run)
