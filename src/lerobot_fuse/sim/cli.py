"""`lerobot-fuse sim record` and `lerobot-fuse sim render`."""

from __future__ import annotations

import argparse

from lerobot_fuse.sim.tasks import INSTRUCTION_CHOICES, TASKS

OBJECT_CHOICES = ("seen", "held_out", "all")


def _add_env_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, choices=TASKS, help="simulator task")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed (default 0)")
    parser.add_argument(
        "--objects", choices=OBJECT_CHOICES, default="seen", help="object split (default seen)"
    )
    parser.add_argument("--camera-size", type=int, default=64, help="camera height and width (default 64)")
    parser.add_argument("--tactile-size", type=int, default=32, help="tactile height and width (default 32)")
    parser.add_argument("--sample-rate", type=int, default=8000, help="microphone sample rate (default 8000)")
    parser.add_argument(
        "--instruction", choices=INSTRUCTION_CHOICES, default="simple", help="modal command (default simple)"
    )
    parser.add_argument(
        "--ambiguous-prob",
        type=float,
        default=0.3,
        help="tabletop: probability of a distractor with the target's colour, 1 makes every scene ambiguous "
        "(default 0.3)",
    )
    parser.add_argument(
        "--shuffle-button-sounds",
        action="store_true",
        help="buttons: draw the colour-to-sound map per episode",
    )
    parser.add_argument(
        "--privileged-target",
        action="store_true",
        help="diagnostic probe: append the target's x, y, z to the state (never for the recipes)",
    )
    parser.add_argument(
        "--privileged-target-offset",
        type=float,
        default=0.0,
        metavar="M",
        help="with --privileged-target: std (m) of an error on the target's x, y drawn once per episode",
    )
    parser.add_argument(
        "--privileged-target-jitter",
        type=float,
        default=0.0,
        metavar="M",
        help="with --privileged-target: std (m) of an error on the target's x, y drawn at every frame",
    )
    parser.add_argument(
        "--privileged-match",
        action="store_true",
        help="diagnostic probe: append +1/-1/0 to the state while the fingers touch the target / another "
        "object / nothing (never for the recipes)",
    )
    parser.add_argument(
        "--privileged-identity",
        action="store_true",
        help="diagnostic probe: append a one-hot of the target object (the task's whole catalogue) to the "
        "state, naming it without language (never for the recipes)",
    )
    parser.add_argument(
        "--start-spread",
        type=float,
        nargs="+",
        default=None,
        metavar="M",
        help="half-width (m) of the box around home the gripper starts in: one value or x y z "
        "(default 0.02; wider starts make demonstrations approach each object from many directions)",
    )


def _env_kwargs(args: argparse.Namespace) -> dict:
    return {
        "objects": args.objects,
        "camera_height": args.camera_size,
        "camera_width": args.camera_size,
        "tactile_height": args.tactile_size,
        "tactile_width": args.tactile_size,
        "sample_rate": args.sample_rate,
        "ambiguous_prob": args.ambiguous_prob,
        "shuffle_button_sounds": args.shuffle_button_sounds,
        "privileged_target": args.privileged_target,
        "privileged_target_offset": args.privileged_target_offset,
        "privileged_target_jitter": args.privileged_target_jitter,
        "privileged_match": args.privileged_match,
        "privileged_identity": args.privileged_identity,
        **({"start_spread": tuple(args.start_spread)} if args.start_spread else {}),
    }


def _record(args: argparse.Namespace) -> int:
    from lerobot_fuse.sim.recorder import record_dataset

    summary = record_dataset(
        args.task,
        args.episodes,
        args.out,
        repo_id=args.repo_id,
        vision_only=args.vision_only,
        seed=args.seed,
        keep_failures=args.keep_failures,
        vcodec=args.vcodec,
        perturbation=args.perturbation,
        bag_search=args.bag_search,
        bag_aim=args.bag_aim,
        tabletop_search=args.tabletop_search,
        policy=args.policy,
        expert_share=args.expert_share,
        takeover_steps=args.takeover_steps,
        n_action_steps=args.n_action_steps,
        instruction=args.instruction,
        **_env_kwargs(args),
    )
    print(
        f"wrote {summary.episodes} episodes, {summary.frames} frames to {summary.root} "
        f"({summary.frames_per_second:.1f} frames/s, {summary.failed_attempts} failed attempts skipped)"
    )
    if summary.policy_successes is not None:
        print(f"the policy succeeded in {summary.policy_successes} of its {args.episodes} rollouts")
    return 0


