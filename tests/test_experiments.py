"""Tests of topo_slam.experiments (runner, records, paper experiments, sweeps) and
topo_slam.figures."""

import argparse
import contextlib
import importlib.util
import json
import math
import warnings
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import topo_slam
from topo_slam import experiments as ex
from topo_slam import figures, worlds
from topo_slam.cli.common import seeds
from topo_slam.experiments import runner
from topo_slam.io.records import jsonable
from topo_slam.simulation import (
    default_world,
    random_planar_world,
    random_walk,
    true_hypothesis,
)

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
    assert back.meta == json.loads(json.dumps(jsonable(rec.meta)))
    for k in ex.COLUMNS:
        np.testing.assert_array_equal(back.columns[k], rec.columns[k])
        assert back.columns[k].dtype == rec.columns[k].dtype
    if suffix == ".json":
        json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))


def test_a_record_without_the_geometry_columns_loads(tmp_path):
    # Records saved before the truth's odometry and junction distances were recorded.
    world, walk = small_case(5, 12)
    rec, _ = ex.run_tracker(world, walk, edge_noise=0.01, vertex_noise=0.01)
    path = rec.save(tmp_path / "new.json")
    old = json.loads(path.read_text())
    for k in ("truth_d2_odometry", "truth_d2_junction"):
        del old["columns"][k]
    (tmp_path / "old.json").write_text(json.dumps(old))
    back = ex.load_record(tmp_path / "old.json")
    assert {len(v) for v in back.columns.values()} == {12}
    assert np.isnan(back.columns["truth_d2_odometry"]).all()
    np.testing.assert_array_equal(back.columns["leaves"], rec.columns["leaves"])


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


@needs_pandas
def test_sweep_table_keeps_runs_of_the_default_size():
    specs = ex.sweep_specs(seeds=range(2), world="office", steps=10)
    assert {s.size for s in specs} == {None}
    table = ex.sweep_table([ex.run_spec(s) for s in specs])
    assert table["runs"].tolist() == [2] and table["size"].tolist() == ["None"]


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


@needs_matplotlib
def test_cli_experiment_with_drift_models_it(tmp_path, capsys):
    # --drift and --junction-sd simulate the sensors and, without the tracker's own
    # --odometry-drift / --junction-shape, the tracker models them (docs/model.md 8.10, 8.11).
    argv = ["experiment", "2", "--seed", "1", "--steps", "80", "--no-progress"]
    argv += ["--drift", "0.02", "--junction-sd", "0.05"]
    plain = parser().parse_args(argv[:6] + ["--out", str(tmp_path / "plain")])
    assert plain.run(plain) == 0
    args = parser().parse_args(argv + ["--out", str(tmp_path / "geo")])
    assert args.run(args) == 0
    rec = ex.load_record(tmp_path / "geo" / "record.json")
    assert rec.meta["options"]["odometry_drift"] == [0.02, 0.005]
    assert rec.meta["options"]["junction_sd"] == 0.05
    assert rec.meta["measurements"]["drift"] == 0.02
    assert "best_is_truth" in rec.meta
    # The odometry and the shape only ever add evidence: far fewer leaves on this walk.
    base = ex.load_record(tmp_path / "plain" / "record.json")
    assert rec.meta["peak_leaves"] < base.meta["peak_leaves"]
    d2 = rec.columns["truth_d2_odometry"]
    assert np.isfinite(d2).sum() > 10 and np.isnan(base.columns["truth_d2_odometry"]).all()
    # An explicit model wins over the simulated one.
    args = parser().parse_args(
        argv + ["--odometry-drift", "0.05,0.01", "--out", str(tmp_path / "own")]
    )
    assert args.run(args) == 0
    own = ex.load_record(tmp_path / "own" / "record.json")
    assert own.meta["options"]["odometry_drift"] == [0.05, 0.01]
    # And 'none' switches the model off: the run is the one without geometry.
    args = parser().parse_args(
        argv
        + ["--odometry-drift", "none", "--junction-shape", "none"]
        + ["--out", str(tmp_path / "off")]
    )
    assert args.run(args) == 0
    off = ex.load_record(tmp_path / "off" / "record.json")
    assert "odometry_drift" not in off.meta["options"]
    assert off.meta["peak_leaves"] == base.meta["peak_leaves"]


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


