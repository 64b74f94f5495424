"""Evidence: tracker configurations compared on GVG-like worlds (issue 6).

:func:`evidence_sweep` compares tracker configurations (``EVIDENCE_CONFIGS``: the paper's
tests, lower thresholds, revival, the predictive likelihood; each bounded by
``max_hypotheses``) on GVG-like worlds with two vertex features (``EVIDENCE_CASES``),
leaving out configurations the installed engine refuses; :func:`evidence_table` and
:func:`format_evidence_table` summarise it (``studies/evidence.py``, ``docs/evidence.md``).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

import topo_slam
from topo_slam.experiments.runner import run_tracker
from topo_slam.experiments.sweep import sweep
from topo_slam.options import TrackerOptions
from topo_slam.simulation.generators import PlacedWorld, voronoi_world
from topo_slam.simulation.library import make_walk
from topo_slam.simulation.walk import Walk
from topo_slam.simulation.world import World

__all__ = [
    "EVIDENCE_CASES",
    "EVIDENCE_CONFIGS",
    "EVIDENCE_LIMIT",
    "EVIDENCE_SD",
    "EvidenceCase",
    "EvidenceSpec",
    "engine_refuses",
    "evidence_options",
    "evidence_specs",
    "evidence_sweep",
    "evidence_table",
    "evidence_walk",
    "evidence_world",
    "format_evidence_table",
    "run_evidence",
]

EVIDENCE_SD = 0.1  # sd of every measurement component (edge length, both vertex features)
EVIDENCE_LIMIT = 20_000  # max_hypotheses of every configuration (on_limit="keep_best")

# Tracker configurations: TopoSlam keywords over the paper's defaults (gate 16, tau 1e-6).
EVIDENCE_CONFIGS: dict[str, dict] = {
    "paper": {},
    "tau=1e-9": {"posterior_threshold": 1e-9},
    "tau=1e-12": {"posterior_threshold": 1e-12},
    "gate=25 tau=1e-9": {"gate": 25.0, "posterior_threshold": 1e-9},
    "revival": {"revival": 1000},
    "predictive": {"likelihood": "predictive"},
    "predictive+revival": {"likelihood": "predictive", "revival": 1000},
    "revival=10^4+collapse=4": {"revival": 10_000, "collapse": 4.0},
    "gate=25 tau=1e-9 revival=10^4+collapse=4": {
        "gate": 25.0,
        "posterior_threshold": 1e-9,
        "revival": 10_000,
        "collapse": 4.0,
    },
}


@dataclass(frozen=True)
class EvidenceCase:
    """A family of evidence runs: ``seeds`` worlds (seed ``s`` fixes world ``s``, its
    start and its walk) of ``sites`` Voronoi sites in a ``size`` rectangle (metres),
    corridor lengths rounded to ``edge_quantum``, ``features`` vertex features (2, or 1:
    the clearance alone; see :func:`evidence_world`), walks of ``steps`` steps without
    immediate reversal."""

    name: str
    sites: int
    steps: int
    seeds: int
    size: tuple[float, float] = (20.0, 15.0)
    edge_quantum: float = 1.0
    features: int = 2

    def describe(self) -> str:
        w, h = self.size
        f = "" if self.features == 2 else f", {self.features} vertex feature(s)"
        return f"{self.sites} sites in {w:g} m x {h:g} m{f}, {self.steps} steps, {self.seeds} seeds"


EVIDENCE_CASES: dict[str, EvidenceCase] = {
    c.name: c
    for c in (
        # The cases. In a 4 m x 3 m rectangle (sites 0.5-0.7 m apart) nearly every
        # corridor rounds to 1 m, so places are told apart by their degree and their two
        # features alone; this reproduces the figures for the paper's tests.
        EvidenceCase("a", 20, 150, 40, size=(4.0, 3.0)),
        EvidenceCase("b", 30, 300, 30, size=(4.0, 3.0)),
        EvidenceCase("c", 50, 400, 20, size=(4.0, 3.0)),
        # The same in voronoi_world's default 20 m x 15 m: corridors of 1-15 m, far less
        # aliasing.
        EvidenceCase("a-wide", 20, 150, 40),
        EvidenceCase("b-wide", 30, 300, 30),
        EvidenceCase("c-wide", 50, 400, 20),
    )
}


@lru_cache(maxsize=128)
def evidence_world(
    seed: int,
    sites: int,
    size: tuple[float, float] = (20.0, 15.0),
    edge_quantum: float = 1.0,
    features: int = 2,
) -> PlacedWorld:
    """``voronoi_world(seed, sites, size=size, edge_quantum=edge_quantum)`` with two
    vertex features: the clearance (distance to the nearest site) and the distance to the
    fourth-nearest site (the nearest obstacle beyond the three a meet point is equidistant
    from; the last site when there are fewer than four). ``features=1`` keeps the
    clearance alone (``voronoi_world``'s own feature). Edge feature: the corridor's length
    rounded to ``edge_quantum``."""
    if features not in (1, 2):
        raise ValueError("features must be 1 or 2")
    placed = voronoi_world(
        int(seed), int(sites), size=(float(size[0]), float(size[1])), edge_quantum=edge_quantum
    )
    if features == 1:
        return placed
    pts = np.asarray(placed.params["site_points"], dtype=np.float64)
    dist = np.sort(np.linalg.norm(placed.positions[:, None, :] - pts[None, :, :], axis=2), axis=1)
    vf = np.column_stack([dist[:, 0], dist[:, min(3, dist.shape[1] - 1)]])
    world = World(placed.world.rotation, placed.world.edge_features, vf)
    params = dict(placed.params, vertex_features=["clearance", "fourth-nearest site"])
    return replace(placed, world=world, name="voronoi-2f", params=params)


def evidence_walk(
    world: World | PlacedWorld,
    seed: int,
    steps: int,
    *,
    drift: float | None = None,
    heading_drift: float | None = None,
    junction_sd: float | None = None,
) -> Walk:
    """The walk of run ``seed``: start place uniform, then ``steps`` steps of policy
    ``"no_reversal"``, Gaussian noise of sd ``EVIDENCE_SD`` on every component (two
    streams spawned from ``seed``, independent of the world's). ``drift``,
    ``heading_drift``, ``junction_sd`` (a ``PlacedWorld`` only): odometry and junction
    angles along its drawing, as ``simulation.random_walk``; the rest of the walk is the
    same with and without them."""
    r_start, r_walk = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    start = int(r_start.integers(world.num_vertices))
    return make_walk(
        world,
        int(steps),
        r_walk,
        policy="no_reversal",
        start=start,
        edge_sd=EVIDENCE_SD,
        vertex_sd=EVIDENCE_SD,
        drift=drift,
        heading_drift=heading_drift,
        junction_sd=junction_sd,
    )


def evidence_options(config: str | dict, limit: int | None = EVIDENCE_LIMIT) -> TrackerOptions:
    """The ``TrackerOptions`` of a configuration (a name of ``EVIDENCE_CONFIGS`` or a dict
    of ``TopoSlam`` keywords), bounded by ``max_hypotheses=limit`` (keep best)."""
    kw = dict(EVIDENCE_CONFIGS[config] if isinstance(config, str) else config)
    if limit is not None:
        kw.setdefault("max_hypotheses", int(limit))
        kw.setdefault("on_limit", "keep_best")
    return TrackerOptions.from_kwargs(kw)


def engine_refuses(options: TrackerOptions) -> str | None:
    """Why the installed engine refuses ``options`` (``TypeError``/``ValueError`` at
    construction, e.g. an option it does not have yet), or ``None`` if it accepts them."""
    try:
        topo_slam.TopoSlam(
            3, np.ones(2), edge_noise=1.0, vertex_noise=np.ones(2), **options.kwargs()
        )
    except (TypeError, ValueError) as exc:
        return f"{type(exc).__name__}: {exc}"
    return None


@dataclass(frozen=True)
class EvidenceSpec:
    """One evidence run (picklable): configuration ``config`` (its ``options``) on world
    and walk ``seed`` of ``case``."""

    case: EvidenceCase
    config: str
    options: TrackerOptions
    seed: int


def run_evidence(spec: EvidenceSpec) -> dict:
    """Run one spec; one flat row: case, configuration, seed, the world's size and
    ``Record.summary()`` (the truth followed until it is first lost, and at the end),
    plus ``truth_returned`` (lost at some step, a leaf again at the end)."""
    case = spec.case
    placed = evidence_world(
        spec.seed, case.sites, tuple(case.size), case.edge_quantum, case.features
    )
    walk = evidence_walk(placed.world, spec.seed, case.steps)
    var = EVIDENCE_SD**2
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="max_hypotheses cut", category=RuntimeWarning)
        record, _ = run_tracker(
            placed.world,
            walk,
            edge_noise=var,
            vertex_noise=np.full(placed.world.vertex_dim, var),
            options=spec.options,
            track_truth="until_lost",
        )
    row = {
        "case": case.name,
        "config": spec.config,
        "seed": spec.seed,
        "vertices": placed.world.num_vertices,
        "edges": placed.world.num_edges,
        "visited": len(set(walk.true_vertices.tolist())),
    }
    row.update(record.summary())
    row["truth_returned"] = bool(row["truth_lost_step"] is not None and row["truth_survived"])
    return row


def evidence_specs(
    cases: Iterable[EvidenceCase | str] = ("a", "b"),
    configs: Iterable[str | tuple[str, dict]] = tuple(EVIDENCE_CONFIGS),
    *,
    seeds: int | None = None,
    limit: int | None = EVIDENCE_LIMIT,
) -> tuple[list[EvidenceSpec], dict[str, str]]:
    """The runs of ``cases`` x ``configs`` (names of ``EVIDENCE_CASES`` /
    ``EVIDENCE_CONFIGS``, or an ``EvidenceCase`` / a ``(name, kwargs)`` pair), seeds
    ``0 .. case.seeds - 1`` (or ``0 .. seeds - 1``). A configuration the installed engine
    refuses is left out: returns ``(specs, {config: reason})``."""
    families = [EVIDENCE_CASES[c] if isinstance(c, str) else c for c in cases]
    chosen = []
    skipped: dict[str, str] = {}
    for c in configs:
        name, kw = (c, EVIDENCE_CONFIGS[c]) if isinstance(c, str) else c
        opts = evidence_options(kw, limit)
        reason = engine_refuses(opts)
        if reason is None:
            chosen.append((name, opts))
        else:
            skipped[name] = reason
    specs = [
        EvidenceSpec(case, name, opts, s)
        for case in families
        for name, opts in chosen
        for s in range(case.seeds if seeds is None else int(seeds))
    ]
    return specs, skipped


def evidence_sweep(
    cases: Iterable[EvidenceCase | str] = ("a", "b"),
    configs: Iterable[str | tuple[str, dict]] = tuple(EVIDENCE_CONFIGS),
    *,
    seeds: int | None = None,
    limit: int | None = EVIDENCE_LIMIT,
    executor=None,
    max_workers: int | None = None,
    progress: bool = True,
) -> tuple[list[dict], dict[str, str]]:
    """Run :func:`evidence_specs` with :func:`sweep` (a process pool of ``max_workers``
    by default, or any ``executor``); returns ``(rows, skipped)``."""
    specs, skipped = evidence_specs(cases, configs, seeds=seeds, limit=limit)
    rows = sweep(specs, executor, max_workers=max_workers, progress=progress, fn=run_evidence)
    return rows, skipped


_LOST_KINDS = ("gate", "posterior", "limit")


def evidence_table(rows: Sequence[dict]) -> list[dict]:
    """One line per (case, configuration), in order of first appearance:

    ``runs``; ``best`` / ``survived``: runs whose truth is the most probable leaf / a leaf
    at the end; ``lost_gate`` / ``lost_posterior`` / ``lost_limit`` / ``lost_other``:
    runs whose truth was first removed by that test (``lost_other``: ``"posterior|limit"``
    or ``"unknown"``), ``returned`` of them a leaf again at the end; ``tracking_lost``:
    runs that ended with no leaf; ``limit_runs``: runs in which ``max_hypotheses`` cut
    leaves at least once; peak leaves (median, max); wall and engine time per run
    (seconds: mean, max; mean).
    """
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["case"], r["config"]), []).append(r)
    out = []
    for (case, config), rs in groups.items():
        peaks = [int(r["peak_leaves"]) for r in rs]
        walls = [float(r["wall_time"]) for r in rs]
        lost = [r["truth_lost_by"] for r in rs if r["truth_lost_by"] is not None]
        out.append(
            {
                "case": case,
                "config": config,
                "runs": len(rs),
                "best": sum(bool(r["best_is_truth"]) for r in rs),
                "survived": sum(bool(r["truth_survived"]) for r in rs),
                "lost_gate": lost.count("gate"),
                "lost_posterior": lost.count("posterior"),
                "lost_limit": lost.count("limit"),
                "lost_other": sum(k not in _LOST_KINDS for k in lost),
                "returned": sum(bool(r["truth_returned"]) for r in rs),
                "tracking_lost": sum(r["tracking_lost_step"] is not None for r in rs),
                "limit_runs": sum(int(r["limit_steps"] or 0) > 0 for r in rs),
                "peak_median": float(np.median(peaks)),
                "peak_max": max(peaks),
                "wall_mean": float(np.mean(walls)),
                "wall_max": max(walls),
                "engine_mean": float(np.mean([float(r["engine_time"]) for r in rs])),
            }
        )
    return out


def format_evidence_table(table: Sequence[dict]) -> str:
    """:func:`evidence_table` as a Markdown table (counts out of the runs)."""
    head = (
        "| case | configuration | truth most probable | truth survived |"
        " lost by gate / posterior / limit / other | came back | tracking lost |"
        " limit hit (runs) | peak leaves median / max | wall s/run mean / max |"
        " engine s/run mean |"
    )
    lines = [head, "|" + "---|" * 11]
    for t in table:
        n = t["runs"]
        lines.append(
            f"| {t['case']} | {t['config']} | {t['best']}/{n} | {t['survived']}/{n} |"
            f" {t['lost_gate']} / {t['lost_posterior']} / {t['lost_limit']} /"
            f" {t['lost_other']} | {t['returned']} | {t['tracking_lost']} |"
            f" {t['limit_runs']} | {t['peak_median']:g} / {t['peak_max']} |"
            f" {t['wall_mean']:.3f} / {t['wall_max']:.3f} | {t['engine_mean']:.3f} |"
        )
    return "\n".join(lines)
