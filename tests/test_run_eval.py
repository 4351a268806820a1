"""`reproduce`'s in-process `lerobot-eval` (`recipes.runners.run_eval`) and its policy cache."""

import random

import numpy as np
import torch


def _eval_args(checkpoint, task: str, out) -> list[str]:
    return [
        f"--policy.path={checkpoint}",
        "--env.type=fuse_sim",
        f"--env.task={task}",
        "--env.episode_length=3",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--eval.use_async_envs=false",
        "--policy.device=cpu",
        "--seed=7",
        f"--output_dir={out / task}",
    ]


def test_making_the_env_draws_no_random_numbers():
    # A cached evaluation restores the random state its policy's build left, which is only what a fresh
    # build would give if making the env, done before building the policy, draws nothing.
    from lerobot.envs import make_env
    from lerobot.utils.random_utils import set_seed

    from lerobot_fuse.sim.env_config import FuseSimEnvConfig

    set_seed(3)
    before = (random.getstate(), np.random.get_state()[1].copy(), torch.get_rng_state())
    envs = make_env(FuseSimEnvConfig(task="buttons"), n_envs=2, use_async_envs=False)
    after = (random.getstate(), np.random.get_state()[1].copy(), torch.get_rng_state())
    assert envs and before[0] == after[0]
    assert np.array_equal(before[1], after[1]) and torch.equal(before[2], after[2])


def test_a_cached_evaluation_draws_what_the_same_command_alone_draws(tabletop_fuse_checkpoint, tmp_path):
    # Building a policy draws random initial weights before loading the checkpoint's. A cached policy
    # skipped those draws, so its rollouts sampled other noise than `lerobot-eval` run alone with the same
    # arguments (the cpu run's FuSe pressed 41 of 50 buttons after its bag evaluation, 34 alone). Every
    # episode of this tiny policy runs its 3 steps, so equal random states after the evaluations mean
    # the rollouts started from the same one.
    from lerobot_fuse.recipes.runners import run_eval

    cache: dict = {}
    run_eval(_eval_args(tabletop_fuse_checkpoint, "tabletop", tmp_path / "cached"), policy_cache=cache)
    [(built, *_)] = cache.values()
    run_eval(_eval_args(tabletop_fuse_checkpoint, "buttons", tmp_path / "cached"), policy_cache=cache)
    after_cached = torch.get_rng_state()
    [(reused, *_)] = cache.values()
    assert reused is built  # the second evaluation reused the policy
    run_eval(_eval_args(tabletop_fuse_checkpoint, "buttons", tmp_path / "alone"))
    assert torch.equal(after_cached, torch.get_rng_state())
