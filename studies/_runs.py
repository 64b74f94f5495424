"""What every study script does with its runs: run them on a process pool, optionally
write every run's row to a CSV file, print the study's table and the time taken; and the
cells every table has for a group of runs."""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor

import numpy as np

# The recommended preset's search until its threshold went down to 1e-20
# (docs/evidence-calibrated.md); docs/evidence-geometry.md was measured with it.
RECOMMENDED_1E9 = {"gate": 25.0, "posterior_threshold": 1e-9, "max_hypotheses": 100_000}


def run_study(
    run_one: Callable, jobs: Sequence, *, workers: int, csv_path: str | None, table: Callable
) -> list[dict]:
    """``run_one(job)`` for every job on ``workers`` processes, in job order."""
    t0 = time.perf_counter()
    with ProcessPoolExecutor(workers) as pool:
        rows = list(pool.map(run_one, jobs))
    if csv_path:
        with open(csv_path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    print(table(rows))
    print(f"\n{len(rows)} runs in {time.perf_counter() - t0:.0f} s on {workers} workers")
    return rows


def outcome_cells(rs: Sequence[dict], seconds: str) -> dict[str, str]:
    """A group of runs' cells: ``best`` and ``survived`` (``k/n``), ``search`` and
    ``model`` (failure counts), ``peaks`` (``median / max``) and ``seconds`` (the median of
    the rows' ``seconds`` key)."""
    n = len(rs)
    peaks = [r["peak_leaves"] for r in rs]
    return {
        "best": f"{sum(r['best_is_truth'] for r in rs)}/{n}",
        "survived": f"{sum(r['truth_survived'] for r in rs)}/{n}",
        "search": str(sum(r["failure"] == "search" for r in rs)),
        "model": str(sum(r["failure"] == "model" for r in rs)),
        "peaks": f"{int(np.median(peaks))} / {max(peaks)}",
        "seconds": f"{np.median([r[seconds] for r in rs]):.2f}",
    }
