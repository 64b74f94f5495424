"""Checkpoints: `TopoSlam.save` / `TopoSlam.load` (and pickling) keep the whole tracker, so
that loading and stepping on gives exactly what never stopping gives; bad files are refused
with a clear error."""

import copy
import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import topo_slam
from topo_slam import simulation
from topo_slam.simulation import random_planar_world, random_walk, random_world
from topo_slam.simulation.odometry import geometry_inputs

OPTION_SETS = [
    dict(edge_noise=0.04, vertex_noise=0.04),
    dict(edge_noise=[0.04, 0.09], vertex_noise=[[0.04, 0.01], [0.01, 0.03]], gate=None),
    dict(edge_noise=0.04, vertex_noise=0.04, posterior_threshold=0.0, planarity=False),
    dict(edge_noise=0.04, vertex_noise=0.04, max_hypotheses=5, allow_self_loops=True),
    dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        degree_test=False,
        max_hypotheses=50,
        on_limit="raise",
        gate=9.0,
    ),
    # Beyond the paper: the dormant set and the history (replays, fitted priors) must
    # survive a checkpoint too.
    dict(edge_noise=0.04, vertex_noise=0.04, gate=2.0, posterior_threshold=0.05, revival=4),
    dict(edge_noise=0.04, vertex_noise=0.04, posterior_threshold=0.05, revival=30, collapse=1.0),
    dict(edge_noise=0.04, vertex_noise=0.04, p_slip=0.2, likelihood="predictive"),
    dict(
        edge_noise=0.04,
        vertex_noise=[0.04],
        likelihood="predictive",
        edge_prior=([1.5], 0.5),
        vertex_prior=([1.2], [[0.3]]),
        revival=2,
        gate=4.0,
    ),
    # The map priors (the nodes' arrival log-priors) and bounded-mass pruning.
    dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        likelihood="predictive",
        prior="arrival",
        new_place=(2.0, 3.0),
        prune_mass=0.05,
        revival=3,
    ),
    dict(edge_noise=0.04, vertex_noise=0.04, prior="arrival", new_place=0.4, gate=None),
    dict(edge_noise=0.04, vertex_noise=0.04, prior="none", prune_mass=0.2),
    # The outlier mixture (docs/model.md 8.12), with its gate and the collapse test.
    dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        outlier_rate=0.1,
        outlier_scale=3.0,
        gate=2.0,
        revival=3,
        collapse=2.0,
    ),
    dict(edge_noise=0.04, vertex_noise=0.04, likelihood="predictive", outlier_rate=0.02),
]


def walk_for(options, seed, steps):
    rng = np.random.default_rng(seed)
    d_e = np.ndim(options["edge_noise"]) and len(options["edge_noise"])
    d_v = np.ndim(options["vertex_noise"]) and len(options["vertex_noise"])
    world = random_planar_world(
        rng,
        8,
        edge_values=[np.full(max(d_e, 1), v) for v in (1.0, 2.0)],
        vertex_values=[np.full(max(d_v, 1), v) for v in (1.0, 1.5)],
    )
    return random_walk(
        world, steps, rng, edge_sd=0.2, vertex_sd=0.2, p_slip=options.get("p_slip", 0.0)
    )


def state(slam):
    return (
        slam.k,
        [
            (
                h.key(),
                h.log_posterior,
                h.log_likelihood,
                h.edges,
                h.vertex_means.tobytes(),
                h.edge_means.tobytes(),
                h.vertex_counts.tobytes(),
                h.edge_counts.tobytes(),
            )
            for h in slam.hypotheses()
        ],
    )


def drive(slam, steps):
    """Step on; the reports, or the exception type that stopped it."""
    out = []
    for u, degree, z_e, z_v in steps:
        try:
            out.append(slam.step(int(u), int(degree), z_e, z_v))
        except (topo_slam.TrackingLost, topo_slam.HypothesisLimitExceeded) as e:
            out.append(type(e))
            break
    return out


