"""Draws docs/bag_touch.png from docs/bag_touch.json: bag-task success per condition.

Usage: python docs/plot_bag_touch.py docs/bag_touch.json docs/bag_touch.png

Each bar is `lerobot-eval` on 50 new bag scenes (200 where its label says so) with its 95% Wilson
interval; the lighter part on top is the partial successes (the target touched). The dashed line is
what a policy that cannot feel reaches by picking a pocket at random (one in three).
"""

import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lerobot_fuse.recipes.results import wilson_interval  # noqa: E402


def main(source: str, target: str) -> None:
    data = json.loads(open(source).read())
    runs = data["runs"]
    # A fixed width per bar keeps the labels legible as conditions are added.
    figure, axis = plt.subplots(figsize=(max(12, 0.3 * len(runs)), 6))
    for index, run in enumerate(runs):
        successes, partial, episodes = run["successes"], run.get("partial", 0), run["episodes"]
        rate = 100 * successes / episodes
        low, high = (100 * bound for bound in wilson_interval(successes, episodes))
        color = f"C{run.get('color', index)}"
        axis.bar(index, rate, color=color, yerr=[[rate - low], [high - rate]], capsize=4)
        axis.bar(index, 100 * partial / episodes, bottom=rate, color=color, alpha=0.3)
        axis.text(index, high + 2, f"{rate:.0f}%", ha="center", fontsize=8)
    axis.axhline(100 / 3, color="gray", ls="--", lw=0.8)
    axis.text(len(runs) - 0.5, 100 / 3 + 1.5, "random pocket", color="gray", fontsize=7, ha="right")
    axis.set_xticks(range(len(runs)), [run["label"] for run in runs], fontsize=7, rotation=55, ha="right")
    axis.set_ylabel("success on new bag scenes (%)")
    axis.set_ylim(0, 100)
    axis.set_title(data.get("title", "bag task"), fontsize=10)
    figure.tight_layout()
    figure.savefig(target, dpi=120)


if __name__ == "__main__":
    main(*sys.argv[1:3])
