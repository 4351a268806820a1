"""FuSe against the bare SmolVLA it wraps: training step time, select_action latency, peak memory.

For each backbone size, both policies are built from the same backbone checkpoint with the same cameras,
state, action chunk and batch. Timings are measured side by side in one process, interleaving the two
policies repetition by repetition so machine load affects both alike; each FuSe figure is printed with
its ratio to SmolVLA's. Peak memory of one training step is measured in a fresh child process per policy
(the step's activations, gradients and optimizer state: on CPU the peak resident size sampled every
millisecond above the size before the step; on GPU `torch.cuda.max_memory_allocated` above the allocation before),
since a process's peak cannot be reset.

Usage:
    .venv/bin/python benchmarks/bench_policy.py --sizes tiny base --encoders small paper --batch 2 --reps 3

`--input-checks` times FuSe's preprocessor + select_action on a raw observation with and without its
input checks (`lerobot_fuse.policy.input_checks`) instead.

`--encoders small` uses the test suite's tiny tactile/audio encoders; `paper` the paper's ViT-S/16 at 224
and ResNet-26 at 128x128 with 16 audio tokens and 24 readouts.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("USE_TF", "0")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

SAMPLE_RATE = 8000


def _features(image_side: int):
    from lerobot.configs import FeatureType, PolicyFeature

    visual, state = FeatureType.VISUAL, FeatureType.STATE
    features = {"observation.images.primary": PolicyFeature(visual, (3, image_side, image_side))}
    for side in ("left", "right"):
        for suffix in ("", "_background"):
            features[f"observation.tactile.{side}{suffix}"] = PolicyFeature(visual, (3, 64, 64))
    features["observation.audio.waveform"] = PolicyFeature(state, (SAMPLE_RATE,))
    features["observation.state"] = PolicyFeature(state, (8,))
    return features, {"action": PolicyFeature(FeatureType.ACTION, (7,))}


def build(kind: str, backbone: Path, encoders: str, device: str):
    """Returns (policy, preprocessor) for kind 'smolvla' or 'fuse'."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig  # registers "smolvla"

    base = PreTrainedConfig.from_pretrained(backbone)
    assert isinstance(base, SmolVLAConfig)
    image_side = base.resize_imgs_with_padding[0]
    inputs, outputs = _features(image_side)
    torch.manual_seed(0)
    if kind == "smolvla":
        from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
        from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors

        base.vlm_model_name = str(backbone / base.vlm_model_name)
        base.input_features = {k: v for k, v in inputs.items() if "tactile" not in k and "audio" not in k}
        base.output_features = outputs
        base.chunk_size = base.n_action_steps = 4
        base.device = device
        base.train_expert_only = False  # the same trainable trunk as FuSe's default
        policy = SmolVLAPolicy(base)
        pre, _ = make_smolvla_pre_post_processors(base)
        return policy.to(device), pre
    from fuse_fixtures import TINY_OVERRIDES

    from lerobot_fuse.policy.configuration_fuse import FuseConfig
    from lerobot_fuse.policy.modeling_fuse import FusePolicy
    from lerobot_fuse.policy.processor_fuse import make_fuse_pre_post_processors

    overrides = dict(TINY_OVERRIDES) if encoders == "small" else {}
    overrides.update(audio_sample_rate=SAMPLE_RATE)
    if encoders == "small":
        overrides["tactile_size"] = 32
    config = FuseConfig(
        backbone_path=str(backbone),
        device=device,
        push_to_hub=False,
        input_features=inputs,
        output_features=outputs,
        **overrides,
    )
    policy = FusePolicy(config)
    pre, _ = make_fuse_pre_post_processors(config)
    return policy.to(device), pre


