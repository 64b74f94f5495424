"""The Python API of the engine: input checking, lost tracks, exhaustiveness, determinism
and the shape of what comes back.

A rejected call must raise ``ValueError`` or ``TypeError`` whose message names the
offending argument, and must leave the tracker exactly as it was. "Exactly" is checked
bit for bit on the observable state (``k``, the leaves in order with their keys, scores,
means and counts, the measurement dimensions) and by stepping on afterwards: the tracker
then behaves as if the bad call had never happened. ``num_nodes`` and ``memory()`` are
not part of that state: the tree merges single-child chains whenever it is traversed,
reads included.
"""

from __future__ import annotations

import math
import re

import networkx as nx
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import topo_slam
from topo_slam import TopoSlam, TrackingLost
from topo_slam.simulation import (
    random_planar_world,
    random_walk,
    random_world,
    true_hypothesis,
)

MAX_DEGREE = 1 << 16  # the engine's documented bound on a degree
I64_MAX = 2**63 - 1
I64_MIN = -(2**63)

# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------


def leaf_record(h):
    """Everything a hypothesis exposes, in a form that compares bit for bit."""
    return (
        h.key(),
        h.vertex,
        h.arrival_edge,
        h.log_posterior.hex(),
        h.log_likelihood.hex(),
        h.posterior.hex(),
        h.edges,
        h.degrees,
        h.vertex_means.shape,
        h.vertex_means.tobytes(),
        h.vertex_counts.tobytes(),
        h.edge_means.shape,
        h.edge_means.tobytes(),
        h.edge_counts.tobytes(),
    )


def snapshot(s):
    """The tracker's observable state."""
    return (
        s.k,
        len(s),
        s.edge_dim,
        s.vertex_dim,
        [leaf_record(h) for h in s.hypotheses()],
    )


def brief(s):
    """The least that must not change: k, len and (key, log_posterior) of every leaf."""
    return (s.k, len(s), [(h.key(), h.log_posterior.hex()) for h in s.hypotheses()])


def assert_exception(exc, allowed, name):
    """``exc`` is one of ``allowed`` (never e.g. a PanicException) and names ``name``."""
    assert isinstance(exc, allowed), (
        f"expected {' or '.join(a.__name__ for a in allowed)} naming {name!r}, "
        f"got {type(exc).__module__}.{type(exc).__name__}: {exc}"
    )
    # As a word: "u" must not be found inside "numpy", nor "degree" inside "degrees".
    named = re.search(rf"(?<![A-Za-z0-9_]){re.escape(name)}(?![A-Za-z0-9_])", str(exc))
    assert named, f"the message does not name {name!r}: {exc!r}"


def call(fn, *args, **kwargs):
    """The exception ``fn`` raises (BaseException included, so panics are caught too)."""
    try:
        fn(*args, **kwargs)
    except BaseException as e:  # a pyo3 PanicException derives from BaseException only
        if isinstance(e, (KeyboardInterrupt, SystemExit)):
            raise
        return e
    return None


D2 = [1.0, 2.0]  # a two-component measurement


def advanced(**options):
    """A tracker after four steps, holding 13 leaves at various vertices and arrival slots;
    edge and vertex measurements have two components."""
    kw = dict(edge_noise=0.04, vertex_noise=0.04, gate=None, posterior_threshold=0.0)
    kw.update(options)
    s = TopoSlam(3, D2, **kw)
    s.run([0, 1, 1, 2], [3, 3, 3, 3], [[1.0, 2.0], [2.0, 1.0], [1.0, 2.0], [2.0, 1.0]], [D2] * 4)
    return s


def fresh_matrix_noise():
    """A tracker before its first step, with 2x2 noise matrices fixing both dimensions."""
    return TopoSlam(3, D2, edge_noise=0.04 * np.eye(2), vertex_noise=[[0.05, 0.01], [0.01, 0.04]])


def fresh_scalar_noise():
    """A tracker before its first step whose edge dimension is not fixed yet."""
    return TopoSlam(3, D2, edge_noise=0.04, vertex_noise=0.04)


GOOD_STEP = dict(u=1, degree=3, edge_measurement=[1.0, 2.0], vertex_measurement=D2)
GOOD_RUN = dict(
    us=[1, 0, 2],
    degrees=[3, 3, 3],
    edge_measurements=[[1.0, 2.0], [2.0, 1.0], [1.0, 2.0]],
    vertex_measurements=[D2, D2, D2],
)


def assert_rejected(factory, bad, allowed, name, then=GOOD_STEP):
    """``bad(tracker)`` raises one of ``allowed`` naming ``name``; the tracker is unchanged
    and behaves afterwards exactly like a twin that never saw the bad call."""
    s, twin = factory(), factory()
    before = snapshot(s)
    before_brief = brief(s)
    exc = call(bad, s)
    assert exc is not None, f"accepted a bad input (expected an error naming {name!r})"
    assert_exception(exc, allowed, name)
    assert brief(s) == before_brief
    assert snapshot(s) == before
    assert s.step(**then) == twin.step(**then)
    assert snapshot(s) == snapshot(twin)


BAD_INPUT = (ValueError, TypeError)

# --------------------------------------------------------------------------------------
# Bad input to the constructor
# --------------------------------------------------------------------------------------

GOOD_INIT = dict(
    initial_degree=3,
    initial_vertex_measurement=D2,
    edge_noise=0.04,
    vertex_noise=0.04,
)

NOT_A_NUMBER = [
    pytest.param("1.0", id="str"),
    pytest.param(b"1", id="bytes"),  # one byte: converts to one number if at all
    pytest.param(None, id="None"),
    pytest.param({}, id="dict"),
    pytest.param({"a": 1.0}, id="dict-items"),
    pytest.param(True, id="bool"),
    pytest.param(np.bool_(True), id="np.bool_"),
    pytest.param(object(), id="object"),
    pytest.param(["a", "b"], id="list-of-str"),
    pytest.param([[1.0, 2.0], [3.0]], id="ragged"),
]

NOT_AN_INT = [
    pytest.param(3.0, id="float"),
    pytest.param(np.float64(3.0), id="np.float64"),
    pytest.param("3", id="str"),
    pytest.param(None, id="None"),
    pytest.param({}, id="dict"),
    pytest.param([3], id="list"),
    pytest.param(True, id="bool"),
]

BAD_NOISE_VALUES = [
    pytest.param(0.0, id="zero"),
    pytest.param(-0.04, id="negative"),
    pytest.param(math.nan, id="nan"),
    pytest.param(math.inf, id="inf"),
    pytest.param(-math.inf, id="-inf"),
    pytest.param([0.04, 0.0], id="diag-zero"),
    pytest.param([0.04, -0.01], id="diag-negative"),
    pytest.param([0.04, math.nan], id="diag-nan"),
    pytest.param([0.04, math.inf], id="diag-inf"),
    pytest.param([[0.04, 0.01], [0.0, 0.04]], id="not-symmetric"),
    pytest.param([[0.04, 0.08], [0.08, 0.04]], id="not-positive-definite"),
    pytest.param([[0.0, 0.0], [0.0, 0.04]], id="singular"),
    pytest.param([[-0.04, 0.0], [0.0, -0.04]], id="negative-definite"),
    pytest.param([[0.04, math.nan], [math.nan, 0.04]], id="matrix-nan"),
    pytest.param([[math.inf, 0.0], [0.0, 0.04]], id="matrix-inf"),
    pytest.param(np.full((2, 2, 2), 0.04), id="3-D"),
    pytest.param(np.full((2, 3), 0.04), id="not-square"),
    pytest.param([], id="empty"),
    pytest.param(np.zeros((0, 0)), id="empty-matrix"),
]


