"""LeRobot's own `lerobot-train` on a tiny multisensor data set: train, resume, finetune, load, act."""

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import psutil
import pytest
import torch
from fuse_fixtures import BACKBONE_TYPES, SAMPLE_RATE, raw_batch

from lerobot_fuse.backbones.tiny_backbone import cpu_policy_flags

LEROBOT_TRAIN = str(Path(sys.executable).with_name("lerobot-train"))


def run_train(args: list[str]) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "USE_TF": "0", "TOKENIZERS_PARALLELISM": "false"}
    result = subprocess.run([LEROBOT_TRAIN, *args], capture_output=True, text=True, env=env, timeout=600)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-4000:]
    return output


def run_process_group(command: list[str], env: dict[str, str], timeout: float) -> tuple[int | None, str]:
    """Runs `command` and returns its exit code and output.

    On timeout every process it started, at any depth, gets SIGABRT first, so that each Python process
    prints where it is stuck (`PYTHONFAULTHANDLER`), then SIGKILL; the exit code is then None and the
    output holds those stacks. The processes are found by parent links, not by session: torchrun starts
    each worker in a session of its own, and a kill of torchrun's session left the workers holding the
    output pipe, so that reading it never ended (the 2026-12-22 CI hung 90 min there). They are aborted one
    at a time, workers first: they share one pipe, and aborted at once their stacks came out interleaved
    character by character (2026-12-18 CI).
    """
    env = {**env, "PYTHONFAULTHANDLER": "1"}
    with subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True
    ) as process:
        try:
            output, _ = process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            # Taken before any signal: once a parent dies its children are re-parented and out of reach.
            # psutil lists them by parent links, parents before their children.
            tree = [
                process.pid,
                *(child.pid for child in psutil.Process(process.pid).children(recursive=True)),
            ]
            for pid in reversed(tree):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGABRT)
                time.sleep(0.5)  # lets this process write its stack before the next one starts
            time.sleep(2)
            for pid in tree:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            try:
                output, _ = process.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                # A process started after the snapshot still holds the pipe: stop reading rather than wait.
                output = f"(the output pipe was still open 20 s after the kill; processes {tree})"
            return None, output
    return process.returncode, output


def two_step_args(
    backbone_dir: Path, dataset_root: Path, out: Path, backbone_type: str = "smolvla"
) -> list[str]:
    """lerobot-train arguments of two FuSe steps on the tiny data set, offline, on CPU."""
    return [
        "--policy.type=fuse",
        f"--policy.backbone_type={backbone_type}",
        f"--policy.backbone_path={backbone_dir}",
        "--dataset.repo_id=local/fuse_tiny",
        f"--dataset.root={dataset_root}",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--steps=2",
        "--batch_size=2",
        "--save_freq=2",
        "--log_freq=1",
        "--num_workers=0",
        "--wandb.enable=false",
        f"--output_dir={out}",
        *cpu_policy_flags(),  # the sample rate comes from the data set's feature info
    ]


@pytest.fixture(scope="module", params=BACKBONE_TYPES)
def trained_run(request, tiny_backbones, dataset_root, tmp_path_factory) -> Path:
    """A two-step lerobot-train run on each backbone."""
    backbone_type = request.param
    out = tmp_path_factory.mktemp("runs") / f"fuse_{backbone_type}"
    output = run_train(two_step_args(tiny_backbones(backbone_type), dataset_root, out, backbone_type))
    for part in ("loss_bc:", "loss_generative:", "loss_contrastive:"):
        assert part in output
    assert "FuSe ignores data set features it has no encoder for: observation.imu" in output
    return out


