"""Tests of topo_slam.experiments (runner, records, paper experiments, sweeps) and
topo_slam.figures."""

import argparse
import importlib.util
import json
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import topo_slam
from topo_slam import experiments as ex
from topo_slam import figures, worlds
from topo_slam.simulation import default_world, random_walk, true_hypothesis

needs_pandas = pytest.mark.skipif(
    importlib.util.find_spec("pandas") is None, reason="pandas is in the experiments extra"
)
needs_matplotlib = pytest.mark.skipif(
    importlib.util.find_spec("matplotlib") is None,
    reason="matplotlib is in the experiments extra",
)


def small_case(seed=0, steps=40):
    world = default_world()
    walk = random_walk(world, steps, np.random.default_rng(seed), edge_sd=0.1, vertex_sd=0.1)
    return world, walk


# --------------------------------------------------------------------------------------
# Following the truth
# --------------------------------------------------------------------------------------


def test_truth_tracker_matches_true_hypothesis():
    placed = worlds.office_world(1)
    walk = worlds.make_walk(placed, 120, 3, policy="uniform", start=4)
    truth = ex.TruthTracker(placed.world, walk, 0.01, 0.01)
    assert truth.key() == true_hypothesis(placed.world, walk, 0).key()
    for k in range(1, len(walk) + 1):
        truth.advance()
        assert truth.key() == true_hypothesis(placed.world, walk, k).key()


def test_truth_d2_is_the_gate_statistic():
    world, walk = small_case(1, 60)
    truth = ex.TruthTracker(world, walk, 0.01, 0.04)
    for k in range(1, len(walk) + 1):
        prev = true_hypothesis(world, walk, k - 1)
        cur = true_hypothesis(world, walk, k)
        truth.advance()
        # The edge of step k, as the true map numbers it, and its statistics before k.
        e = len(prev.edges)
        for i in range(len(cur.edges)):
            if i < len(prev.edges) and cur.edge_counts[i] == prev.edge_counts[i] + 1:
                e = i
        if e < len(prev.edges):
            m = prev.edge_counts[e]
            d = walk.edge_measurements[k - 1] - prev.edge_means[e]
            assert truth.d2_edge == pytest.approx(float(d @ d) / 0.01 / (1 + 1 / m))
        else:
            assert math.isnan(truth.d2_edge)
        y = cur.vertex
        if y < prev.num_vertices:
            m = prev.vertex_counts[y]
            d = walk.vertex_measurements[k - 1] - prev.vertex_means[y]
            assert truth.d2_vertex == pytest.approx(float(d @ d) / 0.04 / (1 + 1 / m))
        else:
            assert math.isnan(truth.d2_vertex)


# --------------------------------------------------------------------------------------
# The runner, checked against an independent recomputation
# --------------------------------------------------------------------------------------


def test_runner_record_matches_an_independent_run():
    world, walk = small_case(2, 50)
    rec, slam = ex.run_tracker(world, walk, edge_noise=0.01, vertex_noise=0.01)
    assert len(rec) == 50 and rec.meta["steps_done"] == 50
    c = rec.columns
    other = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, edge_noise=0.01, vertex_noise=0.01
    )
    for k, (u, d, ze, zv) in enumerate(walk.steps(), start=1):
        r = other.step(u, d, ze, zv)
        i = k - 1
        assert c["leaves"][i] == r.leaves == len(other)
        assert c["created"][i] == r.created
        # Every leaf expands, so what was created and not removed is a leaf.
        removed = (
            c["pruned_degree"][i]
            + c["pruned_gate"][i]
            + c["pruned_planarity"][i]
            + c["pruned_posterior"][i]
        )
        assert c["created"][i] - removed == c["leaves"][i]
        # Rank of the truth by sorting the leaves ourselves (ties: any place among equals).
        key = true_hypothesis(world, walk, k).key()
        leaves = other.hypotheses()
        lp = {h.key(): h.log_posterior for h in leaves}
        if key in lp:
            higher = sum(v > lp[key] for v in lp.values())
            equal = sum(v == lp[key] for v in lp.values())
            assert higher + 1 <= c["truth_rank"][i] <= higher + equal
            assert c["truth_log_posterior"][i] == lp[key]
            assert c["truth_posterior"][i] == pytest.approx(math.exp(lp[key]))
            best = max(lp.values())
            assert c["best_is_truth"][i] == (c["truth_rank"][i] == 1)
            assert c["best_posterior"][i] == pytest.approx(math.exp(best))
        else:
            assert c["truth_rank"][i] == 0 and c["truth_posterior"][i] == 0.0
        assert c["truth_vertices"][i] == true_hypothesis(world, walk, k).num_vertices
        assert c["time"][i] >= 0
    assert rec.meta["peak_leaves"] == c["leaves"].max()
    assert rec.meta["final_leaves"] == len(slam)