@pytest.mark.filterwarnings("ignore:max_hypotheses cut")
@given(
    seed=st.integers(0, 2**32 - 1),
    options=st.sampled_from(OPTION_SETS),
    steps=st.integers(2, 25),
    data=st.data(),
)
def test_load_and_continue_equals_never_stopping(tmp_path_factory, seed, options, steps, data):
    walk = walk_for(options, seed, steps)
    cut = data.draw(st.integers(0, steps), label="save after step")
    all_steps = list(walk.steps())
    start = (walk.initial_degree, walk.initial_vertex_measurement)
    straight = topo_slam.TopoSlam(*start, **options)
    stopped = topo_slam.TopoSlam(*start, **options)
    first = drive(straight, all_steps[:cut])
    assert drive(stopped, all_steps[:cut]) == first
    if first and not isinstance(first[-1], topo_slam.StepReport):
        return
    path = tmp_path_factory.mktemp("ckpt") / "tracker.topo"
    stopped.save(path)
    loaded = topo_slam.TopoSlam.load(path)
    assert state(loaded) == state(stopped)
    for attr in (
        "gate",
        "posterior_threshold",
        "degree_test",
        "allow_self_loops",
        "planarity",
        "max_hypotheses",
        "on_limit",
        "p_slip",
        "likelihood",
        "revival",
        "collapse",
        "num_dormant",
        "edge_dim",
        "vertex_dim",
    ):
        assert getattr(loaded, attr) == getattr(stopped, attr), attr
    assert drive(loaded, all_steps[cut:]) == drive(straight, all_steps[cut:])
    assert state(loaded) == state(straight)


def test_pickle_and_deepcopy_round_trip():
    options = OPTION_SETS[1]
    walk = walk_for(options, 7, 12)
    slam = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options)
    drive(slam, list(walk.steps()))
    for clone in (pickle.loads(pickle.dumps(slam)), copy.deepcopy(slam)):
        assert state(clone) == state(slam)
        assert clone is not slam


@pytest.fixture()
def saved(tmp_path):
    options = OPTION_SETS[0]
    walk = walk_for(options, 3, 15)
    slam = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options)
    drive(slam, list(walk.steps()))
    path = tmp_path / "good.topo"
    slam.save(path)
    return slam, path


def test_truncated_files_are_refused(saved, tmp_path):
    slam, path = saved
    data = path.read_bytes()
    bad = tmp_path / "bad.topo"
    for cut in sorted({0, 1, 7, 8, 12, 23, 24, 25, len(data) // 2, len(data) - 9, len(data) - 1}):
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match="checkpoint"):
            topo_slam.TopoSlam.load(bad)


@given(position=st.integers(0, 10**9), bit=st.integers(0, 7))
def test_damaged_files_are_refused(tmp_path_factory, position, bit):
    options = OPTION_SETS[0]
    walk = walk_for(options, 3, 10)
    slam = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options)
    drive(slam, list(walk.steps()))
    path = tmp_path_factory.mktemp("dmg") / "t.topo"
    slam.save(path)
    data = bytearray(path.read_bytes())
    data[position % len(data)] ^= 1 << bit
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checkpoint"):
        topo_slam.TopoSlam.load(path)


def test_a_newer_version_is_refused_with_a_clear_message(saved):
    _, path = saved
    data = bytearray(path.read_bytes())
    data[8:12] = (99).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="newer"):
        topo_slam.TopoSlam.load(path)


def test_a_version_2_checkpoint_loads_and_continues_like_never_stopping():
    # tests/data/checkpoint-v2.tsc was saved by the version-2 engine (before the map prior)
    # after 8 steps of this walk with these options; the rest is today's engine.
    world = simulation.default_world()
    walk = simulation.random_walk(world, 12, np.random.default_rng(7), edge_sd=0.1, vertex_sd=0.1)
    options = dict(edge_noise=0.01, vertex_noise=0.01, revival=5)
    old = topo_slam.TopoSlam.load(Path(__file__).parent / "data" / "checkpoint-v2.tsc")
    assert old.k == 8 and old.options["prior"] == "bic" and old.options["prune_mass"] == 0.0
    assert (old.outlier_rate, old.outlier_scale) == (0.0, 10.0)
    fresh = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options)
    inputs = (walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    fresh.run(*(x[:8] for x in inputs))
    for slam in (old, fresh):
        slam.run(*(x[8:] for x in inputs))
    assert [(h.key(), h.log_likelihood, h.log_posterior) for h in old.hypotheses()] == [
        (h.key(), h.log_likelihood, h.log_posterior) for h in fresh.hypotheses()
    ]
    assert old.num_dormant == fresh.num_dormant


def test_a_version_4_checkpoint_reads_resaves_byte_for_byte_and_continues(tmp_path):
    # tests/data/checkpoint-v4.tsc was saved by the engine before `heading` (7b982f8; the
    # script: odometry, junction shape and layout on the placed default world, 8 steps of
    # this walk). Today's engine writes version 4 unchanged for a tracker without heading.
    world = simulation.default_placed_world()
    walk = simulation.random_walk(
        world.world,
        12,
        np.random.default_rng(7),
        edge_sd=0.1,
        vertex_sd=0.1,
        geometry=world,
        drift=0.02,
        junction_sd=0.05,
    )
    path = Path(__file__).parent / "data" / "checkpoint-v4.tsc"
    old = topo_slam.TopoSlam.load(path)
    assert old.k == 8 and old.heading is False and old.junction_sd == 0.05
    old.save(tmp_path / "again.tsc")
    assert (tmp_path / "again.tsc").read_bytes() == path.read_bytes()
    options = dict(
        odometry_drift=(0.02, 0.005), junction_sd=0.05, layout_radius=0.5, likelihood="predictive"
    )
    initial, sensed = geometry_inputs(walk, options)
    fresh = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=0.01,
        **options,
        **initial,
    )
    for i, ((u, d, z_e, z_v), kw) in enumerate(zip(walk.steps(), sensed)):
        for slam in (fresh,) if i < 8 else (old, fresh):
            slam.step(u, d, z_e, z_v, **kw)
    assert [(h.key(), h.log_likelihood, h.log_posterior) for h in old.hypotheses()] == [
        (h.key(), h.log_likelihood, h.log_posterior) for h in fresh.hypotheses()
    ]