def _render(args: argparse.Namespace) -> int:
    from lerobot_fuse.sim.video import render_episode, write_animation

    frames, info = render_episode(
        args.task, seed=args.seed, tile=args.tile, instruction=args.instruction, **_env_kwargs(args)
    )
    path = write_animation(frames, args.out)
    outcome = "success" if info["is_success"] else "wrong target" if info["is_wrong_target"] else "no success"
    print(f"wrote {len(frames)} frames to {path} (expert episode: {outcome})")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Adds the `sim` subcommand (with `record` and `render`) to the project's command line."""
    sim = subparsers.add_parser("sim", help="the fuse_sim multisensory simulator")
    actions = sim.add_subparsers(dest="sim_command", required=True)

    record = actions.add_parser("record", help="record expert demonstrations as a LeRobotDataset v3")
    _add_env_arguments(record)
    record.add_argument("--episodes", type=int, required=True, help="number of episodes")
    record.add_argument("--out", required=True, help="data set root directory (must not exist)")
    record.add_argument("--repo-id", default=None, help="data set repo id (default fuse_sim/<task>)")
    record.add_argument("--vision-only", action="store_true", help="cameras, state, action and task only")
    record.add_argument("--keep-failures", action="store_true", help="keep episodes the expert failed")
    record.add_argument(
        "--vcodec", default="h264", help="camera video codec (default h264; LeRobot's: libsvtav1)"
    )
    record.add_argument(
        "--perturbation",
        type=float,
        default=0.0,
        help="std (m) of random pushes to the executed long moves; the expert's own action is recorded, so "
        "the data show recoveries (default 0)",
    )
    record.add_argument(
        "--bag-search",
        choices=("random", "in_order"),
        default="random",
        help="bag: the expert feels the pockets in random order (default) or left to right, leaving a "
        "wrong pocket straight for the next (a one-frame policy can imitate only the latter)",
    )
    record.add_argument(
        "--bag-aim",
        choices=("exact", "layout"),
        default="exact",
        help="bag: the expert aims for each pocket's object (default), which the closed bag hides, or for "
        "the pocket's place in the bag's fixed layout, which the cameras and state tell",
    )
    record.add_argument(
        "--tabletop-search",
        choices=("direct", "by_touch"),
        default="direct",
        help="tabletop: the expert goes straight for the named object (default) or, where the command names "
        "a material and several objects look like the target, grasps them left to right until it feels it",
    )
    record.add_argument(
        "--policy",
        default=None,
        metavar="CHECKPOINT",
        help="tabletop, or bag with --bag-search in_order: this policy checkpoint acts and the expert "
        "labels every state it reaches (DAgger); every episode is kept",
    )
    record.add_argument(
        "--expert-share",
        type=float,
        default=0.0,
        help="with --policy: probability that a step executes the expert's action instead (default 0)",
    )
    record.add_argument(
        "--takeover-steps",
        type=int,
        default=0,
        metavar="N",
        help="with --policy: wherever the policy draws a new action chunk, the expert drives a copy of the "
        "simulator for up to N steps, each takeover its own episode (what chunked policies need; default 0: "
        "label every visited state)",
    )
    record.add_argument(
        "--n-action-steps",
        type=int,
        default=None,
        metavar="N",
        help="with --policy: actions executed per drawn chunk instead of the checkpoint's (as "
        "lerobot-eval --policy.n_action_steps; 1 replans every step)",
    )
    record.set_defaults(func=_record)

    render = actions.add_parser("render", help="write a GIF/MP4 of an expert episode with every sensor")
    _add_env_arguments(render)
    render.add_argument("--out", required=True, help="output file, .gif or .mp4")
    render.add_argument("--tile", type=int, default=128, help="tile size in pixels (default 128)")
    render.set_defaults(func=_render)
