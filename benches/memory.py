"""Resident memory against the tracker's own account: after every step of the walk of
benches/threads.py (its 15th step leaves its most, 1.36e6), the leaves, the process's
resident bytes gained since the tracker was made and ``memory()["held_bytes"]``, both per
leaf, and their ratio.

    OPENBLAS_NUM_THREADS=1 python -m benches.memory [--steps 15] [--threads 1]

(from the repository root).

Resident size is the kernel's count (/proc/self/statm), so it includes what the allocator
keeps after a free and leaves out room reserved but never touched; ``held_bytes`` counts
capacities. With ``--tolerance T`` the script fails unless the two agree within ``T``
(a fraction) at the largest step.
"""

import argparse
import os
import sys
import time

import topo_slam
from benches.threads import walk

PAGE = os.sysconf("SC_PAGE_SIZE")


def resident() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tolerance", type=float, default=None)
    args = ap.parse_args()
    w = walk()
    steps = list(w.steps())[: args.steps]
    base = resident()
    slam = topo_slam.TopoSlam(
        w.initial_degree,
        w.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=0.01,
        posterior_threshold=1e-9,
        p_slip=0.05,
        threads=args.threads,
    )
    print("| step | leaves | s | resident B/leaf | held B/leaf | held / resident |")
    print("|---|---|---|---|---|---|")
    peak = (0, 0.0)
    for k, step in enumerate(steps, 1):
        start = time.perf_counter()
        slam.step(*step)
        dt = time.perf_counter() - start
        leaves = len(slam)
        rss = resident() - base
        held = slam.memory()["held_bytes"]
        ratio = held / rss
        print(
            f"| {k} | {leaves:,} | {dt:.2f} | {rss / leaves:.0f} | {held / leaves:.0f}"
            f" | {ratio:.3f} |"
        )
        if leaves >= peak[0]:
            peak = (leaves, ratio)
    if args.tolerance is not None and abs(peak[1] - 1) > args.tolerance:
        sys.exit(f"held / resident {peak[1]:.3f} at {peak[0]:,} leaves")


if __name__ == "__main__":
    main()