def test_other_files_are_refused(tmp_path):
    p = tmp_path / "x.topo"
    p.write_text("not a checkpoint at all, just text that is long enough")
    with pytest.raises(ValueError, match="magic"):
        topo_slam.TopoSlam.load(p)
    with pytest.raises(FileNotFoundError):
        topo_slam.TopoSlam.load(tmp_path / "missing.topo")


def test_save_replaces_atomically_and_leaves_no_temporary_file(saved, tmp_path):
    slam, path = saved
    before = path.read_bytes()
    slam.save(path)
    assert path.read_bytes() == before  # same tracker, same bytes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.topo"]
    with pytest.raises(OSError):
        slam.save(tmp_path / "no-such-dir" / "t.topo")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.topo"]
    assert path.read_bytes() == before


def test_a_tracker_with_impossible_leaves_round_trips():
    # Found in review: leaves of log-likelihood -inf (kept with gate and threshold off) made
    # the loader refuse a tracker's own checkpoint.
    slam = topo_slam.TopoSlam(
        2,
        0.0,
        edge_noise=1.0,
        vertex_noise=1.0,
        gate=None,
        posterior_threshold=0.0,
        allow_self_loops=True,
        planarity=False,
        degree_test=False,
    )
    slam.step(1, 3, 1.0, 1.0)
    slam.step(1, 2, -1e200, 1e200)
    assert any(h.log_likelihood == float("-inf") for h in slam.hypotheses())
    assert state(pickle.loads(pickle.dumps(slam))) == state(slam)


def test_the_face_test_is_version_6_and_the_others_keep_their_bytes(tmp_path):
    """A tracker with ``min_face`` writes version 6 and continues after loading like one
    that never stopped, the face test pruning after the load; the same walk without it
    writes the version it wrote before."""
    rng = np.random.default_rng(0)
    one = [np.array([1.0])]
    world = random_world(rng, 4, 7, allow_self_loops=False, edge_values=one, vertex_values=one)
    walk = random_walk(world, 14, rng, edge_sd=0.2, vertex_sd=0.2)
    start = (walk.initial_degree, walk.initial_vertex_measurement)
    steps = list(walk.steps())
    pruned = {}
    for min_face, version in [(3, 6), (None, 3)]:
        options = dict(edge_noise=0.04, vertex_noise=0.04, min_face=min_face, revival=4)
        slam = topo_slam.TopoSlam(*start, **options)
        for step in steps[:7]:
            slam.step(*step)
        path = tmp_path / f"{min_face}.tsc"
        slam.save(path)
        assert int.from_bytes(path.read_bytes()[8:12], "little") == version
        old = topo_slam.TopoSlam.load(path)
        assert old.min_face == min_face and old.options == slam.options
        reports = [(old.step(*step), slam.step(*step)) for step in steps[7:]]
        assert all(a == b for a, b in reports)
        pruned[min_face] = sum(a.pruned_planarity for a, _ in reports)
        assert [(h.key(), h.log_posterior) for h in old.hypotheses()] == [
            (h.key(), h.log_posterior) for h in slam.hypotheses()
        ]
    assert pruned[3] > pruned[None]  # the face test pruned after the load
