"""Draws docs/backbone_seeds.png from docs/backbone_seeds.json: success per backbone seed and recipe.

Usage: python docs/plot_backbone_seeds.py docs/backbone_seeds.json docs/backbone_seeds.png (also
docs/dagger_tabletop.json -> docs/dagger_tabletop.png)

The JSON holds {"setting": str, "recipes": {recipe: {backbone seed: [successes, episodes]}}}; each bar is
one `lerobot-eval` on 50 new scenes with its 95% Wilson interval.
"""

import json
import sys
import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lerobot_fuse.recipes.results import wilson_interval  # noqa: E402


def main(source: str, target: str) -> None:
    data = json.loads(open(source).read())
    recipes = data["recipes"]
    seeds = sorted({seed for runs in recipes.values() for seed in runs}, key=int)
    width = 0.8 / len(recipes)
    # The legend sits below the axes (a row per recipe), so the figure grows with it and covers no bar.
    legend_height = 0.2 * len(recipes)
    figure, axis = plt.subplots(figsize=(7.5, 4.2 + legend_height))
    for index, (recipe, runs) in enumerate(recipes.items()):
        xs, rates, errors = [], [], [[], []]
        for position, seed in enumerate(seeds):
            if seed not in runs:
                continue
            successes, episodes = runs[seed]
            rate = 100 * successes / episodes
            low, high = (100 * bound for bound in wilson_interval(successes, episodes))
            xs.append(position + (index - (len(recipes) - 1) / 2) * width)
            rates.append(rate)
            errors[0].append(rate - low)
            errors[1].append(high - rate)
        axis.bar(xs, rates, width, yerr=errors, capsize=3, label=recipe)
    axis.axhline(80, color="gray", ls="--", lw=0.8)
    axis.set_xticks(range(len(seeds)), [f"backbone seed {seed}" for seed in seeds])
    axis.set(ylabel="success, % of 50 new scenes", ylim=(0, 100))
    axis.set_title(textwrap.fill(data["setting"], 110), fontsize=8)
    figure.legend(*axis.get_legend_handles_labels(), fontsize=8, loc="lower center", ncol=1)
    figure.tight_layout(rect=(0, (legend_height + 0.1) / (4.2 + legend_height), 1, 1))
    figure.savefig(target, dpi=110)


if __name__ == "__main__":
    main(*sys.argv[1:3])
