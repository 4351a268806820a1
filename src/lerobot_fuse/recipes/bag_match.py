"""The bag comparison's table and plot: each policy's success on new bag scenes, with Fisher's p.

Used by `lerobot-fuse reproduce` (its ``bag_*`` stages, `--scale small`) and by
`examples/bag_match_summary.py`. Both lay out their evaluations as
``DIR/eval/<policy>_seed<S>/eval_info.json`` (one `lerobot-eval` run per scene seed).
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_fuse.recipes.results import episode_outcomes, fisher_exact_p, wilson_interval

LABELS = {
    "fuse": "FuSe + generative match token",
    "vision": "vision-only SmolVLA",
    "fuse_masked": "FuSe, touch and sound masked",
}


def policy_results(out: Path, policy: str) -> dict:
    """Successes per scene seed of one policy's evaluations (``out/eval/<policy>_seed*``), and their total.

    Raises:
        FileNotFoundError: No evaluation of `policy`, or one without its ``eval_info.json``.
    """
    directories = sorted((out / "eval").glob(f"{policy}_seed*"))
    per_seed = {}
    for directory in directories:
        info_path = directory / "eval_info.json"
        if not info_path.is_file():
            raise FileNotFoundError(f"{info_path}: no eval_info.json (was that lerobot-eval interrupted?)")
        n, successes, _ = episode_outcomes(json.loads(info_path.read_text()))
        per_seed[directory.name.removeprefix(f"{policy}_seed")] = {"n": n, "success": successes}
    if not per_seed:
        raise FileNotFoundError(f"{out / 'eval'}: no evaluation of policy {policy!r} ({policy}_seed*/)")
    n = sum(r["n"] for r in per_seed.values())
    successes = sum(r["success"] for r in per_seed.values())
    low, high = wilson_interval(successes, n)
    return {"per_seed": per_seed, "n": n, "success": successes, "interval": [low, high]}


def compare(out: Path, policies: list[str]) -> dict[str, dict]:
    """`policy_results` of each policy, each with Fisher's exact p against the first (`p_against_first`)."""
    results = {policy: policy_results(out, policy) for policy in policies}
    first = results[policies[0]]
    for r in results.values():
        r["p_against_first"] = fisher_exact_p(r["success"], r["n"], first["success"], first["n"])
    return results


def summary_table(results: dict[str, dict]) -> str:
    """Markdown table of `compare`'s results, one row per policy."""
    first, *_ = results
    lines = [
        f"| policy | successes per scene seed | new scenes | success [95% interval] | p against {first} |",
        "| --- | --- | --- | --- | --- |",
    ]
    for policy, r in results.items():
        seeds = ", ".join(f"{seed}: {v['success']}/{v['n']}" for seed, v in r["per_seed"].items())
        low, high = r["interval"]
        share = 100 * r["success"] / r["n"]
        rate = f"{r['success']}/{r['n']} = {share:.1f}% [{100 * low:.0f}, {100 * high:.0f}]"
        p = "-" if policy == first else f"{r['p_against_first']:.2g}"
        lines.append(f"| {LABELS.get(policy, policy)} | {seeds} | {r['n']} | {rate} | {p} |")
    return "\n".join(lines)


def write_plot(results: dict[str, dict], path: Path, title: str | None = None) -> bool:
    """Bars of each policy's success rate with its Wilson interval; False when matplotlib is missing."""
    try:
        import matplotlib
    except ImportError:
        return False
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = [100 * r["success"] / r["n"] for r in results.values()]
    errors = [
        [rate - 100 * r["interval"][0] for rate, r in zip(rates, results.values(), strict=True)],
        [100 * r["interval"][1] - rate for rate, r in zip(rates, results.values(), strict=True)],
    ]
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(results), 4))
    ax.bar(
        range(len(results)), rates, yerr=errors, capsize=6, color=plt.get_cmap("tab10").colors[: len(rates)]
    )
    for i, (rate, r) in enumerate(zip(rates, results.values(), strict=True)):
        ax.text(i, rate + 1, f"{r['success']}/{r['n']}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(range(len(results)), [LABELS.get(p, p) for p in results], fontsize=8, rotation=10)
    ax.set_ylabel("success % on new bag scenes (95% Wilson)")
    ax.set_ylim(0, 100)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True