def make(**changes):
    kw = dict(GOOD_INIT)
    kw.update(changes)
    return TopoSlam(**kw)


def test_good_constructor_arguments_are_accepted():
    s = make()
    assert (s.k, len(s), s.edge_dim, s.vertex_dim) == (0, 1, None, 2)
    assert (s.gate, s.posterior_threshold) == (16.0, 1e-6)
    assert (s.degree_test, s.allow_self_loops, s.planarity) == (True, False, True)


@pytest.mark.parametrize("value", [0, -1, -(2**40), MAX_DEGREE + 1, 10**12, I64_MAX, 2**70])
def test_initial_degree_out_of_range(value):
    assert_exception(call(make, initial_degree=value), BAD_INPUT, "initial_degree")


@pytest.mark.parametrize("value", NOT_AN_INT)
def test_initial_degree_wrong_type(value):
    assert_exception(call(make, initial_degree=value), BAD_INPUT, "initial_degree")


@pytest.mark.parametrize(
    "value",
    [
        pytest.param([], id="empty"),
        pytest.param([1.0, math.nan], id="nan"),
        pytest.param([math.inf, 1.0], id="inf"),
        pytest.param(-math.inf, id="-inf-scalar"),
        pytest.param([[1.0, 2.0]], id="2-D"),
        pytest.param(np.ones((1, 1, 2)), id="3-D"),
        *NOT_A_NUMBER,
    ],
)
def test_initial_vertex_measurement_bad(value):
    e = call(make, initial_vertex_measurement=value)
    assert_exception(e, BAD_INPUT, "initial_vertex_measurement")


@pytest.mark.parametrize("which", ["edge_noise", "vertex_noise"])
@pytest.mark.parametrize("value", BAD_NOISE_VALUES + NOT_A_NUMBER)
def test_noise_bad(which, value):
    assert_exception(call(make, **{which: value}), BAD_INPUT, which)


@pytest.mark.parametrize(
    "value",
    [
        pytest.param(0.04 * np.eye(3), id="3x3-matrix"),
        pytest.param([0.04], id="1-diag"),
        pytest.param([0.04, 0.04, 0.04], id="3-diag"),
    ],
)
def test_vertex_noise_dimension_differs_from_initial_measurement(value):
    assert_exception(call(make, vertex_noise=value), BAD_INPUT, "vertex_noise")


@pytest.mark.parametrize(
    "value",
    [-1.0, -1e-300, -math.inf, math.nan, "16", {}, [16.0], True, False],
    ids=["-1", "-tiny", "-inf", "nan", "str", "dict", "list", "True", "False"],
)
def test_gate_bad(value):
    assert_exception(call(make, gate=value), BAD_INPUT, "gate")


@pytest.mark.parametrize(
    "value",
    [-0.1, -1e-300, 1.0, 1.5, math.inf, -math.inf, math.nan, None, "0.1", True, False],
    ids=["-0.1", "-tiny", "1", "1.5", "inf", "-inf", "nan", "None", "str", "True", "False"],
)
def test_posterior_threshold_bad(value):
    assert_exception(call(make, posterior_threshold=value), BAD_INPUT, "posterior_threshold")


@pytest.mark.parametrize("which", ["degree_test", "allow_self_loops", "planarity"])
@pytest.mark.parametrize("value", [1, 0, None, "yes"], ids=["1", "0", "None", "str"])
def test_switch_wrong_type(which, value):
    assert_exception(call(make, **{which: value}), BAD_INPUT, which)


@pytest.mark.parametrize(
    "value",
    [-0.1, 1.0, 1.5, math.inf, math.nan, None, "0.1", True],
    ids=["-0.1", "1", "1.5", "inf", "nan", "None", "str", "True"],
)
def test_p_slip_bad(value):
    assert_exception(call(make, p_slip=value), BAD_INPUT, "p_slip")


@pytest.mark.parametrize("value", ["Paper", "bayes", "", None, 1, True])
def test_likelihood_bad(value):
    assert_exception(call(make, likelihood=value), BAD_INPUT, "likelihood")


@pytest.mark.parametrize(
    "value",
    [
        pytest.param(0, id="zero"),
        pytest.param(-3, id="negative"),
        pytest.param(2.0, id="float"),
        pytest.param(True, id="bool"),
        pytest.param("5", id="str"),
    ],
)
def test_revival_bad(value):
    assert_exception(call(make, revival=value), BAD_INPUT, "revival")


@pytest.mark.parametrize(
    "value",
    [0.0, -1.0, math.inf, math.nan, True, "4"],
    ids=["zero", "negative", "inf", "nan", "bool", "str"],
)
def test_collapse_bad(value):
    assert_exception(call(make, revival=10, collapse=value), BAD_INPUT, "collapse")


@pytest.mark.parametrize(
    "value",
    [-0.1, 1.0, math.inf, math.nan, True, "0.1"],
    ids=["negative", "one", "inf", "nan", "bool", "str"],
)
def test_outlier_rate_bad(value):
    assert_exception(call(make, outlier_rate=value), BAD_INPUT, "outlier_rate")


@pytest.mark.parametrize(
    "value",
    [1.0, 0.5, -2.0, math.inf, math.nan, True, "10"],
    ids=["one", "below-one", "negative", "inf", "nan", "bool", "str"],
)
def test_outlier_scale_bad(value):
    assert_exception(call(make, outlier_scale=value), BAD_INPUT, "outlier_scale")


def test_outlier_options_are_reported():
    s = make(outlier_rate=0.05, outlier_scale=4.0)
    assert (s.outlier_rate, s.outlier_scale) == (0.05, 4.0)
    d = make()
    assert (d.outlier_rate, d.outlier_scale) == (0.0, 10.0)


def test_collapse_needs_revival():
    e = call(make, collapse=4.0)
    assert_exception(e, ValueError, "collapse")
    assert "revival" in str(e)


@pytest.mark.parametrize("which", ["edge_prior", "vertex_prior"])
@pytest.mark.parametrize(
    "value",
    [
        pytest.param(1.0, id="not-a-pair"),
        pytest.param(([1.0, 2.0],), id="one-item"),
        pytest.param(([1.0, 2.0], 0.0), id="zero-variance"),
        pytest.param(([1.0, math.nan], 0.1), id="nan-mean"),
        pytest.param(([1.0, 2.0], [[0.1, 0.0], [0.0, -0.1]]), id="not-positive-definite"),
        pytest.param(([1.0, 2.0], [[0.1]]), id="covariance-dimension"),
        pytest.param(([1.0, 2.0], "0.1"), id="str-covariance"),
    ],
)
def test_prior_bad(which, value):
    assert_exception(call(make, likelihood="predictive", **{which: value}), BAD_INPUT, which)