@needs_pandas
def test_cli_sweep_with_drift_groups_by_the_tracker_options(tmp_path, capsys):
    argv = ["sweep", "--world", "experiment1", "--seeds", "2", "--steps", "30"]
    argv += ["--drift", "0.02", "--threshold", "1e-6", "1e-9", "--executor", "serial"]
    argv += ["--no-progress", "--out", str(tmp_path)]
    args = parser().parse_args(argv)
    assert args.run(args) == 0
    import pandas as pd

    runs = pd.read_csv(tmp_path / "runs.csv")
    table = pd.read_csv(tmp_path / "table.csv")
    # Two thresholds: two lines, each of two runs, each modelling the drift.
    assert len(runs) == 4 and len(table) == 2 and list(table["runs"]) == [2, 2]
    assert all("odometry_drift" in o for o in table["options"])
    assert set(runs["drift"]) == {0.02}


def test_seeds_argument():
    assert seeds("3") == [0, 1, 2]
    assert seeds("5-7") == [5, 6, 7]
    assert seeds("1,4") == [1, 4]
    with pytest.raises(argparse.ArgumentTypeError):
        seeds("x")


# --------------------------------------------------------------------------------------
# Tracker options passed through, the truth's rank, the limit's blame
# --------------------------------------------------------------------------------------