def test_runner_blames_the_gate_and_rerun_without_it_keeps_the_truth():
    run = ex.run_paper_experiment(1, 0, options=ex.TrackerOptions(gate=3.0))
    m = run.record.meta
    k = m["truth_lost_step"]
    assert m["truth_lost_by"] == "gate" and k is not None
    assert not m["truth_survived"] and not m["best_is_truth"]
    c = run.record.columns
    if k <= len(c["step"]):
        assert c["truth_rank"][k - 1] == 0
        assert max(c["truth_d2_edge"][k - 1], c["truth_d2_vertex"][k - 1]) > 3.0
    again = ex.run_paper_experiment(1, 0, steps=k, options=ex.TrackerOptions(gate=None))
    assert again.record.columns["truth_rank"][k - 1] > 0


def test_runner_blames_the_posterior_test_and_rerun_without_it_keeps_the_truth():
    base = worlds.office_world(1)
    placed = worlds.aliased_world(1, base, copies=2)
    lib, walk, en, vn = ex.simulate(placed, 9, steps=100)
    rec, _ = ex.run_tracker(placed.world, walk, edge_noise=en, vertex_noise=vn)
    k = rec.meta["truth_lost_step"]
    assert rec.meta["truth_lost_by"] == "posterior" and k is not None
    assert rec.columns["pruned_posterior"][k - 1] > 0
    assert rec.columns["truth_rank"][k - 2] > 0
    opts = ex.TrackerOptions(posterior_threshold=0.0)
    again, _ = ex.run_tracker(
        placed.world, walk, edge_noise=en, vertex_noise=vn, options=opts, steps=k
    )
    assert again.columns["truth_rank"][k - 1] > 0


def test_runner_stops_at_tracking_lost():
    world, walk = small_case(3, 60)
    # A hopeless gate: every revisit is gated away, so tracking is lost at once.
    rec, slam = ex.run_tracker(
        world, walk, edge_noise=1e-6, vertex_noise=1e-6, options={"gate": 1e-9}
    )
    m = rec.meta
    assert m["tracking_lost_step"] is not None
    assert m["steps_done"] == m["tracking_lost_step"] - 1 == slam.k
    assert not m["truth_survived"] and not m["best_is_truth"]
    assert m["truth_lost_step"] is not None


def test_runner_without_per_step_truth_and_progress_off_when_not_a_tty(capsys):
    world, walk = small_case(4, 30)
    rec, _ = ex.run_tracker(
        world, walk, edge_noise=0.01, vertex_noise=0.01, track_truth=False, progress=True
    )
    assert capsys.readouterr().err == ""
    assert rec.columns["truth_rank"][:-1].sum() == 0
    full, _ = ex.run_tracker(world, walk, edge_noise=0.01, vertex_noise=0.01)
    assert rec.meta["truth_rank_final"] == full.meta["truth_rank_final"]
    assert rec.meta["best_is_truth"] == full.meta["best_is_truth"]


# --------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_record_round_trip(tmp_path, suffix):
    world, walk = small_case(5, 30)
    rec, _ = ex.run_tracker(world, walk, edge_noise=0.01, vertex_noise=0.01, meta={"x": 1})
    path = rec.save(tmp_path / f"rec{suffix}")
    back = ex.load_record(path)
    assert back.meta == json.loads(json.dumps(ex._clean(rec.meta)))
    for k in ex.COLUMNS:
        np.testing.assert_array_equal(back.columns[k], rec.columns[k])
        assert back.columns[k].dtype == rec.columns[k].dtype
    if suffix == ".json":
        json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))


@needs_pandas
def test_records_load_in_pandas(tmp_path):
    import pandas as pd

    world, walk = small_case(6, 20)
    rec, _ = ex.run_tracker(world, walk, edge_noise=0.01, vertex_noise=0.01)
    rec.save(tmp_path / "r.json")
    rec.save(tmp_path / "r.npz")
    a = pd.DataFrame(json.loads((tmp_path / "r.json").read_text())["columns"])
    with np.load(tmp_path / "r.npz") as z:
        b = pd.DataFrame({k: z[k] for k in z.files if k != "meta"})
    assert len(a) == len(b) == 20
    assert list(a["leaves"]) == list(b["leaves"]) == list(rec.to_frame()["leaves"])


# --------------------------------------------------------------------------------------
# The paper's experiments
# --------------------------------------------------------------------------------------


def test_experiment_worlds():
    w1 = ex.experiment_world(1)
    w2 = ex.experiment_world(2)
    assert w1.world.is_planar() and w2.world.is_planar()
    assert 15 <= w1.num_vertices <= 30
    assert w2.num_vertices >= 2 * w1.num_vertices
    assert np.all(np.bincount(w2.vertex_source) == 3)


def test_experiment_1_runs_and_is_reproducible():
    a = ex.run_paper_experiment(1, 4)
    b = ex.run_paper_experiment(1, 4)
    assert a.record.meta["steps_done"] == 100
    for k in ex.COLUMNS:
        if k != "time":
            np.testing.assert_array_equal(a.record.columns[k], b.record.columns[k])
    assert a.walk == b.walk


def test_experiment_2_short():
    run = ex.run_paper_experiment(2, 0, steps=60)
    assert run.record.meta["steps_done"] == 60
    assert run.record.meta["world"]["vertices"] == ex.experiment_world(2).num_vertices


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------