def test_prior_dimension_must_fit_the_measurements():
    # The vertex prior must match the initial vertex measurement (2 components here).
    e = call(make, likelihood="predictive", vertex_prior=([1.0, 2.0, 3.0], 0.1))
    assert_exception(e, BAD_INPUT, "vertex_prior")

    # An edge prior fixes the edge dimension; a step with another one is refused.
    def factory():
        return make(likelihood="predictive", edge_prior=([1.0, 2.0], 0.1))

    assert factory().edge_dim == 2
    assert_rejected(
        factory,
        lambda s: s.step(0, 3, [1.0], D2),
        BAD_INPUT,
        "edge_measurement",
        then=dict(u=0, degree=3, edge_measurement=[1.0, 2.0], vertex_measurement=D2),
    )
    e = call(
        make, edge_noise=[0.1, 0.1, 0.1], likelihood="predictive", edge_prior=([1.0, 2.0], 0.1)
    )
    assert_exception(e, BAD_INPUT, "edge_prior")


def test_priors_need_the_predictive_likelihood():
    e = call(make, edge_prior=([1.0], 0.1))
    assert_exception(e, ValueError, "edge_prior")
    assert "predictive" in str(e)


def test_beyond_the_paper_options_are_reported():
    s = make(p_slip=0.1, likelihood="predictive", revival=7, collapse=3.0, threads=2)
    assert (s.p_slip, s.likelihood, s.revival, s.collapse, s.threads, s.num_dormant) == (
        0.1,
        "predictive",
        7,
        3.0,
        2,
        0,
    )
    d = make()
    assert (d.p_slip, d.likelihood, d.revival, d.threads) == (0.0, "paper", None, None)


def test_gate_limits_are_accepted():
    assert make(gate=0.0).gate == 0.0
    assert make(gate=math.inf).gate == math.inf
    assert make(gate=None).gate is None
    assert make(posterior_threshold=0.0).posterior_threshold == 0.0
    assert make(posterior_threshold=0.999).posterior_threshold == 0.999


def test_constructor_arguments_after_the_start_are_keyword_only():
    e = call(TopoSlam, 3, D2, 0.04, 0.04)
    assert isinstance(e, TypeError)


# --------------------------------------------------------------------------------------
# Bad input to step: the tracker must not change
# --------------------------------------------------------------------------------------


def step_with(**changes):
    kw = dict(GOOD_STEP)
    kw.update(changes)
    return lambda s: s.step(**kw)


STEP_BAD_VALUES = [
    # Dimensions against z_v0 and against the first edge measurement.
    ("vertex_measurement", [1.0]),
    ("vertex_measurement", [1.0, 2.0, 3.0]),
    ("vertex_measurement", 1.0),
    ("edge_measurement", [1.0, 2.0, 3.0]),
    ("edge_measurement", 1.0),
    ("edge_measurement", []),
    ("vertex_measurement", []),
    # Non-finite values.
    ("edge_measurement", [math.nan, 1.0]),
    ("edge_measurement", [1.0, math.inf]),
    ("edge_measurement", [-math.inf, 1.0]),
    ("vertex_measurement", [1.0, math.nan]),
    ("vertex_measurement", [math.inf, 1.0]),
    ("vertex_measurement", np.array([1.0, -np.inf])),
    # Shapes.
    ("edge_measurement", [[1.0, 2.0]]),
    ("edge_measurement", np.ones((1, 1, 2))),
    ("vertex_measurement", np.ones((2, 1))),
    ("vertex_measurement", np.ones((1, 2, 1))),
    # Degrees.
    ("degree", 0),
    ("degree", -1),
    ("degree", -(2**40)),
    ("degree", I64_MIN),
    ("degree", MAX_DEGREE + 1),
    ("degree", 10**12),
    ("degree", I64_MAX),
    ("degree", 2**64 + 3),
    ("degree", -(2**70)),
]


@pytest.mark.parametrize(
    ("name", "value"),
    [pytest.param(n, v, id=f"{n}={v!r}"[:60]) for n, v in STEP_BAD_VALUES],
)
def test_step_bad_value(name, value):
    assert_rejected(advanced, step_with(**{name: value}), BAD_INPUT, name)


def advanced_1d():
    """Like ``advanced`` with one-component measurements, where a junk value that converts
    to one number cannot be caught by the dimension check by luck."""
    s = TopoSlam(3, 1.0, edge_noise=0.04, vertex_noise=0.04, gate=None, posterior_threshold=0.0)
    s.run([0, 1, 1, 2], [3, 3, 3, 3], [1.0, 2.0, 1.0, 2.0], [1.0] * 4)
    return s


GOOD_STEP_1D = dict(u=1, degree=3, edge_measurement=1.0, vertex_measurement=1.0)


@pytest.mark.parametrize("dim", [1, 2])
@pytest.mark.parametrize("name", ["edge_measurement", "vertex_measurement"])
@pytest.mark.parametrize("value", NOT_A_NUMBER)
def test_step_measurement_wrong_type(name, value, dim):
    if dim == 1:
        bad = lambda s: s.step(**{**GOOD_STEP_1D, name: value})  # noqa: E731
        assert_rejected(advanced_1d, bad, BAD_INPUT, name, then=GOOD_STEP_1D)
    else:
        assert_rejected(advanced, step_with(**{name: value}), BAD_INPUT, name)


@pytest.mark.parametrize("name", ["u", "degree"])
@pytest.mark.parametrize(
    "value",
    [1.0, np.float64(1.0), 1.5, "1", None, {}, [1], True],
    ids=["float", "np.float64", "1.5", "str", "None", "dict", "list", "bool"],
)
def test_step_int_wrong_type(name, value):
    assert_rejected(advanced, step_with(**{name: value}), BAD_INPUT, name)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("edge_measurement", 1.0),
        ("edge_measurement", [1.0, 2.0, 3.0]),
        ("vertex_measurement", 1.0),
        ("vertex_measurement", [1.0, 2.0, 3.0]),
    ],
)
def test_step_dimension_differs_from_noise_matrix(name, value):
    # Before the first step: the dimensions come from the noise matrices alone.
    assert_rejected(fresh_matrix_noise, step_with(**{name: value}), BAD_INPUT, name)


def test_rejected_first_step_leaves_the_edge_dimension_open():
    # With a scalar edge noise the first step fixes the edge dimension; a rejected first
    # step must not, so a later first step may use another dimension.
    s = fresh_scalar_noise()
    e = call(s.step, 0, 3, [1.0, 2.0, 3.0], [1.0])
    assert_exception(e, BAD_INPUT, "vertex_measurement")
    assert s.edge_dim is None and s.k == 0
    e = call(s.run, [0], [3], [[1.0, 2.0, 3.0]], [[math.nan, 1.0]])
    assert_exception(e, BAD_INPUT, "vertex_measurements")
    assert s.edge_dim is None and s.k == 0
    s.step(0, 3, [5.0], D2)
    assert s.edge_dim == 1
    # Once fixed, the edge dimension holds.
    assert_rejected(
        lambda: _stepped(fresh_scalar_noise()),
        step_with(),
        BAD_INPUT,
        "edge_measurement",
        then=dict(u=1, degree=3, edge_measurement=[4.0], vertex_measurement=D2),
    )


