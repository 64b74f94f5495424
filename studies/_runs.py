"""What every study script does with its runs: run them on a process pool, optionally
write every run's row to a CSV file, print the study's table and the time taken."""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor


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
