"""How big each `lerobot-fuse reproduce --scale` run is."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_fuse.recipes.stages import BAG_STAGES, FULL_STAGES, STAGE_NAMES


@dataclass(frozen=True)
class Scale:
    """Sizes of one reproduction run.

    Attributes:
        name: "tiny", "small", "cpu" or "paper".
        vision_episodes: Vision-only demonstrations per training task (backbone pretraining).
        multi_episodes: Multisensory demonstrations per training task (FuSe finetuning).
        describe_episodes: Held-out multisensory episodes per task whose last frame is described.
        pretrain_steps: Steps of the vision-only SmolVLA pretraining.
        train_steps: Steps of each finetuning condition.
        batch_size: Batch size of every training run.
        eval_episodes: Episodes per evaluation setting and condition.
        eval_batch_size: Parallel simulator copies of one evaluation.
        two_stage_episodes: Episodes of the two-stage (press, describe, re-prompt) task per condition.
        backbone: Recipe backbone the pretraining builds on ("tiny" or "cpu": `make-tiny-backbone`'s
            architecture of that size; "smolvla_base": the published checkpoint).
        grounding_steps: Steps of VLM grounding pretraining on simulator images before the
            behaviour-cloning pretraining (`lerobot_fuse.vlm_grounding`; 0: a random VLM).
        grounding_commands: `pretrain_grounding`'s `commands`: "visual" (targets named by the simple and
            the visual commands) or "visual_tactile" (the tactile and visual+tactile ones too).
        grounding_rephrase_prob: `pretrain_grounding`'s `rephrase_prob`: the share of grounding commands
            replaced by one of the rephrasings FuSe's action loss draws.
        grounding_ambiguous_share: `pretrain_grounding`'s `ambiguous_share`: the share of grounding examples
            drawn from ambiguous tabletop scenes and named by a material word.
        model_size: Recipe `model_size` of the FuSe encoders and heads.
        camera_size: Simulator camera side (the tiny VLM sees 64x64 images).
        warmup_steps: Learning-rate warmup of every run (the paper's 2k is longer than small runs).
        lr: Peak learning rate.
        finetune_lr: Peak learning rate of the conditions that finetune the pretrained policy (None:
            `lr`); scratch trains its random weights at `lr`.
        pretraining_stats: Normalise the finetuning (multisensory) set with the pretrained policy's state
            and action statistics (`lerobot-fuse edit-dataset copy-stats`) instead of its own, so every
            finetuning condition starts from the policy as it was pretrained.
        sensor_attention: `FuseConfig.sensor_attention` of the FuSe conditions that finetune the
            pretrained policy with its VLM frozen; scratch, whose VLM trains, keeps the paper's
            ``bidirectional``. ``after_context`` leaves the frozen trunk computing the pretrained tokens
            as before finetuning.
        videos: Evaluation episodes rendered to video per setting.
        episode_length: Evaluation episode limit in steps; 0 keeps each task's default (tiny runs cut
            episodes short: they test the plumbing, not the policy).
        two_stage_conditions: Conditions run on the two-stage task (the paper: FuSe vs from scratch).
        dagger_rounds: DAgger rounds on tabletop after the pretraining (stage ``dagger``; 0: none). In
            each, the latest pretrained policy drives `dagger_episodes` new scenes, the expert takes over
            for `dagger_takeover_steps` steps wherever the policy draws a chunk, and the policy is trained
            again from the backbone on the vision-only demonstrations plus every round so far
            (docs/reproduce.md rows 63-71: 80% of new tabletop scenes over three backbones with 2 rounds).
        dagger_episodes: Scenes the policy drives in each DAgger round.
        dagger_takeover_steps: Expert steps of each takeover.
        dagger_collect_action_steps: Actions the policy executes per chunk while collecting.
        dagger_round_steps: Training steps after each round but the last.
        dagger_final_steps: Training steps after the last round (the policy the conditions finetune).
        eval_action_steps: `--policy.n_action_steps` of every evaluation (1: a new chunk every step, as
            the 80% tabletop recipe is scored); 0 keeps each checkpoint's own.
        stages: The stages this scale runs (`lerobot_fuse.recipes.stages`): the paper's experiments
            (`FULL_STAGES`), the bag comparison (`BAG_STAGES`) or both, then the report.
        backbone_seed: `make-tiny-backbone --seed` of the run's random backbones.
        num_workers: Data-loading worker processes of every training run.
        bag_episodes: Demonstrations of the bag comparison, recorded twice: with touch and sound for FuSe,
            `--vision-only` for SmolVLA (same seeds, so the same scenes and expert moves).
        bag_stage_steps: Steps of each of the two training stages of each bag policy (the second starts
            from the first's checkpoint with the next seed and a fresh schedule, as B68 was trained).
        bag_eval_seeds: Scene seeds of the bag evaluations, `eval_episodes` new scenes each.
        bag_masked_eval_seeds: Scene seeds of FuSe's evaluation with touch and sound masked.
        bag_describe_episodes: Held-out bag episodes (with touch and sound) on whose last frame, the target
            held, the bag FuSe policy's `describe` is scored per sensor combination.
        bag_fuse_layout: FuSe's `auxiliary_pass_layout` in the bag comparison. "shared_cameras" trains in
            0.6x of "packed"'s time and leaves the match token's touch-only pass as it is.
    """

    name: str
    vision_episodes: int
    multi_episodes: int
    describe_episodes: int
    pretrain_steps: int
    train_steps: int
    batch_size: int
    eval_episodes: int
    eval_batch_size: int
    two_stage_episodes: int
    backbone: str = "tiny"
    grounding_steps: int = 0
    grounding_commands: str = "visual"
    grounding_rephrase_prob: float = 0.0
    grounding_ambiguous_share: float = 0.0
    model_size: str = "tiny"
    camera_size: int = 64
    warmup_steps: int = 2000
    lr: float = 3e-4
    finetune_lr: float | None = None
    pretraining_stats: bool = False
    sensor_attention: str = "bidirectional"
    videos: int = 0
    episode_length: int = 0
    two_stage_conditions: tuple[str, ...] = ("fuse", "scratch")
    dagger_rounds: int = 0
    dagger_episodes: int = 200
    dagger_takeover_steps: int = 8
    dagger_collect_action_steps: int = 4
    dagger_round_steps: int = 2000
    dagger_final_steps: int = 4000
    eval_action_steps: int = 0
    stages: tuple[str, ...] = FULL_STAGES
    backbone_seed: int = 0
    num_workers: int = 0
    bag_episodes: int = 400
    bag_stage_steps: int = 2000
    bag_eval_seeds: tuple[int, ...] = (1000, 2000, 3000, 4000)
    bag_masked_eval_seeds: tuple[int, ...] = (1000, 2000, 3000, 4000)
    bag_describe_episodes: int = 50
    bag_fuse_layout: str = "shared_cameras"


SCALES: dict[str, Scale] = {
    # Every stage end to end in minutes (the test suite runs it).
    "tiny": Scale(
        name="tiny",
        vision_episodes=1,
        multi_episodes=1,
        describe_episodes=1,
        pretrain_steps=2,
        grounding_steps=2,
        train_steps=2,
        batch_size=2,
        eval_episodes=1,
        eval_batch_size=1,
        two_stage_episodes=1,
        warmup_steps=1,
        # The finetuning choices of the `cpu` scale, so the tests see them.
        finetune_lr=1e-4,
        pretraining_stats=True,
        sensor_attention="after_context",
        episode_length=3,
        two_stage_conditions=("fuse", "scratch", "no_aux", "contrastive_only", "generative_only"),
        dagger_rounds=1,
        dagger_episodes=1,
        dagger_takeover_steps=4,  # MIN_TAKEOVER_FRAMES: shorter takeovers are dropped
        dagger_collect_action_steps=4,
        dagger_round_steps=2,
        dagger_final_steps=2,
        eval_action_steps=1,
        stages=STAGE_NAMES[:-1],
        bag_episodes=1,
        bag_stage_steps=2,
        bag_eval_seeds=(1000,),
        bag_masked_eval_seeds=(1000,),
        bag_describe_episodes=1,
    ),
    # The claim sight cannot reach, on 2 CPU cores: FuSe with the generative match token against
    # vision-only SmolVLA on the bag, both from one random `cpu` backbone and the same 400 demonstrations,
    # 2000 + 2000 steps each, scored replanning on 200 new scenes (docs/reproduce.md B67-B71: 52.5% against
    # 30% over two training seeds, with the "packed" layout). Run on 2026-12-24: 121 min with a test run
    # beside it (about 110 alone), FuSe 48.5% against 31.0% of 200 (docs/results_small_bag.md). The fields
    # the bag stages do not read are 0: the paper's other experiments take far longer here (`--scale cpu`).
    "small": Scale(
        name="small",
        vision_episodes=0,
        multi_episodes=0,
        describe_episodes=0,
        pretrain_steps=0,
        train_steps=0,
        batch_size=16,
        eval_episodes=50,
        eval_batch_size=25,
        two_stage_episodes=0,
        backbone="cpu",
        warmup_steps=100,
        lr=1e-3,
        videos=1,
        eval_action_steps=1,
        stages=BAG_STAGES,
        backbone_seed=1,
        bag_masked_eval_seeds=(1000, 2000),  # 0-4% in B65-B70; 100 scenes say as much in half the time
    ),
    # The CPU reproduction. The 2026-12-12 run (tiny random backbone, 40 vision demonstrations, 600
    # pretraining steps) took 84 min and left every policy below 15%. The backbone is now `cpu` with a
    # VLM grounded where the expert reads it, pretrained on 400 demonstrations per task, then two DAgger
    # rounds on tabletop and a 4000-step training, scored replanning every step: the recipe of
    # docs/reproduce.md rows 63-71 (80% of new tabletop scenes over three backbones). That pretraining
    # alone takes about 2 hours on 2 CPU cores, so this scale does not fit the 2-hour budget. Its two runs
    # (2026-12-24) grounded on the visual commands only; the grounding below has run the stages up to the
    # vision-only and FuSe conditions only. It was `--scale small` until 2026-12-24.
    "cpu": Scale(
        name="cpu",
        vision_episodes=400,
        # 100 a task (the 2026-12-12 run had 20): 300 finetuning steps then pass over the data about once,
        # not 6 times, which leaves less room to overfit it and forget the pretrained tabletop skill.
        multi_episodes=100,
        describe_episodes=6,
        pretrain_steps=2000,
        train_steps=300,
        batch_size=16,
        eval_episodes=50,
        eval_batch_size=25,
        two_stage_episodes=50,
        backbone="cpu",
        grounding_steps=1500,
        # The VLM is a stand-in for one pretrained on the web, which would read material words and
        # rephrasings too. Grounded on the visual commands only, FuSe (VLM frozen) fell from vision-only's
        # level: the sampled commands it cannot read cost (docs/reproduce.md, "`--scale cpu`, a second
        # run"). On one backbone seed, the whole recipe on this grounding gave FuSe 167/300 over six
        # settings against 140/300 (tactile-only commands 22/50 against 6/50; buttons 29/50 against 34/50).
        grounding_commands="visual_tactile",
        grounding_rephrase_prob=0.5,
        warmup_steps=100,
        lr=1e-3,
        # Finetuned at the pretraining's 1e-3 on the multisensory set's own statistics, vision-only kept
        # 71% of 200 tabletop scenes and 66% of the buttons the pretrained policy pressed in 75.5%; at 1e-4
        # with the pretraining's statistics it keeps 73% and 76.5%, and FuSe gets 72% on tabletop (69.5%
        # before); FuSe's buttons stay at 55% (docs/reproduce.md, "Where the finetuning starts").
        finetune_lr=1e-4,
        pretraining_stats=True,
        # With FuSe's tokens after the context, taking no position, FuSe keeps 66% of 200 buttons scenes
        # against 55% (p = 0.005) and is level on tabletop (docs/reproduce.md, "Where FuSe's buttons go").
        sensor_attention="after_context",
        videos=1,
        dagger_rounds=2,
        eval_action_steps=1,
        stages=STAGE_NAMES[:-1],
    ),
    # The paper's step counts and batch size, from the published SmolVLA, for a GPU.
    "paper": Scale(
        name="paper",
        vision_episodes=1000,
        multi_episodes=1000,
        describe_episodes=50,
        pretrain_steps=50_000,
        train_steps=50_000,
        batch_size=1024,
        eval_episodes=100,
        eval_batch_size=50,
        two_stage_episodes=100,
        backbone="smolvla_base",
        model_size="paper",
        camera_size=224,
        warmup_steps=2000,
        videos=10,
    ),
}
