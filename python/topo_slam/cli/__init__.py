"""The ``topo-slam`` command line: one module per command.

Each module named in ``COMMANDS`` (``topo_slam.cli.<name>``) defines ``add_parser(
subparsers)``, which adds its parser and sets ``run`` with ``set_defaults``, and ``run(args)
-> exit code``. Adding a command is one new module and one entry in ``COMMANDS``. The
tracker's flags come from one table (``topo_slam.options``, added by
``common.add_tracker_flags``), so every command that builds a tracker takes the same ones.

``main`` is the one error printer: a command stopped by bad input (an ``OSError``,
``ValueError`` or ``ImportError``, or tracking that cannot go on) gives one line on stderr
and exit status 1; bad arguments give argparse's usage and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Callable

import topo_slam
from topo_slam.cli.common import PROG, fail
from topo_slam.cli.demo import DEMO_DEFAULTS
from topo_slam.cli.demo import run as run_demo

__all__ = ["COMMANDS", "DEMO_DEFAULTS", "PROG", "build_parser", "main", "run_demo", "subcommand"]

COMMANDS = ("demo", "experiment", "sweep", "gvg", "simulate", "run", "carmen")

# Commands registered from elsewhere with @subcommand: name -> parser builder.
_EXTRA: dict[str, Callable[[argparse._SubParsersAction], object]] = {}


def subcommand(name: str):
    """Register ``fn(subparsers)`` as the parser builder of another subcommand ``name``
    (the parser must set ``run`` with ``set_defaults``)."""

    def register(fn):
        if name in COMMANDS or name in _EXTRA:
            raise ValueError(f"subcommand {name!r} registered twice")
        _EXTRA[name] = fn
        return fn

    return register


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Multi-hypothesis topological SLAM on edge-ordered graphs"
        " (Tully, Kantor, Choset, Werner, IROS 2009).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {topo_slam.__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(f"topo_slam.cli.{name}").add_parser(subparsers)
    for add_parser in _EXTRA.values():
        add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (argparse exits with 2 on bad usage)."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except (
        OSError,
        ValueError,
        ImportError,
        topo_slam.TrackingLost,
        topo_slam.HypothesisLimitExceeded,
    ) as exc:
        return fail(f"{PROG} {args.command}", exc)