@needs_matplotlib
def test_figures_render(tmp_path):
    run = ex.run_paper_experiment(1, 1, steps=60)
    truth = ex.TruthTracker(run.placed.world, run.walk, 1.0, 1.0)
    for _ in range(60):
        truth.advance()
    paths = figures.save_experiment_figures(
        tmp_path, run.record, run.placed, run.walk, run.slam.best(), truth_key=truth.key()
    )
    for name in ("fig6", "world", "map"):
        assert paths[name].exists() and paths[name].stat().st_size > 15_000, name
    assert paths["fig6"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    many = [ex.run_paper_experiment(1, s, steps=40).record for s in range(3)]
    fig = figures.figure6(many, tmp_path / "many.png")
    assert (tmp_path / "many.png").stat().st_size > 15_000
    assert len(fig.axes) == 2 and fig.axes[0].get_yscale() == "log"


def test_hypothesis_layout_of_the_truth_is_exact():
    run = ex.run_paper_experiment(1, 3)
    truth = true_hypothesis(run.placed.world, run.walk)
    leaf = [h for h in run.slam.hypotheses() if h.key() == truth.key()]
    assert leaf, "seed 3 keeps the truth"
    first, visits, edge_world = figures.hypothesis_layout(leaf[0], run.placed.world, run.walk)
    assert tuple(first) == truth.world_vertex
    assert all(len(v) == 1 for v in visits)
    assert all(len(e) == 1 for e in edge_world)


# --------------------------------------------------------------------------------------
# Sweeps and the command line
# --------------------------------------------------------------------------------------


def tiny_specs():
    return ex.sweep_specs(
        seeds=range(2),
        noise_levels=(1.0, 2.0),
        sizes=(2,),
        options=(ex.TrackerOptions(), ex.TrackerOptions(gate=9.0)),
        world="office",
        steps=25,
    )


def strip(rows):
    return [{k: v for k, v in r.items() if k not in ("engine_time", "wall_time")} for r in rows]


def test_sweep_on_executors_agrees():
    specs = tiny_specs()
    assert len(specs) == 8
    serial = [ex.run_spec(s) for s in specs]
    with ThreadPoolExecutor(2) as pool:
        threaded = ex.sweep(specs, pool, progress=False)
    assert strip(threaded) == strip(serial)
    procs = ex.sweep(specs[:3], max_workers=2, progress=False)  # the default process pool
    assert strip(procs) == strip(serial[:3])


@needs_pandas
def test_sweep_table():
    rows = [ex.run_spec(s) for s in tiny_specs()]
    table = ex.sweep_table(rows)
    assert len(table) == 4 and set(table["runs"]) == {2}
    for col in ("accuracy", "truth_survived", "peak_leaves_max", "time_mean_s"):
        assert col in table.columns
    assert table["accuracy"].between(0, 1).all()
    acc = np.mean([r["best_is_truth"] for r in rows])
    assert np.average(table["accuracy"], weights=table["runs"]) == pytest.approx(acc)


def test_sweep_on_a_dask_cluster():
    distributed = pytest.importorskip(
        "distributed",
        reason="dask[distributed] is an optional extra (installed by the test command)",
    )
    specs = tiny_specs()[:4]
    cluster = distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    )
    with cluster, distributed.Client(cluster) as client:
        rows = ex.sweep(specs, client.get_executor(), progress=False)
    assert strip(rows) == strip([ex.run_spec(s) for s in specs])


def parser():
    p = argparse.ArgumentParser(prog="topo-slam")
    ex.add_cli(p.add_subparsers(dest="command", required=True))
    return p


@needs_matplotlib
def test_cli_experiment(tmp_path, capsys):
    args = parser().parse_args(
        ["experiment", "1", "--seed", "2", "--out", str(tmp_path), "--steps", "50", "--no-progress"]
    )
    assert args.run(args) == 0
    out = capsys.readouterr().out
    assert "Experiment 1" in out and "peak leaves" in out
    for name in ("record.json", "library.npz", "fig6.png", "world.png", "map.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    rec = ex.load_record(tmp_path / "record.json")
    assert rec.meta["steps_done"] == 50 and rec.meta["seed"] == 2


@needs_pandas
def test_cli_sweep(tmp_path, capsys):
    argv = ["sweep", "--world", "office", "--seeds", "3", "--sizes", "2", "3", "--steps", "20"]
    argv += ["--gates", "16", "none", "--executor", "serial", "--out", str(tmp_path)]
    args = parser().parse_args(argv)
    assert args.run(args) == 0
    out = capsys.readouterr().out
    assert "accuracy" in out
    import pandas as pd

    runs = pd.read_csv(tmp_path / "runs.csv")
    table = pd.read_csv(tmp_path / "table.csv")
    assert len(runs) == 12 and len(table) == 4
    assert len(list((tmp_path / "records").glob("*.npz"))) == 12


def test_seeds_argument():
    assert ex._seeds_arg("3") == [0, 1, 2]
    assert ex._seeds_arg("5-7") == [5, 6, 7]
    assert ex._seeds_arg("1,4") == [1, 4]
    with pytest.raises(argparse.ArgumentTypeError):
        ex._seeds_arg("x")