def _stepped(s):
    s.step(0, 3, [5.0], D2)
    return s


def test_step_keyword_and_positional_forms_agree():
    a, b = advanced(), advanced()
    assert a.step(**GOOD_STEP) == b.step(*GOOD_STEP.values())
    assert snapshot(a) == snapshot(b)


@pytest.mark.parametrize(
    "top",
    [-1, 1.5, "1", True, 2**70],
    ids=["negative", "float", "str", "bool", "huge"],
)
def test_hypotheses_top_bad(top):
    s = advanced()
    before = snapshot(s)
    e = call(s.hypotheses, top=top)
    if top == 2**70 and e is None:
        return  # "more than there are" is a fine reading of a huge top
    assert_exception(e, BAD_INPUT, "top")
    assert snapshot(s) == before


# --------------------------------------------------------------------------------------
# Large motion inputs: u is any integer, reduced modulo the degree (MODEL.md section 2)
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "u",
    [I64_MAX, I64_MAX - 1, I64_MAX - 2, 10**18 + 7, I64_MIN, I64_MIN + 1, -(10**18) - 5],
)
def test_large_u_is_reduced_modulo_the_degree(u):
    # Every leaf of advanced() sits at a vertex of degree 3 (the degree test is on), and
    # some arrived by slot 1 or 2, so (alpha + u) must not overflow.
    s, ref = advanced(), advanced()
    assert {h.arrival_edge for h in s.hypotheses()} == {0, 1, 2}
    assert s.step(u, 3, [1.0, 2.0], D2) == ref.step(u % 3, 3, [1.0, 2.0], D2)
    assert snapshot(s) == snapshot(ref)


@pytest.mark.parametrize("u", [2**63, 2**64 + 1, 2**100, -(2**63) - 1, -(2**90)])
def test_u_beyond_64_bits_is_reduced_or_rejected_clearly(u):
    s, ref = advanced(), advanced()
    before = snapshot(s)
    e = call(s.step, u, 3, [1.0, 2.0], D2)
    if e is None:
        ref.step(u % 3, 3, [1.0, 2.0], D2)
        assert snapshot(s) == snapshot(ref)
    else:
        assert_exception(e, BAD_INPUT, "u")
        assert snapshot(s) == before


def test_run_u_beyond_64_bits_is_reduced_or_rejected_clearly():
    for us in (np.array([2**63, 2**64 - 1], dtype=np.uint64), [2**63, 2**64 - 1]):
        s, ref = advanced(), advanced()
        before = snapshot(s)
        e = call(s.run, us, [3, 3], [[1.0, 2.0]] * 2, [D2] * 2)
        if e is None:
            ref.run([int(u) % 3 for u in us], [3, 3], [[1.0, 2.0]] * 2, [D2] * 2)
            assert snapshot(s) == snapshot(ref), f"us={us!r} was not reduced modulo 3"
        else:
            assert_exception(e, BAD_INPUT, "us")
            assert snapshot(s) == before


# --------------------------------------------------------------------------------------
# Bad input to run: nothing happens, not even the good rows before the bad one
# --------------------------------------------------------------------------------------


def run_with(**changes):
    kw = dict(GOOD_RUN)
    kw.update(changes)
    return lambda s: s.run(**kw)


def test_good_run_is_accepted():
    s = advanced()
    assert len(s.run(**GOOD_RUN)) == 3 and s.k == 7


RUN_BAD = [
    # Floats (and other non-integers) where integers are needed.
    ("us", [1.0, 0.0, 2.0]),
    ("us", np.array([1.0, 0.0, 2.0])),
    ("us", [1, 0.5, 2]),
    ("degrees", [3.0, 3.0, 3.0]),
    ("degrees", np.array([3.0, 3.0, 3.0])),
    ("degrees", np.array([3.0, 3.0, 3.0], dtype=np.float32)),
    ("us", [True, False, True]),
    ("us", np.array([True, False, True])),
    ("degrees", [True, True, True]),
    ("us", "102"),
    ("us", None),
    ("us", {}),
    ("us", 1),
    ("degrees", None),
    ("degrees", "333"),
    ("us", [1, "a", 2]),
    ("us", np.ones((3, 1), dtype=np.int64)),
    ("degrees", np.full((3, 1), 3)),
    # Mismatched lengths, each argument in turn the odd one out.
    ("us", [1, 0, 2, 0]),
    ("degrees", [3, 3]),
    ("edge_measurements", [[1.0, 2.0]] * 4),
    ("vertex_measurements", [D2] * 2),
    # A bad row in the middle.
    ("edge_measurements", [[1.0, 2.0], [math.nan, 1.0], [1.0, 2.0]]),
    ("edge_measurements", [[1.0, 2.0], [1.0, math.inf], [1.0, 2.0]]),
    ("vertex_measurements", [D2, [-math.inf, 1.0], D2]),
    ("vertex_measurements", [D2, D2, [math.nan, math.nan]]),
    ("degrees", [3, 0, 3]),
    ("degrees", [3, -3, 3]),
    ("degrees", [3, MAX_DEGREE + 1, 3]),
    ("degrees", [3, 3, 10**15]),
    ("edge_measurements", [[1.0, 2.0], [1.0, 2.0, 3.0], [1.0, 2.0]]),
    # Dimensions against the tracker's.
    ("edge_measurements", [[1.0, 2.0, 3.0]] * 3),
    ("edge_measurements", [1.0, 2.0, 3.0]),
    ("vertex_measurements", [[1.0]] * 3),
    ("vertex_measurements", [1.0, 2.0, 3.0]),
    # Shapes and types.
    ("edge_measurements", np.ones((3, 1, 2))),
    ("vertex_measurements", np.ones((3, 2, 1))),
    ("edge_measurements", 1.0),
    ("edge_measurements", None),
    ("edge_measurements", "1.0"),
    ("vertex_measurements", {}),
    ("vertex_measurements", True),
    ("edge_measurements", np.ones((3, 0))),
]


@pytest.mark.parametrize(
    ("name", "value"),
    [pytest.param(n, v, id=f"{n}={v!r}"[:60]) for n, v in RUN_BAD],
)
def test_run_bad(name, value):
    assert_rejected(advanced, run_with(**{name: value}), BAD_INPUT, name)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("edge_measurements", [[1.0]] * 3),
        ("edge_measurements", [1.0, 2.0, 3.0]),
        ("vertex_measurements", [[1.0, 2.0, 3.0]] * 3),
    ],
)
def test_run_dimension_differs_from_noise_matrix(name, value):
    assert_rejected(fresh_matrix_noise, run_with(**{name: value}), BAD_INPUT, name)


