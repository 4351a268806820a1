"""Does a tabletop policy search by touch? Replays a checkpoint on ambiguous scenes and reads the simulator.

For each episode (seeds `--seed`, `--seed + 1`, ... as `lerobot-eval --seed` uses them, every scene with a
same-colour twin of another material, `--instruction` as `lerobot-eval --env.instruction`) it records the
objects the fingers squeezed, in order, and sorts the episode (`OUTCOMES`) by what the by-touch expert
(`sim record --tabletop-search by_touch`) would call it: the target felt first and lifted, the twin felt,
let go and the target lifted after it (a search), another object lifted, the twin felt and nothing lifted,
or nothing lifted without the twin ever felt. It also says how often the first object felt is the leftmost candidate, the one the
expert feels first. The policy draws a new action chunk every step (`lerobot-eval
--policy.n_action_steps=1`, observation history kept); its sampling noise differs from `lerobot-eval`'s.

Usage:
    python examples/tabletop_touch_search.py CHECKPOINT [--episodes 100] [--seed 1000]
        [--instruction visual,tactile] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

from lerobot_fuse.sim.env import FuseSimEnv
from lerobot_fuse.sim.expert import touch_search_candidates
from lerobot_fuse.sim.recorder import PolicyActor
from lerobot_fuse.vocabulary import COMMAND_INDEX

VISUAL_TACTILE = COMMAND_INDEX[frozenset({"visual", "tactile"})]

OUTCOMES = (
    "target first",
    "searched: twin, then target",
    "another object lifted",
    "twin felt, nothing lifted",
    "twin never felt, nothing lifted",
)


def outcome(squeezed: list[int], success: bool, wrong_lift: bool, target: int, twin: int) -> str:
    """The episode's kind from the objects squeezed (in order), its success and whether it lifted another."""
    if success:
        return "target first" if squeezed[:1] == [target] else "searched: twin, then target"
    if wrong_lift:
        return "another object lifted"
    return "twin felt, nothing lifted" if twin in squeezed else "twin never felt, nothing lifted"


def replay(checkpoint: str, episodes: int, seed: int, instruction: str) -> list[dict]:
    """One record per episode: seed, success, the objects squeezed, target, twin, the leftmost and its kind."""
    actor = PolicyActor(checkpoint, "tabletop", n_action_steps=1)
    env = FuseSimEnv(task="tabletop", ambiguous_prob=1.0, instruction=instruction, sensors="all")
    records = []
    for episode in range(episodes):
        observation, info = env.reset(seed=seed + episode)
        actor.reset()
        scene = env.scene
        target = scene.target_index
        look_alikes = [
            i
            for i, placed in enumerate(scene.objects)
            if i != target and placed.spec.color == scene.objects[target].spec.color
        ]
        twin = look_alikes[0]
        # The expert's order under the visual+tactile command, whatever command the policy is given.
        leftmost = touch_search_candidates(scene, command_index=VISUAL_TACTILE)[0]
        squeezed, done = [], False
        while not done:
            observation, _, terminated, truncated, info = env.step(actor.act(observation, scene.instruction))
            done = terminated or truncated
            touching = env.held if env.held is not None else env.contact_object
            if touching is not None and (not squeezed or squeezed[-1] != touching):
                squeezed.append(int(touching))
        success = bool(info["is_success"])
        records.append(
            {
                "seed": seed + episode,
                "success": success,
                "squeezed": squeezed,
                "target": target,
                "twin": twin,
                "leftmost": leftmost,
                "outcome": outcome(squeezed, success, bool(info["is_wrong_target"]), target, twin),
            }
        )
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="a policy checkpoint directory (.../pretrained_model)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument(
        "--instruction", default="visual,tactile", help="the modal command (default visual,tactile)"
    )
    parser.add_argument("--json", default=None, help="write the per-episode records here")
    args = parser.parse_args()
    records = replay(args.checkpoint, args.episodes, args.seed, args.instruction)
    counts = Counter(r["outcome"] for r in records)
    print(f"success {sum(r['success'] for r in records)} / {len(records)}")
    for name in OUTCOMES:
        print(f"  {name}: {counts.get(name, 0)}")
    felt = [r for r in records if r["squeezed"]]
    print(
        f"first object felt is the leftmost look-alike in {sum(r['squeezed'][0] == r['leftmost'] for r in felt)}"
        f" of {len(felt)} episodes that felt one; the twin was leftmost in "
        f"{sum(r['leftmost'] == r['twin'] for r in records)} of {len(records)}"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(records, f, indent=1)


if __name__ == "__main__":
    main()
