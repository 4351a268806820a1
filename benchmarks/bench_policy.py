"""FuSe against the bare backbone it wraps: training step time, select_action latency, peak memory.

For each backbone (`--backbones smolvla pi0 pi05 multi_task_dit`) and size, both policies are built from the
same backbone checkpoint (`lerobot-fuse make-tiny-backbone --backbone B --size S`, random weights) with the
same cameras, state, action chunk and batch; both are fed the same batch from FuSe's preprocessor (the bare
policy reads its cameras, state, tokens and actions from it; preprocessing is not timed). Timings are measured side by side in one process, interleaving the two
policies repetition by repetition so machine load affects both alike; each FuSe figure is printed with
its ratio to the bare backbone's. On a CPU the process's CPU time is printed too: on a machine shared with other
jobs it moves much less with their load than the wall-clock time does. Peak memory of one training step is measured in a fresh child process per policy
(the step's activations, gradients and optimizer state: on CPU the peak resident size sampled every
millisecond above the size before the step; on GPU `torch.cuda.max_memory_allocated` above the allocation before),
since a process's peak cannot be reset.

FuSe's training modes are compared in the same run: `--fuse-modes` lists them, each `LAYOUT:K` (the
`auxiliary_pass_layout` and `generative_combinations_per_step`), or `default` (the config's defaults),
`faithful` (packed:7, every combination every step) and `masked` (masked:7, the layout before issue 10:
every auxiliary pass the whole prefix). The modes share one FuSe model (only the two fields change
between steps), so they cost no extra memory and see the same weights' shapes.

`multi_task_dit` (`--sizes tiny` or `base`: LeRobot's default DiT over CLIP ViT-B/16's architecture, random
weights, since LeRobot publishes no checkpoint of it) compares FuSe with LeRobot's own `MultiTaskDiTPolicy`
loaded from the same checkpoint
(`MultiTaskDiTBackbone.load_bare_policy`, with FuSe's action chunk and denoising steps). Its train step reads
FuSe's batch with the state given LeRobot's observation-step axis (`bare_train_batch`); its select_action
reads FuSe's observation as it is (LeRobot's `select_action` fills the observation queues that its
`predict_action_chunk` stacks). Its CLIP vision encoder is frozen, as FuSe's default
`freeze_vision_encoder=true` freezes FuSe's (LeRobot's policy has no such option), so both train the same
modules of the checkpoint.

Usage:
    .venv/bin/python benchmarks/bench_policy.py --backbones smolvla pi0 pi05 --sizes tiny base \
        --encoders small paper --batch 2 --reps 3 --fuse-modes masked faithful default

`--sizes base` for pi0/pi05 is the published architecture (gemma_2b + gemma_300m, SigLIP So400m at 224;
LeRobot's own config and classes, random init, no download); `--sizes small` is LeRobot's smallest
(`paligemma_variant=gemma_300m`), handled the same way. One float32 copy of the base weights is about
13 GB, so each is built once (base in bfloat16, LeRobot's `dtype="bfloat16"`: SigLIP and the norms stay
float32; small in float32) and both policies use that one module: FuSe is built around it and the bare
LeRobot policy is constructed on the meta device and handed FuSe's core (`build_shared_base`). Train
steps there only with `--base-train`, and then with the PaliGemma trunk frozen for both (`train_vlm=false`,
`train_expert_only=true`: AdamW over 3B parameters does not fit in 24 GiB); memory is the process's peak
resident size around each step (`--no-memory` is implied).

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


NAMED_MODES = {"faithful": "packed:7", "masked": "masked:7"}


def mode_overrides(mode: str) -> dict:
    """FuseConfig fields of a `--fuse-modes` entry."""
    if mode == "default":
        return {}
    layout, _, combinations = NAMED_MODES.get(mode, mode).partition(":")
    return {"auxiliary_pass_layout": layout, "generative_combinations_per_step": int(combinations)}


# Sizes a backbone can be built at (`make-tiny-backbone --size`); the others take every `--sizes` choice.
BACKBONE_SIZES = {"multi_task_dit": ("tiny", "base"), "smolvla": ("tiny", "cpu", "base")}


def check_size(backbone_type: str, size: str) -> None:
    """Raises ValueError when `size` is not one `backbone_type` can be built at."""
    sizes = BACKBONE_SIZES.get(backbone_type)
    if sizes is not None and size not in sizes:
        raise ValueError(
            f"--sizes {size!r} is not available for {backbone_type}: it supports {', '.join(sizes)} only "
            "(no cpu size is defined for it)"
        )


def image_side(config) -> int:
    """Side of the square images the backbone's config resizes cameras to."""
    if getattr(config, "resize_imgs_with_padding", None):
        return config.resize_imgs_with_padding[0]
    if getattr(config, "image_resize_shape", None):  # multi_task_dit
        return config.image_resize_shape[0]
    return config.image_resolution[0]


