"""The tracker's options: one table of ``TopoSlam`` keywords, defaults and flags.

``OPTIONS`` lists every keyword of ``TopoSlam(initial_degree, initial_vertex_measurement,
*, edge_noise, vertex_noise, **options)`` after the two noise arguments, with its default
(the paper's behaviour) and, where the command line offers it, its flag. The command line
builds its tracker flags from it (``topo_slam.cli.args``), the experiments and the logs
read their defaults and pass a mapping of these keywords straight to ``TopoSlam``;
``tests/test_layout.py`` checks the table against the engine's own signature.

:class:`TrackerOptions` is a hashable, picklable set of options for sweeps (the five tests
of the paper by name, every other keyword in ``extra``).
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Callable

from topo_slam import argtypes

__all__ = [
    "DEFAULTS",
    "NOISE_KEYWORDS",
    "OPTIONS",
    "PRESETS",
    "Option",
    "TrackerOptions",
    "by_keyword",
]

# The required keywords, before the options (variances: a scalar, a diagonal or a matrix).
NOISE_KEYWORDS = ("edge_noise", "vertex_noise")


def onoff(text: str) -> bool:
    """``on``/``off`` (also true/false, 1/0, yes/no) as a bool."""
    t = text.strip().lower()
    if t in ("on", "true", "1", "yes"):
        return True
    if t in ("off", "false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected on/off, got {text!r}")


@dataclass(frozen=True)
class Option:
    """One ``TopoSlam`` keyword.

    ``flag``: its command-line flag (None: the API only), parsed by ``type`` (a function
    of the text, raising ``argparse.ArgumentTypeError``), or one of ``choices``, or a
    switch when ``switch`` is set (the flag sets the value that is not the default).
    ``grid``: ``topo-slam sweep`` takes several values and runs each. ``affects_results``:
    False for an option the results do not depend on (the thread count), which records
    leave out. ``label``: how summaries name it.
    """

    keyword: str
    default: Any
    flag: str | None = None
    type: Callable[[str], Any] | None = None
    choices: tuple[str, ...] | None = None
    switch: bool = False
    metavar: str | None = None
    help: str = ""
    grid: bool = False
    affects_results: bool = True
    label: str = ""


OPTIONS: tuple[Option, ...] = (
    Option(
        "gate",
        16.0,
        "--gate",
        argtypes.gate,
        metavar="G|none",
        help="gate on squared Mahalanobis distances (16 = 4 sigma; 'none' disables)",
        grid=True,
        label="gate",
    ),
    Option(
        "posterior_threshold",
        1e-6,
        "--threshold",
        argtypes.threshold,
        metavar="TAU",
        help="drop leaves with posterior below this (0 disables)",
        grid=True,
        label="posterior threshold",
    ),
    Option(
        "degree_test",
        True,
        "--degree-test",
        onoff,
        metavar="on|off",
        help="the degree test",
        label="degree test",
    ),
    Option(
        "allow_self_loops",
        False,
        "--self-loops",
        switch=True,
        help="also propose loop closures onto the vertex itself",
        label="self-loops",
    ),
    Option(
        "planarity",
        True,
        "--planarity",
        onoff,
        metavar="on|off",
        help="the edge-ordered planarity test (--no-planarity: off)",
        grid=True,
        label="planarity test",
    ),
    Option(
        "min_face",
        None,
        "--min-face",
        argtypes.int_at_least(1),
        metavar="N",
        help="the face test: drop maps with a closed face shorter than N edges (needs planarity)",
        label="min face",
    ),
    Option(
        "max_hypotheses",
        None,
        "--max-hypotheses",
        argtypes.int_at_least(1),
        metavar="N",
        help="keep at most N leaves after each step (default: no limit)",
        label="max hypotheses",
    ),
    Option(
        "on_limit",
        "keep_best",
        "--on-limit",
        choices=("keep_best", "raise"),
        help="with --max-hypotheses: keep the N most probable, or stop (exit status 1)",
        label="on limit",
    ),
    Option(
        "p_slip",
        0.0,
        "--p-slip",
        argtypes.probability,
        metavar="P",
        help="probability of a wrong turn (leaving by a neighbouring slot) the tracker models",
        label="p_slip",
    ),
    Option(
        "likelihood",
        "paper",
        "--likelihood",
        choices=("paper", "predictive"),
        help="the paper's likelihood, or full Gaussian densities with fitted priors",
        label="likelihood",
    ),
    Option("edge_prior", None, label="edge prior"),
    Option("vertex_prior", None, label="vertex prior"),
    Option(
        "revival",
        None,
        "--revival",
        argtypes.int_at_least(1),
        metavar="B",
        help="keep B dropped branches and revive the best when no leaf survives",
        label="revival",
    ),
    Option(
        "collapse",
        None,
        "--collapse",
        argtypes.positive_float,
        metavar="C",
        help="with --revival: also revive when the best leaf loses more than C in a step",
        label="collapse",
    ),
    Option(
        "prior",
        "bic",
        "--prior",
        choices=("bic", "none", "arrival"),
        help="the map prior: the paper's BIC, none, or the calibrated arrival prior",
        label="prior",
    ),
    Option(
        "new_place",
        (1.0, 1.0),
        "--new-place",
        argtypes.new_place,
        metavar="P|A,B",
        help="with --prior arrival: chance of a new place, or Beta pseudo-counts to learn it",
        label="new place",
    ),
    Option(
        "prune_mass",
        0.0,
        "--prune-mass",
        argtypes.threshold,
        metavar="EPS",
        help="drop the least probable leaves while the mass dropped per step stays <= EPS",
        label="prune mass",
    ),
    Option(
        "outlier_rate",
        0.0,
        "--outlier-rate",
        argtypes.probability,
        metavar="W",
        help="chance that a revisited corridor or place is measured as an outlier (0: off)",
        label="outlier rate",
    ),
    Option(
        "outlier_scale",
        10.0,
        "--outlier-scale",
        argtypes.spread,
        metavar="S",
        help="with --outlier-rate: the outliers' spread, S times the noise's",
        label="outlier scale",
    ),
    Option(
        "threads",
        None,
        "--threads",
        argtypes.int_at_least(1),
        metavar="N",
        help="threads for large steps (default: one per core; results do not depend on it)",
        affects_results=False,
        label="threads",
    ),
    Option(
        "odometry_drift",
        None,
        "--odometry-drift",
        argtypes.drift,
        metavar="T,H",
        help="score revisits by the odometry, drifting T (translation) and H (heading, rad) "
        "per square root metre (docs/model.md 8.10; needs the inputs' odometry; 'none': off)",
        label="odometry drift",
    ),
    Option(
        "layout_radius",
        None,
        "--layout-radius",
        argtypes.positive_or_none,
        metavar="R",
        help="with --odometry-drift: a new place within R m of a known one is unlikely"
        " ('none': off)",
        label="layout radius",
    ),
    Option(
        "junction_sd",
        None,
        "--junction-shape",
        argtypes.positive_or_none,
        metavar="SD",
        help="score the shape of junctions, corridor directions measured with sd SD rad "
        "(docs/model.md 8.11; needs the inputs' junction angles; 'none': off)",
        label="junction sd",
    ),
    Option(
        "heading",
        False,
        "--heading",
        onoff,
        metavar="on|off",
        help="with --odometry-drift and --junction-shape: score the odometry heading of a "
        "revisited place's corridors (docs/model.md 8.13)",
        label="heading",
    ),
    # The start's inputs for the options above (docs/model.md 8.10, 8.11): not options,
    # but keywords of the constructor, so ``TopoSlam.options`` gives them back too.
    Option("initial_odometry", None, label="initial odometry"),
    Option("initial_distance", None, label="initial distance"),
    Option("initial_junction_angles", None, label="initial junction angles"),
)

DEFAULTS: dict[str, Any] = {o.keyword: o.default for o in OPTIONS}

# Named option sets for ``TopoSlam(..., **PRESETS[name])`` (``topo_slam.presets``, the
# command line's ``--preset``). "recommended" is the best measured configuration for
# worlds with look-alike places (docs/evidence-calibrated.md, studies/calibrated.py): gate
# 25 and a 10^5-leaf bound, with a threshold of 1e-20 so low that the bound does the
# pruning while the robot explores (at 56 places the threshold 1e-9 dropped the truth in 28
# of 40 runs; 1e-20: 23/40 most probable, against 9/40); no prior or pruning rule tried did
# better. "geometry" is the best measured one for a robot with odometry and junction shape
# (docs/evidence-geometry.md, studies/geometry.py: Experiment 2 39/40 at 2 % drift): gate
# 25, threshold 1e-9, the same bound, the predictive likelihood without a map prior, and
# the heading; the sensors' own figures (``odometry_drift``, ``junction_sd``) are the
# user's to add.
_LEAF_BOUND = 100_000
PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "paper": MappingProxyType(dict(DEFAULTS)),
        "recommended": MappingProxyType(
            {"gate": 25.0, "posterior_threshold": 1e-20, "max_hypotheses": _LEAF_BOUND}
        ),
        "geometry": MappingProxyType(
            {
                "gate": 25.0,
                "posterior_threshold": 1e-9,
                "max_hypotheses": _LEAF_BOUND,
                "likelihood": "predictive",
                "prior": "none",
                "heading": True,
            }
        ),
    }
)


def by_keyword(keyword: str) -> Option:
    """The table's entry for ``keyword`` (KeyError if the engine has no such option)."""
    for o in OPTIONS:
        if o.keyword == keyword:
            return o
    raise KeyError(keyword)


