"""What the commands share: the tracker's flags (from ``topo_slam.options``), the walk's
flags, and the one-line error."""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path
from typing import Any

from topo_slam import argtypes
from topo_slam.io.files import one_line
from topo_slam.io.logs import SUFFIXES
from topo_slam.options import (
    DEFAULTS,
    OPTIONS,
    PRESETS,
    Option,
    TrackerOptions,
    by_keyword,
    onoff,
)

__all__ = [
    "PROG",
    "add_tracker_flags",
    "add_walk_flags",
    "command_parser",
    "describe_options",
    "fail",
    "given_tracker_flags",
    "log_path",
    "seeds",
    "tracker_option_sets",
    "tracker_options",
]

PROG = "topo-slam"


def command_parser(subparsers, name: str, **kwargs) -> argparse.ArgumentParser:
    """The parser of command ``name`` (``help``, ``description``), defaults in --help."""
    return subparsers.add_parser(
        name, formatter_class=argparse.ArgumentDefaultsHelpFormatter, **kwargs
    )


def fail(prog: str, message) -> int:
    """Print ``prog: message`` as one line on stderr; the exit status 1."""
    print(f"{prog}: {one_line(message)}", file=sys.stderr)
    return 1


# --------------------------------------------------------------------------------------
# Argument types beyond topo_slam.argtypes
# --------------------------------------------------------------------------------------


def log_path(text: str) -> str:
    """A log file name: ``.jsonl`` or ``.npz``."""
    if Path(text).suffix.lower() not in SUFFIXES:
        raise argparse.ArgumentTypeError(f"must end in .jsonl or .npz, got {text!r}")
    return text


def seeds(text: str) -> list[int]:
    """``N`` (seeds 0..N-1), ``A-B`` (inclusive) or ``a,b,c``."""
    try:
        if "," in text:
            return [int(v) for v in text.split(",") if v.strip()]
        if "-" in text.strip()[1:]:
            a, b = text.split("-", 1)
            return list(range(int(a), int(b) + 1))
        return list(range(int(text)))
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds: N, A-B or a,b,c; got {text!r}") from None


# --------------------------------------------------------------------------------------
# The tracker's flags
# --------------------------------------------------------------------------------------


# The namespace attribute that names the tracker keywords given on the command line.
GIVEN = "tracker_flags_given"


class _TrackerFlag(argparse.Action):
    """Store the value (a switch, ``nargs=0``: its ``const``) and note the keyword in
    ``GIVEN``: the value parsed stays the table's default when the flag is absent (so
    every command reads its options as before), yet a flag given at that default still
    overrides a log's recommended options (``tracker_options(args, defaults)``)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, self.const if self.nargs == 0 else values)
        setattr(namespace, GIVEN, getattr(namespace, GIVEN, frozenset()) | {self.dest})


def _add_option(group, o: Option, grid: bool) -> None:
    assert o.flag is not None
    many = grid and o.grid
    default = [o.default] if many else o.default
    if o.switch:
        group.add_argument(
            o.flag,
            dest=o.keyword,
            action=_TrackerFlag,
            nargs=0,
            const=not o.default,
            default=default,
            help=o.help,
        )
        group.add_argument(  # so that a log's recommendation can be turned back off
            "--no-" + o.flag[2:],
            dest=o.keyword,
            action=_TrackerFlag,
            nargs=0,
            const=o.default,
            default=argparse.SUPPRESS,
            help=f"the opposite of {o.flag} (the default)",
        )
        return
    names = [o.flag]
    if many and o.type is not onoff:
        names.append(o.flag + "s")  # sweep's --gates and --thresholds
    group.add_argument(
        *names,
        dest=o.keyword,
        action=_TrackerFlag,
        type=o.type,
        choices=o.choices,
        nargs="+" if many else None,
        default=default,
        metavar=o.metavar,
        help=o.help + (" (several values: one run each)" if many else ""),
    )
    if o.type is onoff:  # --no-planarity, as run has always had it
        group.add_argument(
            "--no-" + o.flag[2:],
            dest=o.keyword,
            action=_TrackerFlag,
            nargs=0,
            const=[False] if many else False,
            default=argparse.SUPPRESS,
            help=f"the same as {o.flag} off",
        )


def add_tracker_flags(parser: argparse.ArgumentParser, *, grid: bool = False) -> None:
    """Add a flag for every option of ``topo_slam.options.OPTIONS`` that has one, stored
    under its ``TopoSlam`` keyword; with ``grid`` the options marked ``grid`` take several
    values (a list)."""
    group = parser.add_argument_group("tracker options (TopoSlam keywords)")
    group.add_argument(
        "--preset",
        choices=list(PRESETS),
        help="start from a named option set of topo_slam.presets (flags given override it)",
    )
    for o in OPTIONS:
        if o.flag is not None:
            _add_option(group, o, grid)


def given_tracker_flags(args: argparse.Namespace) -> frozenset[str]:
    """The keywords of the tracker flags given on the command line."""
    return getattr(args, GIVEN, frozenset())


def tracker_options(
    args: argparse.Namespace, defaults: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The parsed tracker flags as ``TopoSlam`` keywords. ``defaults`` (``TopoSlam``
    keywords, e.g. a log's recommended options) take the place of the table's default of
    every flag not given, and add the keywords that have no flag; a ``--preset`` given
    overrides them."""
    defaults = {**(defaults or {}), **PRESETS.get(getattr(args, "preset", None) or "", {})}
    given = given_tracker_flags(args)
    out = {}
    for o in OPTIONS:
        if o.keyword in defaults and (o.flag is None or o.keyword not in given):
            out[o.keyword] = defaults[o.keyword]
        elif o.flag is not None:
            out[o.keyword] = getattr(args, o.keyword)
    return out


