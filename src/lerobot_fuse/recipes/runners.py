"""Running LeRobot's own training and evaluation in this process, and recording the equivalent commands.

`lerobot-fuse reproduce` runs a dozen trainings and about fifty evaluations; paying LeRobot's import
time (tens of seconds on a loaded 2-core machine) for each would dominate a small run, so each job
is decoded with draccus exactly as `lerobot-train` / `lerobot-eval` decode their command lines and run
through LeRobot's functions in this process. The equivalent command line of every job is appended to
`DIR/commands.sh`, so any single result can be regenerated on its own.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path

from lerobot_fuse.recipes.compose import as_lerobot_train_argv, format_command, recipe_args

logger = logging.getLogger(__name__)


def log_command(commands_file: Path | None, program: str, args: Sequence[str]) -> None:
    """Appends `program args` to the run's command log (a shell script)."""
    if commands_file is None:
        return
    commands_file.parent.mkdir(parents=True, exist_ok=True)
    if not commands_file.exists():
        commands_file.write_text(
            "#!/bin/sh\n# The jobs of this lerobot-fuse reproduce run, in order.\nset -e\n"
        )
    with commands_file.open("a") as f:
        f.write(format_command(args, program) + "\n")


def run_train(
    overrides: Sequence[str], config_dir: str | Path | None = None, commands_file: Path | None = None
) -> list[str]:
    """Trains a recipe with LeRobot's `train()` (see `lerobot_fuse.recipes.compose.train_recipe`).

    Returns:
        The `lerobot-train` arguments of the run.
    """
    from lerobot.scripts.lerobot_train import train

    from lerobot_fuse.recipes.compose import decode_train_config

    args = recipe_args(overrides, config_dir)
    log_command(commands_file, "lerobot-train", args)
    logger.info("training: %s", format_command(args))
    with as_lerobot_train_argv(args):
        train(decode_train_config(args))
    return args


def eval_args(
    policy_path: str | Path,
    env: dict[str, object],
    n_episodes: int,
    batch_size: int,
    output_dir: str | Path,
    seed: int = 1000,
    n_action_steps: int | None = None,
) -> list[str]:
    """The `lerobot-eval` arguments of one evaluation on `fuse_sim` (CPU, synchronous vector env).

    `n_action_steps` overrides the checkpoint's actions per drawn chunk (1: a new chunk every step).
    """
    args = [f"--policy.path={policy_path}", "--env.type=fuse_sim"]
    if n_action_steps is not None:
        args.append(f"--policy.n_action_steps={n_action_steps}")
    args += [f"--env.{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in env.items()]
    args += [
        f"--eval.n_episodes={n_episodes}",
        f"--eval.batch_size={min(batch_size, n_episodes)}",
        "--eval.use_async_envs=false",
        "--policy.device=cpu",
        f"--seed={seed}",
        f"--output_dir={output_dir}",
    ]
    return args


def run_eval(
    args: Sequence[str], videos: int = 0, commands_file: Path | None = None, policy_cache: dict | None = None
) -> dict:
    """Runs one `lerobot-eval` job in this process and writes `eval_info.json` to its output dir.

    The config is decoded with draccus as `lerobot-eval` decodes it, and the steps of LeRobot's
    `eval_main` are taken with LeRobot's own functions (`make_env`, `make_policy`,
    `make_pre_post_processors`, `make_env_pre_post_processors`, `eval_policy_all`); the one difference
    is that only `videos` episodes are rendered (`eval_main` always renders 10). With `policy_cache`,
    the policy and its processors built for a checkpoint are reused by later evaluations of it with
    the same ``--policy.*`` arguments and seed, which then also start from the random state that
    building them left: building a policy draws random initial weights before loading the checkpoint's,
    so without that a cached evaluation sampled other flow-matching noise than the same command run
    alone (`lerobot-eval` from `commands.sh`), and its result depended on the evaluations before it.

    Returns:
        LeRobot's eval info (`overall`, `per_task`, `per_group`).
    """
    import draccus
    import torch
    from lerobot.configs import parser
    from lerobot.configs.eval import EvalPipelineConfig
    from lerobot.envs import close_envs, make_env, make_env_pre_post_processors
    from lerobot.policies import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy_all
    from lerobot.utils.random_utils import get_rng_state, set_rng_state, set_seed

    log_command(commands_file, "lerobot-eval", args)
    saved_argv = list(args)
    # EvalPipelineConfig.__post_init__ reads --policy.path from sys.argv (see as_lerobot_train_argv).
    with as_lerobot_train_argv(saved_argv, program="lerobot-eval"):
        cli_args = parser.filter_path_args(EvalPipelineConfig.__get_path_fields__(), saved_argv)
        cfg = draccus.parse(config_class=EvalPipelineConfig, args=cli_args)
    set_seed(cfg.seed)
    output_dir = Path(cfg.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    envs = make_env(cfg.env, n_envs=cfg.eval.batch_size, use_async_envs=cfg.eval.use_async_envs)
    # A checkpoint evaluated with other policy options (masked sensors, actions per chunk) is another policy.
    key = json.dumps(
        [str(cfg.policy.pretrained_path), sorted(a for a in args if a.startswith("--policy.")), cfg.seed]
    )
    if policy_cache is not None and key in policy_cache:
        policy, preprocessor, postprocessor, built_state = policy_cache[key]
        set_rng_state(built_state)  # as if built again: `make_env` draws nothing
    else:
        policy = make_policy(cfg=cfg.policy, env_cfg=cfg.env, rename_map=cfg.rename_map)
        preprocessor, postprocessor = make_pre_post_processors(
            policy_cfg=cfg.policy,
            pretrained_path=cfg.policy.pretrained_path,
            preprocessor_overrides={
                "device_processor": {"device": str(policy.config.device)},
                "rename_observations_processor": {"rename_map": cfg.rename_map},
            },
        )
        if policy_cache is not None:
            policy_cache.clear()  # one checkpoint at a time
            policy_cache[key] = (policy, preprocessor, postprocessor, get_rng_state())
    policy.eval()
    env_preprocessor, env_postprocessor = make_env_pre_post_processors(env_cfg=cfg.env, policy_cfg=cfg.policy)
    with torch.no_grad():
        info = eval_policy_all(
            envs=envs,
            policy=policy,
            env_preprocessor=env_preprocessor,
            env_postprocessor=env_postprocessor,
            preprocessor=preprocessor,
            postprocessor=postprocessor,
            n_episodes=cfg.eval.n_episodes,
            max_episodes_rendered=videos,
            videos_dir=output_dir / "videos" if videos else None,
            start_seed=cfg.seed,
            max_parallel_tasks=cfg.env.max_parallel_tasks,
        )
    close_envs(envs)
    (output_dir / "eval_info.json").write_text(json.dumps(info, indent=2))
    return info
