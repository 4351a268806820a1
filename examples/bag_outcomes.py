"""How a bag policy ends its episodes: replays a checkpoint on `lerobot-eval`'s bag scenes.

`lerobot-eval`'s success rate does not tell a policy that lifts the wrong object from one that keeps
squeezing pockets and never commits. For each episode (seeds `--seed`, `--seed + 1`, ... as
`lerobot-eval --seed` uses them) this records whether it succeeded, lifted another object (the episode
ends there), touched the target, ran out of time, and how often the gripper closed. "Right when lifting"
(successes over successes plus wrong lifts) near one in three means the lift does not depend on what the
fingers feel; near 1, the policy lifts only the named object. "Success by pocket" splits the episodes by
the target's place in the in-order search (0: the leftmost pocket, which the in-order expert squeezes
first): a policy that lifts whatever it touches first succeeds only at 0, one that cannot move on after a
wrong pocket falls off after it. "Empty closes" are closes that felt nothing until the gripper opened again:
the fingers shut beside a pocket, not on it, so they count misses of aim rather than of choice. The
policy's own sampling noise differs from `lerobot-eval`'s, so its success rate differs by run noise.

Usage:
    python examples/bag_outcomes.py CHECKPOINT [--episodes 20] [--seed 1000] [--sensors all|vision]
        [--episode-length N] [--n-action-steps N] [--privileged-match] [--privileged-identity] [--json OUT]

`--n-action-steps` replays as `lerobot-eval --policy.n_action_steps` evaluates (1: a new chunk every step).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from lerobot_fuse.sim.env import FuseSimEnv
from lerobot_fuse.sim.recorder import PolicyActor


def target_pocket(scene) -> int:
    """The target's place in the in-order search: 0 for the leftmost pocket (smallest x), 1 the next, ..."""
    slots = scene.bag_slots()
    target = np.argmin(np.linalg.norm(slots - scene.objects[scene.target_index].position[:2], axis=1))
    order = np.argsort(slots[:, 0], kind="stable")
    return int(np.flatnonzero(order == target)[0])


def count_closes(opened: list[bool], touching: list[bool]) -> tuple[int, int]:
    """Closes commanded, and how many of them felt nothing before the gripper was commanded open again.

    Args:
        opened: Per step, whether the policy commanded the gripper open.
        touching: Per step, whether an object was between the fingers after that step.

    Returns:
        (closes, empty closes); a close still held when the episode ends counts as well.
    """
    closes = empty = 0
    was_open, felt = True, False
    for is_open, touch in zip(opened, touching, strict=True):
        if was_open and not is_open:
            closes, felt = closes + 1, False
        if not is_open:
            felt = felt or touch
        elif not was_open and not felt:
            empty += 1
        was_open = is_open
    if not was_open and not felt:
        empty += 1
    return closes, empty


def replay(
    checkpoint: str,
    episodes: int,
    seed: int,
    sensors: str = "all",
    episode_length: int | None = None,
    privileged_match: bool = False,
    privileged_identity: bool = False,
    n_action_steps: int | None = None,
) -> list[dict]:
    """One record per episode: success, wrong object lifted, target touched, timed out, closes (and empty ones).

    `privileged_match` gives the policy the simulator's probe (for a policy trained on data recorded
    with `sim record --privileged-match`); `privileged_identity` the target's one-hot (`--privileged-identity`).
    """
    options = {
        "sensors": sensors,
        "privileged_match": privileged_match,
        "privileged_identity": privileged_identity,
    }
    actor = PolicyActor(checkpoint, "bag", n_action_steps, env_options=options)
    env = FuseSimEnv(task="bag", **options, episode_length=episode_length)
    records = []
    for episode in range(episodes):
        observation, info = env.reset(seed=seed + episode)
        pocket = target_pocket(env.scene)
        actor.reset()
        opened, touching, terminated, truncated = [], [], False, False
        while not (terminated or truncated):
            action = actor.act(observation, env.scene.instruction)
            opened.append(bool(action[6] >= 0.5))
            observation, _, terminated, truncated, info = env.step(action)
            touching.append(env.contact_object is not None or env.held is not None)
        closes, empty_closes = count_closes(opened, touching)
        success, wrong_lift = bool(info["is_success"]), bool(info["is_wrong_target"])
        records.append(
            {
                "seed": seed + episode,
                "target_pocket": pocket,
                "success": success,
                "wrong_lift": wrong_lift,
                "touched_target": bool(info["touched_target"]),
                # An outcome decided near the limit is followed by the time limit: it is not a timeout.
                "timed_out": bool(truncated) and not (success or wrong_lift),
                "closes": closes,
                "empty_closes": empty_closes,
                "steps": len(opened),
            }
        )
    return records


def summarise(records: list[dict]) -> dict:
    """Counts over the episodes, how often a lift was of the named object, and success by target pocket."""
    successes = sum(r["success"] for r in records)
    wrong = sum(r["wrong_lift"] for r in records)
    pockets = [r["target_pocket"] for r in records if "target_pocket" in r]
    by_pocket = [
        [sum(r["success"] for r in records if r.get("target_pocket") == k), pockets.count(k)]
        for k in range(max(pockets) + 1 if pockets else 0)
    ]
    return {
        "episodes": len(records),
        "successes": successes,
        "wrong_lifts": wrong,
        "touched_target": sum(r["touched_target"] for r in records),
        "timed_out": sum(r["timed_out"] for r in records),
        "closes_per_episode": float(np.mean([r["closes"] for r in records])) if records else 0.0,
        # Of all closes, the share that felt nothing (aim missed the pocket); None without closes.
        "empty_close_share": (
            sum(r.get("empty_closes", 0) for r in records) / sum(r["closes"] for r in records)
            if sum(r["closes"] for r in records)
            else None
        ),
        "right_when_lifting": successes / (successes + wrong) if successes + wrong else None,
        # [successes, episodes] for the target in the first, second, ... pocket of the in-order search.
        "success_by_pocket": by_pocket,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="a policy checkpoint directory (.../pretrained_model)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--sensors", choices=("all", "vision"), default="all")
    parser.add_argument("--episode-length", type=int, default=None, help="default: the task's 70 steps")
    parser.add_argument(
        "--n-action-steps", type=int, default=None, help="actions per drawn chunk (default: the checkpoint's)"
    )
    parser.add_argument("--privileged-match", action="store_true", help="the simulator's touch-match probe")
    parser.add_argument(
        "--privileged-identity", action="store_true", help="the simulator's target one-hot probe"
    )
    parser.add_argument("--json", default=None, help="also write the records and the summary here")
    args = parser.parse_args(argv)
    records = replay(
        args.checkpoint,
        args.episodes,
        args.seed,
        args.sensors,
        args.episode_length,
        args.privileged_match,
        args.privileged_identity,
        args.n_action_steps,
    )
    summary = summarise(records)
    print(json.dumps(summary))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"summary": summary, "records": records}, handle, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
