"""Benchmark of fuse_sim: environment steps/s and recording frames/s, single process, one core.

Every rate is printed with its ratio to a baseline measured in the same process. For env steps the
baseline is the bare kinematic step (arm, gripper, contact, buttons, scoring; no camera, tactile or
audio rendering); for recording it is generating the same kind of expert episodes without writing them.

Usage:
    .venv/bin/python benchmarks/bench_sim.py [--tasks tabletop bag] [--steps 3000] [--record-episodes 10]
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_fuse.sim.env import FuseSimEnv  # noqa: E402
from lerobot_fuse.sim.expert import ScriptedExpert  # noqa: E402


def _actions(env: FuseSimEnv, count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, (count, 7)).astype(np.float32)
    actions[:, 2] -= 0.02  # drift down so that contacts and presses happen
    return actions


def kinematics_rate(task: str, steps: int) -> float:
    """Steps/s of the bare kinematic step (no sensor rendering): the baseline."""
    env = FuseSimEnv(task=task, sensors="vision")
    env.reset(seed=0)
    actions = _actions(env, steps)
    start = time.perf_counter()
    for i, action in enumerate(actions):
        previous_gap = env.opening * 0.08
        env._move(action)
        env._update_contact(previous_gap)
        env._update_buttons()
        env._update_outcome()
        if i % 40 == 39:
            env.reset(seed=i)
    return steps / (time.perf_counter() - start)


def step_rate(task: str, steps: int, sensors: str) -> float:
    """Steps/s of `env.step` with the given sensors rendered (resets included)."""
    env = FuseSimEnv(task=task, sensors=sensors)
    env.reset(seed=0)
    actions = _actions(env, steps)
    start = time.perf_counter()
    for i, action in enumerate(actions):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset(seed=i)
    return steps / (time.perf_counter() - start)


def expert_rate(task: str, steps: int) -> float:
    """Steps/s of the scripted expert acting in the env with all sensors."""
    env = FuseSimEnv(task=task)
    expert = ScriptedExpert(seed=0)
    done, seed, count = True, 0, 0
    start = time.perf_counter()
    while count < steps:
        if done:
            observation, _ = env.reset(seed=seed)
            expert.reset(env, seed=seed)
            seed += 1
        observation, _, terminated, truncated, _ = env.step(expert.act(observation))
        done = terminated or truncated
        count += 1
    return count / (time.perf_counter() - start)


def record_rate(task: str, episodes: int, vision_only: bool) -> float:
    """Frames/s written by `record_dataset` (simulation, expert, encoding, parquet and statistics)."""
    from lerobot_fuse.sim.recorder import record_dataset

    with tempfile.TemporaryDirectory() as tmp:
        summary = record_dataset(task, episodes, Path(tmp) / "ds", vision_only=vision_only, progress=False)
    return summary.frames_per_second


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["tabletop", "bag", "buttons", "compositional"])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--record-episodes", type=int, default=10, help="0 skips the recording rows")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    logging.disable(logging.WARNING)
    rows = []
    for task in args.tasks:
        baseline = kinematics_rate(task, args.steps)
        rows.append((task, "kinematics only", "steps/s", baseline, "kinematics", 1.0))
        for sensors, label in (("vision", "step, cameras + state"), ("all", "step, all sensors")):
            rate = step_rate(task, args.steps, sensors)
            rows.append((task, label, "steps/s", rate, "kinematics", rate / baseline))
        expert = expert_rate(task, args.steps // 2)
        rows.append(
            (task, "step + scripted expert, all sensors", "steps/s", expert, "kinematics", expert / baseline)
        )
        if args.record_episodes:
            for vision_only, label in ((True, "record, vision-only"), (False, "record, all sensors")):
                rate = record_rate(task, args.record_episodes, vision_only)
                rows.append((task, label, "frames/s", rate, "expert generation", rate / expert))
    print("| task | measurement | unit | rate | baseline (same process) | ratio |")
    print("| --- | --- | --- | ---: | --- | ---: |")
    for task, label, unit, rate, baseline_name, ratio in rows:
        print(f"| {task} | {label} | {unit} | {rate:,.1f} | {baseline_name} | {ratio:.3f} |")
    print(
        "\nDefaults: cameras 64x64, tactile 32x32, audio 8000 Hz; one process, cv2 and OpenMP on one thread."
    )


if __name__ == "__main__":
    main()
