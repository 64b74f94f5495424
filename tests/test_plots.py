"""plot_hypothesis / plot_top_hypotheses: a hypothesis's map drawn on its own (Agg only)."""

from types import SimpleNamespace

import numpy as np
import pytest

import topo_slam
from topo_slam.plots import plot_hypothesis, plot_top_hypotheses
from topo_slam.simulation import default_world, random_walk


@pytest.fixture(scope="module")
def slam():
    world = default_world()
    rng = np.random.default_rng(1)
    walk = random_walk(world, 30, rng, edge_sd=0.1, vertex_sd=0.1, policy="no_reversal")
    s = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=0.04,
        vertex_noise=0.04,
        gate=None,
        posterior_threshold=1e-3,
    )
    s.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    assert len(s) >= 3
    return s


def fake_hypothesis(slots, vertex=0, arrival_edge=0, posterior=0.5):
    """A stand-in leaf with the attributes the plots read, built from a rotation system."""
    edges = []
    for x, row in enumerate(slots):
        for s, twin in enumerate(row):
            if twin is not None and (x, s) < tuple(twin):
                edges.append((x, s, *twin))
    return SimpleNamespace(
        slots=slots,
        edges=tuple(edges),
        edge_means=np.arange(1.0, len(edges) + 1.0)[:, None],
        vertex_means=np.full((len(slots), 1), 0.5),
        vertex=vertex,
        arrival_edge=arrival_edge,
        posterior=posterior,
        num_vertices=len(slots),
    )


# Two places joined by two corridors (a parallel pair), a self-loop at 0, one open slot at 1.
PARALLEL_AND_LOOP = (
    ((1, 0), (1, 1), (0, 3), (0, 2)),
    ((0, 0), (0, 1), None),
)


def slot_labels(ax):
    """{vertex: [slot numbers drawn]} from the slot-label Text artists (gid ``slot:x:s``)."""
    out = {}
    for t in ax.texts:
        gid = t.get_gid() or ""
        if gid.startswith("slot:"):
            _, x, s = gid.split(":")
            assert t.get_text() == s
            out.setdefault(int(x), []).append(int(s))
    return out


def assert_all_slots_labelled(ax, h):
    labels = slot_labels(ax)
    for x, row in enumerate(h.slots):
        assert sorted(labels.get(x, [])) == list(range(len(row))), x
    assert set(labels) == set(range(len(h.slots)))


def assert_png(path):
    assert path.exists()
    assert path.stat().st_size > 10_000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_hypothesis_png_and_slot_labels(slam, tmp_path):
    for h in slam.hypotheses(3):
        ax = plot_hypothesis(h)
        assert_all_slots_labelled(ax, h)
        vertex_labels = [t for t in ax.texts if (t.get_gid() or "").startswith("vertex:")]
        edge_labels = [t for t in ax.texts if (t.get_gid() or "").startswith("edge:")]
        assert len(vertex_labels) == h.num_vertices
        assert len(edge_labels) == len(h.edges)
        assert f"{h.posterior:.3g}" in ax.get_title()
    path = tmp_path / "best.png"
    plot_hypothesis(slam.best()).figure.savefig(path, dpi=100)
    assert_png(path)


def test_plot_hypothesis_on_given_axes(slam):
    from matplotlib.figure import Figure

    ax = Figure().subplots()
    assert plot_hypothesis(slam.best(), ax, title="mine") is ax
    assert ax.get_title() == "mine"


def test_rotation_layout_reads_counter_clockwise(slam):
    """With the map's own embedding, explored slots appear in slot order counter-clockwise."""
    h = slam.best()
    ax = plot_hypothesis(h)
    assert "rotation layout" in ax.get_title()
    pos = {}
    for t in ax.texts:
        gid = t.get_gid() or ""
        if gid.startswith(("slot:", "vertex:")):
            pos[gid] = np.asarray(t.get_position())
    for x, row in enumerate(h.slots):
        if len(row) < 3:
            continue
        centre = pos[f"vertex:{x}"]
        ang = [np.arctan2(*(pos[f"slot:{x}:{s}"] - centre)[::-1]) for s in range(len(row))]
        steps = [(ang[(s + 1) % len(row)] - ang[s]) % (2 * np.pi) for s in range(len(row))]
        assert sum(steps) == pytest.approx(2 * np.pi)  # one turn: the order is ccw


def test_parallel_edges_and_self_loop(tmp_path):
    h = fake_hypothesis(PARALLEL_AND_LOOP, vertex=1, arrival_edge=1)
    for layout in (None, "spring", {0: (0.0, 0.0), 1: (1.0, 0.0)}):
        ax = plot_hypothesis(h, layout=layout)
        assert_all_slots_labelled(ax, h)
        # Each of the three edges is its own polyline, so the pair and the loop are distinct.
        curves = [ln.get_xydata() for ln in ax.lines if len(ln.get_xydata()) >= 3]
        assert len(curves) == 3
        assert not np.allclose(curves[0], curves[1])
    path = tmp_path / "loops.png"
    plot_hypothesis(h).figure.savefig(path, dpi=100)
    assert_png(path)


def test_self_loop_from_the_engine(tmp_path):
    # A place with two corridors that are one loop: leave by 1, come back by the other end.
    s = topo_slam.TopoSlam(
        2, 1.0, edge_noise=0.04, vertex_noise=0.04, allow_self_loops=True, gate=None
    )
    s.step(1, 2, 3.0, 1.0)
    loops = [h for h in s.hypotheses() if any(x == w for x, _, w, _ in h.edges)]
    assert loops
    ax = plot_hypothesis(loops[0])
    assert_all_slots_labelled(ax, loops[0])
    plot_top_hypotheses(s, path=tmp_path / "engine_loops.png")
    assert_png(tmp_path / "engine_loops.png")


def test_plot_top_hypotheses(slam, tmp_path):
    fig = plot_top_hypotheses(slam, top=3)
    titled = [ax for ax in fig.axes if ax.get_title()]
    assert len(titled) == 3
    for ax, h in zip(titled, slam.hypotheses(3)):
        assert f"p = {h.posterior:.3g}" in ax.get_title()
    path = tmp_path / "top.png"
    fig.savefig(path, dpi=80)
    assert_png(path)
    # A list of leaves works too, sorted by posterior; spare panels are blank.
    fig = plot_top_hypotheses(slam.hypotheses()[::-1], top=3, ncols=2)
    assert fig.axes[0].get_title().startswith("#1: p = " + f"{slam.best().posterior:.3g}")
    assert not fig.axes[3].axison
    with pytest.raises(ValueError):
        plot_top_hypotheses([])


def test_bad_layout():
    with pytest.raises(ValueError):
        plot_hypothesis(fake_hypothesis(PARALLEL_AND_LOOP), layout="circle")