def test_run_with_no_steps_and_stray_rows_is_rejected():
    for changes, name in [
        (dict(degrees=[3]), "degrees"),
        (dict(edge_measurements=[[1.0, 2.0]]), "edge_measurements"),
        (dict(vertex_measurements=[D2]), "vertex_measurements"),
    ]:
        empty = dict(us=[], degrees=[], edge_measurements=[], vertex_measurements=[])
        empty.update(changes)
        assert_rejected(advanced, lambda s, kw=empty: s.run(**kw), BAD_INPUT, name)


# --------------------------------------------------------------------------------------
# Fuzzing: junk never gets anything but ValueError/TypeError, and never changes the state
# --------------------------------------------------------------------------------------

junk = st.one_of(
    st.none(),
    st.booleans(),
    st.text(max_size=4),
    st.binary(max_size=3),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([2**63, -(2**63) - 1, 2**64 + 1, -(2**80)]),
    st.floats(),
    st.complex_numbers(max_magnitude=1e6),
    st.lists(st.floats(), max_size=4),
    st.lists(st.integers(min_value=-5, max_value=5), max_size=4),
    st.lists(st.lists(st.floats(), max_size=3), max_size=3),
    st.lists(st.one_of(st.none(), st.text(max_size=2), st.floats()), max_size=3),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    hnp.arrays(
        dtype=st.sampled_from([np.float64, np.float32, np.int64, np.uint8, np.bool_]),
        shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=3),
    ),
)


def check_outcome(s, before, e, what):
    """A call on junk: success, or a clean rejection that left the state alone."""
    if e is None:
        return
    assert isinstance(e, (ValueError, TypeError, TrackingLost)), (
        f"{what}: {type(e).__module__}.{type(e).__name__}: {e}"
    )
    assert snapshot(s) == before, what


@given(arg=st.sampled_from(list(GOOD_STEP)), value=junk)
def test_fuzz_step(arg, value):
    s = advanced()
    before = snapshot(s)
    e = call(step_with(**{arg: value}), s)
    check_outcome(s, before, e, f"step({arg}={value!r})")


@given(arg=st.sampled_from(list(GOOD_RUN)), value=junk)
def test_fuzz_run(arg, value):
    s = advanced()
    before = snapshot(s)
    e = call(run_with(**{arg: value}), s)
    if isinstance(e, TrackingLost):
        return  # junk that is a valid input may lose the track after some steps
    check_outcome(s, before, e, f"run({arg}={value!r})")


@given(
    arg=st.sampled_from(
        [*GOOD_INIT, "gate", "posterior_threshold", "degree_test", "allow_self_loops", "planarity"]
    ),
    value=junk,
)
def test_fuzz_constructor(arg, value):
    e = call(make, **{arg: value})
    if e is not None:
        assert isinstance(e, (ValueError, TypeError)), (
            f"TopoSlam({arg}={value!r}): {type(e).__module__}.{type(e).__name__}: {e}"
        )


@given(
    rows=st.lists(
        st.tuples(
            st.integers(min_value=-(2**62), max_value=2**62),
            st.sampled_from([0, 1, 3, 3, 3, MAX_DEGREE + 1, -1]),
            st.lists(st.sampled_from([1.0, 2.0, math.nan, math.inf]), min_size=1, max_size=3),
            st.lists(st.sampled_from([1.0, 2.0, -math.inf]), min_size=1, max_size=3),
        ),
        min_size=1,
        max_size=4,
    )
)
def test_fuzz_run_rows(rows):
    # Rows that are each plausible but may be bad anywhere: a run either does every step or
    # (on bad input) none, and a failing row is named with its argument.
    s, ref = advanced(), advanced()
    before = snapshot(s)
    us, degrees, ze, zv = (list(c) for c in zip(*rows))
    e = call(s.run, us, degrees, ze, zv)
    if e is None:
        for row in rows:
            ref.step(*row)
        assert snapshot(s) == snapshot(ref)
    elif isinstance(e, TrackingLost):
        pass
    else:
        assert isinstance(e, (ValueError, TypeError)), f"{type(e).__name__}: {e}"
        assert any(re.search(rf"\b{n}\b", str(e)) for n in GOOD_RUN), e
        assert snapshot(s) == before


# --------------------------------------------------------------------------------------
# TrackingLost
# --------------------------------------------------------------------------------------


def test_tracking_lost_is_exported_and_a_runtime_error():
    assert issubclass(TrackingLost, RuntimeError)
    assert topo_slam.TrackingLost is topo_slam._core.TrackingLost
    assert not issubclass(TrackingLost, (ValueError, TypeError))


def dead_end(**options):
    """Two dead ends joined by one corridor, after the first step."""
    kw = dict(edge_noise=0.04, vertex_noise=0.04)
    kw.update(options)
    s = TopoSlam(1, [1.0], **kw)
    s.step(0, 1, 1.0, 1.0)
    return s


def _first(s):
    s.step(0, 2, 1.0, 1.0)
    return s


# (tracker factory, a step that loses the track, a good step afterwards)
LOST = [
    # The gate: the only child revisits the start with a far measurement.
    pytest.param(lambda: dead_end(gate=1e-4), (0, 1, 5.0, 5.0), (0, 1, 1.0, 1.0), id="gate-both"),
    pytest.param(lambda: dead_end(gate=1e-4), (0, 1, 1.0, 1.5), (0, 1, 1.0, 1.0), id="gate-vertex"),
    pytest.param(lambda: dead_end(gate=1e-4), (0, 1, 1.5, 1.0), (0, 1, 1.0, 1.0), id="gate-edge"),
    # The degree test: the only place reachable has degree 1, not 2.
    pytest.param(dead_end, (0, 2, 1.0, 1.0), (0, 1, 1.0, 1.0), id="degree"),
    # Zero likelihood (gate off): the distance overflows to infinity.
    pytest.param(
        lambda: dead_end(gate=None), (0, 1, 1e200, 1.0), (0, 1, 1.0, 1.0), id="zero-likelihood"
    ),
    # The posterior test removes both children (posteriors 2/3 and 1/3, both < 0.9); with
    # a far vertex measurement the new-vertex child wins clearly.
    pytest.param(
        lambda: _first(
            TopoSlam(2, [1.0], edge_noise=0.04, vertex_noise=0.04, posterior_threshold=0.9)
        ),
        (1, 2, 1.0, 1.0),
        (1, 2, 1.0, 5.0),
        id="posterior",
    ),
    # Thirteen leaves, each going back by the corridor it came by to a place of degree 3.
    pytest.param(advanced, (0, 1, [1.0, 2.0], D2), (1, 3, [1.0, 2.0], D2), id="many-leaves"),
]


@pytest.mark.parametrize(("factory", "bad", "good"), LOST)
def test_tracking_lost_leaves_the_tracker_unchanged_and_usable(factory, bad, good):
    s, twin = factory(), factory()
    before, k = snapshot(s), s.k
    e = call(s.step, *bad)
    assert isinstance(e, TrackingLost), f"expected TrackingLost, got {e!r}"
    assert f"step {k + 1}" in str(e)
    assert snapshot(s) == before
    # Usable: the same again fails the same way, and a good step works as on a twin.
    e2 = call(s.step, *bad)
    assert type(e2) is TrackingLost and str(e2) == str(e)
    assert snapshot(s) == before
    assert s.step(*good) == twin.step(*good)
    assert snapshot(s) == snapshot(twin)