@dataclass(frozen=True)
class TrackerOptions:
    """``TopoSlam`` options (defaults: the paper's).

    The paper's five tests are fields; ``extra`` holds any other keyword of ``OPTIONS``
    as sorted ``(name, value)`` pairs (the engine checks them when a tracker is made);
    :meth:`from_kwargs` builds both from a dict.
    """

    gate: float | None = DEFAULTS["gate"]
    posterior_threshold: float = DEFAULTS["posterior_threshold"]
    degree_test: bool = DEFAULTS["degree_test"]
    allow_self_loops: bool = DEFAULTS["allow_self_loops"]
    planarity: bool = DEFAULTS["planarity"]
    extra: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def from_kwargs(cls, kwargs: dict) -> TrackerOptions:
        """Named fields from ``kwargs``, every other keyword into ``extra`` (sorted)."""
        names = {f for f in cls.__dataclass_fields__ if f != "extra"}
        known = {k: v for k, v in kwargs.items() if k in names}
        extra = tuple(sorted((k, v) for k, v in kwargs.items() if k not in names))
        return cls(**known, extra=extra)

    def kwargs(self) -> dict:
        """The options as ``TopoSlam`` keywords."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "extra"}
        out.update(dict(self.extra))
        return out

    def get(self, name: str, default=None):
        """The value of a field or of an ``extra`` keyword."""
        if name in self.__dataclass_fields__ and name != "extra":
            return getattr(self, name)
        return dict(self.extra).get(name, default)

    def label(self) -> str:
        gate = "none" if self.gate is None else f"{self.gate:g}"
        s = f"gate={gate} tau={self.posterior_threshold:g}"
        if not self.planarity:
            s += " no-planarity"
        if not self.degree_test:
            s += " no-degree"
        if self.allow_self_loops:
            s += " self-loops"
        for k, v in self.extra:
            s += f" {k}={v}"
        return s
