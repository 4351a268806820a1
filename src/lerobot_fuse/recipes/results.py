"""`DIR/results.md`, `DIR/results.json` and `DIR/results.png` from a reproduction run's outputs."""

from __future__ import annotations

import json
import math
from pathlib import Path

from lerobot_fuse.recipes.evaluation import two_stage_summary

CONDITION_LABELS = {
    "fuse": "FuSe",
    "vision_only": "Vision-only finetune",
    "scratch": "FuSe from scratch",
    "no_aux": "FuSe, no aux losses",
    "contrastive_only": "Contrastive only",
    "generative_only": "Generative only",
    "pretrained": "Pretrained, not finetuned",
}


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95% Wilson score interval of a success rate (0..1); (0, 1) when n is 0."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def fisher_exact_p(successes_a: int, n_a: int, successes_b: int, n_b: int) -> float:
    """Two-sided p-value of Fisher's exact test that two success rates are equal.

    Sums the hypergeometric probabilities of every table with the observed margins that is no more likely
    than the observed one (the usual two-sided rule, as `scipy.stats.fisher_exact`).
    """
    for name, k, n in (("a", successes_a, n_a), ("b", successes_b, n_b)):
        if not 0 <= k <= n:
            raise ValueError(f"successes_{name} must be within 0..n_{name}, found {k} of {n}")
    total = successes_a + successes_b

    def probability(k: int) -> float:
        return math.comb(n_a, k) * math.comb(n_b, total - k) / math.comb(n_a + n_b, total)

    observed = probability(successes_a)
    tables = range(max(0, total - n_b), min(total, n_a) + 1)
    # The relative tolerance keeps tables that tie with the observed one despite rounding.
    return min(1.0, sum(p for p in map(probability, tables) if p <= observed * (1 + 1e-9)))


def episode_outcomes(eval_info: dict) -> tuple[int, int, int]:
    """(n, successes, partial-only successes) of a LeRobot eval info from a `fuse_sim` evaluation.

    fuse_sim's reward is 1 while successful and 0.5 while partially successful, so an episode whose
    maximum reward is 0.5 had a partial success only.
    """
    successes, rewards = [], []
    for task in eval_info["per_task"]:
        successes += task["metrics"]["successes"]
        rewards += task["metrics"]["max_rewards"]
    n = len(successes)
    full = sum(bool(s) for s in successes)
    partial = sum((not s) and r >= 0.5 for s, r in zip(successes, rewards, strict=True))
    return n, full, partial


def format_rate(k: int, n: int) -> str:
    """The rate k/n as a percentage with its 95% Wilson interval ("40% [17, 69]"); "n/a" when n is 0."""
    low, high = wilson_interval(k, n)
    return f"{100 * k / n:.0f}% [{100 * low:.0f}, {100 * high:.0f}]" if n else "n/a"


def collect(out: Path, settings: dict[str, dict], conditions: list[str]) -> dict:
    """Gathers every evaluation of a run into one dict (written as results.json)."""
    results: dict = {"evaluate": {}, "two_stage": {}, "describe": {}}
    for condition in conditions:
        for setting in settings:
            info_path = out / "eval" / condition / setting / "eval_info.json"
            if info_path.is_file():
                n, full, partial = episode_outcomes(json.loads(info_path.read_text()))
                results["evaluate"].setdefault(setting, {})[condition] = {
                    "n": n,
                    "success": full,
                    "partial": partial,
                }
        two_stage = out / "two_stage" / f"{condition}.json"
        if two_stage.is_file():
            # Counted again from the episode records, so files written by older versions score alike.
            summary = two_stage_summary(json.loads(two_stage.read_text())["episodes"])
            results["two_stage"][condition] = {
                "n": summary["n_episodes"],
                "success": summary["successes"],
                "partial": summary["partial_successes"],
                "skipped_first_stage": summary["skipped_first_stage"],
                "descriptions_correct": summary["descriptions_correct"],
            }
        describe = out / "describe" / f"{condition}.json"
        if describe.is_file():
            results["describe"][condition] = json.loads(describe.read_text())["per_combination"]
    return results