def _value(o: Option, value) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if value is None:
        return "none"
    return f"{value:g}" if isinstance(value, float) else str(value)


def describe_options(options: dict[str, Any]) -> str:
    """``gate G, posterior threshold T, planarity test on|off`` and every other option
    whose value is not the default, for a command's summary line."""
    shown = ("gate", "posterior_threshold", "planarity")
    parts = []
    for o in OPTIONS:
        if o.keyword in options and (
            o.keyword in shown or options[o.keyword] != DEFAULTS[o.keyword]
        ):
            parts.append(f"{o.label} {_value(o, options[o.keyword])}")
    return ", ".join(parts)


# --------------------------------------------------------------------------------------
# The walk's flags
# --------------------------------------------------------------------------------------


def add_walk_flags(
    parser: argparse.ArgumentParser,
    *,
    steps: int | None,
    min_steps: int = 0,
    policies: tuple[str, ...] = ("uniform", "no_reversal"),
    policy: str | None = "no_reversal",
    edge_sd: float = 0.1,
    vertex_sd: float = 0.1,
    sd_help: str = "noise sd of the {} (m)",
) -> None:
    """``--steps``, ``--policy``, ``--edge-sd`` and ``--vertex-sd`` of a simulated walk."""
    parser.add_argument(
        "--steps",
        type=argtypes.int_at_least(min_steps),
        default=steps,
        help="edges to traverse",
    )
    parser.add_argument(
        "--policy",
        choices=policies,
        default=policy,
        help="how the simulated robot picks its next corridor",
    )
    parser.add_argument(
        "--edge-sd",
        type=argtypes.positive_float,
        default=edge_sd,
        help=sd_help.format("edge lengths"),
    )
    parser.add_argument(
        "--vertex-sd",
        type=argtypes.positive_float,
        default=vertex_sd,
        help=sd_help.format("clearances"),
    )


def add_sensor_flags(parser: argparse.ArgumentParser, *, modelled: bool) -> None:
    """``--drift``, ``--heading-drift`` and ``--junction-sd``: a simulated walk's odometry
    and junction angles (docs/model.md 8.10, 8.11; each off by default). ``modelled``: the
    command tracks the walk, and the tracker models what is simulated unless its own
    flags say otherwise (:func:`sensor_options`)."""
    also = "; the tracker models it unless given its own value" if modelled else ""
    positive = argtypes.positive_float if modelled else argtypes.nonnegative_float
    parser.add_argument(
        "--drift",
        type=positive,
        default=None,
        metavar="FRACTION",
        help="simulate odometry with this translation drift (m per sqrt(m): the sd of the"
        f" error of a 1 m drive, per axis, as a fraction of it; e.g. 0.02 good, 0.10 poor){also}",
    )
    parser.add_argument(
        "--heading-drift",
        type=argtypes.nonnegative_float,
        default=None,
        metavar="RAD",
        help="the odometry's heading drift (rad per sqrt(m); default a quarter of --drift)",
    )
    parser.add_argument(
        "--junction-sd",
        # Not `junction_sd`: that is the tracker option's (--junction-shape), which this
        # flag sets only through sensor_options.
        dest="walk_junction_sd",
        type=positive,
        default=None,
        metavar="RAD",
        help=f"simulate junction angles, each corridor direction measured with this sd (rad){also}",
    )


def sensor_options(options: TrackerOptions, args: argparse.Namespace) -> TrackerOptions:
    """``options`` modelling the sensors the walk simulates (:func:`add_sensor_flags`):
    ``odometry_drift`` = (``--drift``, heading drift) and ``junction_sd`` = ``--junction-sd``,
    each unless its tracker flag (``--odometry-drift``, ``--junction-shape``; ``none`` for
    off) or the options set it."""
    from topo_slam.simulation.odometry import check_drift

    kwargs = options.kwargs()
    given = given_tracker_flags(args)

    def unset(keyword: str) -> bool:
        return keyword not in given and kwargs.get(keyword) is None

    if args.drift is not None and unset("odometry_drift"):
        kwargs["odometry_drift"] = check_drift(args.drift, args.heading_drift, None)[:2]
    if args.walk_junction_sd is not None and unset("junction_sd"):
        kwargs["junction_sd"] = args.walk_junction_sd
    return TrackerOptions.from_kwargs(kwargs)


def tracker_option_sets(args: argparse.Namespace) -> list[TrackerOptions]:
    """The parsed tracker flags as ``TrackerOptions``: one per combination of the values of
    the grid flags (one set without ``grid``). Options at their default stay out of
    ``extra``, so that a run without them is recorded as it always was."""
    options = tracker_options(args)
    grid = [k for k, v in options.items() if by_keyword(k).grid and isinstance(v, list)]
    named = set(TrackerOptions.__dataclass_fields__)
    out = []
    for values in itertools.product(*(options[k] for k in grid)):
        chosen = {**options, **dict(zip(grid, values))}
        kept = {k: v for k, v in chosen.items() if k in named or v != DEFAULTS[k]}
        out.append(TrackerOptions.from_kwargs(kept))
    return out
