"""Resident memory against the tracker's own account: after every step of the walk of
benches/threads.py (its 15th step leaves its most, 1.36e6), the leaves, the process's
resident bytes gained since the tracker was made and ``memory()["held_bytes"]``, both per
leaf, and their ratio.

    OPENBLAS_NUM_THREADS=1 python -m benches.memory [--steps 15] [--threads 1]
    OPENBLAS_NUM_THREADS=1 python -m benches.memory --walk large-maps --steps 200

``--walk large-maps``: a 50-place world with two place and three corridor values, walked
without reversal, whose leaves' maps grow past 50 places (issue 15's "bytes per leaf at 50
places"); its table adds the best map's places.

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

import numpy as np

import topo_slam
from benches.threads import walk
from topo_slam.simulation import random_walk, random_world

PAGE = os.sysconf("SC_PAGE_SIZE")


def resident() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


def large_maps_walk():
    rng = np.random.default_rng(5)
    values = [np.array([v]) for v in (1.0, 2.0, 3.0)]
    world = random_world(rng, 50, 75, edge_values=values, vertex_values=values[:2])
    return random_walk(world, 300, rng, edge_sd=0.1, vertex_sd=0.1, policy="no_reversal")


# Per walk: the walk, and the tracker's options beyond the noise.
WALKS = {
    "small-maps": (walk, {"posterior_threshold": 1e-9, "p_slip": 0.05}),
    "large-maps": (large_maps_walk, {"posterior_threshold": 1e-12, "max_hypotheses": 10**6}),
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--walk", choices=list(WALKS), default="small-maps")
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tolerance", type=float, default=None)
    args = ap.parse_args()
    make, options = WALKS[args.walk]
    w = make()
    steps = list(w.steps())[: args.steps]
    base = resident()
    slam = topo_slam.TopoSlam(
        w.initial_degree,
        w.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=0.01,
        threads=args.threads,
        **options,
    )
    print(
        "| step | leaves | places (best map) | s | resident B/leaf | held B/leaf | held/resident |"
    )
    print("|---|---|---|---|---|---|---|")
    peak = (0, 0.0)
    for k, step in enumerate(steps, 1):
        start = time.perf_counter()
        slam.step(*step)
        dt = time.perf_counter() - start
        leaves = len(slam)
        rss = resident() - base
        held = slam.memory()["held_bytes"]
        ratio = held / rss
        places = slam.hypotheses(top=1)[0].num_vertices
        print(
            f"| {k} | {leaves:,} | {places} | {dt:.2f} | {rss / leaves:.0f}"
            f" | {held / leaves:.0f} | {ratio:.3f} |"
        )
        if leaves >= peak[0]:
            peak = (leaves, ratio)
    if args.tolerance is not None and abs(peak[1] - 1) > args.tolerance:
        sys.exit(f"held / resident {peak[1]:.3f} at {peak[0]:,} leaves")


if __name__ == "__main__":
    main()