def bare_train_batch(backbone_type: str, batch: dict) -> dict:
    """FuSe's preprocessed training batch as the bare policy's `forward` reads it.

    LeRobot's `MultiTaskDiTPolicy` reads the state with an observation-step axis, (B, 1, state), as its data
    loader gives it (`n_obs_steps=1`; it stacks the cameras itself). The other backbones read FuSe's batch
    as it is.
    """
    if backbone_type != "multi_task_dit":
        return batch
    from lerobot.utils.constants import OBS_STATE

    return {**batch, OBS_STATE: batch[OBS_STATE][:, None]}


def build(
    kind: str,
    backbone: Path,
    encoders: str,
    device: str,
    mode: str = "default",
    backbone_type: str = "smolvla",
):
    """Returns (policy, FuSe preprocessor) for kind 'bare' (the LeRobot backbone policy) or 'fuse'."""
    from lerobot.configs import PreTrainedConfig

    from lerobot_fuse.backbones import backbone_spec

    adapter = backbone_spec(backbone_type).adapter_class()
    base = PreTrainedConfig.from_pretrained(backbone)
    inputs, outputs = _features(image_side(base))
    torch.manual_seed(0)
    fuse, pre = _build_fuse(backbone, backbone_type, encoders, device, mode, inputs, outputs)
    if kind == "fuse":
        return fuse, pre
    fuse_config = fuse.config
    del fuse
    bare_inputs = {k: v for k, v in inputs.items() if "tactile" not in k and "audio" not in k}
    if backbone_type == "multi_task_dit":
        policy = adapter.load_bare_policy(
            backbone,
            input_features=bare_inputs,
            output_features=outputs,
            horizon=fuse_config.chunk_size,
            n_action_steps=fuse_config.n_action_steps,
            num_inference_steps=fuse_config.num_denoising_steps,
            num_integration_steps=fuse_config.num_denoising_steps,
            device=device,
        )
        if fuse_config.freeze_vision_encoder:  # as FuSe's adapter freezes its CLIP vision
            from lerobot_fuse.backbones.multi_task_dit import freeze_clip_vision

            freeze_clip_vision(policy.observation_encoder)
        return policy.to(device), pre
    base.input_features = bare_inputs
    base.output_features = outputs
    base.chunk_size = base.n_action_steps = 4
    base.device = device
    base.train_expert_only = False  # the same trainable trunk as FuSe's default
    if backbone_type == "smolvla":
        from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

        base.vlm_model_name = str(backbone / base.vlm_model_name)
        policy = SmolVLAPolicy(base)
    else:
        from lerobot_fuse.backbones.paligemma import PaliGemmaSizes

        policy = adapter.policy_class(base, sizes=PaliGemmaSizes.load(backbone))
    return policy.to(device), pre


def _build_fuse(
    backbone: Path, backbone_type: str, encoders: str, device: str, mode: str, inputs, outputs, **fields
):
    from fuse_fixtures import TINY_OVERRIDES

    from lerobot_fuse.policy.configuration_fuse import FuseConfig
    from lerobot_fuse.policy.modeling_fuse import FusePolicy
    from lerobot_fuse.policy.processor_fuse import make_fuse_pre_post_processors

    overrides = dict(TINY_OVERRIDES) if encoders == "small" else {}
    overrides.update(audio_sample_rate=SAMPLE_RATE)
    if encoders == "small":
        overrides["tactile_size"] = 32
    overrides.update(mode_overrides(mode))
    overrides.update(fields)
    config = FuseConfig(
        backbone_type=backbone_type,
        backbone_path=str(backbone),
        # A published-size pi0/pi05 checkpoint is written as a config only (no random 13 GB file).
        load_backbone_weights=(backbone / "model.safetensors").is_file(),
        device=device,
        push_to_hub=False,
        input_features=inputs,
        output_features=outputs,
        **overrides,
    )
    policy = FusePolicy(config)
    pre, _ = make_fuse_pre_post_processors(config)
    return policy.to(device), pre


