"""Draws docs/target_precision.png from docs/target_precision.json: success against the target's error.

Usage: python docs/plot_target_precision.py docs/target_precision.json docs/target_precision.png

Each point is one `lerobot-eval` on 50 new scenes with its 95% Wilson interval; the x axis is the standard
deviation per axis of the error on the target's x, y in the state (per-episode offset and per-frame jitter
added in quadrature), the marker tells which kind of error it was.
"""

import json
import math
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lerobot_fuse.recipes.results import wilson_interval  # noqa: E402


def main(source: str, target: str) -> None:
    data = json.loads(open(source).read())
    figure, axis = plt.subplots(figsize=(7.0, 4.2))
    kinds = {"held": ("o", "per-episode offset"), "jitter": ("s", "per-frame jitter"), "both": ("^", "both")}
    shown = set()
    for run in data["runs"]:
        offset, jitter = run["offset_cm"], run["jitter_cm"]
        kind = "both" if offset and jitter else "jitter" if jitter else "held"
        error = math.hypot(offset, jitter)
        successes, episodes = run["successes"], run["episodes"]
        rate = 100 * successes / episodes
        low, high = (100 * bound for bound in wilson_interval(successes, episodes))
        marker, name = kinds[kind]
        axis.errorbar(
            error,
            rate,
            yerr=[[rate - low], [high - rate]],
            fmt=marker,
            capsize=3,
            color=f"C{list(kinds).index(kind)}",
            label=None if kind in shown else name,
        )
        shown.add(kind)
        axis.annotate(run["label"], (error, rate), textcoords="offset points", xytext=(6, 4), fontsize=7)
    axis.axhline(80, color="gray", ls="--", lw=0.8)
    axis.axvline(data["grounding_estimate_error_cm_per_axis"], color="C3", ls=":", lw=1)
    axis.text(
        data["grounding_estimate_error_cm_per_axis"] + 0.05,
        90,
        "grounding's estimate",
        color="C3",
        fontsize=7,
    )
    axis.set_xlabel("error of the target's x, y in the state (cm, std per axis)")
    axis.set_ylabel("success on 50 new tabletop scenes (%)")
    axis.set_ylim(0, 100)
    axis.set_xlim(-0.3, data["grounding_estimate_error_cm_per_axis"] + 1.2)
    axis.set_title("How precise a target must be for the expert to use it", fontsize=10)
    axis.legend(fontsize=8, loc="lower left")
    figure.tight_layout()
    figure.savefig(target, dpi=120)


if __name__ == "__main__":
    main(*sys.argv[1:3])
