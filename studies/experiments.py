"""The paper's two experiments over many seeds: hypothesis peak, final leaves, the truth's
fate, and -- where the truth is lost -- which test removed it.

    python studies/experiments.py [--seeds 20] [--workers N] [--json out.json]

Experiment 1: 100 uniform random traversals of the office floor of ``experiment_world(1)``
(21 places, 22 corridors, two corridor loops, like the paper's Fig. 1). Experiment 2: 500
uniform random traversals of ``experiment_world(2)`` (three copies of that floor, one
mirrored on each side, joined by link corridors: 63 places, 70 corridors, every place
and corridor a copy of one of the 21/22 originals, as in the paper's Fig. 5). Seed ``s``
records the measurement library (10 trials per element; sd 0.15 m on lengths, 0.05 m on
clearances), picks the start place and drives the walk; the tracker gets the library's
pooled variances and the paper's options (gate 16, threshold 1e-6).

How the removing test is found: the runner follows the true map/state pair itself (its
key and its squared Mahalanobis distances, independently of the engine). At the first
step whose leaves lack it, the truth's child was created (expansion is exhaustive), and
the degree and planarity tests never reject it; so it was the gate if one of its
distances exceeded 16, else the posterior threshold, and the step's removal count for
that test must be non-zero. Then each loss is re-run up to the loss step with the blamed
test switched off; "confirmed" means the truth is a leaf at that step in the re-run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from topo_slam import experiments as ex


def measure(spec: ex.RunSpec) -> dict:
    """One run plus, if the truth was lost, the confirming re-run."""
    row = ex.run_spec(spec)
    row["confirmed"] = None
    if row["truth_lost_step"] is not None:
        check = ex.verify_loss(spec, row["truth_lost_step"], row["truth_lost_by"])
        row["confirmed"] = check["confirmed"]
        row["rerun_peak_leaves"] = check["peak_leaves"]
    return row


def fate(row: dict) -> str:
    if row["best_is_truth"]:
        return "most probable"
    if row["truth_survived"]:
        return f"survived (rank {row['truth_rank_final']})"
    return f"lost @{row['truth_lost_step']} by {row['truth_lost_by']}"


def report(name: str, rows: list[dict], out=sys.stdout):
    print(f"\n== {name}: {len(rows)} seeds", file=out)
    print(
        f"{'seed':>4} {'peak':>6} {'final':>6} {'visited':>8} {'time s':>7}  fate"
        "  [confirmed by re-run]",
        file=out,
    )
    for r in rows:
        extra = ""
        if r["truth_lost_step"] is not None:
            extra = f"  [{r['confirmed']}]"
        if r["tracking_lost_step"] is not None:
            extra += f"  tracking lost @{r['tracking_lost_step']}"
        print(
            f"{r['seed']:>4} {r['peak_leaves']:>6} {r['final_leaves']:>6}"
            f" {r['visited']:>4}/{r['vertices']:<3} {r['engine_time']:>7.3f}  {fate(r)}{extra}",
            file=out,
        )
    peaks = [r["peak_leaves"] for r in rows]
    finals = [r["final_leaves"] for r in rows if r["tracking_lost_step"] is None]
    n = len(rows)
    best = sum(r["best_is_truth"] for r in rows)
    survived = sum(r["truth_survived"] and not r["best_is_truth"] for r in rows)
    lost = [r for r in rows if not r["truth_survived"]]
    by = {}
    for r in lost:
        by[r["truth_lost_by"]] = by.get(r["truth_lost_by"], 0) + 1
    confirmed = sum(1 for r in lost if r["confirmed"])
    one_leaf = sum(1 for r in rows if r["tracking_lost_step"] is None and r["final_leaves"] == 1)
    print(
        f"peak leaves: median {statistics.median(peaks):g}, mean {statistics.mean(peaks):.1f},"
        f" max {max(peaks)}",
        file=out,
    )
    if finals:
        print(
            f"final leaves (runs that finished): median {statistics.median(finals):g},"
            f" max {max(finals)}; exactly one leaf left in {one_leaf}/{n}",
            file=out,
        )
    print(
        f"truth: most probable at the end {best}/{n}, survived but not most probable"
        f" {survived}/{n}, lost {len(lost)}/{n} (by test: {by or 'none'};"
        f" confirmed by re-run {confirmed}/{len(lost)}); tracking lost (no leaf) in"
        f" {sum(r['tracking_lost_step'] is not None for r in rows)}/{n}",
        file=out,
    )
    if lost:
        steps = sorted(r["truth_lost_step"] for r in lost)
        print(f"loss steps: {steps}", file=out)
    print(
        f"engine time per run: mean {statistics.mean(r['engine_time'] for r in rows):.3f} s",
        file=out,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 per experiment")
    p.add_argument("--workers", type=int, default=None, help="processes (default: CPUs)")
    p.add_argument("--json", type=Path, default=None, help="write every row here")
    p.add_argument("--experiments", type=int, nargs="+", default=[1, 2], choices=(1, 2))
    p.add_argument("--policy", default=None, help="override the walk policy of both")
    args = p.parse_args(argv)
    specs = {
        n: [
            ex.RunSpec(
                world=f"experiment{n}",
                world_seed=ex.EXPERIMENTS[n].world_seed,
                seed=s,
                steps=ex.EXPERIMENTS[n].steps,
                policy=args.policy or ex.EXPERIMENTS[n].policy,
            )
            for s in range(args.seeds)
        ]
        for n in args.experiments
    }
    t0 = time.perf_counter()
    results = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for n, sp in specs.items():
            results[n] = ex.sweep(sp, pool, fn=measure)
    for n, rows in results.items():
        w = ex.experiment_world(n)
        report(
            f"Experiment {n} ({ex.EXPERIMENTS[n].steps} steps, {w.num_vertices} places,"
            f" policy {args.policy or ex.EXPERIMENTS[n].policy},"
            f" {w.num_edges} corridors)",
            rows,
        )
    print(f"\nwall time {time.perf_counter() - t0:.1f} s")
    if args.json:
        args.json.write_text(json.dumps({str(k): v for k, v in results.items()}, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
