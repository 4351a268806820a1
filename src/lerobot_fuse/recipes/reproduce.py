"""`lerobot-fuse reproduce --scale tiny|small|cpu|paper --out DIR`: the paper's experiments in `fuse_sim`.

Each scale runs its `Scale.stages`, then the report: `--scale small` the bag comparison alone (stages 6),
`cpu` and `tiny` every stage, `paper` stages 1-5. Each stage writes `DIR/.done/<stage>` when finished; a
rerun skips finished stages, and inside the long stages every finished training run or evaluation is kept:

1. ``record_vision``: vision-only expert demonstrations of the training tasks (tabletop, bag, buttons);
   ``pretrain``: plain SmolVLA (`experiment=pretrain_backbone`) trained on them, the stand-in for
   large vision-only pretraining (tiny/small: `make-tiny-backbone`'s architecture, random weights);
   ``dagger``: with `Scale.dagger_rounds`, DAgger rounds on tabletop (the pretrained policy drives new
   scenes, the expert takes over wherever it draws a chunk, the policy is trained again on everything);
   the last round's policy is then the pretrained backbone of every condition.
2. ``record_multisensory``: multisensory demonstrations of the same tasks (new seeds) and held-out
   episodes for `describe`; ``train``: FuSe from the pretrained backbone, vision-only finetuning of it,
   FuSe from scratch, FuSe without auxiliary losses, contrastive only, generative only (one recipe each).
3. ``evaluate``: `lerobot-eval` of every condition on tabletop/bag (seen and held-out objects), buttons,
   ambiguous tabletop scenes with a single-modality vs a multimodal instruction, and both compositional
   tasks with their single prompt (zero-shot: no compositional demonstrations are recorded), and of the
   pretrained policy itself on the tabletop and ambiguous settings (`PRETRAINED_SETTINGS`, a reference);
   ``two_stage``: the multi-step task driven by `describe` (see `lerobot_fuse.recipes.evaluation`).
4. ``describe``: exact-match score of generated descriptions per sensor combination.
5. ``report``: `DIR/results.md`, `DIR/results.json`, `DIR/results.png` (runs last, after stages 6).
6. ``record_bag``, ``train_bag``, ``evaluate_bag``, ``describe_bag``: FuSe with the generative match token
   against vision-only SmolVLA on the bag alone (docs/reproduce.md B67-B71), from one random backbone and
   the same demonstrations, each trained in two stages and scored on new scenes, and FuSe's `describe` on
   held-out episodes; everything under ``DIR/bag``.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Sequence
from pathlib import Path

from lerobot_fuse.recipes.scales import SCALES, Scale
from lerobot_fuse.recipes.stages import BAG_STAGES, STAGE_NAMES

logger = logging.getLogger(__name__)

TRAIN_TASKS = ("tabletop", "bag", "buttons")
CONDITIONS = ("fuse", "vision_only", "scratch", "no_aux", "contrastive_only", "generative_only")
FUSE_CONDITIONS = tuple(c for c in CONDITIONS if c != "vision_only")
# FuSe conditions that finetune the pretrained weights keep its VLM frozen, as it was frozen in pretraining
# and as the vision-only finetune keeps it: training it at the finetuning rate cost the `cpu` run's FuSe 13
# points over four tabletop settings (docs/reproduce.md, "`--scale cpu`"). Scratch trains its whole random
# trunk, as FuSe's recipe (`train_vlm: true`) does.
FROZEN_VLM_CONDITIONS = tuple(c for c in FUSE_CONDITIONS if c != "scratch")
# Evaluation settings: fuse_sim env options (`--env.*`) and a table label.
EVAL_SETTINGS: dict[str, dict] = {
    "tabletop_seen": {"label": "tabletop, seen", "env": {"task": "tabletop", "objects": "seen"}},
    "tabletop_held_out": {"label": "tabletop, held-out", "env": {"task": "tabletop", "objects": "held_out"}},
    "bag_seen": {"label": "bag, seen", "env": {"task": "bag", "objects": "seen"}},
    "bag_held_out": {"label": "bag, held-out", "env": {"task": "bag", "objects": "held_out"}},
    "buttons": {"label": "buttons", "env": {"task": "buttons"}},
    "ambiguous_visual": {
        "label": "ambiguous, visual instr.",
        "env": {"task": "tabletop", "ambiguous_prob": 1.0, "instruction": "visual"},
    },
    "ambiguous_visual_tactile": {
        "label": "ambiguous, visual+tactile instr.",
        "env": {"task": "tabletop", "ambiguous_prob": 1.0, "instruction": "visual,tactile"},
    },
    "compositional_object": {
        "label": "compositional: object by button sound",
        "env": {"task": "compositional", "compositional_variant": "object"},
    },
    "compositional_button": {
        "label": "compositional: same sound, one prompt",
        "env": {"task": "compositional", "compositional_variant": "button"},
    },
}
# The reference column's name: the policy every condition finetunes (`Run.pretrained`), not finetuned.
PRETRAINED_REFERENCE = "pretrained"
# It is scored as it is on the settings a camera-only policy can attempt: what finetuning keeps of the
# tabletop skill, and how it reads ambiguous prompts.
PRETRAINED_SETTINGS = ("tabletop_seen", "tabletop_held_out", "ambiguous_visual", "ambiguous_visual_tactile")
SEEDS = {
    "vision": 100_000,
    "multisensory": 0,
    "describe": 50_000,
    "eval": 1000,
    "two_stage": 5000,
    "dagger": 300_000,  # round r records seeds 300000 + 10000 (r - 1) onwards
    "bag": 100_000,  # the bag comparison's demonstrations (B28's seeds)
    "bag_train": 1000,  # the bag policies' first stage (the second: + 1), as B67-B69
    "bag_describe": 150_000,
}


class ReproduceError(RuntimeError):
    """A stage cannot run (a missing input, or a job that failed)."""


class Run:
    """Paths and settings of one reproduction run in `out`."""

    def __init__(self, scale: Scale, out: Path, config_dir: str | Path | None = None) -> None:
        self.scale = scale
        self.out = out.resolve()
        self.config_dir = config_dir
        self.done_dir = self.out / ".done"
        self.commands = self.out / "commands.sh"
        self.backbone = self.out / "backbone"
        last = f"dagger_round{scale.dagger_rounds}" if scale.dagger_rounds else "pretrain"
        # What every condition finetunes: the pretraining's policy, or the last DAgger round's.
        self.pretrained = self.checkpoint(last)

    def data(self, name: str) -> Path:
        return self.out / "data" / name

    def checkpoint(self, condition: str) -> Path:
        return self.out / "train" / condition / "checkpoints" / "last" / "pretrained_model"

    def is_done(self, stage: str) -> bool:
        return (self.done_dir / stage).is_file()

    def mark_done(self, stage: str, seconds: float) -> None:
        self.done_dir.mkdir(parents=True, exist_ok=True)
        (self.done_dir / stage).write_text(
            json.dumps({"seconds": round(seconds, 1), "finished": time.time()})
        )

    def common_train_overrides(self, steps: int, output_dir: Path, lr: float | None = None) -> list[str]:
        s = self.scale
        return [
            f"steps={steps}",
            f"batch_size={s.batch_size}",
            f"output_dir={output_dir}",
            f"save_freq={steps}",
            f"log_freq={max(1, min(50, steps // 10))}",
            f"num_workers={s.num_workers}",
            "policy.device=cpu" if s.name != "paper" else "policy.device=cuda",
            f"policy.scheduler_warmup_steps={min(s.warmup_steps, max(1, steps // 10))}",
            f"policy.optimizer_lr={s.lr if lr is None else lr}",
        ]


def _record(
    task: str, episodes: int, root: Path, repo_id: str, seed: int, vision_only: bool, scale: Scale
) -> None:
    from lerobot_fuse.sim.recorder import record_dataset

    if root.exists():
        shutil.rmtree(root)  # a part left by an interrupted run
    record_dataset(
        task,
        episodes,
        root,
        repo_id=repo_id,
        vision_only=vision_only,
        seed=seed,
        camera_height=scale.camera_size,
        camera_width=scale.camera_size,
    )


def _merge(parts: list[tuple[str, Path]], repo_id: str, root: Path, with_language: bool) -> None:
    """Aggregates per-task data sets (LeRobot's `aggregate_datasets` + sensor files + language tables)."""
    from lerobot_fuse.language import LANGUAGE_TABLE_PATH, LanguageTable
    from lerobot_fuse.sensor_files import aggregate_with_sensor_files
    from lerobot_fuse.sim.recorder import merge_entry

    if root.exists():
        shutil.rmtree(root)
    aggregate_with_sensor_files([r for r, _ in parts], [p for _, p in parts], repo_id, root)
    if with_language:
        entries: dict = {}
        for _, path in parts:
            for task, entry in LanguageTable.load(path / LANGUAGE_TABLE_PATH).instructions.items():
                merge_entry(entries, entry, task)
        LanguageTable(instructions=entries, extra={"generator": "fuse_sim", "sim_task": "multi"}).save(
            root / LANGUAGE_TABLE_PATH
        )


def _record_training_tasks(
    run: Run, part: str, repo_suffix: str, seed_key: str, episodes: int, vision_only: bool
) -> list[tuple[str, Path]]:
    """Records `episodes` demonstrations of each training task; returns their (repo id, root) pairs."""
    parts = []
    for i, task in enumerate(TRAIN_TASKS):
        root = run.data("parts") / f"{part}_{task}"
        repo = f"fuse_sim/{task}{repo_suffix}"
        _record(task, episodes, root, repo, SEEDS[seed_key] + 10_000 * i, vision_only, run.scale)
        parts.append((repo, root))
    return parts


def stage_record_vision(run: Run) -> None:
    parts = _record_training_tasks(run, "vision", "_vision", "vision", run.scale.vision_episodes, True)
    _merge(parts, "fuse_sim/vision", run.data("vision"), with_language=False)


def _make_backbone(run: Run, path: Path | None = None, grounding_steps: int | None = None) -> None:
    """`make-tiny-backbone` of the scale's size with the simulator's features, grounded if asked.

    Args:
        run: The run (its scale gives the size and seed).
        path: Where to write it (default: the run's ``backbone``).
        grounding_steps: VLM grounding steps (default: the scale's; 0: random weights).

    A backbone without its completion marker (an interrupted grounding) is rebuilt.
    """
    from lerobot_fuse.backbones.tiny_backbone import make_tiny_backbone, save_grounding_result
    from lerobot_fuse.sim.env import STATE_DIM

    path = run.backbone if path is None else path
    steps = run.scale.grounding_steps if grounding_steps is None else grounding_steps
    marker = path / ".complete"
    if marker.is_file():
        return
    shutil.rmtree(path, ignore_errors=True)
    make_tiny_backbone(
        path,
        size=run.scale.backbone,
        seed=run.scale.backbone_seed,
        cameras=("primary", "wrist"),
        state_dim=STATE_DIM,
    )
    if steps:
        from lerobot_fuse.vlm_grounding import pretrain_grounding

        s = run.scale
        result = pretrain_grounding(
            path,
            steps=steps,
            commands=s.grounding_commands,
            rephrase_prob=s.grounding_rephrase_prob,
            ambiguous_share=s.grounding_ambiguous_share,
        )
        save_grounding_result(
            path, result, s.grounding_commands, s.grounding_rephrase_prob, s.grounding_ambiguous_share
        )
    marker.write_text("")


def _pretrain(run: Run, name: str, repo_id: str, data: Path, steps: int) -> None:
    """Trains the vision-only pretraining recipe from the backbone on `data` into ``train/<name>``."""
    from lerobot_fuse.recipes.runners import run_train

    if run.scale.backbone in ("tiny", "cpu"):
        _make_backbone(run)
        grounded = run.scale.grounding_steps > 0
        overrides = [
            f"experiment={'pretrain_grounded' if grounded else 'pretrain_backbone'}",
            f"backbone={run.scale.backbone}",
            f"recipe.backbone.path={run.backbone}",
        ]
    else:
        # From the published SmolVLA: vision-only finetuning on the simulator's scenes.
        overrides = ["experiment=vision_only", "backbone=smolvla_base"]
    output = run.out / "train" / name
    if output.exists():
        shutil.rmtree(output)
    overrides += [f"dataset.repo_id={repo_id}", f"dataset.root={data}"]
    overrides += run.common_train_overrides(steps, output)
    run_train(overrides, run.config_dir, run.commands)


def stage_pretrain(run: Run) -> None:
    _pretrain(run, "pretrain", "fuse_sim/vision", run.data("vision"), run.scale.pretrain_steps)


def stage_dagger(run: Run) -> None:
    """DAgger rounds on tabletop from the pretrained policy (`Scale.dagger_rounds`; none: nothing to do).

    A round whose trained policy exists is skipped; an interrupted one is recorded and trained again.
    """
    from lerobot_fuse.sim.recorder import record_dataset

    s = run.scale
    parts = [("fuse_sim/vision", run.data("vision"))]
    policy = run.checkpoint("pretrain")
    for round_ in range(1, s.dagger_rounds + 1):
        name = f"dagger_round{round_}"
        takeovers = run.data("parts") / name
        parts.append((f"fuse_sim/{name}", takeovers))
        if (run.checkpoint(name) / "config.json").is_file():
            logger.info("dagger: %s already trained, skipped", name)
            policy = run.checkpoint(name)
            continue
        if not (policy / "config.json").is_file():
            raise ReproduceError(f"dagger {name}: no policy to drive the scenes at {policy} (stage pretrain)")
        if takeovers.exists():
            shutil.rmtree(takeovers)
        summary = record_dataset(
            "tabletop",
            s.dagger_episodes,
            takeovers,
            repo_id=f"fuse_sim/{name}",
            vision_only=True,
            seed=SEEDS["dagger"] + 10_000 * (round_ - 1),
            camera_height=s.camera_size,
            camera_width=s.camera_size,
            policy=policy,
            takeover_steps=s.dagger_takeover_steps,
            n_action_steps=s.dagger_collect_action_steps,
        )
        logger.info("dagger: %s recorded %s", name, summary)
        data = run.data(name)
        _merge(parts, f"fuse_sim/vision_{name}", data, with_language=False)
        steps = s.dagger_final_steps if round_ == s.dagger_rounds else s.dagger_round_steps
        start = time.perf_counter()
        _pretrain(run, name, f"fuse_sim/vision_{name}", data, steps)
        logger.info("dagger: %s trained %d steps in %.0f s", name, steps, time.perf_counter() - start)
        policy = run.checkpoint(name)


def stage_record_multisensory(run: Run) -> None:
    parts = _record_training_tasks(run, "multi", "", "multisensory", run.scale.multi_episodes, False)
    _merge(parts, "fuse_sim/multisensory", run.data("multisensory"), with_language=True)
    held_out = _record_training_tasks(
        run, "describe", "_describe", "describe", run.scale.describe_episodes, False
    )
    _merge(held_out, "fuse_sim/describe", run.data("describe"), with_language=True)


def condition_overrides(run: Run, condition: str) -> list[str]:
    """The recipe overrides of one finetuning condition."""
    if not (run.pretrained / "config.json").is_file():
        raise ReproduceError(
            f"condition {condition}: no pretrained backbone at {run.pretrained} (stages pretrain, dagger)"
        )
    overrides = [
        f"experiment={condition}",
        "backbone=pretrained_sim",
        f"recipe.backbone.path={run.pretrained}",
    ]
    if condition != "vision_only":
        overrides.append(f"model_size={run.scale.model_size}")
    if condition in FROZEN_VLM_CONDITIONS:
        overrides += ["policy.train_vlm=false", f"policy.sensor_attention={run.scale.sensor_attention}"]
    overrides += ["dataset.repo_id=fuse_sim/multisensory", f"dataset.root={run.data('multisensory')}"]
    lr = run.scale.finetune_lr if condition != "scratch" else None
    return overrides + run.common_train_overrides(run.scale.train_steps, run.out / "train" / condition, lr)


STATS_FEATURES = ("observation.state", "action")


def _normalise_like_the_pretraining(run: Run) -> None:
    """Gives the multisensory set the pretrained policy's state and action statistics (in place)."""
    from lerobot_fuse.edit_dataset import copy_stats
    from lerobot_fuse.recipes.runners import log_command

    root = run.data("multisensory")
    copy_stats(root, run.pretrained, list(STATS_FEATURES))
    args = ["edit-dataset", "copy-stats", f"--root={root}", f"--from={run.pretrained}", "--features"]
    log_command(run.commands, "lerobot-fuse", [*args, *STATS_FEATURES])


def stage_train(run: Run) -> None:
    from lerobot_fuse.recipes.runners import run_train

    if run.scale.pretraining_stats:
        _normalise_like_the_pretraining(run)
    for condition in CONDITIONS:
        if (run.checkpoint(condition) / "config.json").is_file():
            logger.info("train: %s already trained, skipped", condition)
            continue
        output = run.out / "train" / condition
        if output.exists():
            shutil.rmtree(output)
        start = time.perf_counter()
        run_train(condition_overrides(run, condition), run.config_dir, run.commands)
        logger.info("train: %s took %.0f s", condition, time.perf_counter() - start)


def stage_evaluate(run: Run) -> None:
    from lerobot_fuse.recipes.runners import eval_args, run_eval

    cache: dict = {}
    jobs = [(c, s) for c in CONDITIONS for s in EVAL_SETTINGS] + [
        (PRETRAINED_REFERENCE, s) for s in PRETRAINED_SETTINGS
    ]
    for condition, setting in jobs:
        output = run.out / "eval" / condition / setting
        if (output / "eval_info.json").is_file():
            continue
        if output.exists():
            shutil.rmtree(output)
        env = dict(
            EVAL_SETTINGS[setting]["env"],
            camera_height=run.scale.camera_size,
            camera_width=run.scale.camera_size,
        )
        if run.scale.episode_length:
            env["episode_length"] = run.scale.episode_length
        if condition in ("vision_only", PRETRAINED_REFERENCE):
            env["sensors"] = "vision"
        args = eval_args(
            run.pretrained if condition == PRETRAINED_REFERENCE else run.checkpoint(condition),
            env,
            run.scale.eval_episodes,
            run.scale.eval_batch_size,
            output,
            seed=SEEDS["eval"],
            n_action_steps=run.scale.eval_action_steps or None,
        )
        start = time.perf_counter()
        run_eval(args, videos=run.scale.videos, commands_file=run.commands, policy_cache=cache)
        logger.info("evaluate: %s / %s took %.0f s", condition, setting, time.perf_counter() - start)


def stage_two_stage(run: Run) -> None:
    from lerobot_fuse.recipes.evaluation import two_stage_episodes

    for condition in run.scale.two_stage_conditions:
        out = run.out / "two_stage" / f"{condition}.json"
        if out.is_file():
            continue
        two_stage_episodes(
            run.checkpoint(condition),
            run.scale.two_stage_episodes,
            seed=SEEDS["two_stage"],
            camera_size=run.scale.camera_size,
            episode_length=run.scale.episode_length or None,
            out=out,
        )


def stage_describe(run: Run) -> None:
    from lerobot_fuse.recipes.evaluation import score_describe

    for condition in FUSE_CONDITIONS:
        out = run.out / "describe" / f"{condition}.json"
        if not out.is_file():
            score_describe(run.checkpoint(condition), run.data("describe"), "fuse_sim/describe", out=out)


# --- the bag comparison (BAG_STAGES) ------------------------------------------------------------------
# Each bag policy trains in two stages: `<policy>_a` from the backbone, then `<policy>` from that checkpoint
# with the next seed (`experiment=continue`).
BAG_POLICIES = ("fuse", "vision")
BAG_SEARCH = "in_order"  # the expert feels the pockets left to right, so a policy can learn one order


def _bag(run: Run) -> Path:
    return run.out / "bag"


def _bag_checkpoint(run: Run, name: str) -> Path:
    return _bag(run) / "train" / name / "checkpoints" / "last" / "pretrained_model"


def _add_job_seconds(run: Run, job: str, seconds: float) -> None:
    """Adds a finished job's wall time to ``bag/job_seconds.json`` (so resumed runs add up)."""
    path = _bag(run) / "job_seconds.json"
    timings = json.loads(path.read_text()) if path.is_file() else {}
    timings[job] = round(seconds, 1)
    path.write_text(json.dumps(timings, indent=2))


def _record_bag(run: Run, root: Path, episodes: int, seed: int, vision_only: bool = False) -> None:
    """Records `episodes` in-order bag demonstrations at `root`, unless a complete recording is there."""
    from lerobot_fuse.sim.recorder import record_dataset

    if (root / ".complete").is_file():
        return
    shutil.rmtree(root, ignore_errors=True)
    record_dataset(
        "bag",
        episodes,
        root,
        repo_id=f"fuse_sim/bag_{root.name}",
        vision_only=vision_only,
        seed=seed,
        bag_search=BAG_SEARCH,
        camera_height=run.scale.camera_size,
        camera_width=run.scale.camera_size,
    )
    (root / ".complete").write_text("")


def stage_record_bag(run: Run) -> None:
    """A random backbone (no grounding) and the bag's demonstrations, with and without touch and sound.

    Both recordings use the same seeds, so the same scenes and expert moves; an existing complete one is
    kept (and its recorded time with it).
    """
    backbone = _bag(run) / "backbone"
    if not (backbone / ".complete").is_file():
        start = time.perf_counter()
        _make_backbone(run, backbone, grounding_steps=0)
        _add_job_seconds(run, "backbone", time.perf_counter() - start)
    for policy in BAG_POLICIES:
        root = _bag(run) / "data" / policy
        if (root / ".complete").is_file():
            continue
        start = time.perf_counter()
        _record_bag(run, root, run.scale.bag_episodes, SEEDS["bag"], vision_only=policy == "vision")
        _add_job_seconds(run, f"record_{policy}", time.perf_counter() - start)


def bag_train_overrides(run: Run, name: str) -> list[str]:
    """The recipe overrides of one bag training stage (`fuse_a`, `fuse`, `vision_a` or `vision`)."""
    s = run.scale
    policy, first = name.removesuffix("_a"), name.endswith("_a")
    seed = SEEDS["bag_train"] + (0 if first else 1)
    if not first:
        overrides = ["experiment=continue", f"recipe.backbone.path={_bag_checkpoint(run, policy + '_a')}"]
    elif policy == "fuse":
        overrides = [
            "experiment=bag_match",
            f"backbone={s.backbone}",
            f"recipe.backbone.path={_bag(run) / 'backbone'}",
            f"policy.auxiliary_pass_layout={s.bag_fuse_layout}",
        ]
    else:
        # B69's SmolVLA: the backbone's checkpoint trained with its VLM frozen, the action expert learning.
        overrides = [
            "experiment=pretrain_grounded",
            f"backbone={s.backbone}",
            f"recipe.backbone.path={_bag(run) / 'backbone'}",
        ]
    data = _bag(run) / "data" / policy
    overrides += [f"dataset.repo_id=fuse_sim/bag_{policy}", f"dataset.root={data}", f"seed={seed}"]
    return overrides + run.common_train_overrides(s.bag_stage_steps, _bag(run) / "train" / name)


def stage_train_bag(run: Run) -> None:
    """FuSe with the match token and vision-only SmolVLA, two stages each; trained stages are kept."""
    from lerobot_fuse.recipes.runners import run_train

    for name in ("fuse_a", "fuse", "vision_a", "vision"):
        if (_bag_checkpoint(run, name) / "config.json").is_file():
            logger.info("train_bag: %s already trained, skipped", name)
            continue
        output = _bag(run) / "train" / name
        if output.exists():
            shutil.rmtree(output)
        start = time.perf_counter()
        run_train(bag_train_overrides(run, name), run.config_dir, run.commands)
        seconds = time.perf_counter() - start
        _add_job_seconds(run, f"train_{name}", seconds)
        logger.info("train_bag: %s took %.0f s", name, seconds)


def stage_evaluate_bag(run: Run) -> None:
    """`lerobot-eval` of both policies on new bag scenes, replanning at every step; FuSe also masked."""
    from lerobot_fuse.recipes.runners import eval_args, run_eval

    s = run.scale
    # (name, policy, env options, scene seeds); masked, FuSe reads the absent sensors as optional (below).
    jobs = [
        ("fuse", "fuse", {}, s.bag_eval_seeds),
        ("fuse_masked", "fuse", {"sensors": "vision"}, s.bag_masked_eval_seeds),
        ("vision", "vision", {"sensors": "vision"}, s.bag_eval_seeds),
    ]
    cache: dict = {}
    for name, policy, env_options, seeds in jobs:
        for seed in seeds:
            output = _bag(run) / "eval" / f"{name}_seed{seed}"
            if (output / "eval_info.json").is_file():
                continue
            shutil.rmtree(output, ignore_errors=True)
            env = dict(task="bag", camera_height=s.camera_size, camera_width=s.camera_size, **env_options)
            if s.episode_length:
                env["episode_length"] = s.episode_length
            args = eval_args(
                _bag_checkpoint(run, policy),
                env,
                s.eval_episodes,
                s.eval_batch_size,
                output,
                seed=seed,
                n_action_steps=s.eval_action_steps or None,
            )
            if name == "fuse_masked":
                args.append('--policy.optional_sensors=["tactile","audio"]')
            start = time.perf_counter()
            run_eval(args, videos=s.videos, commands_file=run.commands, policy_cache=cache)
            _add_job_seconds(run, f"eval_{name}_seed{seed}", time.perf_counter() - start)


def stage_describe_bag(run: Run) -> None:
    """`describe` of the bag FuSe policy on the last frame of held-out bag episodes (the target held)."""
    from lerobot_fuse.recipes.evaluation import score_describe

    root = _bag(run) / "data" / "describe"
    start = time.perf_counter()
    _record_bag(run, root, run.scale.bag_describe_episodes, SEEDS["bag_describe"])
    out = _bag(run) / "describe" / "fuse.json"
    score_describe(_bag_checkpoint(run, "fuse"), root, "fuse_sim/bag_describe", out=out)
    _add_job_seconds(run, "describe_fuse", time.perf_counter() - start)


BAG_HEADING = "## Bag: FuSe against vision-only (the task sight cannot solve)"


def _bag_report(run: Run) -> tuple[dict, str]:
    """The bag comparison's results and its Markdown section; writes ``bag/bag_match.{json,png}``."""
    from lerobot_fuse.recipes.bag_match import compare, summary_table, write_plot
    from lerobot_fuse.recipes.results import format_rate

    results = compare(_bag(run), ["fuse", "vision", "fuse_masked"])
    path = _bag(run) / "job_seconds.json"
    seconds = json.loads(path.read_text()) if path.is_file() else {}
    (_bag(run) / "bag_match.json").write_text(json.dumps(results, indent=2))
    s = run.scale
    write_plot(results, _bag(run) / "bag_match.png", f"fuse_sim bag, --scale {s.name}")
    fuse, vision = results["fuse"], results["vision"]
    gap = 100 * (fuse["success"] / fuse["n"] - vision["success"] / vision["n"])
    text = "\n".join(
        [
            BAG_HEADING,
            "",
            f"One random `{s.backbone}` backbone; {s.bag_episodes} in-order demonstrations recorded with "
            f"touch and sound (FuSe + generative match token, `auxiliary_pass_layout={s.bag_fuse_layout}`) and "
            f"`--vision-only` (SmolVLA, VLM frozen); each trained {s.bag_stage_steps} + {s.bag_stage_steps} "
            f"steps at batch {s.batch_size}; `lerobot-eval` replanning every step on new scenes "
            f"({s.eval_episodes} per scene seed). The paper's claim: FuSe >= vision-only + 20 points.",
            "",
            summary_table(results),
            "",
            f"FuSe - vision-only: {gap:+.1f} points (p = {vision['p_against_first']:.2g}). "
            + "Job wall times (s): "
            + (", ".join(f"{k} {v:.0f}" for k, v in seconds.items()) or "n/a")
            + f"; total {sum(seconds.values()):.0f} s.",
        ]
    )
    describe = {}
    describe_path = _bag(run) / "describe" / "fuse.json"
    if describe_path.is_file():
        describe = json.loads(describe_path.read_text())["per_combination"]
        scored = {combo: r for combo, r in describe.items() if r["n"]}
        text += (
            "\n\n`describe` of the FuSe policy on the last frame of held-out bag episodes (the target held), "
            "exact match with the command for each sensor combination (combinations without a command in "
            "these scenes left out):\n\n| sensors | exact match [95% interval] |\n| --- | --- |\n"
            + "\n".join(
                f"| {combo} | {r['exact']}/{r['n']} = {format_rate(r['exact'], r['n'])} |"
                for combo, r in scored.items()
            )
        )
    return {"policies": results, "job_seconds": seconds, "describe": describe}, text


def stage_report(run: Run) -> None:
    from lerobot_fuse.recipes.results import collect, write_markdown, write_plot

    s = run.scale
    results = collect(run.out, EVAL_SETTINGS, [*CONDITIONS, PRETRAINED_REFERENCE])
    timings = {}
    for stage in STAGE_NAMES:
        marker = run.done_dir / stage
        if marker.is_file():
            timings[stage] = json.loads(marker.read_text())["seconds"]
    results["scale"] = s.__dict__
    results["stage_seconds"] = timings
    bag_text = ""
    if "evaluate_bag" in s.stages:
        if (_bag(run) / "eval").is_dir():
            results["bag"], bag_text = _bag_report(run)
        else:  # the bag stages take about as long as all the others on 2 CPU cores; a run may leave them
            bag_text = (
                f"{BAG_HEADING}\n\n"
                f"Not run yet: no bag evaluations under {_bag(run) / 'eval'}. `lerobot-fuse reproduce --scale "
                f"{s.name} --out {run.out} --stages {' '.join(BAG_STAGES)} report` adds them."
            )
    (run.out / "results.json").write_text(json.dumps(results, indent=2))
    wall = (
        f"Stage wall times (s): {', '.join(f'{k} {v:.0f}' for k, v in timings.items()) or 'n/a'} (each is "
        "the time of the invocation that finished the stage: a resumed stage counts only the part done "
        "after resuming)."
    )
    path = run.out / "results.md"
    if "evaluate" not in s.stages:
        path.write_text(f"# lerobot-fuse reproduce --scale {s.name}\n\n{wall}\n\n{bag_text}\n")
        shutil.copyfile(_bag(run) / "bag_match.png", run.out / "results.png")
        return
    header = (
        f"# lerobot-fuse reproduce --scale {s.name}\n\n"
        f"fuse_sim; {s.vision_episodes} vision-only and {s.multi_episodes} multisensory demonstrations per "
        f"training task ({', '.join(TRAIN_TASKS)}); pretraining {s.pretrain_steps} steps, finetuning "
        f"{s.train_steps} steps at batch {s.batch_size}; {s.eval_episodes} evaluation episodes per task and "
        f"condition. {wall}"
    )
    write_markdown(results, EVAL_SETTINGS, path, header)
    if bag_text:
        path.write_text(path.read_text() + "\n" + bag_text + "\n")
    if not write_plot(results, EVAL_SETTINGS, run.out / "results.png", f"fuse_sim, --scale {s.name}"):
        logger.warning("matplotlib is not installed: no results.png")


STAGES = {
    "record_vision": stage_record_vision,
    "pretrain": stage_pretrain,
    "dagger": stage_dagger,
    "record_multisensory": stage_record_multisensory,
    "train": stage_train,
    "evaluate": stage_evaluate,
    "two_stage": stage_two_stage,
    "describe": stage_describe,
    "record_bag": stage_record_bag,
    "train_bag": stage_train_bag,
    "evaluate_bag": stage_evaluate_bag,
    "describe_bag": stage_describe_bag,
    "report": stage_report,
}
assert tuple(STAGES) == STAGE_NAMES


def reproduce(
    scale: str,
    out: str | Path,
    stages: Sequence[str] | None = None,
    force: bool = False,
    config_dir: str | Path | None = None,
) -> dict[str, str]:
    """Runs the reproduction stages in order, skipping those already done.

    Args:
        scale: "tiny", "small", "cpu" or "paper" (see `lerobot_fuse.recipes.scales`).
        out: Output folder; a rerun with the same folder resumes.
        stages: Run only these (default: the scale's `stages` and the report), each one of the scale's.
            The report is always rewritten when it is among them.
        force: Rerun the chosen stages even when marked done.
        config_dir: The recipes folder.

    Returns:
        What happened to each stage: "ran" or "skipped".
    """
    if scale not in SCALES:
        raise ReproduceError(f"--scale: expected one of {sorted(SCALES)}, found {scale!r}")
    run = Run(SCALES[scale], Path(out), config_dir)
    run.out.mkdir(parents=True, exist_ok=True)
    marker = run.out / "scale.json"
    if marker.is_file() and json.loads(marker.read_text())["name"] != scale:
        found = json.loads(marker.read_text())["name"]
        raise ReproduceError(f"--out {run.out} holds a --scale {found} run; found --scale {scale}")
    marker.write_text(json.dumps(run.scale.__dict__))
    planned = [*run.scale.stages, "report"]
    chosen = list(stages) if stages else planned
    unknown = [s for s in chosen if s not in planned]
    if unknown:
        raise ReproduceError(f"--stages: --scale {scale} runs the stages {planned}, found {unknown}")
    status = {}
    for stage in STAGE_NAMES:
        if stage not in chosen:
            continue
        if run.is_done(stage) and not force:
            logger.info("stage %s: done, skipped", stage)
            status[stage] = "skipped"
            continue
        logger.info("stage %s: running", stage)
        start = time.perf_counter()
        STAGES[stage](run)
        run.mark_done(stage, time.perf_counter() - start)
        status[stage] = "ran"
        logger.info("stage %s: done in %.0f s", stage, time.perf_counter() - start)
    (run.out / "reproduce_status.json").write_text(json.dumps(status, indent=2))
    return status