def test_tracking_lost_in_run_stops_at_the_last_completed_step():
    s, ref = dead_end(gate=1e-4), dead_end(gate=1e-4)
    e = call(s.run, [0, 0, 0], [1, 1, 1], [1.0, 1.0, 9.0], [1.0, 1.0, 1.0])
    assert isinstance(e, TrackingLost), e
    assert "step 4" in str(e)
    expected = ref.run([0, 0], [1, 1], [1.0, 1.0], [1.0, 1.0])
    assert s.k == 3 and snapshot(s) == snapshot(ref)
    # The exception carries the reports of the steps that did complete.
    assert e.reports == expected and [r.step for r in e.reports] == [2, 3]


# --------------------------------------------------------------------------------------
# Exhaustiveness: with the risky tests off, the true hypothesis is always a leaf
# --------------------------------------------------------------------------------------

MAX_LEAVES = 3000

EDGE_VALUES = {1: (1.0, 2.0, 3.0), 2: ((1.0, 2.0), (2.0, 1.0), (2.0, 2.0))}
VERTEX_VALUES = {1: (1.0, 2.0), 2: ((1.0, 1.0), (1.0, 2.0))}


def assert_leaf_equals_truth(h, th):
    assert h.key() == th.key()
    assert (h.vertex, h.arrival_edge) == (th.vertex, th.arrival_edge)
    assert h.slots == th.slots
    assert h.edges == th.edges
    assert (h.num_vertices, h.num_edges) == (th.num_vertices, th.num_edges)
    np.testing.assert_array_equal(h.vertex_counts, th.vertex_counts)
    np.testing.assert_array_equal(h.edge_counts, th.edge_counts)
    assert h.vertex_means.shape == th.vertex_means.shape
    np.testing.assert_allclose(h.vertex_means, th.vertex_means, rtol=1e-12, atol=1e-12)
    if th.num_edges:
        assert h.edge_means.shape == th.edge_means.shape
        np.testing.assert_allclose(h.edge_means, th.edge_means, rtol=1e-12, atol=1e-12)
    else:
        assert h.edge_means.size == 0


def check_truth_is_a_leaf(world, walk, **options):
    s = TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=[0.01] * world.vertex_dim,
        gate=None,
        posterior_threshold=0.0,
        degree_test=True,
        **options,
    )
    for k in range(len(walk) + 1):
        if k:
            u, degree, ze, zv = (
                int(walk.us[k - 1]),
                int(walk.degrees[k - 1]),
                walk.edge_measurements[k - 1],
                walk.vertex_measurements[k - 1],
            )
            report = s.step(u, degree, ze, zv)
            assert report.step == k and report.leaves == len(s)
        leaves = {h.key(): h for h in s.hypotheses()}
        assert len(leaves) == len(s), "two leaves with the same map and state"
        th = true_hypothesis(world, walk, k)
        assert th.key() in leaves, f"the true hypothesis is not a leaf after step {k}"
        assert_leaf_equals_truth(leaves[th.key()], th)
        if len(s) > MAX_LEAVES:
            break


@given(
    seed=st.integers(min_value=0, max_value=2**32 - 1),
    num_vertices=st.integers(min_value=1, max_value=8),
    extra_edges=st.integers(min_value=0, max_value=4),
    steps=st.integers(min_value=0, max_value=10),
    dims=st.sampled_from([(1, 1), (2, 1), (1, 2), (2, 2)]),
    world_loops=st.booleans(),
    tracker_loops=st.booleans(),
    planarity=st.booleans(),
    policy=st.sampled_from(["uniform", "no_reversal"]),
)
def test_true_hypothesis_is_a_leaf_on_planar_worlds(
    seed, num_vertices, extra_edges, steps, dims, world_loops, tracker_loops, planarity, policy
):
    rng = np.random.default_rng(seed)
    world_loops = world_loops or num_vertices == 1
    world = random_planar_world(
        rng,
        num_vertices,
        extra_edges=extra_edges,
        allow_self_loops=world_loops,
        edge_values=EDGE_VALUES[dims[0]],
        vertex_values=VERTEX_VALUES[dims[1]],
    )
    walk = random_walk(world, steps, rng, edge_sd=0.1, vertex_sd=0.1, policy=policy)
    # A world with self-loops needs the self-loop closures to be exhaustive (MODEL.md 3).
    check_truth_is_a_leaf(
        world, walk, planarity=planarity, allow_self_loops=world_loops or tracker_loops
    )


@given(
    seed=st.integers(min_value=0, max_value=2**32 - 1),
    num_vertices=st.integers(min_value=1, max_value=5),
    extra=st.integers(min_value=0, max_value=3),
    steps=st.integers(min_value=0, max_value=8),
)
def test_true_hypothesis_is_a_leaf_on_any_world_without_planarity(seed, num_vertices, extra, steps):
    rng = np.random.default_rng(seed)
    world = random_world(rng, num_vertices, num_vertices - 1 + extra + (num_vertices == 1))
    walk = random_walk(world, steps, rng, edge_sd=0.1, vertex_sd=0.1)
    check_truth_is_a_leaf(world, walk, planarity=False, allow_self_loops=True)


# --------------------------------------------------------------------------------------
# Determinism
# --------------------------------------------------------------------------------------


def a_walk(seed, steps=10, dims=(2, 1)):
    rng = np.random.default_rng(seed)
    world = random_planar_world(
        rng,
        7,
        extra_edges=3,
        edge_values=EDGE_VALUES[dims[0]],
        vertex_values=VERTEX_VALUES[dims[1]],
    )
    return world, random_walk(world, steps, rng, edge_sd=0.1, vertex_sd=0.1, policy="no_reversal")


def tracker_for(walk, **options):
    kw = dict(edge_noise=0.02, vertex_noise=0.02)
    kw.update(options)
    return TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **kw)


OPTION_SETS = [
    pytest.param({}, id="paper-defaults"),
    pytest.param(dict(gate=None, posterior_threshold=0.0), id="exhaustive"),
    pytest.param(dict(planarity=False, allow_self_loops=True, gate=9.0), id="loops"),
]


@pytest.mark.parametrize("options", OPTION_SETS)
@pytest.mark.parametrize("seed", [4, 13])
def test_same_inputs_same_leaves_bit_for_bit(seed, options):
    _, walk = a_walk(seed)
    a, b = tracker_for(walk, **options), tracker_for(walk, **options)
    for step in walk.steps():
        assert a.step(*step) == b.step(*step)
        assert snapshot(a) == snapshot(b)
    assert len(a) > 40
    # Reading does not change anything.
    assert snapshot(a) == snapshot(a)
    assert [leaf_record(h) for h in a.hypotheses(top=3)] == snapshot(b)[-1][:3]


@pytest.mark.parametrize("options", OPTION_SETS)
@pytest.mark.parametrize("seed", [16, 18])
def test_run_equals_repeated_step(seed, options):
    _, walk = a_walk(seed)
    a, b = tracker_for(walk, **options), tracker_for(walk, **options)
    reports = a.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    assert reports == [b.step(*step) for step in walk.steps()]
    assert snapshot(a) == snapshot(b)
    assert len(a) > 20


