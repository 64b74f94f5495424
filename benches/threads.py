"""Thread scaling of large steps, from Python: the same walk at 1 and 2 threads (or those
given), timing every step and the largest one.

    OPENBLAS_NUM_THREADS=1 python benches/threads.py [--repeat 2] [--threads 1 2]

Set OPENBLAS_NUM_THREADS=1: numpy's OpenBLAS threads busy-wait after numpy work and take a
core from the tracker's pool. Results are identical at every thread count
(tests/test_threads.py); only the time differs.
"""

import argparse
import time

import numpy as np

import topo_slam
from topo_slam.simulation import random_walk, random_world


def walk():
    # Few feature values: aliasing keeps loop closures alive, and steps reach 10^6 leaves.
    rng = np.random.default_rng(3)
    world = random_world(
        rng, 9, 14, edge_values=[np.array([1.0]), np.array([2.0])], vertex_values=[np.array([1.0])]
    )
    return random_walk(world, 40, rng, edge_sd=0.1, vertex_sd=0.1, policy="no_reversal")


def tracker(w, threads):
    """The tracker the walk `w` is timed with, on `threads` threads."""
    return topo_slam.TopoSlam(
        w.initial_degree,
        w.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=0.01,
        posterior_threshold=1e-9,
        p_slip=0.05,
        threads=threads,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--steps", type=int, default=16)
    args = ap.parse_args()
    w = walk()
    steps = list(w.steps())[: args.steps]
    for _ in range(args.repeat):
        for threads in args.threads:
            slam = tracker(w, threads)
            total = scored = largest = 0.0
            peak = 0
            for step in steps:
                leaves = len(slam)
                start = time.perf_counter()
                report = slam.step(*step)
                dt = time.perf_counter() - start
                total += dt
                scored += report.created - report.pruned_degree
                if leaves > peak:
                    peak, largest = leaves, dt
            print(
                f"threads={threads}: {len(steps)} steps {total:.2f} s,"
                f" {scored / total / 1e6:.2f} M children scored/s;"
                f" the step from {peak:,} leaves {largest * 1e3:.0f} ms"
            )


if __name__ == "__main__":
    main()
