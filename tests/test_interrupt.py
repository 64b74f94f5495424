"""Ctrl-C during a long `run` returns promptly and leaves the tracker at its last completed
step (the run releases the GIL and looks for signals between steps and within them), on
one thread and when large steps run on the thread pool.

A step's write-back into the tree (after its children are chosen) is not interruptible, so
the tree is held at 2e5 leaves (a step of about 0.15 s on one core), and the
bound below measures the signal checks, not the size of the tree. That an expansion stops
at its next check is `an_interrupted_step_or_run_changes_nothing` in rust/core/tests."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

SCRIPT = textwrap.dedent(
    """
    import signal
    import sys
    import numpy as np
    import topo_slam
    from topo_slam import simulation

    # A shell starts background jobs with SIGINT ignored; Python then installs no handler.
    signal.signal(signal.SIGINT, signal.default_int_handler)

    # No gate and a tiny threshold on an aliased floor: the tree grows to the limit of
    # 2e5 leaves within a second, so every step expands hundreds of thousands of children.
    rng = np.random.default_rng(2)
    world = simulation.random_planar_world(rng, 60)
    walk = simulation.random_walk(world, 3000, rng, edge_sd=0.3, vertex_sd=0.3,
                                  policy="no_reversal")
    options = dict(edge_noise=0.09, vertex_noise=0.09, gate=None, posterior_threshold=1e-9,
                   max_hypotheses=200_000, on_limit="keep_best", threads=int(sys.argv[1]))
    start = (walk.initial_degree, walk.initial_vertex_measurement)
    slam = topo_slam.TopoSlam(*start, **options)
    print("ready", flush=True)
    try:
        slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
        print("finished", flush=True)
    except KeyboardInterrupt as e:
        print("caught", flush=True)
        k = slam.k
        assert len(e.reports) == k and all(r.step == i + 1 for i, r in enumerate(e.reports))
        # The tracker is exactly where k completed steps leave it.
        again = topo_slam.TopoSlam(*start, **options)
        again.run(walk.us[:k], walk.degrees[:k], walk.edge_measurements[:k],
                  walk.vertex_measurements[:k])
        same = len(again) == len(slam) and [
            (h.key(), h.log_posterior) for h in again.hypotheses(top=20)
        ] == [(h.key(), h.log_posterior) for h in slam.hypotheses(top=20)]
        print(f"interrupted k={k} leaves={len(slam)} same={same}", flush=True)
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child process is POSIX")
@pytest.mark.parametrize("threads", [1, 2])
def test_ctrl_c_stops_a_long_run_within_a_second(threads):
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(threads)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(1.5)
        sent = time.perf_counter()
        os.kill(proc.pid, signal.SIGINT)
        caught = proc.stdout.readline().strip()
        elapsed = time.perf_counter() - sent
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert caught == "caught", (caught, out, err)
    # The run looks every 50 ms, within steps too; generous for a loaded machine.
    assert elapsed < 1.0, elapsed
    fields = dict(kv.split("=") for kv in out.split()[1:])
    assert 0 < int(fields["k"]) < 3000 and int(fields["leaves"]) > 0
    assert fields["same"] == "True", out