def test_run_in_pieces_equals_one_run():
    _, walk = a_walk(17)
    a, b = tracker_for(walk), tracker_for(walk)
    whole = a.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    pieces = []
    for lo, hi in [(0, 3), (3, 3), (3, 7), (7, len(walk))]:
        pieces += b.run(
            walk.us[lo:hi],
            walk.degrees[lo:hi],
            walk.edge_measurements[lo:hi],
            walk.vertex_measurements[lo:hi],
        )
    assert whole == pieces
    assert snapshot(a) == snapshot(b)


# --------------------------------------------------------------------------------------
# run: accepted forms
# --------------------------------------------------------------------------------------


def _forms(walk):
    """The same sequences as numpy arrays of several shapes and dtypes, and as lists."""
    us, deg = walk.us, walk.degrees
    ze, zv = walk.edge_measurements, walk.vertex_measurements
    yield "arrays", (us, deg, ze, zv)
    yield "lists", (us.tolist(), deg.tolist(), ze.tolist(), zv.tolist())
    yield "tuples", (tuple(us.tolist()), tuple(deg.tolist()), ze.tolist(), zv.tolist())
    yield "int32-uint8", (us.astype(np.int32), deg.astype(np.uint8), ze, zv)
    yield (
        "fortran-strided",
        (
            us[::-1][::-1],
            deg,
            np.asfortranarray(ze),
            np.repeat(zv, 2, axis=0)[::2],
        ),
    )
    if ze.shape[1] == 1:
        yield "(K,)-edges", (us, deg, ze[:, 0], zv)
        yield "(K,)-edges-list", (us, deg, ze[:, 0].tolist(), zv)
    if zv.shape[1] == 1:
        yield "(K,)-vertices", (us, deg, ze, zv[:, 0])
    yield "float32", (us, deg, ze.astype(np.float32), zv.astype(np.float32))


@pytest.mark.parametrize("dims", [(1, 1), (2, 1), (1, 2), (3, 2)])
def test_run_accepts_arrays_and_lists(dims):
    rng = np.random.default_rng(11)
    world = random_planar_world(
        rng,
        6,
        extra_edges=2,
        edge_values=rng.uniform(1, 3, size=(3, dims[0])),
        vertex_values=rng.uniform(1, 3, size=(2, dims[1])),
    )
    walk = random_walk(world, 8, rng, edge_sd=0.05, vertex_sd=0.05)
    for name, (us, deg, ze, zv) in _forms(walk):
        a, b = tracker_for(walk), tracker_for(walk)
        reports = a.run(us, deg, ze, zv)
        assert len(reports) == len(walk), name
        assert [r.step for r in reports] == list(range(1, len(walk) + 1)), name
        ze64 = np.asarray(ze, dtype=np.float64).reshape(len(walk), -1)
        zv64 = np.asarray(zv, dtype=np.float64).reshape(len(walk), -1)
        expected = [
            b.step(int(u), int(d), e, v) for u, d, e, v in zip(walk.us, walk.degrees, ze64, zv64)
        ]
        assert reports == expected, name
        assert snapshot(a) == snapshot(b), name


def test_run_with_no_steps_returns_an_empty_list():
    for s in (advanced(), fresh_scalar_noise(), fresh_matrix_noise()):
        before = snapshot(s)
        assert s.run([], [], [], []) == []
        assert (
            s.run(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)))
            == []
        )
        assert s.run((), (), np.zeros(0), np.zeros(0)) == []
        assert snapshot(s) == before
    # An empty run fixes no dimension.
    s = fresh_scalar_noise()
    s.run([], [], [], [])
    assert s.edge_dim is None


def test_step_accepts_scalars_lists_and_arrays_alike():
    forms = [
        (1.5, [2.0]),
        ([1.5], np.array([2.0])),
        (np.float64(1.5), np.array(2.0)),
        (np.array([1.5], dtype=np.float32), (2,)),
        ((1.5,), 2),
    ]
    results = []
    for ze, zv in forms:
        s = TopoSlam(2, 1.0, edge_noise=0.04, vertex_noise=0.04)
        reports = [s.step(0, 2, ze, zv), s.step(np.int64(1), np.uint8(2), ze, zv)]
        results.append((reports, snapshot(s)))
    assert all(r == results[0] for r in results)


# --------------------------------------------------------------------------------------
# Hypotheses: order, scores, snapshots, export
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walked():
    world, walk = a_walk(24)
    s = tracker_for(walk, gate=None, posterior_threshold=0.0, allow_self_loops=True)
    s.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    assert len(s) > 20
    return s


def test_top_is_a_prefix_and_best_is_first(walked):
    everything = [leaf_record(h) for h in walked.hypotheses()]
    assert len(everything) == len(walked)
    for n in [0, 1, 2, 5, len(walked) - 1, len(walked), len(walked) + 7]:
        assert [leaf_record(h) for h in walked.hypotheses(top=n)] == everything[:n]
    assert [leaf_record(h) for h in walked.hypotheses(top=None)] == everything
    assert leaf_record(walked.best()) == everything[0]


def test_posteriors_sorted_normalised_and_consistent(walked):
    hs = walked.hypotheses()
    lp = [h.log_posterior for h in hs]
    assert all(a >= b for a, b in zip(lp, lp[1:]))
    assert all(h.posterior == math.exp(h.log_posterior) for h in hs)
    assert math.fsum(h.posterior for h in hs) == pytest.approx(1.0, abs=1e-12)
    assert all(math.isfinite(h.log_likelihood) and h.log_posterior <= 0.0 for h in hs)
    # log posterior = log likelihood - N log k + const, one constant for all leaves.
    k = walked.k
    consts = [h.log_posterior - h.log_likelihood + h.num_vertices * math.log(k) for h in hs]
    assert max(consts) - min(consts) < 1e-9


def test_log_posteriors_are_the_hypotheses_in_their_order(walked):
    lp = walked.log_posteriors()
    assert lp.dtype == np.float64 and lp.shape == (len(walked),)
    assert [x.hex() for x in lp.tolist()] == [h.log_posterior.hex() for h in walked.hypotheses()]


def test_hypothesis_fields_are_consistent(walked):
    for h in walked.hypotheses():
        n, m = h.num_vertices, h.num_edges
        assert len(h.slots) == n and h.degrees == tuple(len(row) for row in h.slots)
        assert len(h.edges) == m
        assert h.vertex_means.shape == (n, walked.vertex_dim)
        assert h.edge_means.shape == (m, walked.edge_dim)
        assert h.vertex_counts.shape == (n,) and h.edge_counts.shape == (m,)
        assert h.vertex_counts.dtype == np.uint32 and h.edge_counts.dtype == np.uint32
        assert h.vertex_means.dtype == np.float64 and h.edge_means.dtype == np.float64
        assert 0 <= h.vertex < n and 0 <= h.arrival_edge < h.degrees[h.vertex]
        assert h.slots[h.vertex][h.arrival_edge] is not None or walked.k == 0
        assert int(h.vertex_counts.sum()) == walked.k + 1
        assert int(h.edge_counts.sum()) == walked.k
        explored = sum(t is not None for row in h.slots for t in row)
        assert explored == 2 * m
        for x, s, w, t in h.edges:
            assert h.slots[x][s] == (w, t) and h.slots[w][t] == (x, s)
        key = h.key()
        assert key == (h.slots, h.vertex, h.arrival_edge)
        assert hash(key) == hash(h.key())
        assert topo_slam.is_planar(h.slots) == (topo_slam.genus(h.slots) == 0)


