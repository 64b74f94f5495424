"""How far the truth falls below the most probable maps: a lower bound on its rank under
the model, at every step (issue 12).

Without slips, every leaf of a tracker scores what the model gives its map and state
(``log_likelihood + log_prior``), however the search came by it, and ``truth_score``
gives the truth's score whether or not the tracker holds it. So at each step, one more
than the number of leaves scoring above the truth (``leaves_above``) is a lower bound on
the truth's rank among *all* the maps the model allows. A tracker with a bound well above
10^5 leaves finds many such leaves: at a step where the lower bound passes 10^5, a set of
the 10^5 most probable maps of all does not hold the truth.

Per seed it runs the configuration twice: with its own bound (the outcome, as in
``calibrated.py``) and with ``--limit`` leaves, recording the bound at every step of the
second run until it passes ``--above`` (the run stops there unless ``--full``).

    python studies/rank_bound.py                       # p56, recommended + world min_face
    python studies/rank_bound.py --seeds 4 --limit 150000 --workers 2
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

from _runs import run_study
from calibrated import CASES, CONFIGS, run_one, setup

import topo_slam
from topo_slam.experiments.truth_score import leaves_above, truth_score


def rank_bound(case, config: str, seed: int, limit: int, above: int, full: bool) -> dict:
    """The truth's rank bound over a run with ``limit`` leaves: the largest (and its step)
    and the first step it passes ``above``; for the CSV also the last step's and the steps
    run."""
    world, walk, noise, options, _ = setup(case, config, seed)
    if options.get("p_slip", 0.0) > 0:
        raise ValueError("with slips a map is reached along several paths: give p_slip=0")
    options["max_hypotheses"] = limit
    slam = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, **noise, **options
    )
    worst, worst_step, passed, bound, done = 1, 0, None, 1, 0
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "max_hypotheses cut", RuntimeWarning)
        for k, step in enumerate(walk.steps(), start=1):
            try:
                slam.step(*step)
            except topo_slam.TrackingLost:
                break
            done = k
            bound = 1 + leaves_above(slam, sum(truth_score(world, walk, options, steps=k, **noise)))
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
        "last_bound": bound,
        "bound_steps": done,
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
        "| seed | places | outcome | lost at step | largest rank bound of the steps run (step) |"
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
    if args.limit <= args.above:
        p.error("--limit must be above --above, or the bound can never pass it")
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
