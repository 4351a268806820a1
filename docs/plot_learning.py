"""Draws docs/learning_tabletop.png from docs/learning_tabletop.json (the "Learnability" runs).

Usage: python docs/plot_learning.py docs/learning_tabletop.json docs/learning_tabletop.png [ROWS]

ROWS (optional, comma-separated row numbers, e.g. 12,28,39) keeps only those rows' runs (every training
seed of each), for a figure that shows the current recipe against its predecessors.
"""

import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _row_number(label: str) -> str:
    # Labels start with their row: "12: ..." or "12, training seed 1".
    return label.split(":")[0].split(",")[0].strip()


def main(source: str, target: str, rows: str | None = None) -> None:
    data = json.loads(open(source).read())
    runs = data["runs"]
    if rows:
        kept = set(rows.split(","))
        runs = [run for run in runs if _row_number(run["label"]) in kept]
    # The legend takes a row per two runs: the figure grows with it rather than covering the axes.
    legend_height = 0.17 * ((len(runs) + 1) // 2)
    figure, (success_axis, gap_axis) = plt.subplots(1, 2, figsize=(11, 4.7 + legend_height))
    colours = plt.get_cmap("tab20").colors
    markers = "osD^v"
    for index, run in enumerate(runs):
        # One style per run in both panels (runs without a probed gap would shift a shared cycle); past
        # 20 runs the colours repeat with another marker and a dashed line.
        style = {
            "marker": markers[index // 20 % len(markers)],
            "ls": "-" if index < 20 else "--",
            "color": colours[(2 * index) % 20 + (2 * index) // 20 % 2],
            "label": run["label"],
        }
        steps = [int(s) for s in run["success"]]
        success_axis.plot(steps, list(run["success"].values()), **style)
        if run.get("task_gap"):
            gap_steps = [int(s) for s in run["task_gap"]]
            gap_axis.plot(gap_steps, list(run["task_gap"].values()), **style)
    success_axis.axhline(80, color="gray", ls="--", lw=0.8)
    success_axis.set(xlabel="training steps (batch 16)", ylabel="success, % of 50 new scenes", ylim=(0, 100))
    success_axis.set_title("fuse_sim tabletop, new scenes, lerobot-eval", fontsize=10)
    gap_axis.set(xlabel="training steps", ylabel="loss(other frames' instructions) - loss")
    gap_axis.set_title("grounding: loss gap, instructions swapped", fontsize=10)
    handles, labels = success_axis.get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower center", ncol=2, fontsize=7.5)
    figure.tight_layout(rect=(0, (legend_height + 0.3) / (4.7 + legend_height), 1, 1))
    figure.savefig(target, dpi=110)


if __name__ == "__main__":
    main(*sys.argv[1:4])
