"""Instructions per child on fixed workloads, counted by callgrind inside `Tracker::pass`
only, so neither the machine's load nor the setup around the steps changes them.

    python -m benches.instructions [--workload voronoi office threads]

(from the repository root; needs valgrind, Debian's package). ``voronoi`` is eight
simulated Voronoi worlds of 20 sites (seeds 0-7), a 100-step walk on each (no reversals,
noise sd 0.1) tracked with the true noise (variance 0.01), the paper's tests and tau 1e-9:
small trees (at most 227 leaves), where a step's fixed costs count; far below the 8,192
leaves at which a step is shared out among threads, so the machine's core count does not
change the figures. ``office`` is ``examples/scenarios 8x6 on``, office 8x6 with tau
1e-9, built with cargo (into ``$CARGO_TARGET_DIR`` or ``target``). ``threads`` is the walk of
``benches/threads.py`` (16 steps, up to 1.36e6 leaves) at one thread. ``voronoi`` and
``threads`` run through the installed package; ``voronoi`` needs scipy (the
``experiments`` extra, which the ``test`` extra includes).

A surviving child is a leaf after a step (the leaves summed over the steps), a scored one a
child not removed by the degree test, a created one every child Algorithm 1 enumerates.
The table compares builds on any machine: run it before and after a change.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COLLECT = "--toggle-collect=*Tracker::pass*"


def callgrind(cmd: list[str]) -> tuple[int, str]:
    """Instructions collected inside `Tracker::pass` while `cmd` runs, and its stdout."""
    run = subprocess.run(
        ["valgrind", "--tool=callgrind", COLLECT, "--callgrind-out-file=/dev/null", *cmd],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    if run.returncode != 0:
        raise RuntimeError(f"{cmd} failed under callgrind:\n{run.stderr[-2000:]}")
    found = re.search(r"Collected : (\d+)", run.stderr)
    if found is None or int(found.group(1)) == 0:
        # No count, or no function named `Tracker::pass` (a stripped build).
        raise RuntimeError(f"callgrind counted nothing in {cmd}:\n{run.stderr[-2000:]}")
    return int(found.group(1)), run.stdout


def office() -> tuple[int, tuple[int, int, int]]:
    subprocess.run(
        ["cargo", "build", "-q", "--release", "-p", "topo_slam_core", "--example", "scenarios"],
        check=True,
        cwd=ROOT,
    )
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    n, out = callgrind([str(target / "release" / "examples" / "scenarios"), "8x6", "on"])
    # | scenario | planarity | steps | peak leaves | created | scored | surviving | ...
    row = next(line for line in out.splitlines() if line.startswith("| office"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    return n, (int(cells[4]), int(cells[5]), int(cells[6]))


def driven(name: str) -> tuple[int, tuple[int, int, int]]:
    """Workload `name` run by `drive` in a Python process under callgrind."""
    n, out = callgrind([sys.executable, "-m", "benches.instructions", "--drive", name])
    created, scored, surviving = (int(v) for v in out.split()[-3:])
    return n, (created, scored, surviving)


def voronoi_runs():
    """The `voronoi` workload's trackers, each with its walk's steps."""
    import numpy as np

    import topo_slam
    from topo_slam.simulation import random_walk, voronoi_world

    for seed in range(8):
        rng = np.random.default_rng(seed)
        world = voronoi_world(rng, 20).world
        w = random_walk(world, 100, rng, edge_sd=0.1, vertex_sd=0.1, policy="no_reversal")
        slam = topo_slam.TopoSlam(
            w.initial_degree,
            w.initial_vertex_measurement,
            edge_noise=0.01,
            vertex_noise=0.01,
            posterior_threshold=1e-9,
        )
        yield slam, list(w.steps())


def threads_runs():
    """The walk of benches/threads.py at one thread, 16 steps."""
    from benches.threads import tracker, walk

    w = walk()
    yield tracker(w, 1), list(w.steps())[:16]


# The workloads run in a Python process: their trackers, each with its steps.
DRIVEN = {"voronoi": voronoi_runs, "threads": threads_runs}


def drive(name: str) -> None:
    """Run workload `name` of `DRIVEN`; prints its child counts."""
    created = scored = surviving = 0
    for slam, steps in DRIVEN[name]():
        for step in steps:
            report = slam.step(*step)
            created += report.created
            scored += report.created - report.pruned_degree
            surviving += report.leaves
    print(created, scored, surviving)


WORKLOADS = {
    "voronoi": lambda: driven("voronoi"),
    "office": office,
    "threads": lambda: driven("threads"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workload", nargs="+", choices=list(WORKLOADS), default=list(WORKLOADS))
    ap.add_argument("--drive", choices=list(DRIVEN), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.drive:
        drive(args.drive)
        return
    print("| workload | instructions in Tracker::pass | per created | per scored | per surviving |")
    print("|---|---|---|---|---|")
    for name in args.workload:
        n, counts = WORKLOADS[name]()
        per = " | ".join(f"{n / c:,.0f}" for c in counts)
        print(f"| {name} | {n:,} | {per} |")


if __name__ == "__main__":
    main()