def build_shared_base(backbone: Path, backbone_type: str, encoders: str, device: str, train: bool) -> dict:
    """FuSe at a LeRobot pi0/pi05 size and the bare LeRobot policy sharing one core (one copy of weights).

    Returns {"bare": (policy, preprocessor), "fuse": (policy, preprocessor)} as `build` gives them.
    """
    from lerobot.configs import PreTrainedConfig

    from lerobot_fuse.backbones import backbone_spec

    base = PreTrainedConfig.from_pretrained(backbone)
    inputs, outputs = _features(image_side(base))
    torch.manual_seed(0)
    # LeRobot builds the model in float32 and then casts it (13 GB at the base size before the cast): with
    # the config's dtype as the default dtype its parameters are created in that dtype directly.
    default_dtype = torch.get_default_dtype()
    torch.set_default_dtype(getattr(torch, base.dtype))
    try:
        extra = {"train_vlm": False} if train else {}
        fuse, pre = _build_fuse(
            backbone, backbone_type, encoders, device, "default", inputs, outputs, **extra
        )
    finally:
        torch.set_default_dtype(default_dtype)
    # What LeRobot keeps in float32 (its cast touches only the PaliGemma + expert trunk, which keeps SigLIP
    # and the norms in float32 itself): the core's action and state projections, and FuSe's own modules.
    for name, child in fuse.model.backbone.core.named_children():
        if name != "paligemma_with_expert":
            child.float()
    for name, child in fuse.model.named_children():
        if name != "backbone":
            child.float()
    base.input_features = {k: v for k, v in inputs.items() if "tactile" not in k and "audio" not in k}
    base.output_features = outputs
    base.chunk_size = base.n_action_steps = 4
    base.train_expert_only = train  # FuSe's core was built with the same setting
    base.device = "meta"  # the shell only: its own core is never materialised
    with torch.device("meta"):
        bare = backbone_spec(backbone_type).adapter_class().policy_class(base)
    bare.model = fuse.model.backbone.core
    bare.config.device = device
    return {"bare": (bare, pre), "fuse": (fuse, pre)}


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


def train_step_time(policy, batch: dict, optimizer, device: str) -> tuple[float, float]:
    """(wall-clock, process CPU) seconds of one training step."""
    policy.train()
    _sync(device)
    start, cpu = time.perf_counter(), time.process_time()
    optimizer.zero_grad()
    loss, _ = policy.forward(batch)
    loss.backward()
    optimizer.step()
    _sync(device)
    return time.perf_counter() - start, time.process_time() - cpu


def act_time(policy, observation: dict, device: str) -> tuple[float, float]:
    """(wall-clock, process CPU) seconds of one chunk prediction."""
    # As in lerobot-eval: eval mode, no autograd (a train-mode call after a train step measured noise).
    policy.eval()
    policy.reset()
    _sync(device)
    start, cpu = time.perf_counter(), time.process_time()
    with torch.no_grad():
        policy.select_action(observation)  # an empty queue: one full chunk prediction
    _sync(device)
    return time.perf_counter() - start, time.process_time() - cpu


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


def _peak_child(
    kind: str,
    backbone: str,
    encoders: str,
    device: str,
    batch_size: int,
    mode: str,
    backbone_type: str,
    queue,
) -> None:
    import psutil
    from lerobot.configs import PreTrainedConfig

    policy, pre = build(kind, Path(backbone), encoders, device, mode, backbone_type)
    batch = pre(make_batch(batch_size, image_side(PreTrainedConfig.from_pretrained(backbone))))
    if kind == "bare":
        batch = bare_train_batch(backbone_type, batch)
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


def peak_memory_mb(
    kind: str,
    backbone: Path,
    encoders: str,
    device: str,
    batch_size: int,
    mode: str = "default",
    backbone_type: str = "smolvla",
) -> float:
    context = mp.get_context("spawn")
    queue = context.Queue()
    child = context.Process(
        target=_peak_child,
        args=(kind, str(backbone), encoders, device, batch_size, mode, backbone_type, queue),
    )
    child.start()
    child.join()
    if child.exitcode != 0:
        raise RuntimeError(f"peak-memory child for {kind} failed with exit code {child.exitcode}")
    return queue.get(timeout=10)


