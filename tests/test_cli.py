"""The ``topo-slam`` command line: ``demo`` output, verdict, exit codes."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import topo_slam
from topo_slam import simulation
from topo_slam.cli import main

VERDICT_YES = "verdict: the most probable map IS the true map"
VERDICT_NO = "verdict: the most probable map is NOT the true map"
ROW = re.compile(r"^\s*\d+(\s+\S+){7,8}$")


def independent_run(
    steps,
    seed=0,
    sd=0.1,
    gate=16.0,
    threshold=1e-6,
    policy="no_reversal",
):
    """The demo recomputed without the CLI: per-step reports, final tracker, truth key."""
    world = simulation.default_world()
    walk = simulation.random_walk(
        world, steps, np.random.default_rng(seed), edge_sd=sd, vertex_sd=sd, policy=policy
    )
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=sd**2,
        vertex_noise=sd**2,
        gate=gate,
        posterior_threshold=threshold,
    )
    reports = [slam.step(*s) for s in walk.steps()]
    return world, walk, reports, slam, simulation.true_hypothesis(world, walk).key()


def expected_verdict(slam, true_key) -> str:
    if slam.best().key() == true_key:
        return VERDICT_YES
    keys = [h.key() for h in slam.hypotheses()]
    where = f"rank {keys.index(true_key) + 1}" if true_key in keys else "lost"
    return f"{VERDICT_NO} (truth {where}"


def table_rows(out: str) -> list[list[str]]:
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("------"))
    rows = []
    for line in lines[start + 1 :]:
        if not line.strip():
            break
        assert ROW.match(line), line
        rows.append(line.split())
    return rows


def test_demo_defaults_60_steps(capsys):
    assert main(["demo", "--steps", "60", "--no-progress"]) == 0
    captured = capsys.readouterr()
    out = captured.out
    assert captured.err == ""

    # Header.
    assert "14 vertices, 15 edges" in out
    assert "60 steps, policy no_reversal, seed 0" in out
    assert "gate 16, posterior threshold 1e-06" in out

    # Table: default --every 20, checked against an independent run (same seed, defaults).
    _, _, reports, slam, true_key = independent_run(60)
    header = next(line for line in out.splitlines() if line.split()[:1] == ["step"]).split()
    with_planarity = getattr(reports[0], "pruned_planarity", None) is not None
    assert ("-planar" in header) == with_planarity
    rows = table_rows(out)
    assert [int(r[0]) for r in rows] == [20, 40, 60]
    col = {name: i for i, name in enumerate(header)}
    for r in rows:
        k = int(r[0])
        window = reports[k - 20 : k]
        assert int(r[col["leaves"]]) == reports[k - 1].leaves
        assert int(r[col["created"]]) == sum(rep.created for rep in window)
        assert int(r[col["-degree"]]) == sum(rep.pruned_degree for rep in window)
        assert int(r[col["-gate"]]) == sum(rep.pruned_gate for rep in window)
        assert int(r[col["-post"]]) == sum(rep.pruned_posterior for rep in window)
        if with_planarity:
            assert int(r[col["-planar"]]) == sum(rep.pruned_planarity for rep in window)

    # The last row's truth columns and the final map.
    keys = [h.key() for h in slam.hypotheses()]
    last = rows[-1]
    if true_key in keys:
        assert int(last[col["rank"]]) == keys.index(true_key) + 1
    else:
        assert last[col["P(truth)"]] == "lost"
    best = slam.best()
    assert f"most probable map: {best.num_vertices} vertices, {best.num_edges} edges" in out
    assert f"posterior of the most probable map: {best.posterior:.6g}" in out

    # Verdict, recomputed.
    verdict = [line for line in out.splitlines() if line.startswith("verdict:")]
    assert len(verdict) == 1
    assert verdict[0].startswith(expected_verdict(slam, true_key))


@pytest.mark.parametrize(
    "steps, seed, sd, policy",
    [
        (200, 0, 0.1, "no_reversal"),  # the full default demo
        (10, 0, 0.1, "no_reversal"),  # truth not the best here (at the time of writing)
        (60, 2, 1.0, "uniform"),  # truth pruned here (at the time of writing)
        (30, 3, 0.3, "uniform"),
    ],
)
def test_demo_verdict_matches_independent_run(capsys, steps, seed, sd, policy):
    argv = ["demo", "--steps", str(steps), "--seed", str(seed), "--no-progress"]
    argv += ["--edge-sd", str(sd), "--vertex-sd", str(sd), "--policy", policy]
    assert main(argv) == 0
    out = capsys.readouterr().out
    *_, slam, true_key = independent_run(steps, seed=seed, sd=sd, policy=policy)
    verdict = [line for line in out.splitlines() if line.startswith("verdict:")]
    assert len(verdict) == 1
    assert verdict[0].startswith(expected_verdict(slam, true_key))


def test_demo_every_and_gate_none(capsys):
    argv = ["demo", "--steps", "25", "--every", "10", "--gate", "none", "--threshold", "0"]
    assert main([*argv, "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "gate none, posterior threshold 0" in out
    assert [int(r[0]) for r in table_rows(out)] == [10, 20, 25]


def test_demo_prints_best_map_rotation(capsys):
    assert main(["demo", "--steps", "40", "--seed", "5", "--no-progress"]) == 0
    out = capsys.readouterr().out
    *_, slam, _ = independent_run(40, seed=5)
    best = slam.best()
    for x, row in enumerate(best.slots):
        cells = "  ".join(
            f"{s}:{'-' if t is None else f'{t[0]}.{t[1]}'}" for s, t in enumerate(row)
        )
        assert re.search(
            rf"^\s+{x}\s+{best.degrees[x]}\s+\S+\s+\d+\s+{re.escape(cells)}$", out, re.M
        )
    for e, (x, s, w, t) in enumerate(best.edges):
        mean, count = best.edge_means[e][0], best.edge_counts[e]
        assert re.search(rf"^\s+{e}\s+{x}\.{s} -- {w}\.{t}\s+{mean:.3f}\s+{count}$", out, re.M)


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["bogus"],
        ["demo", "--steps", "0"],
        ["demo", "--steps", "ten"],
        ["demo", "--seed", "-1"],
        ["demo", "--edge-sd", "0"],
        ["demo", "--vertex-sd", "nan"],
        ["demo", "--gate", "-1"],
        ["demo", "--gate", "wide"],
        ["demo", "--threshold", "1"],
        ["demo", "--policy", "random"],
        ["demo", "--every", "0"],
        ["demo", "--unknown"],
    ],
)
def test_bad_arguments_exit_2(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_tracking_lost_exits_1_with_message(capsys):
    # A gate this tight rejects the first revisit (seed 0: the dead end at step 1 forces
    # a return to the start at step 2); make sure the engine really loses track here.
    with pytest.raises(topo_slam.TrackingLost):
        independent_run(200, gate=1e-4)
    assert main(["demo", "--gate", "0.0001", "--no-progress"]) == 1
    captured = capsys.readouterr()
    assert "tracking lost at step" in captured.err
    assert "--gate" in captured.err
    assert "Traceback" not in captured.err
    assert "verdict:" not in captured.out


def _run(cmd):
    env = {**os.environ, "PYTHONWARNINGS": "error"}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)


def test_python_dash_m():
    proc = _run([sys.executable, "-m", "topo_slam.cli", "demo", "--steps", "20", "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    assert "verdict:" in proc.stdout
    assert proc.stderr == ""


def test_no_progress_bar_when_stderr_is_not_a_terminal():
    proc = _run([sys.executable, "-m", "topo_slam.cli", "demo", "--steps", "20"])
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""


def test_tracking_lost_subprocess_has_no_traceback():
    proc = _run([sys.executable, "-m", "topo_slam.cli", "demo", "--gate", "0.0001"])
    assert proc.returncode == 1
    assert "tracking lost" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_installed_script():
    script = Path(sys.executable).with_name("topo-slam")
    if not script.exists():
        pytest.skip("topo-slam console script not installed next to the interpreter")
    proc = _run([str(script), "demo", "--steps", "20", "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    assert "verdict:" in proc.stdout
    bad = _run([str(script), "demo", "--steps", "-3"])
    assert bad.returncode == 2


def test_simulate_with_wrong_turns_through_main(tmp_path, capsys):
    from topo_slam import logs

    path = tmp_path / "walk.jsonl"
    argv = ["simulate", "--steps", "50", "--seed", "2", "--p-slip", "0.3", "--out", str(path)]
    assert main(argv) == 0
    assert "wrong turns" in capsys.readouterr().out
    world = simulation.default_world()
    walk = simulation.random_walk(
        world, 50, np.random.default_rng(2), policy="no_reversal", p_slip=0.3
    )
    log = logs.read_log(path)
    assert log.to_walk() == walk and np.count_nonzero(walk.slips) > 0
    assert logs.true_hypothesis(log) == simulation.true_hypothesis(world, walk)
    for bad in ("1", "-0.5", "nan"):
        with pytest.raises(SystemExit) as exc:
            main(["simulate", "--out", str(tmp_path / "x.jsonl"), "--p-slip", bad])
        assert exc.value.code == 2
        assert "--p-slip" in capsys.readouterr().err
