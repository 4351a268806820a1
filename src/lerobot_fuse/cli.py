"""`lerobot-fuse`: the project's command line.

Each subcommand lives beside the code it drives and exposes `add_parser(subparsers)`; the parser sets
`func`, which receives the parsed arguments and returns the exit status. Modules are imported only to
build the parser, so heavy imports belong inside the `func`s.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# Modules contributing subcommands; one that is missing (an optional part not installed) is skipped.
SUBCOMMAND_MODULES = (
    "lerobot_fuse.backbones.tiny_backbone",
    "lerobot_fuse.describe",
    "lerobot_fuse.input_probe",
    "lerobot_fuse.sensor_files",
    "lerobot_fuse.edit_dataset",
    "lerobot_fuse.convert.cli",
    "lerobot_fuse.sim.cli",
    "lerobot_fuse.recipes.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lerobot-fuse", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for module_name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name is not None and module_name.startswith(err.name):
                continue
            raise
        module.add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