def run(
    size: str,
    encoders: str,
    batch_size: int,
    reps: int,
    device: str,
    workdir: Path,
    modes: list[str],
    memory: bool = True,
    backbone_type: str = "smolvla",
    base_train: bool = False,
) -> list[str]:
    from lerobot_fuse.backbones.tiny_backbone import make_tiny_backbone

    check_size(backbone_type, size)
    shared = size in ("small", "base") and backbone_type in ("pi0", "pi05")
    backbone = workdir / f"{backbone_type}_{size}"
    if not (backbone / "config.json").exists():
        make_tiny_backbone(backbone, size=size, backbone=backbone_type)
    if shared:
        from lerobot.configs import PreTrainedConfig

        from lerobot_fuse.backbones import backbone_spec

        backbone_spec(backbone_type).adapter_class()  # imports (registers) LeRobot's config class
        config = PreTrainedConfig.from_pretrained(backbone)
        # bfloat16 only where float32 does not fit: on a CPU without native bfloat16 matmuls (AVX2 here)
        # they run 46-246x slower than float32 ones (benchmarks/bench_matmul_dtype.py).
        dtype = "bfloat16" if size == "base" else "float32"
        if config.dtype != dtype:
            config.dtype = dtype
            config.save_pretrained(backbone)
        policies = build_shared_base(backbone, backbone_type, encoders, device, base_train)
    else:
        policies = {
            kind: build(kind, backbone, encoders, device, backbone_type=backbone_type)
            for kind in ("bare", "fuse")
        }
    train = base_train or not shared
    raw = make_batch(batch_size, image_side(policies["bare"][0].config))
    # One preprocessed batch for both (the bare policy ignores FuSe's keys).
    batch = policies["fuse"][1]({**raw})
    batches = {"bare": bare_train_batch(backbone_type, batch), "fuse": batch}
    # Both act on FuSe's observation as it is (multi_task_dit's select_action adds the step axis itself).
    observation = {k: v for k, v in batch.items() if k != "action"}
    observations = {kind: observation for kind in policies}
    optimizers = {
        kind: torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
        for kind, (policy, _) in policies.items()
    }
    if shared:  # one optimizer over FuSe's parameters (the shared core's included): one copy of its state
        optimizers["bare"] = optimizers["fuse"]
    fuse_config = policies["fuse"][0].config
    defaults = {name: getattr(fuse_config, name) for name in mode_overrides("masked:7")}
    # Every measured variant: SmolVLA, then each FuSe mode (one model, its mode's fields set per step).
    variants = [("bare", "bare", {})] + [
        (f"fuse {mode}", "fuse", {**defaults, **mode_overrides(mode)}) for mode in modes
    ]
    measures = ("train", "act", "train_cpu", "act_cpu")
    times = {(name, what): [] for name, _, _ in variants for what in measures}
    rss: dict[str, float] = {}
    for rep in range(reps + 1):  # the first repetition warms up and is dropped
        # Alternate the order, so no variant always inherits another's allocator state.
        for name, kind, fields in variants if rep % 2 else variants[::-1]:
            policy = policies[kind][0]
            for field_name, value in fields.items():
                setattr(policy.config, field_name, value)
            with _RssSampler() as sampler:
                before = sampler.peak
                step = train_step_time(policy, batches[kind], optimizers[kind], device) if train else None
                act = act_time(policy, observations[kind], device)
            # In-process, since the policies share their weights (no child builds its own); after the
            # warm-up, which allocates the optimizer state for whichever variant happens to run first.
            if shared and rep:
                rss[name] = max(rss.get(name, 0.0), (sampler.peak - before) / 2**20)
            if rep:
                for what, measured in (("train", step), ("act", act)):
                    if measured is not None:
                        times[(name, what)].append(measured[0])
                        times[(name, f"{what}_cpu")].append(measured[1])
    names = [name for name, _, _ in variants]
    peaks = {}
    if memory and not shared:
        peaks["bare"] = peak_memory_mb(
            "bare", backbone, encoders, device, batch_size, "default", backbone_type
        )
        for mode in modes:
            peaks[f"fuse {mode}"] = peak_memory_mb(
                "fuse", backbone, encoders, device, batch_size, mode, backbone_type
            )
    params = {
        kind: sum(p.numel() for p in policy.parameters()) / 1e6 for kind, (policy, _) in policies.items()
    }

    def row(measure: str, values: dict[str, float], digits: int) -> str:
        base = values["bare"]
        # No ratio to a baseline that rounds to zero (an in-process RSS growth can be 0 MiB).
        cells = [f"{base:.{digits}f}"] + [
            f"{values[name]:.{digits}f}" + (f" ({values[name] / base:.2f}x)" if round(base, digits) else "")
            for name in names[1:]
        ]
        return f"| {backbone_type} {size} | {encoders} | {measure} | " + " | ".join(cells) + " |"

    rows = [f"| backbone | encoders | measure | bare {backbone_type} | {' | '.join(names[1:])} |"]
    rows.append("| --- " * (4 + len(modes)) + "|")
    units = [("train", "train step (s)"), ("act", "select_action (s)")]
    if device == "cpu":  # on a shared CPU the process's own CPU time is the steadier figure
        units += [("train_cpu", "train step, CPU time (s)"), ("act_cpu", "select_action, CPU time (s)")]
    for what, unit in units:
        if times[(names[0], what)]:
            rows.append(row(unit, {name: statistics.median(times[(name, what)]) for name in names}, 4))
    if memory and not shared:
        rows.append(row("peak memory of a train step (MiB)", peaks, 0))
    if shared:
        import resource

        steps = "train step + select_action" if train else "select_action"
        rows.append(row(f"peak RSS above the weights, {steps} (MiB)", rss, 0))
        peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        rows.append(
            f"| {backbone_type} {size} | {encoders} | process peak RSS (GiB) | {peak_gib:.1f} (both) |"
        )
        trainable = {
            kind: sum(p.numel() for p in policy.parameters() if p.requires_grad) / 1e6
            for kind, (policy, _) in policies.items()
        }
        rows.append(row("trainable parameters (M)", {name: trainable[kind] for name, kind, _ in variants}, 2))
    rows.append(
        row("parameters (M)", {name: params[kind] for name, kind, _ in variants}, 2),
    )
    return rows


