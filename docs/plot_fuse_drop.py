"""Draws docs/fuse_drop.png from docs/fuse_drop.json: tabletop success of FuSe variants at `--scale cpu`.

Usage: python docs/plot_fuse_drop.py docs/fuse_drop.json docs/fuse_drop.png

One group of bars per training variant, one bar per evaluation setting, each `lerobot-eval` on the JSON's
`episodes` new scenes (a run's own `episodes` where it has one) with its 95% Wilson interval; a dashed line
at `threshold` (default 70, the issue's mark; null: none). docs/ambiguous_prompts.json uses it too.
"""

import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lerobot_fuse.recipes.results import wilson_interval  # noqa: E402


def main(source: str, target: str) -> None:
    data = json.loads(open(source).read())
    runs, settings, episodes = data["runs"], data["settings"], data["episodes"]
    threshold = data.get("threshold", 70)
    width = 0.8 / len(settings)
    figure, axis = plt.subplots(figsize=(11, 5))
    for column, setting in enumerate(settings):
        offsets = [index + (column - (len(settings) - 1) / 2) * width for index in range(len(runs))]
        rates, errors = [], [[], []]
        for run in runs:
            successes, scenes = run["successes"][column], run.get("episodes", episodes)
            rate = 100 * successes / scenes
            low, high = (100 * bound for bound in wilson_interval(successes, scenes))
            rates.append(rate)
            errors[0].append(rate - low)
            errors[1].append(high - rate)
        axis.bar(offsets, rates, width, yerr=errors, capsize=3, label=setting, color=f"C{column}")
        for offset, rate in zip(offsets, rates, strict=True):
            axis.text(offset, 2, f"{rate:.0f}", ha="center", fontsize=7, color="white")
    if threshold is not None:
        axis.axhline(threshold, color="gray", ls="--", lw=0.8)
        label = f"dashed: the issue's {threshold}%"
        axis.text(len(runs) - 0.5, threshold + 1, label, color="gray", fontsize=7, ha="right")
    axis.set_xticks(range(len(runs)), [run["label"] for run in runs], fontsize=8, rotation=25, ha="right")
    if all(run.get("episodes", episodes) == episodes for run in runs):
        axis.set_ylabel(f"success on {episodes} new scenes (%)")
    else:
        axis.set_ylabel("success on new scenes (%)")
    # Headroom above 100% keeps the legend off the bars.
    axis.set_ylim(0, 118)
    axis.set_yticks(range(0, 101, 20))
    axis.legend(fontsize=8, loc="upper center", ncol=len(settings))
    axis.set_title(data["title"], fontsize=10)
    figure.tight_layout()
    figure.savefig(target, dpi=120)


if __name__ == "__main__":
    main(*sys.argv[1:3])
