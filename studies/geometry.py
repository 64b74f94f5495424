"""Evidence for issue 13: odometry (docs/model.md 8.10) and junction shape (8.11) against the
paper's purely topological model, on the same seeds.

Cases (seed ``s`` fixes the world where it varies, the start, the walk and, for the
paper's experiments, the measurement library):

- ``exp1`` / ``exp2``: the paper's Experiment 1 (100 steps) and 2 (500 steps), as
  ``topo-slam experiment`` runs them (``experiments.run_paper_experiment``);
- ``aliased``: ``topo-slam sweep --world aliased``'s floor (three copies of the
  Experiment 1 floor, 4 corridor lengths and 3 clearances), 300 steps;
- ``p56``: the dense Voronoi family of ``studies/calibrated.py`` (43 sites in 4 m x 3 m,
  median 56 places, corridor lengths rounded to 1 m, two vertex features), 500 steps.

Every walk is simulated with odometry of translation drift ``--drifts`` (m per sqrt(m);
heading drift a quarter of it) and junction angles of sd ``JUNCTION_SD``; the geometry's
random numbers come after all others, so the walk, its measurements and every run without
geometry are the same at every drift. Configurations: a base (``paper``: the paper's gate
16 and threshold 1e-6; ``recommended``: gate 25, threshold 1e-9, 10^5 leaves, what
``topo_slam.presets["recommended"]`` was when docs/evidence-geometry.md was measured;
``recommended, predictive``: the same with ``likelihood="predictive"``, its priors fitted
online, docs/model.md 8.3; ``recommended, predictive, prior=none``: and no map prior,
8.7), each bounded by ``max_hypotheses`` (keep best), and a
geometry: ``none``, ``odometry`` (the tracker models the simulated drift),
``odometry+junction``, ``odometry+junction+layout`` (``layout_radius`` per case).

    python studies/geometry.py                              # everything
    python studies/geometry.py --cases exp2 --seeds 10 --bases paper
    python studies/geometry.py --csv runs.csv               # also every run's row
"""

from __future__ import annotations

import argparse
import os
import warnings
from dataclasses import dataclass

import numpy as np
from _runs import RECOMMENDED_1E9, outcome_cells, run_study

from topo_slam.experiments import evidence_walk, evidence_world, run_tracker
from topo_slam.experiments.paper import experiment_world, simulate
from topo_slam.experiments.sweep import spec_world
from topo_slam.experiments.truth_score import truth_score
from topo_slam.options import TrackerOptions
from topo_slam.simulation.odometry import HEADING_PER_DRIFT

JUNCTION_SD = 0.05  # rad, each corridor direction (about 3 degrees)
LIMIT = 20_000
DRIFTS = (0.02, 0.10)


@dataclass(frozen=True)
class Case:
    name: str
    steps: int
    seeds: int
    layout_radius: float  # m: about half the shortest corridor


CASES = {
    c.name: c
    for c in (
        Case("exp1", 100, 40, 1.0),
        Case("exp2", 500, 40, 1.0),
        Case("aliased", 300, 40, 1.0),
        Case("p56", 500, 40, 0.25),
    )
}
# The recommended preset's search when this study was run, so that its tables rerun.
RECOMMENDED = RECOMMENDED_1E9
BASES = {
    "paper": {},
    "recommended": RECOMMENDED,
    "recommended, predictive": {**RECOMMENDED, "likelihood": "predictive"},
    "recommended, predictive, prior=none": {
        **RECOMMENDED,
        "likelihood": "predictive",
        "prior": "none",
    },
}
GEOMETRIES = (
    "none",
    "odometry",
    "odometry+junction",
    "odometry+junction+layout",
    "odometry+junction+heading",
    "odometry+junction+layout+heading",
)


def options_of(case: Case, base: str, geometry: str, drift: float) -> TrackerOptions:
    kw = dict(BASES[base])
    kw.setdefault("max_hypotheses", LIMIT)
    kw.setdefault("on_limit", "keep_best")
    if "odometry" in geometry:
        kw["odometry_drift"] = (drift, HEADING_PER_DRIFT * drift)
    if "junction" in geometry:
        kw["junction_sd"] = JUNCTION_SD
    if "layout" in geometry:
        kw["layout_radius"] = case.layout_radius
    if "heading" in geometry:
        kw["heading"] = True
    return TrackerOptions.from_kwargs(kw)