def check_cost(size: str, encoders: str, batch_size: int, reps: int, device: str, workdir: Path) -> list[str]:
    """FuSe's preprocessor + select_action on a raw observation, with and without the input checks.

    The two pipelines differ only by `FuseInputCheckProcessorStep`; they are timed interleaved, in eval
    mode without autograd, on the same raw observation (no action: an acting transition).
    """
    import dataclasses

    from lerobot.processor import TransitionKey

    from lerobot_fuse.backbones.tiny_backbone import make_tiny_backbone
    from lerobot_fuse.policy.input_checks import FuseInputCheckProcessorStep

    backbone = workdir / f"smolvla_{size}"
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
    parser.add_argument(
        "--backbones",
        nargs="+",
        default=["smolvla"],
        choices=["smolvla", "pi0", "pi05", "multi_task_dit"],
    )
    parser.add_argument("--sizes", nargs="+", default=["tiny"], choices=["tiny", "cpu", "small", "base"])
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
    parser.add_argument(
        "--fuse-modes",
        nargs="+",
        default=["default"],
        help="FuSe modes side by side: default, faithful, masked or LAYOUT:K (e.g. packed:3)",
    )
    parser.add_argument("--no-memory", action="store_true", help="skip the peak-memory child processes")
    parser.add_argument(
        "--base-train",
        action="store_true",
        help="pi0/pi05 at --sizes small/base: also time a train step (PaliGemma trunk frozen for both)",
    )
    args = parser.parse_args()
    for mode in args.fuse_modes:
        mode_overrides(mode)  # fail early on a malformed entry
    for backbone_type in args.backbones:  # fail early on a size a backbone lacks
        for size in args.sizes:
            try:
                check_size(backbone_type, size)
            except ValueError as error:
                parser.error(str(error))
    args.workdir.mkdir(parents=True, exist_ok=True)
    print(
        f"device={args.device} batch={args.batch} reps={args.reps} torch_threads={torch.get_num_threads()}",
        flush=True,
    )
    runs = [(b, s, e) for b in args.backbones for s in args.sizes for e in args.encoders]
    for backbone_type, size, encoders in runs:
        if args.input_checks:
            rows = [
                "| backbone | encoders | measure | SmolVLA | FuSe | FuSe / SmolVLA |",
                "| --- " * 6 + "|",
            ]
            rows += check_cost(size, encoders, args.batch, args.reps, args.device, args.workdir)
        else:
            rows = run(
                size,
                encoders,
                args.batch,
                args.reps,
                args.device,
                args.workdir,
                args.fuse_modes,
                memory=not args.no_memory,
                backbone_type=backbone_type,
                base_train=args.base_train,
            )
        for row in rows:
            print(row, flush=True)


if __name__ == "__main__":
    main()