@contextlib.contextmanager
def _quiet():
    """Silence the max_hypotheses cut's warning (expected here)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="max_hypotheses cut", category=RuntimeWarning)
        yield


def test_tracker_options_pass_extra_keywords_through():
    opts = ex.TrackerOptions.from_kwargs(
        {"gate": 9.0, "on_limit": "keep_best", "max_hypotheses": 7}
    )
    assert opts.gate == 9.0 and opts.posterior_threshold == 1e-6
    assert opts.extra == (("max_hypotheses", 7), ("on_limit", "keep_best"))
    assert opts.kwargs()["max_hypotheses"] == 7 and opts.get("on_limit") == "keep_best"
    assert opts.get("revival") is None and "max_hypotheses=7" in opts.label()
    world, walk = small_case(3, 30)
    with pytest.warns(RuntimeWarning, match="max_hypotheses cut"):
        rec, slam = ex.run_tracker(
            world,
            walk,
            edge_noise=0.01,
            vertex_noise=0.01,
            options={"posterior_threshold": 0.0, "gate": None, "max_hypotheses": 3},
        )
    assert slam.max_hypotheses == 3 and rec.columns["leaves"].max() == 3
    assert rec.meta["limit_steps"] > 0 and rec.meta["pruned_limit"] >= rec.meta["limit_steps"]
    assert rec.meta["options"]["max_hypotheses"] == 3


def test_find_truth_rank_is_the_rank_in_the_full_list():
    world = random_planar_world(
        np.random.default_rng(0), 12, edge_values=(1.0,), vertex_values=(1.0,)
    )
    walk = random_walk(world, 12, np.random.default_rng(1))
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=0.01,
        gate=None,
        posterior_threshold=0.0,
        degree_test=False,
    )
    slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    leaves = slam.hypotheses()
    assert len(leaves) > runner._TRUTH_TOP * runner._TRUTH_GROWTH  # every search stage is used
    for rank in (1, 2, runner._TRUTH_TOP, runner._TRUTH_TOP + 1, len(leaves) // 2, len(leaves)):
        found, h, best = ex.find_truth(slam, leaves[rank - 1].key())
        assert found == rank and h.key() == leaves[rank - 1].key()
        assert best.key() == leaves[0].key()
    assert ex.find_truth(slam, ((), 0, 0))[:2] == (0, None)


def test_blame_tells_the_limit_from_the_posterior_test():
    # Where the truth is lost at the first step the limit cuts anything, the same run
    # without a limit is the same up to that step: the truth is a leaf there iff the
    # posterior test kept it, i.e. iff the limit removed it.
    world = default_world()
    verdicts = {}
    for seed in range(20):
        walk = random_walk(world, 60, np.random.default_rng(seed), edge_sd=0.1, vertex_sd=0.1)
        for limit in (2, 5):
            with _quiet():
                rec, _ = ex.run_tracker(
                    world,
                    walk,
                    edge_noise=0.01,
                    vertex_noise=0.01,
                    options={"posterior_threshold": 1e-3, "max_hypotheses": limit},
                )
            k, by = rec.meta["truth_lost_step"], rec.meta["truth_lost_by"]
            if by not in ("limit", "posterior"):
                continue
            kw = dict(edge_noise=0.01, vertex_noise=0.01, posterior_threshold=1e-3)
            free = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **kw)
            cut = topo_slam.TopoSlam(
                walk.initial_degree, walk.initial_vertex_measurement, max_hypotheses=limit, **kw
            )
            first = None
            for i, (u, d, ze, zv) in enumerate(walk.steps(), start=1):
                with _quiet():
                    report = cut.step(u, d, ze, zv)
                free.step(u, d, ze, zv)
                if report.pruned_limit and first is None:
                    first = i
                if i == k:
                    break
            if first != k:
                continue
            key = true_hypothesis(world, walk, k).key()
            kept_by_posterior = any(h.key() == key for h in free.hypotheses())
            assert kept_by_posterior == (by == "limit"), (seed, limit, k, by)
            verdicts[by] = verdicts.get(by, 0) + 1
    assert verdicts.get("limit", 0) > 0 and verdicts.get("posterior", 0) > 0, verdicts


# --------------------------------------------------------------------------------------
# The evidence sweep
# --------------------------------------------------------------------------------------

TINY_CASE = ex.EvidenceCase("tiny", 8, 40, 2, size=(5.0, 4.0))
needs_scipy = pytest.mark.skipif(
    importlib.util.find_spec("scipy") is None, reason="voronoi_world needs scipy"
)


@needs_scipy
def test_evidence_world_has_two_vertex_features():
    placed = ex.evidence_world(1, 12, (5.0, 4.0))
    base = worlds.voronoi_world(1, 12, size=(5.0, 4.0), edge_quantum=1.0)
    w = placed.world
    assert w.rotation == base.world.rotation and w.vertex_dim == 2
    np.testing.assert_array_equal(w.edge_features, base.world.edge_features)
    assert np.all(w.edge_features % 1.0 == 0) and np.all(w.edge_features >= 1.0)
    np.testing.assert_allclose(w.vertex_features[:, 0], base.world.vertex_features[:, 0])
    assert np.all(w.vertex_features[:, 1] >= w.vertex_features[:, 0])
    one = ex.evidence_world(1, 12, (5.0, 4.0), features=1).world
    assert one == base.world and one.vertex_dim == 1
    with pytest.raises(ValueError, match="features"):
        ex.evidence_world(1, 12, (5.0, 4.0), features=3)
    a = ex.evidence_walk(w, 3, 25)
    b = ex.evidence_walk(w, 3, 25)
    np.testing.assert_array_equal(a.vertex_measurements, b.vertex_measurements)
    assert a.vertex_measurements.shape == (25, 2)
    assert all(int(a.us[i]) != 0 for i in range(25) if int(w.degree(int(a.true_vertices[i]))) > 1)


@needs_scipy
def test_evidence_sweep_fractions_agree_with_the_runs():
    configs = (
        "paper",
        ("tight", {"posterior_threshold": 1e-12, "max_hypotheses": 4}),
        ("bogus", {"no_such_option": 1}),
    )
    rows, skipped = ex.evidence_sweep(
        [TINY_CASE], configs, executor=ex.SerialExecutor(), progress=False
    )
    assert list(skipped) == ["bogus"] and "no_such_option" in skipped["bogus"]
    assert [(r["config"], r["seed"]) for r in rows] == [
        ("paper", 0),
        ("paper", 1),
        ("tight", 0),
        ("tight", 1),
    ]
    for r in rows:
        # Each row's outcome, recomputed from scratch with the engine and the simulator.
        placed = ex.evidence_world(r["seed"], TINY_CASE.sites, TINY_CASE.size)
        walk = ex.evidence_walk(placed.world, r["seed"], TINY_CASE.steps)
        kw = ex.evidence_options(
            "paper" if r["config"] == "paper" else dict(configs[1][1])
        ).kwargs()
        slam = topo_slam.TopoSlam(
            walk.initial_degree,
            walk.initial_vertex_measurement,
            edge_noise=0.01,
            vertex_noise=np.full(2, 0.01),
            **kw,
        )
        with _quiet():
            try:
                slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
                lost = False
            except topo_slam.TrackingLost:
                lost = True
        assert (r["tracking_lost_step"] is not None) == lost
        if not lost:
            key = true_hypothesis(placed.world, walk).key()
            assert r["best_is_truth"] == (slam.best().key() == key)
            assert r["truth_survived"] == any(h.key() == key for h in slam.hypotheses())
        assert r["vertices"] == placed.world.num_vertices
    tight = [r for r in rows if r["config"] == "tight"]
    assert all(r["peak_leaves"] <= 4 for r in tight)
    assert any(r["limit_steps"] > 0 for r in tight)
    table = ex.evidence_table(rows)
    assert [(t["case"], t["config"]) for t in table] == [("tiny", "paper"), ("tiny", "tight")]
    for t in table:
        rs = [r for r in rows if r["config"] == t["config"]]
        assert t["runs"] == len(rs) == 2
        assert t["best"] == sum(r["best_is_truth"] for r in rs) <= t["survived"]
        assert t["survived"] == sum(r["truth_survived"] for r in rs)
        lost = [r for r in rs if r["truth_lost_by"] is not None]
        kinds = t["lost_gate"] + t["lost_posterior"] + t["lost_limit"] + t["lost_other"]
        assert kinds == len(lost) and t["survived"] == t["runs"] - len(lost) + t["returned"]
        assert t["limit_runs"] == sum(r["limit_steps"] > 0 for r in rs)
        assert t["peak_max"] == max(r["peak_leaves"] for r in rs)
        assert t["wall_max"] == max(r["wall_time"] for r in rs) >= t["wall_mean"] > 0
    text = ex.format_evidence_table(table)
    assert text.count("\n") == 1 + len(table)
    assert f"| tiny | tight | {table[1]['best']}/2 | {table[1]['survived']}/2 |" in text
    # The same runs in a process pool give the same rows.
    again, _ = ex.evidence_sweep([TINY_CASE], configs[:2], max_workers=2, progress=False)
    assert strip(again) == strip(rows)


def test_blame_is_the_same_when_a_revival_rescues_the_step():
    # Up to the step that loses the truth a tracker with revival is the tracker without
    # it; where that step leaves no leaf, the revival's report is of its last pass, yet
    # the truth's loss is blamed on the same test.
    if ex.engine_refuses(ex.TrackerOptions.from_kwargs({"revival": 50})):
        pytest.skip("the installed engine has no revival")
    world = default_world()
    rescued = 0
    for seed in range(20):
        walk = random_walk(
            world, 40, np.random.default_rng(seed), edge_sd=0.1, vertex_sd=0.1, policy="no_reversal"
        )
        runs = [
            ex.run_tracker(world, walk, edge_noise=0.01, vertex_noise=0.01, options=o)[0].meta
            for o in ({"gate": 4.0}, {"gate": 4.0, "revival": 50})
        ]
        plain, revived = runs
        if plain["truth_lost_step"] is None:
            continue
        assert revived["truth_lost_by"] == plain["truth_lost_by"] != "unknown"
        assert revived["truth_lost_step"] == plain["truth_lost_step"]
        if plain["tracking_lost_step"] == plain["truth_lost_step"]:
            rescued += revived["tracking_lost_step"] != plain["truth_lost_step"]
    assert rescued > 0


# --------------------------------------------------------------------------------------
# Wrong turns: the truth follows the path actually driven
# --------------------------------------------------------------------------------------

from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 7),
    p_slip=st.sampled_from([0.3, 0.6, 0.95]),
)
def test_truth_tracker_follows_wrong_turns(seed, n, p_slip):
    rng = np.random.default_rng(seed)
    world = random_planar_world(rng, n, edge_values=[1.0, 2.0, 3.0])
    walk = random_walk(world, 20, rng, p_slip=p_slip)
    truth = ex.TruthTracker(world, walk, 0.01, 0.04)
    for k in range(1, len(walk) + 1):
        prev = true_hypothesis(world, walk, k - 1)
        cur = true_hypothesis(world, walk, k)
        truth.advance()
        assert truth.key() == cur.key()
        # The gate statistic of the step's edge: NaN exactly when the edge is new.
        grown = [i for i in range(len(prev.edges)) if cur.edge_counts[i] > prev.edge_counts[i]]
        if grown:
            (e,) = grown
            d = walk.edge_measurements[k - 1] - prev.edge_means[e]
            m = prev.edge_counts[e]
            assert truth.d2_edge == pytest.approx(float(d @ d) / 0.01 / (1 + 1 / m))
        else:
            assert len(cur.edges) == len(prev.edges) + 1 and math.isnan(truth.d2_edge)


def test_run_tracker_keeps_a_slipping_truth():
    # A tracker that models wrong turns keeps the truth of a walk that takes them; the
    # record finds it at every step (it would not if the truth ignored the slips).
    world = default_world()
    walk = random_walk(world, 60, np.random.default_rng(0), policy="no_reversal", p_slip=0.1)
    assert np.count_nonzero(walk.slips) >= 3
    record, slam = ex.run_tracker(
        world, walk, edge_noise=0.01, vertex_noise=0.01, options={"p_slip": 0.1}
    )
    assert record.meta["truth_survived"] and record.meta["truth_lost_step"] is None
    assert np.all(record.columns["truth_rank"] > 0)
    keys = [h.key() for h in slam.hypotheses()]
    truth = true_hypothesis(world, walk)
    assert record.meta["truth_rank_final"] == keys.index(truth.key()) + 1
    assert record.columns["truth_vertices"][-1] == truth.num_vertices
    # The layout of the truth, and of the leaf equal to it, is exact.
    leaf = slam.hypotheses()[keys.index(truth.key())]
    for hyp in (truth, leaf):
        first, visits, edge_world = figures.hypothesis_layout(hyp, world, walk)
        assert tuple(first) == truth.world_vertex
        assert all(len(v) == 1 for v in visits)
        offset = [int(walk.true_slots[list(walk.true_vertices).index(v)]) for v in first]
        for (x, s, _, _), es in zip(truth.edges, edge_world):
            wx = truth.world_vertex[x]
            assert es == {world.edge_id(wx, (offset[x] + s) % world.degree(wx))}


@given(seed=st.integers(0, 2**32 - 1), steps=st.integers(0, 25))
def test_hypothesis_layout_of_a_slipping_truth(seed, steps):
    rng = np.random.default_rng(seed)
    world = random_planar_world(rng, 6, edge_values=[1.0, 2.0, 3.0])
    walk = random_walk(world, 25, rng, p_slip=0.5)
    truth = true_hypothesis(world, walk, steps)
    first, visits, edge_world = figures.hypothesis_layout(truth, world, walk, steps)
    assert tuple(first) == truth.world_vertex
    assert [len(v) for v in visits] == [1] * truth.num_vertices
    tv, ts = walk.true_vertices, walk.true_slots
    assert set().union(*edge_world) == {
        world.edge_id(int(tv[i + 1]), int(ts[i + 1])) for i in range(steps)
    }
    assert all(len(e) == 1 for e in edge_world)


def test_runner_blames_mass_pruning_and_rerun_without_it_keeps_the_truth():
    # The p56 world of studies/calibrated.py, seed 0: with prune_mass the truth goes.
    placed = ex.evidence_world(0, 43, (4.0, 3.0), 1.0, 2)
    walk = ex.evidence_walk(placed.world, 0, 150)
    noise = dict(edge_noise=0.01, vertex_noise=np.full(2, 0.01))
    opts = dict(gate=25.0, posterior_threshold=0.0, prune_mass=0.05, max_hypotheses=20_000)
    rec, _ = ex.run_tracker(placed.world, walk, **noise, options=opts)
    k = rec.meta["truth_lost_step"]
    assert k is not None and rec.meta["truth_lost_by"] == "mass"
    again, _ = ex.run_tracker(
        placed.world, walk, **noise, options={**opts, "prune_mass": 0.0}, steps=k
    )
    assert again.columns["truth_rank"][k - 1] > 0


@needs_matplotlib
def test_cli_experiment_with_the_geometry_preset_finds_the_true_map(tmp_path, capsys):
    # presets["geometry"] (docs/evidence-geometry.md): the predictive likelihood without a
    # map prior and the heading, the sensors' figures from the simulated ones. Seed 0 of
    # Experiment 2 at 2 % drift is one of the study's 39/40 that end on the true map.
    argv = ["experiment", "2", "--seed", "0", "--no-progress", "--preset", "geometry"]
    args = parser().parse_args(
        argv + ["--drift", "0.02", "--junction-sd", "0.05", "--out", str(tmp_path / "geo")]
    )
    assert args.run(args) == 0
    rec = ex.load_record(tmp_path / "geo" / "record.json")
    options = rec.meta["options"]
    assert options["heading"] is True and options["prior"] == "none"
    assert options["likelihood"] == "predictive"
    assert rec.meta["steps_done"] == 500 and rec.meta["best_is_truth"] is True
    # Without the sensors the heading has nothing to compare: refused, naming it.
    args = parser().parse_args(argv + ["--out", str(tmp_path / "bare")])
    with pytest.raises(ValueError, match="heading"):
        args.run(args)


def test_the_recommended_preset_keeps_the_truth_the_old_threshold_dropped():
    # docs/evidence-calibrated.md: walk 16 of the 28-place family is the one run that the
    # recommended preset lost with the threshold 1e-9 (by the posterior test at step 42, a
    # search error); with the threshold 1e-20 the 10^5-leaf bound does the pruning and the
    # truth is kept.
    placed = ex.evidence_world(16, 24, (4.0, 3.0), 1.0, 2)
    walk = ex.evidence_walk(placed.world, 16, 300)  # the study's walk, run to step 43
    noise = {"edge_noise": 0.01, "vertex_noise": np.full(placed.world.vertex_dim, 0.01)}
    old = {**topo_slam.presets["recommended"], "posterior_threshold": 1e-9}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the bound's cut warns
        lost, _ = ex.run_tracker(placed.world, walk, **noise, options=old, steps=43)
        new = dict(topo_slam.presets["recommended"])
        kept, _ = ex.run_tracker(placed.world, walk, **noise, options=new, steps=43)
    assert lost.summary()["truth_lost_step"] == 42
    assert lost.summary()["truth_lost_by"] == "posterior"
    assert kept.summary()["truth_survived"] and kept.columns["truth_rank"].min() > 0