def make_batch(batch_size: int, image_side: int) -> dict:
    from fuse_fixtures import TASKS

    inputs, _ = _features(image_side)
    batch = {k: torch.rand(batch_size, *f.shape) for k, f in inputs.items()}
    batch["observation.audio.waveform"] = batch["observation.audio.waveform"] * 2 - 1
    batch["action"] = torch.randn(batch_size, 4, 7)
    batch["action_is_pad"] = torch.zeros(batch_size, 4, dtype=torch.bool)
    batch["task"] = [list(TASKS)[i % len(TASKS)] for i in range(batch_size)]
    return batch


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def train_step_time(policy, batch: dict, optimizer, device: str) -> float:
    policy.train()
    _sync(device)
    start = time.perf_counter()
    optimizer.zero_grad()
    loss, _ = policy.forward(batch)
    loss.backward()
    optimizer.step()
    _sync(device)
    return time.perf_counter() - start


def act_time(policy, observation: dict, device: str) -> float:
    # As in lerobot-eval: eval mode, no autograd (a train-mode call after a train step measured noise).
    policy.eval()
    policy.reset()
    _sync(device)
    start = time.perf_counter()
    with torch.no_grad():
        policy.select_action(observation)  # an empty queue: one full chunk prediction
    _sync(device)
    return time.perf_counter() - start


class _RssSampler:
    """Largest resident set size seen by a background thread sampling every millisecond."""

    def __init__(self):
        import threading

        import psutil

        self._process = psutil.Process()
        self.peak = self._process.memory_info().rss
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self._process.memory_info().rss)
            time.sleep(0.001)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def _peak_child(kind: str, backbone: str, encoders: str, device: str, batch_size: int, queue) -> None:
    import psutil

    policy, pre = build(kind, Path(backbone), encoders, device)
    side = (
        policy.config if kind == "smolvla" else policy.model.backbone.smolvla_config
    ).resize_imgs_with_padding[0]
    batch = pre(make_batch(batch_size, side))
    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
        before = torch.cuda.memory_allocated()
        train_step_time(policy, batch, optimizer, device)
        queue.put((torch.cuda.max_memory_allocated() - before) / 2**20)
        return
    before = psutil.Process().memory_info().rss
    with _RssSampler() as sampler:
        train_step_time(policy, batch, optimizer, device)
    queue.put((sampler.peak - before) / 2**20)


def peak_memory_mb(kind: str, backbone: Path, encoders: str, device: str, batch_size: int) -> float:
    context = mp.get_context("spawn")
    queue = context.Queue()
    child = context.Process(
        target=_peak_child, args=(kind, str(backbone), encoders, device, batch_size, queue)
    )
    child.start()
    child.join()
    if child.exitcode != 0:
        raise RuntimeError(f"peak-memory child for {kind} failed with exit code {child.exitcode}")
    return queue.get(timeout=10)


def run(size: str, encoders: str, batch_size: int, reps: int, device: str, workdir: Path) -> list[str]:
    from lerobot_fuse.tiny_backbone import make_tiny_backbone

    backbone = workdir / f"backbone_{size}"
    if not (backbone / "config.json").exists():
        make_tiny_backbone(backbone, size=size)
    policies = {kind: build(kind, backbone, encoders, device) for kind in ("smolvla", "fuse")}
    image_side = policies["smolvla"][0].config.resize_imgs_with_padding[0]
    raw = make_batch(batch_size, image_side)
    batches = {kind: pre({**raw}) for kind, (_, pre) in policies.items()}
    observations = {kind: {k: v for k, v in b.items() if k != "action"} for kind, b in batches.items()}
    optimizers = {
        kind: torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
        for kind, (policy, _) in policies.items()
    }
    times = {(kind, what): [] for kind in policies for what in ("train", "act")}
    for rep in range(reps + 1):  # the first repetition warms up and is dropped
        # Alternate which policy goes first, so neither always inherits the other's allocator state.
        for kind in list(policies) if rep % 2 else list(policies)[::-1]:
            policy = policies[kind][0]
            step = train_step_time(policy, batches[kind], optimizers[kind], device)
            act = act_time(policy, observations[kind], device)
            if rep:
                times[(kind, "train")].append(step)
                times[(kind, "act")].append(act)
    memory = {kind: peak_memory_mb(kind, backbone, encoders, device, batch_size) for kind in policies}
    params = {
        kind: sum(p.numel() for p in policy.parameters()) / 1e6 for kind, (policy, _) in policies.items()
    }
    rows = []
    for what, unit in (("train", "train step (s)"), ("act", "select_action (s)")):
        base = statistics.median(times[("smolvla", what)])
        fuse = statistics.median(times[("fuse", what)])
        rows.append(f"| {size} | {encoders} | {unit} | {base:.4f} | {fuse:.4f} | {fuse / base:.2f}x |")
    rows.append(
        f"| {size} | {encoders} | peak memory of a train step (MiB) | {memory['smolvla']:.0f} | {memory['fuse']:.0f} | "
        f"{memory['fuse'] / memory['smolvla']:.2f}x |"
    )
    rows.append(
        f"| {size} | {encoders} | parameters (M) | {params['smolvla']:.2f} | {params['fuse']:.2f} | "
        f"{params['fuse'] / params['smolvla']:.2f}x |"
    )
    return rows