def _setup(case: Case, seed: int, drift: float):
    """``(world, walk, noise)`` of run ``seed`` of ``case``."""
    sensors = {"drift": drift, "junction_sd": JUNCTION_SD}
    if case.name in ("exp1", "exp2", "aliased"):
        if case.name == "aliased":
            placed = spec_world("aliased", None, seed)
        else:
            placed = experiment_world(int(case.name[-1]))
        _, walk, en, vn = simulate(placed, seed, steps=case.steps, **sensors)
        return placed.world, walk, {"edge_noise": en, "vertex_noise": vn}
    placed = evidence_world(seed, 43, (4.0, 3.0), 1.0, 2)
    walk = evidence_walk(placed, seed, case.steps, **sensors)
    var = 0.1**2
    return placed.world, walk, {"edge_noise": var, "vertex_noise": np.full(2, var)}


def run_one(job: tuple[Case, str, str, float, int]) -> dict:
    case, base, geometry, drift, seed = job
    options = options_of(case, base, geometry, drift)
    world, walk, noise = _setup(case, seed, drift)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        record, slam = run_tracker(world, walk, **noise, options=options)
    s = record.summary()
    row = {
        "case": case.name,
        "drift": drift if geometry != "none" else "",
        "base": base,
        "geometry": geometry,
        "seed": seed,
        "places": world.num_vertices,
    }
    for k in (
        "best_is_truth",
        "truth_survived",
        "truth_lost_step",
        "truth_lost_by",
        "peak_leaves",
        "engine_time",
    ):
        row[k] = s[k]
    # A wrong map won: by a search error (the model scores the truth above the best map
    # found) or a model error (it does not).
    row["failure"] = ""
    if not s["best_is_truth"]:
        t_ll, t_lp = truth_score(world, walk, options.kwargs(), steps=s["steps_done"], **noise)
        best = slam.best()
        found = best.log_likelihood + best.log_prior
        row["failure"] = "search" if t_ll + t_lp > found else "model"
    return row


def table(rows: list[dict]) -> str:
    def order(k):
        case, drift, base, geometry = k
        geo = GEOMETRIES.index(geometry)
        return (list(CASES).index(case), list(BASES).index(base), str(drift), geo)

    keys = sorted({(r["case"], r["drift"], r["base"], r["geometry"]) for r in rows}, key=order)
    out = [
        "| case | base | drift | geometry | truth most probable | truth survived"
        " | lost by | search / model errors | peak leaves (median / max)"
        " | engine time per run (median, s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for case, drift, base, geometry in keys:
        rs = [
            r
            for r in rows
            if (r["case"], r["drift"], r["base"], r["geometry"]) == (case, drift, base, geometry)
        ]
        lost: dict[str, int] = {}
        for r in rs:
            if r["truth_lost_by"]:
                lost[r["truth_lost_by"]] = lost.get(r["truth_lost_by"], 0) + 1
        by = ", ".join(f"{k} {v}" for k, v in sorted(lost.items())) or "-"
        c = outcome_cells(rs, "engine_time")
        out.append(
            f"| {case} | {base} | {drift if drift != '' else '-'} | {geometry}"
            f" | {c['best']} | {c['survived']} | {by} | {c['search']} / {c['model']}"
            f" | {c['peaks']} | {c['seconds']} |"
        )
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    p.add_argument("--bases", nargs="+", default=list(BASES), choices=list(BASES))
    p.add_argument("--geometries", nargs="+", default=list(GEOMETRIES), choices=GEOMETRIES)
    p.add_argument("--drifts", nargs="+", type=float, default=list(DRIFTS))
    p.add_argument("--seeds", type=int, help="seeds per case (default: the case's)")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--csv", help="also write every run's row here")
    args = p.parse_args()
    jobs = []
    for c in args.cases:
        for base in args.bases:
            for geometry in args.geometries:
                # Without geometry the run is the same at every drift: run it once.
                drifts = args.drifts[:1] if geometry == "none" else args.drifts
                for drift in drifts:
                    for seed in range(args.seeds or CASES[c].seeds):
                        jobs.append((CASES[c], base, geometry, drift, seed))
    run_study(run_one, jobs, workers=args.workers, csv_path=args.csv, table=table)


if __name__ == "__main__":
    main()