def test_to_networkx(walked):
    for h in walked.hypotheses(top=10):
        g = h.to_networkx()
        assert type(g) is nx.MultiGraph
        assert g.number_of_nodes() == h.num_vertices
        assert g.number_of_edges() == h.num_edges
        assert sorted(g.nodes) == list(range(h.num_vertices))
        assert g.graph["state"] == (h.vertex, h.arrival_edge)
        for x, data in g.nodes(data=True):
            assert data["degree"] == len(h.slots[x])
            assert data["rotation"] == h.slots[x]
            assert data["count"] == h.vertex_counts[x]
            np.testing.assert_array_equal(data["mean"], h.vertex_means[x])
        seen = set()
        for u, v, key, data in g.edges(keys=True, data=True):
            (x, s), (w, t) = data["slots"]
            assert {u, v} == {x, w}
            assert h.slots[x][s] == (w, t) and h.slots[w][t] == (x, s)
            assert h.edges[key] == (x, s, w, t)
            assert data["count"] == h.edge_counts[key]
            np.testing.assert_array_equal(data["mean"], h.edge_means[key])
            seen |= {(x, s), (w, t)}
        explored = {(x, s) for x, row in enumerate(h.slots) for s, t in enumerate(row) if t}
        assert seen == explored


def test_hypothesis_is_a_snapshot():
    _, walk = a_walk(11)
    s = tracker_for(walk, gate=None, posterior_threshold=0.0)
    steps = list(walk.steps())
    for step in steps[:5]:
        s.step(*step)
    held = s.hypotheses()
    assert len(held) > 1
    best = s.best()
    records = [leaf_record(h) for h in held]
    best_record = leaf_record(best)
    arrays = [(h.vertex_means, h.edge_means) for h in held]
    for step in steps[5:]:
        s.step(*step)
    assert s.k == len(steps)
    assert [leaf_record(h) for h in held] == records
    assert leaf_record(best) == best_record
    # Mutating a returned array changes neither the hypothesis nor the tracker.
    before = snapshot(s)
    for vm, _em in arrays:
        if vm.flags.writeable:
            vm[...] = -1.0
    assert [leaf_record(h) for h in held] == records
    assert snapshot(s) == before
    # A hypothesis outlives its tracker.
    del s
    assert [leaf_record(h) for h in held] == records


def test_step_report_counts_add_up():
    _, walk = a_walk(4)
    s = tracker_for(walk)
    leaves = 1
    for step in walk.steps():
        r = s.step(*step)
        pruned = r.pruned_degree + r.pruned_gate + r.pruned_planarity + r.pruned_posterior
        assert r.created - pruned == r.leaves == len(s)
        assert r.step == s.k
        leaves = r.leaves
    assert leaves == len(s)


# --------------------------------------------------------------------------------------
# Noise forms
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [4, 13, 17])
def test_equivalent_noise_forms_give_the_same_results(seed):
    _, walk = a_walk(seed, steps=10, dims=(2, 2))
    forms = {
        "scalar": (0.04, 0.09),
        "diagonal": ([0.04, 0.04], [0.09, 0.09]),
        "matrix": (0.04 * np.eye(2), 0.09 * np.eye(2)),
        "matrix-list": (
            [[0.04, 0.0], [0.0, 0.04]],
            [[0.09, 0.0], [0.0, 0.09]],
        ),
    }
    results = {}
    for name, (en, vn) in forms.items():
        s = tracker_for(walk, edge_noise=en, vertex_noise=vn, gate=9.0, posterior_threshold=1e-4)
        reports = s.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
        results[name] = (reports, snapshot(s), s.hypotheses())
        assert len(s) > 40
    # A diagonal and the matrix with that diagonal are one noise: bit for bit.
    assert results["diagonal"][:2] == results["matrix"][:2] == results["matrix-list"][:2]
    # The scalar form takes another arithmetic path (divide by sigma^2 rather than multiply
    # by the inverse matrix), so scores may differ in the last bits; nothing else may.
    assert results["scalar"][0] == results["matrix"][0]
    scalar, matrix = results["scalar"][2], results["matrix"][2]
    assert [h.key() for h in scalar] == [h.key() for h in matrix]
    for a, b in zip(scalar, matrix):
        assert a.log_posterior == pytest.approx(b.log_posterior, rel=1e-12, abs=1e-12)
        assert a.log_likelihood == pytest.approx(b.log_likelihood, rel=1e-12, abs=1e-12)
        assert a.vertex_means.tobytes() == b.vertex_means.tobytes()
        assert a.edge_means.tobytes() == b.edge_means.tobytes()


def test_non_isotropic_diagonal_equals_its_matrix():
    _, walk = a_walk(18, steps=10, dims=(2, 2))
    a = tracker_for(walk, edge_noise=[0.04, 0.01], vertex_noise=[0.09, 0.02])
    b = tracker_for(walk, edge_noise=np.diag([0.04, 0.01]), vertex_noise=np.diag([0.09, 0.02]))
    ra = a.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    rb = b.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    assert ra == rb
    assert snapshot(a) == snapshot(b)


def test_nearly_symmetric_noise_is_accepted_and_symmetrised():
    # Round-off asymmetry (as after R = A @ A.T in floating point) is tolerated.
    r = np.array([[0.05, 0.01], [0.01 * (1 + 1e-15), 0.04]])
    s = make(edge_noise=r, initial_vertex_measurement=[1.0], vertex_noise=0.04)
    s.step(0, 3, [1.0, 2.0], 1.0)
    assert s.edge_dim == 2


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(gate=np.True_), "gate"),
        (dict(posterior_threshold=np.False_), "posterior_threshold"),
        (dict(gate=10**400), "gate"),
        (dict(initial_vertex_measurement=[True, 2.0]), "initial_vertex_measurement"),
        (dict(edge_noise=[[1.0, False], [0.0, 1.0]]), "edge_noise"),
    ],
)
def test_bools_and_huge_numbers_are_refused_where_numbers_belong(kwargs, name):
    # Found in review: numpy reads bools inside sequences (and numpy bools) as numbers.
    args = dict(
        initial_degree=3, initial_vertex_measurement=[1.0, 2.0], edge_noise=1.0, vertex_noise=1.0
    )
    args.update(kwargs)
    with pytest.raises((TypeError, ValueError), match=name):
        topo_slam.TopoSlam(**args)


@pytest.mark.parametrize("slots", [[{(0, 1): 1}], [{1, 2}], {0: [None]}])
def test_genus_refuses_mappings_and_sets(slots):
    with pytest.raises(TypeError, match="slots"):
        topo_slam.genus(slots)