def check_cost(size: str, encoders: str, batch_size: int, reps: int, device: str, workdir: Path) -> list[str]:
    """FuSe's preprocessor + select_action on a raw observation, with and without the input checks.

    The two pipelines differ only by `FuseInputCheckProcessorStep`; they are timed interleaved, in eval
    mode without autograd, on the same raw observation (no action: an acting transition).
    """
    import dataclasses

    from lerobot.processor import TransitionKey

    from lerobot_fuse.policy.input_checks import FuseInputCheckProcessorStep
    from lerobot_fuse.tiny_backbone import make_tiny_backbone

    backbone = workdir / f"backbone_{size}"
    if not (backbone / "config.json").exists():
        make_tiny_backbone(backbone, size=size)
    policy, checked = build("fuse", backbone, encoders, device)
    unchecked = dataclasses.replace(
        checked, steps=[s for s in checked.steps if not isinstance(s, FuseInputCheckProcessorStep)]
    )
    assert len(unchecked.steps) == len(checked.steps) - 1
    side = policy.model.backbone.smolvla_config.resize_imgs_with_padding[0]
    raw = {k: v for k, v in make_batch(batch_size, side).items() if not k.startswith("action")}
    pipelines = {"without checks": unchecked, "with checks": checked}
    times = {name: [] for name in pipelines}
    check_step = next(s for s in checked.steps if isinstance(s, FuseInputCheckProcessorStep))
    step_times = []
    for rep in range(reps + 1):
        for name in list(pipelines) if rep % 2 else list(pipelines)[::-1]:
            _sync(device)
            start = time.perf_counter()
            observation = pipelines[name]({**raw})
            elapsed = time.perf_counter() - start
            if rep:
                times[name].append(elapsed + act_time(policy, observation, device))
        start = time.perf_counter()
        check_step({TransitionKey.OBSERVATION: raw})
        if rep:
            step_times.append(time.perf_counter() - start)
    without, with_checks = (statistics.median(times[n]) for n in pipelines)
    return [
        f"| {size} | {encoders} | preprocess + select_action (s) | {without:.4f} (without checks) | "
        f"{with_checks:.4f} (with checks) | {with_checks / without:.3f}x |",
        f"| {size} | {encoders} | the input check step alone (s) | - | {statistics.median(step_times):.6f} | - |",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["tiny"], choices=["tiny", "base"])
    parser.add_argument("--encoders", nargs="+", default=["small", "paper"], choices=["small", "paper"])
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "lerobot_fuse_bench")
    parser.add_argument(
        "--input-checks",
        action="store_true",
        help="instead: FuSe's preprocess + select_action with and without the input checks",
    )
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    print(
        f"device={args.device} batch={args.batch} reps={args.reps} torch_threads={torch.get_num_threads()}",
        flush=True,
    )
    print("| backbone | encoders | measure | SmolVLA | FuSe | FuSe / SmolVLA |")
    print("| --- | --- | --- | --- | --- | --- |")
    measure = check_cost if args.input_checks else run
    for size in args.sizes:
        for encoders in args.encoders:
            for row in measure(size, encoders, args.batch, args.reps, args.device, args.workdir):
                print(row, flush=True)


if __name__ == "__main__":
    main()
