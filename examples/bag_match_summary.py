"""The table and plot of `examples/bag_match.sh`: each policy's success on the bag's new scenes.

Reads ``OUT/eval/<policy>_seed<S>/eval_info.json`` (one `lerobot-eval` run per scene seed), and prints a
Markdown table: the successes per scene seed, the total with its 95% Wilson interval, and Fisher's exact
p against the first policy named (`lerobot_fuse.recipes.bag_match`, which `lerobot-fuse reproduce --scale
small` uses too). Writes ``OUT/bag_match.json`` and ``OUT/bag_match.png`` (bars with their intervals).

Usage:
    python examples/bag_match_summary.py OUT --policies fuse vision fuse_masked
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_fuse.recipes.bag_match import compare, summary_table, write_plot


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("out", type=Path, help="the OUT directory of examples/bag_match.sh")
    parser.add_argument("--policies", nargs="+", default=["fuse", "vision"])
    args = parser.parse_args(argv)
    results = compare(args.out, args.policies)
    print(summary_table(results))
    (args.out / "bag_match.json").write_text(json.dumps(results, indent=2) + "\n")
    if not write_plot(results, args.out / "bag_match.png"):
        print("matplotlib is not installed: no bag_match.png")
    print(f"wrote {args.out / 'bag_match.json'} and {args.out / 'bag_match.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