def write_markdown(results: dict, settings: dict[str, dict], path: Path, header: str) -> None:
    """Writes the paper-like tables: success (and partial) with n and a 95% Wilson interval."""
    lines = [header, ""]
    conditions = [c for c in CONDITION_LABELS if any(c in r for r in results["evaluate"].values())]
    lines += [
        "## Success rate per task and condition",
        "",
        "Cells: success rate [95% Wilson interval], then success-or-partial (the target touched or the first "
        "stage done), n = episodes.",
        "",
        "| task | n | " + " | ".join(CONDITION_LABELS[c] for c in conditions) + " |",
        "| --- | --- | " + " | ".join("---" for _ in conditions) + " |",
    ]
    for setting, spec in settings.items():
        row = results["evaluate"].get(setting, {})
        if not row:
            continue
        n = max(r["n"] for r in row.values())
        cells = []
        for condition in conditions:
            r = row.get(condition)
            cells.append(
                f"{format_rate(r['success'], r['n'])}; {100 * (r['success'] + r['partial']) / r['n']:.0f}%"
                if r
                else "-"
            )
        lines.append(f"| {spec['label']} | {n} | " + " | ".join(cells) + " |")
    if results["two_stage"]:
        lines += [
            "",
            "## Two-stage compositional task (press the unseen blue button, describe its sound, re-prompt)",
            "",
            "| condition | n | full task | first stage (incl. full) | description names the sound | "
            "matching button without the first stage |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for condition, r in results["two_stage"].items():
            first = r["success"] + r["partial"]
            lines.append(
                f"| {CONDITION_LABELS[condition]} | {r['n']} | {format_rate(r['success'], r['n'])} | "
                f"{format_rate(first, r['n'])} | {format_rate(r['descriptions_correct'], r['n'])} | "
                f"{format_rate(r['skipped_first_stage'], r['n'])} |"
            )
    if results["describe"]:
        combos = list(next(iter(results["describe"].values())))
        lines += [
            "",
            "## describe: exact attribute match per sensor combination",
            "",
            "| condition | " + " | ".join(combos) + " |",
            "| --- | " + " | ".join("---" for _ in combos) + " |",
        ]
        for condition, per in results["describe"].items():
            cells = [f"{format_rate(per[c]['exact'], per[c]['n'])} (n={per[c]['n']})" for c in combos]
            lines.append(f"| {CONDITION_LABELS[condition]} | " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def write_plot(results: dict, settings: dict[str, dict], path: Path, title: str) -> bool:
    """Grouped bars per task, one colour per condition, partial success stacked in a lighter shade.

    Returns:
        False (and writes nothing) when matplotlib is not installed.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.colors import to_rgba
    except ImportError:
        return False
    rows = [(s, results["evaluate"][s]) for s in settings if s in results["evaluate"]]
    if results["two_stage"]:
        rows.append(("two_stage", results["two_stage"]))
    conditions = [c for c in CONDITION_LABELS if any(c in row for _, row in rows)]
    colours = plt.get_cmap("tab10").colors
    width = 0.8 / max(1, len(conditions))
    fig, ax = plt.subplots(figsize=(max(8, 1.3 * len(rows)), 4.5))
    for j, condition in enumerate(conditions):
        xs, full, partial = [], [], []
        for i, (_, row) in enumerate(rows):
            r = row.get(condition)
            if r and r["n"]:
                xs.append(i + (j - (len(conditions) - 1) / 2) * width)
                full.append(100 * r["success"] / r["n"])
                partial.append(100 * r["partial"] / r["n"])
        colour = colours[j % len(colours)]
        ax.bar(xs, full, width, color=colour, label=CONDITION_LABELS[condition])
        ax.bar(xs, partial, width, bottom=full, color=to_rgba(colour, 0.35))
    labels = [settings[s]["label"] if s in settings else "two-stage (describe)" for s, _ in rows]
    ax.set_xticks(range(len(rows)), labels, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("success % (lighter: partial)")
    ax.set_ylim(0, 100)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncols=3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True
