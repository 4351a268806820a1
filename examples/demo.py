"""The main demo (`make demo`): FuSe trained with LeRobot's own `lerobot-train` on CPU, offline, in minutes.

1. writes a tiny random SmolVLA backbone (`lerobot-fuse make-tiny-backbone`);
2. records multisensory demonstrations of the bag task in `fuse_sim` (`lerobot-fuse sim record`);
3. finetunes FuSe on them with `lerobot-train --policy.type=fuse` (a few hundred steps);
4. plots the three losses (`losses.png`) and prints what the trained policy says it touches and hears.

Usage:
    python examples/demo.py --out demo_out [--steps 300] [--episodes 16]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent
LOSS_PATTERN = re.compile(
    r"step:(\d+) .*?loss_bc:([\d.]+) loss_generative:([\d.]+) loss_contrastive:([\d.]+)"
)


def run(command: list[str], log: Path | None = None) -> str:
    """Runs a command offline, streaming its output (and keeping it in `log`)."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "USE_TF": "0", "TOKENIZERS_PARALLELISM": "false"}
    print("$", " ".join(command), flush=True)
    lines = []
    with subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    ) as proc:
        for line in proc.stdout:
            lines.append(line)
            if "step:" in line or "Recording" in line or "Error" in line or "FuSe" in line:
                print(line.rstrip()[-200:], flush=True)
    if log is not None:
        log.write_text("".join(lines))
    if proc.returncode:
        sys.exit(
            f"command failed with exit code {proc.returncode}: {' '.join(command)}\n{''.join(lines[-40:])}"
        )
    return "".join(lines)


def parse_losses(train_log: str) -> dict[str, list[float]]:
    """Step and the three losses from lerobot-train's log lines."""
    curves: dict[str, list[float]] = {"step": [], "bc": [], "generative": [], "contrastive": []}
    for match in LOSS_PATTERN.finditer(train_log):
        for key, value in zip(curves, match.groups(), strict=True):
            curves[key].append(float(value))
    return curves


def plot_losses(curves: dict[str, list[float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 3))
    for ax, key in zip(axes, ("bc", "generative", "contrastive"), strict=True):
        ax.plot(curves["step"], curves[key])
        ax.set_title(f"{key} loss")
        ax.set_xlabel("step")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo_out"))
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--batch-size", type=int, default=8)
    args = parser.parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    backbone, data, train = out / "backbone", out / "data", out / "train"
    if not (backbone / "config.json").exists():
        run([str(BIN / "lerobot-fuse"), "make-tiny-backbone", str(backbone)])
    if not (data / "meta" / "info.json").exists():
        run(
            [
                str(BIN / "lerobot-fuse"),
                "sim",
                "record",
                "--task",
                "bag",
                "--episodes",
                str(args.episodes),
                "--out",
                str(data),
                "--repo-id",
                "fuse_sim/bag",
                "--seed",
                "0",
            ]
        )
    checkpoint = train / "checkpoints" / "last" / "pretrained_model"
    if not checkpoint.exists():
        from lerobot_fuse.backbones.tiny_backbone import cpu_policy_flags

        run(
            [
                str(BIN / "lerobot-train"),
                "--policy.type=fuse",
                f"--policy.backbone_path={backbone}",
                "--dataset.repo_id=fuse_sim/bag",
                f"--dataset.root={data}",
                "--policy.push_to_hub=false",
                "--policy.device=cpu",
                f"--steps={args.steps}",
                f"--batch_size={args.batch_size}",
                "--log_freq=10",
                f"--save_freq={args.steps}",
                "--num_workers=0",
                "--wandb.enable=false",
                "--policy.scheduler_warmup_steps=20",
                "--policy.optimizer_lr=1e-3",
                f"--output_dir={train}",
                *cpu_policy_flags(),  # the sample rate comes from the data set
            ],
            log=out / "train.log",
        )
    curves = parse_losses((out / "train.log").read_text())
    plot_losses(curves, out / "losses.png")
    print("\nloss       first    last")
    for key in ("bc", "generative", "contrastive"):
        print(f"{key:<11}{curves[key][0]:7.3f}  {curves[key][-1]:7.3f}")
    print(f"loss curves: {out / 'losses.png'}")

    from lerobot_fuse.describe import describe_frames
    from lerobot_fuse.language import COMMAND_ORDER, LanguageTable

    table = LanguageTable.from_dataset_root(data)
    frames = [5, 25]
    for sensors in (("tactile",), ("tactile", "audio")):
        for record in describe_frames(checkpoint, data, "fuse_sim/bag", frames, sensors):
            truth = table.entry(record["task"]).commands[
                COMMAND_ORDER.index(",".join(sorted(sensors, key=("visual", "tactile", "audio").index)))
            ]
            print(
                f"[{'+'.join(sensors)}] frame {record['frame']}: said {record['description']!r}; "
                f"the data set's command: {truth!r}"
            )


if __name__ == "__main__":
    main()
