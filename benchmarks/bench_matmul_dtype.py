"""bfloat16 against float32 matmuls on this machine: why `bench_policy.py` builds pi0/pi05 small in float32.

LeRobot builds pi0/pi05 in bfloat16 by default (`dtype="bfloat16"`). On a CPU without AVX-512 BF16 or AMX,
torch has no native bfloat16 matmul kernel and a bfloat16 step can be far slower than a float32 one. This
times a trunk-shaped matmul (tokens x width @ width x mlp) in both dtypes, interleaved repetition by
repetition in one process, and prints each dtype's time with its ratio to float32, forward and backward.

Usage:
    .venv/bin/python benchmarks/bench_matmul_dtype.py --tokens 256 --width 1024 --mlp 4096 --reps 5
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch


def matmul_seconds(dtype: torch.dtype, tokens: int, width: int, mlp: int, backward: bool) -> float:
    """Seconds of one (tokens, width) @ (width, mlp) product, with its backward pass when asked."""
    generator = torch.Generator().manual_seed(0)
    inputs = torch.randn(tokens, width, generator=generator).to(dtype).requires_grad_(backward)
    weight = torch.randn(width, mlp, generator=generator).to(dtype).requires_grad_(backward)
    start = time.perf_counter()
    out = inputs @ weight
    if backward:
        out.sum().backward()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tokens", type=int, default=256)
    parser.add_argument("--width", type=int, default=1024)
    parser.add_argument("--mlp", type=int, default=4096)
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    dtypes = {"float32": torch.float32, "bfloat16": torch.bfloat16}
    print(
        f"torch {torch.__version__}, threads={torch.get_num_threads()}, cpu capability "
        f"{torch.backends.cpu.get_cpu_capability()}, shape ({args.tokens}x{args.width}) @ "
        f"({args.width}x{args.mlp})"
    )
    print("| pass | float32 (s) | bfloat16 (s) |")
    print("| --- | --- | --- |")
    for backward in (False, True):
        times = {name: [] for name in dtypes}
        for rep in range(args.reps + 1):  # the first repetition warms up and is dropped
            for name, dtype in dtypes.items() if rep % 2 else reversed(dtypes.items()):
                seconds = matmul_seconds(dtype, args.tokens, args.width, args.mlp, backward)
                if rep:
                    times[name].append(seconds)
        base, other = (statistics.median(times[name]) for name in dtypes)
        label = "forward + backward" if backward else "forward"
        print(f"| {label} | {base:.4f} | {other:.4f} ({other / base:.1f}x) |")


if __name__ == "__main__":
    main()
