"""The `cuboidmaps` command: one entry point that gathers each stage's subcommands.

Each stage module exposes `register(subparsers)`; add it to COMMAND_MODULES. Exit codes:
0 success, 1 problems found or the job failed on bad data, 2 usage errors, 130 interrupted.
Bad input never produces a traceback: stages raise CuboidmapsError, printed here in one line
per problem; an OSError (read-only folder, full disk, permission) is one line naming the path,
exit 1.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .errors import CuboidmapsError, UsageError, os_error_line

COMMAND_MODULES = (
    "cuboidmaps.validate",
    "cuboidmaps.demo",
    "cuboidmaps.bench",
    "cuboidmaps.datasets.synthetic.cli",
    "cuboidmaps.datasets.converters.cli",
    "cuboidmaps.metrics.envmap_stage",
    "cuboidmaps.labeling.lights_cli",
    "cuboidmaps.labeling.label_stage",
    "cuboidmaps.labeling.pair_stage",
    "cuboidmaps.metrics.metric_cli",
    "cuboidmaps.baselines.cli",
    "cuboidmaps.metrics.eval_cli",
    "cuboidmaps.userstudy.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cuboidmaps",
        description="Datasets and benchmarks for indoor illumination estimation with cuboid maps.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2)
        return int(e.code or 0)
    try:
        return int(args.func(args) or 0)
    except UsageError as e:
        for p in e.problems:
            print(f"cuboidmaps {args.command}: error: {p}", file=sys.stderr)
        return 2
    except CuboidmapsError as e:
        for p in e.problems:
            print(f"cuboidmaps {args.command}: error: {p}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"cuboidmaps {args.command}: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    except OSError as e:
        # a read-only folder, a full disk, a missing permission: the stage's own writes have
        # already removed their temporaries (cuboidmaps.durable) and kept what was whole
        print(f"cuboidmaps {args.command}: error: {os_error_line(e)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
