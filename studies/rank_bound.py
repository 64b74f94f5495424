"""How far the truth falls below the most probable maps: a lower bound on its rank under
the model, at every step (issue 12).

Every leaf of a tracker scores what the model gives its map and state (``log_likelihood +
log_prior``), however the search came by it, and ``truth_score`` gives the truth's score
whether or not the tracker holds it. So at each step, one more than the number of leaves
scoring above the truth is a lower bound on the truth's rank among *all* the maps the model
allows. A tracker with a bound well above 10^5 leaves finds many such leaves: a step where
the lower bound passes 10^5 is one where even a search that kept exactly the 10^5 most
probable maps of all, at that step, would drop the truth.

Per seed it runs the configuration twice: with its own bound (the outcome, as in
``calibrated.py``) and with ``--limit`` leaves, recording the bound at every step of the
second run until it passes ``--above`` (the run stops there unless ``--full``).

    python studies/rank_bound.py                       # p56, recommended + world min_face
    python studies/rank_bound.py --seeds 4 --limit 200000 --workers 2
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import numpy as np
from _runs import run_study
from calibrated import CASES, CONFIGS, SD, run_one

import topo_slam
from topo_slam.experiments import evidence_walk, evidence_world
from topo_slam.experiments.truth_score import truth_score
from topo_slam.priors import fit_priors

# Scores of the engine and of truth_score are sums in different orders; a leaf counts as
# above the truth only by more than this.
MARGIN = 1e-6


def rank_bound(case, config: str, seed: int, limit: int, above: int, full: bool) -> dict:
    """The largest lower bound of the truth's rank over the run (and its step), and the
    first step it passes ``above``."""
    world = evidence_world(seed, case.sites, (4.0, 3.0), 1.0, 2).world
    walk = evidence_walk(world, seed, case.steps)
    noise = {"edge_noise": SD**2, "vertex_noise": np.full(world.vertex_dim, SD**2)}
    options = dict(CONFIGS[config])
    if options.pop("world priors", False):
        options.update(fit_priors(world, **noise))
    if options.pop("world faces", False):
        options["min_face"] = min(world.face_lengths())
    options["max_hypotheses"] = limit
    slam = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, **noise, **options
    )
    worst, worst_step, passed, steps, peak = 1, 0, None, 0, 1
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for k, step in enumerate(walk.steps(), start=1):
            peak = max(peak, slam.step(*step).leaves)
            steps = k
            best = slam.best()
            log_z = best.log_likelihood + best.log_prior - best.log_posterior
            t_ll, t_lp = truth_score(world, walk, options, steps=k, **noise)
            above_truth = np.count_nonzero(slam.log_posteriors() + log_z > t_ll + t_lp + MARGIN)
            bound = 1 + int(above_truth)
            if bound > worst:
                worst, worst_step = bound, k
            if passed is None and bound > above:
                passed = k
                if not full:
                    break
    return {
        "worst_bound": worst,
        "worst_step": worst_step,
        "passed_step": passed,
        "bound_steps": steps,
        "bound_peak_leaves": peak,
        "bound_seconds": time.perf_counter() - t0,
    }


def run_both(job) -> dict:
    case, config, seed, limit, above, full = job
    row = run_one((case, config, seed))
    row.update(rank_bound(case, config, seed, limit, above, full))
    print(
        f"seed {seed}: truth most probable {row['best_is_truth']}, rank bound"
        f" {row['worst_bound']:,} at step {row['worst_step']}",
        file=sys.stderr,
        flush=True,
    )
    return row


def table(rows: list[dict], above: int) -> str:
    out = [
        "| seed | places | outcome | lost at step | largest rank bound (step) |"
        f" bound passes {above:,} at step |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        outcome = "truth most probable" if r["best_is_truth"] else f"{r['failure']} error"
        passed = "-" if r["passed_step"] is None else str(r["passed_step"])
        lost = "-" if r["truth_lost_step"] is None else str(r["truth_lost_step"])
        out.append(
            f"| {r['seed']} | {r['places']} | {outcome} | {lost} |"
            f" {r['worst_bound']:,} ({r['worst_step']}) | {passed} |"
        )
    failed = [r for r in rows if not r["best_is_truth"]]
    beyond = [r for r in rows if r["passed_step"] is not None]
    out.append("")
    out.append(
        f"{len(rows) - len(failed)}/{len(rows)} runs end with the truth most probable; in"
        f" {len(beyond)} the truth's rank passes {above:,} at some step"
        f" ({sum(not r['best_is_truth'] for r in beyond)} of them among the"
        f" {len(failed)} failures)."
    )
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--case", default="p56", choices=list(CASES))
    p.add_argument("--config", default="recommended, world min_face", choices=list(CONFIGS))
    p.add_argument("--seeds", type=int, help="seeds (default: the case's)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--limit", type=int, default=200_000, help="the bound of the ranking run")
    p.add_argument("--above", type=int, default=100_000, help="the rank to test against")
    p.add_argument("--full", action="store_true", help="run every step past --above")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--csv", help="also write every run's row here")
    args = p.parse_args()
    case = CASES[args.case]
    seeds = range(args.first_seed, args.first_seed + (args.seeds or case.seeds))
    jobs = [(case, args.config, s, args.limit, args.above, args.full) for s in seeds]
    run_study(
        run_both,
        jobs,
        workers=args.workers,
        csv_path=args.csv,
        table=lambda rows: table(rows, args.above),
    )


if __name__ == "__main__":
    main()
