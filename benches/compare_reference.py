"""Run one simulated walk through the Rust engine and through the tests' pure-Python
reference of MODEL.md, and print children per second, peak memory and the ratio.

    python -m benches.compare_reference [--world default|planar] [--steps N] [--seed S]

(from the repository root, where ``tests.reference`` imports from).

Both see the same walk and the same options, and must end with the same leaves (checked).
Engine memory is the hypothesis tree's own accounting (`TopoSlam.memory()`, allocated
bytes); the reference's is Python's `tracemalloc` peak. Timing is wall-clock on this
machine, so run it on an idle one and repeat.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

import topo_slam
from tests.reference import Reference
from topo_slam import simulation


def make_walk(args):
    rng = np.random.default_rng(args.seed)
    if args.world == "default":
        world = simulation.default_world()
    else:
        world = simulation.random_planar_world(rng, args.vertices)
    walk = simulation.random_walk(
        world, args.steps, rng, edge_sd=args.sd, vertex_sd=args.sd, policy="no_reversal"
    )
    return world, walk


def drive(tracker, walk, memory):
    created = scored = peak_leaves = peak_bytes = 0
    start = time.perf_counter()
    for u, degree, z_e, z_v in walk.steps():
        r = tracker.step(int(u), int(degree), z_e, z_v)
        created += r["created"] if isinstance(r, dict) else r.created
        pruned = r["pruned_degree"] if isinstance(r, dict) else r.pruned_degree
        scored += (r["created"] if isinstance(r, dict) else r.created) - pruned
        leaves = r["leaves"] if isinstance(r, dict) else r.leaves
        peak_leaves = max(peak_leaves, leaves)
        peak_bytes = max(peak_bytes, memory())
    return time.perf_counter() - start, created, scored, peak_leaves, peak_bytes


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--world", choices=["default", "planar"], default="planar")
    p.add_argument("--vertices", type=int, default=30, help="random planar world size")
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--sd", type=float, default=0.25, help="noise sd of both measurements")
    args = p.parse_args(argv)
    world, walk = make_walk(args)
    options = dict(edge_noise=args.sd**2, vertex_noise=args.sd**2, planarity=True)

    engine = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options)
    e_time, e_created, e_scored, e_peak, e_bytes = drive(
        engine, walk, lambda: engine.memory()["allocated_bytes"]
    )

    ref = Reference(walk.initial_degree, walk.initial_vertex_measurement, **options)
    tracemalloc.start()
    r_time, r_created, r_scored, r_peak, _ = drive(ref, walk, lambda: 0)
    r_bytes = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()

    same = {h.key() for h in engine.hypotheses()} == {h.key() for h in ref.leaves}
    print(f"world: {world.num_vertices} vertices, {world.num_edges} edges; walk: {len(walk)} steps")
    print(f"leaves agree with the reference: {same}; peak leaves {e_peak} (reference {r_peak})")
    print(f"children created {e_created}, scored (created - degree-pruned) {e_scored}")
    for name, t, c, s, b in (
        ("engine", e_time, e_created, e_scored, e_bytes),
        ("reference", r_time, r_created, r_scored, r_bytes),
    ):
        print(
            f"{name:>9}: {t:8.3f} s  {c / t / 1e6:9.3f} M created/s  {s / t / 1e6:9.3f} M scored/s"
            f"  peak memory {b / 1e6:8.2f} MB ({b / max(e_peak, 1):.0f} B per peak leaf)"
        )
    print(f"speed-up: {r_time / e_time:.0f}x")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