def test_checkpoint_loads_and_acts(trained_run):
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_fuse.policy.modeling_fuse import FusePolicy

    checkpoint = trained_run / "checkpoints" / "last" / "pretrained_model"
    policy = FusePolicy.from_pretrained(checkpoint)
    assert (
        policy.config.audio_sample_rate == SAMPLE_RATE
    )  # adopted from the data set, not the 44.1 kHz default
    preprocessor, postprocessor = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    saved = json.loads((checkpoint / "policy_preprocessor.json").read_text())
    language = next(s for s in saved["steps"] if s["registry_name"] == "fuse_language_processor")
    assert "Grab the silver keys." in language["config"]["language_table"]["instructions"]
    observation = raw_batch(1)
    for key in ("action", "action_is_pad"):
        observation.pop(key)
    observation = {k: (v[0] if isinstance(v, torch.Tensor) else v[0]) for k, v in observation.items()}
    action = postprocessor(policy.select_action(preprocessor(observation)))
    assert action.shape == (1, 7)
    assert torch.isfinite(action).all()
    # The instruction given at run time is used verbatim (no sampling without actions).
    assert len(policy._action_queue) == policy.config.n_action_steps - 1


def test_resume_continues_the_run(trained_run):
    config = trained_run / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    output = run_train([f"--config_path={config}", "--resume=true", "--steps=3", "--log_freq=1"])
    assert "step:3 " in output and "step:1 " not in output
    assert (trained_run / "checkpoints" / "000003").is_dir()


