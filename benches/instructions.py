"""Instructions per child on fixed workloads, counted by callgrind inside `Tracker::pass`
only, so neither the machine's load nor the setup around the steps changes them.

    python -m benches.instructions [--workload office threads]

(from the repository root; needs valgrind, Debian's package). ``office`` is
``examples/scenarios 8x6 on``, office 8x6 with tau 1e-9, built with cargo (into
``$CARGO_TARGET_DIR`` or ``target``). ``threads`` is the walk of ``benches/threads.py``
(16 steps, up to 1.36e6 leaves) at one thread, through the installed package.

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
        check=True,
        cwd=ROOT,
    )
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


def threads() -> tuple[int, tuple[int, int, int]]:
    n, out = callgrind([sys.executable, "-m", "benches.instructions", "--drive"])
    created, scored, surviving = (int(v) for v in out.split()[-3:])
    return n, (created, scored, surviving)


def drive() -> None:
    """The walk of benches/threads.py at one thread; prints its child counts."""
    from benches.threads import tracker, walk

    w = walk()
    slam = tracker(w, 1)
    created = scored = surviving = 0
    for step in list(w.steps())[:16]:
        report = slam.step(*step)
        created += report.created
        scored += report.created - report.pruned_degree
        surviving += report.leaves
    print(created, scored, surviving)


WORKLOADS = {"office": office, "threads": threads}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workload", nargs="+", choices=list(WORKLOADS), default=list(WORKLOADS))
    ap.add_argument("--drive", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.drive:
        drive()
        return
    print("| workload | instructions in Tracker::pass | per created | per scored | per surviving |")
    print("|---|---|---|---|---|")
    for name in args.workload:
        n, counts = WORKLOADS[name]()
        per = " | ".join(f"{n / c:,.0f}" for c in counts)
        print(f"| {name} | {n:,} | {per} |")


if __name__ == "__main__":
    main()