def test_finetune_from_a_fuse_checkpoint(trained_run, dataset_root, tmp_path):
    from safetensors.torch import load_file

    checkpoint = trained_run / "checkpoints" / "000002" / "pretrained_model"
    out = tmp_path / "finetune"
    run_train(
        [
            f"--policy.path={checkpoint}",
            "--dataset.repo_id=local/fuse_tiny",
            f"--dataset.root={dataset_root}",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            "--steps=1",
            "--batch_size=2",
            "--save_freq=1",
            "--num_workers=0",
            "--wandb.enable=false",
            "--policy.optimizer_lr=1e-7",
            f"--output_dir={out}",
        ]
    )
    before = load_file(str(checkpoint / "model.safetensors"))
    after = load_file(str(out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"))
    # One AdamW step of lr 1e-7 moves a weight by about 1e-7: the run started from the checkpoint's weights,
    # not from the backbone plus fresh FuSe modules (which differ by ~1e-1).
    for key in ("model.tactile_encoder.proj.weight", "model.decoder.lm_head.weight"):
        assert (before[key] - after[key]).abs().max() < 1e-5
        assert (before[key] - after[key]).abs().max() > 0


def test_describe_command_matches_the_policy(trained_run, dataset_root):
    from lerobot_fuse.describe import describe_frames

    checkpoint = trained_run / "checkpoints" / "last" / "pretrained_model"
    records = describe_frames(checkpoint, dataset_root, "local/fuse_tiny", [0, 7], ("tactile", "audio"))
    assert [(r["frame"], r["episode"]) for r in records] == [(0, 0), (7, 1)]
    assert records[0]["task"] == "Grab the silver keys." and records[1]["task"] == "Grab the yellow block."
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "USE_TF": "0"}
    cli = str(Path(sys.executable).with_name("lerobot-fuse"))
    result = subprocess.run(
        [
            cli,
            "describe",
            f"--policy-path={checkpoint}",
            f"--dataset-root={dataset_root}",
            "--repo-id=local/fuse_tiny",
            "--frames",
            "0",
            "7",
            "--sensors=tactile,audio",
        ],
        capture_output=True,
        env=env,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr.decode()[-3000:]
    # Bytes, not text mode: an untrained decoder may emit a carriage return, which text mode turns into a
    # line break.
    lines = [line for line in result.stdout.decode().split("\n") if line.startswith("frame ")]
    assert lines == [
        f"frame {r['frame']} (episode {r['episode']}, task {r['task']!r}): {r['description']}"
        for r in records
    ]
    bad = subprocess.run(
        [
            cli,
            "describe",
            f"--policy-path={checkpoint}",
            f"--dataset-root={dataset_root}",
            "--repo-id=local/fuse_tiny",
            "--sensors=smell",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert bad.returncode != 0 and "sensors must be a non-empty subset" in bad.stderr


def test_a_hung_run_is_stopped_with_every_process_stack():
    # A parent and the child it started both sleep past the timeout, as torchrun and a stuck worker would;
    # the child runs in a session of its own, as torchrun starts its workers. The parent sleeps only once
    # the child runs, so that both exist when the timeout comes.
    child = "import time\nprint('child running', flush=True)\ntime.sleep(120)"
    parent = (
        "import subprocess, sys, time\n"
        f"child = subprocess.Popen([sys.executable, '-c', {child!r}], stdout=subprocess.PIPE, text=True,\n"
        "                         start_new_session=True)\n"
        "child.stdout.readline()\n"
        "time.sleep(120)"
    )
    started = time.monotonic()
    returncode, output = run_process_group([sys.executable, "-c", parent], dict(os.environ), timeout=10)
    assert returncode is None
    assert time.monotonic() - started < 60
    assert output.count("Fatal Python error: Aborted") == 2, output
    # Each stack, whole, names the line its process sleeps on: the parent's fifth, the child's third.
    assert 'File "<string>", line 5 in <module>' in output, output
    assert 'File "<string>", line 3 in <module>' in output, output


def test_two_process_cpu_training_with_torchrun(backbone_dir, dataset_root, tmp_path):
    # torchrun starts two lerobot-train processes; LeRobot's Accelerator joins them over gloo on CPU.
    out = tmp_path / "ddp"
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "USE_TF": "0",
        "TOKENIZERS_PARALLELISM": "false",
        "OMP_NUM_THREADS": "1",
    }
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2"]
    args = two_step_args(backbone_dir, dataset_root, out)
    # A 2-step run takes 10-60 s here. Once (2026-12-18 CI) a run hung until the timeout and could not be
    # made to hang again in 16 reruns; a hung attempt is reported with every process's stack and retried
    # once, so that a second hang fails and a single one is still seen.
    returncode, output = run_process_group([*torchrun, LEROBOT_TRAIN, *args], env, timeout=240)
    if returncode is None:
        warnings.warn(f"torchrun hung for 240 s and is retried; its stacks:\n{output[-6000:]}", stacklevel=1)
        shutil.rmtree(out, ignore_errors=True)
        returncode, output = run_process_group([*torchrun, LEROBOT_TRAIN, *args], env, timeout=240)
    assert returncode is not None, f"torchrun hung twice; the stacks of the second hang:\n{output[-6000:]}"
    assert returncode == 0, output[-4000:]
    assert "Effective batch size: 2 x 2 = 4" in output, output[-4000:]
    assert "loss_contrastive:" in output
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()


def test_finetuning_a_checkpoint_on_another_recording_reads_that_recordings_sensor_files(
    tabletop_fuse_checkpoint, tmp_path
):
    # A DAgger round: `--policy.path` on a new data set in the sensor-file layout. LeRobot rebuilds the
    # preprocessor from the checkpoint; its sensor-file step must read the new set's files (the old set
    # has one episode, so episode 1 of the new one is missing there) and its language table gain the new
    # set's tasks.
    from lerobot_fuse.language import LANGUAGE_TABLE_PATH, LanguageTable
    from lerobot_fuse.sim.recorder import record_dataset

    data = tmp_path / "bag"
    record_dataset("bag", 2, data, repo_id="sim/bag", seed=7, progress=False)
    out = tmp_path / "round"
    output = run_train(
        [
            f"--policy.path={tabletop_fuse_checkpoint}",
            "--dataset.repo_id=sim/bag",
            f"--dataset.root={data}",
            "--policy.push_to_hub=false",
            "--policy.device=cpu",
            "--steps=3",
            "--batch_size=8",
            "--save_freq=3",
            "--log_freq=1",
            "--num_workers=0",
            "--wandb.enable=false",
            f"--output_dir={out}",
        ]
    )
    assert "loss_contrastive:" in output
    saved = json.loads((out / "checkpoints/last/pretrained_model/policy_preprocessor.json").read_text())
    steps = {s["registry_name"]: s["config"] for s in saved["steps"]}
    assert steps["fuse_sensor_files_processor"]["root"] == str(data)
    tasks = steps["fuse_language_processor"]["language_table"]["instructions"]
    bag_tasks = LanguageTable.load(data / LANGUAGE_TABLE_PATH).instructions
    old = json.loads((tabletop_fuse_checkpoint / "policy_preprocessor.json").read_text())
    old_tasks = next(s for s in old["steps"] if s["registry_name"] == "fuse_language_processor")
    assert set(bag_tasks) - set(old_tasks["config"]["language_table"]["instructions"])
    assert set(bag_tasks) | set(old_tasks["config"]["language_table"]["instructions"]) == set(tasks)


def test_a_recorded_training_root_reaches_only_steps_loaded_from_a_checkpoint(
    tabletop_fuse_checkpoint, tmp_path
):
    # The root a checkpoint-built policy records must not leak into steps FuSe's factory builds later in
    # the same process (a test sequence, or reproduce's in-process runs), nor outlive a policy built
    # without a data set.
    from types import SimpleNamespace

    from lerobot_fuse.policy.modeling_fuse import FusePolicy
    from lerobot_fuse.policy.processor_fuse import make_fuse_pre_post_processors
    from lerobot_fuse.sensor_files import FuseSensorFilesProcessorStep
    from lerobot_fuse.training_dataset import training_dataset_root

    new, other = str(tmp_path / "new"), str(tmp_path / "other")
    policy = FusePolicy.from_pretrained(tabletop_fuse_checkpoint, dataset_meta=SimpleNamespace(root=new))
    assert training_dataset_root() == new
    assert FuseSensorFilesProcessorStep(root="saved").root == new
    # Taken once: a step built directly afterwards (as a user would) keeps its own root.
    assert FuseSensorFilesProcessorStep(root="mine").root == "mine"
    FusePolicy.from_pretrained(tabletop_fuse_checkpoint, dataset_meta=SimpleNamespace(root=new))
    preprocessor, _ = make_fuse_pre_post_processors(policy.config, dataset_meta=SimpleNamespace(root=other))
    step = next(s for s in preprocessor.steps if isinstance(s, FuseSensorFilesProcessorStep))
    assert step.root == other and training_dataset_root() is None
    FusePolicy.from_pretrained(tabletop_fuse_checkpoint, dataset_meta=SimpleNamespace(root=new))
    FusePolicy.from_pretrained(tabletop_fuse_checkpoint)  # lerobot-eval: no data set
    assert training_dataset_root() is None and FuseSensorFilesProcessorStep(root="saved").root == "saved"


def test_switching_the_generative_match_on_over_a_checkpoint_makes_acting_tokenise_the_commands(
    tabletop_fuse_checkpoint, tmp_path
):
    # `lerobot-train --policy.path=CKPT --policy.match_token=true --policy.match_source=generative`: LeRobot
    # rebuilds CKPT's preprocessor, whose language step was saved without commands at inference; acting
    # with the new policy would then miss the command tokens its match token reads (a KeyError at eval).
    from types import SimpleNamespace

    from lerobot.processor import PolicyProcessorPipeline

    from lerobot_fuse.policy.configuration_fuse import FuseConfig
    from lerobot_fuse.policy.modeling_fuse import FusePolicy
    from lerobot_fuse.policy.processor_fuse import FuseLanguageProcessorStep
    from lerobot_fuse.training_dataset import set_training_dataset_root

    def language_step_after(config: FuseConfig | None) -> FuseLanguageProcessorStep:
        kwargs = {} if config is None else {"config": config}
        meta = SimpleNamespace(root=str(tmp_path))
        FusePolicy.from_pretrained(tabletop_fuse_checkpoint, dataset_meta=meta, **kwargs)
        pipeline = PolicyProcessorPipeline.from_pretrained(
            tabletop_fuse_checkpoint, config_filename="policy_preprocessor.json"
        )
        return next(s for s in pipeline.steps if isinstance(s, FuseLanguageProcessorStep))

    saved = FuseConfig.from_pretrained(tabletop_fuse_checkpoint)
    assert not saved.reads_commands_when_acting
    try:
        assert not language_step_after(None).commands_at_inference
        switched = FuseConfig.from_pretrained(tabletop_fuse_checkpoint)
        switched.match_token, switched.match_source = True, "generative"
        assert language_step_after(switched).commands_at_inference
        # Taken once, like the root: a step built afterwards keeps its own flag.
        assert not FuseLanguageProcessorStep().commands_at_inference
    finally:
        set_training_dataset_root(None)
