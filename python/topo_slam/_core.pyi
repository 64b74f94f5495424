"""Multi-hypothesis topological SLAM on edge-ordered graphs: the Rust engine."""

import os
from collections.abc import Sequence
from typing import Any, ClassVar, Literal, TypedDict, final

import networkx as nx
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Hypothesis",
    "HypothesisLimitExceeded",
    "StepReport",
    "TopoSlam",
    "TrackingLost",
    "genus",
    "is_planar",
]

# A noise as ``TopoSlam.options`` gives it: a variance, or a ``(d, d)`` covariance.
_Noise = float | NDArray[np.float64]

class _DefaultOptions(TypedDict):
    """The keywords of ``TopoSlam`` that have defaults (``TopoSlam.default_options()``)."""

    gate: float | None
    posterior_threshold: float
    degree_test: bool
    allow_self_loops: bool
    planarity: bool
    min_face: int | None
    max_hypotheses: int | None
    on_limit: Literal["keep_best", "raise"]
    p_slip: float
    likelihood: Literal["paper", "predictive"]
    edge_prior: tuple[NDArray[np.float64], _Noise] | None
    vertex_prior: tuple[NDArray[np.float64], _Noise] | None
    revival: int | None
    collapse: float | None
    prior: Literal["bic", "none", "arrival"]
    new_place: float | tuple[float, float]
    prune_mass: float
    outlier_rate: float
    outlier_scale: float
    threads: int | None
    odometry_drift: tuple[float, float] | None
    layout_radius: float | None
    junction_sd: float | None
    heading: bool
    initial_odometry: NDArray[np.float64] | None
    initial_distance: float | None
    initial_junction_angles: NDArray[np.float64] | None

class _Options(_DefaultOptions):
    """Every keyword of ``TopoSlam`` after the start (``TopoSlam.options``)."""

    edge_noise: _Noise
    vertex_noise: _Noise

class TrackingLost(RuntimeError):
    """No hypothesis survived a step; the tracker is left at its last completed step."""

class HypothesisLimitExceeded(RuntimeError):
    """A step would leave more than ``max_hypotheses`` leaves, with ``on_limit="raise"``.

    The tracker is left at its last completed step.
    """

@final
class StepReport:
    """What one step did: counts of children, before and after each test."""

    __hash__: ClassVar[None]  # type: ignore[assignment]
    @property
    def step(self) -> int:
        """The step number (1 for the first step)."""
    @property
    def created(self) -> int:
        """Children made by expansion, before any test."""
    @property
    def pruned_degree(self) -> int:
        """Children dropped by the degree test."""
    @property
    def pruned_gate(self) -> int:
        """Children dropped by the Mahalanobis gate."""
    @property
    def pruned_planarity(self) -> int:
        """Children dropped by the edge-ordered planarity test and the face test."""
    @property
    def pruned_posterior(self) -> int:
        """Children dropped by the posterior threshold."""
    @property
    def pruned_mass(self) -> int:
        """Leaves dropped by bounded-mass pruning (``prune_mass``)."""
    @property
    def pruned_limit(self) -> int:
        """Leaves cut by ``max_hypotheses`` (the least probable)."""
    @property
    def leaves(self) -> int:
        """Leaves after the step."""
    @property
    def revivals(self) -> int:
        """Dormant branches revived during the step (``revival``)."""
    @property
    def replayed(self) -> int:
        """Steps re-run from revived branches."""
    def __eq__(self, value: object, /) -> bool:
        """Equal when every count and the step number are equal."""

@final
class Hypothesis:
    """One leaf of the tree: a map, the robot's place in it and its scores.

    A snapshot: it does not change when the tracker steps on.
    """

    @property
    def vertex(self) -> int:
        """The vertex the robot is at."""
    @property
    def arrival_edge(self) -> int:
        """The slot of ``vertex`` the robot arrived by."""
    @property
    def log_likelihood(self) -> float:
        """Log-likelihood of the measurements under this map (docs/model.md section 5)."""
    @property
    def log_prior(self) -> float:
        """Log-prior of this map (docs/model.md sections 5.4 and 8.7).

        ``-N log k`` under BIC, 0 under ``prior="none"``, the sum over the map's decisions
        under ``prior="arrival"``.
        """
    @property
    def log_posterior(self) -> float:
        """Normalised log-posterior among the current leaves."""
    @property
    def posterior(self) -> float:
        """``exp(log_posterior)``."""
    @property
    def num_vertices(self) -> int:
        """Vertices of the map."""
    @property
    def num_edges(self) -> int:
        """Edges of the map."""
    @property
    def slots(self) -> tuple[tuple[tuple[int, int] | None, ...], ...]:
        """Per vertex, per slot: ``None`` (unexplored) or the twin ``(vertex, slot)``.

        A vertex's slots are numbered counter-clockwise from slot 0.
        """
    @property
    def edges(self) -> tuple[tuple[int, int, int, int], ...]:
        """Per edge in creation order: ``(x, s, w, t)``, first departed by slot ``s`` of ``x``."""
    @property
    def degrees(self) -> tuple[int, ...]:
        """Degree (number of slots) of every vertex."""
    @property
    def vertex_means(self) -> NDArray[np.float64]:
        """``(num_vertices, d_v)`` running means of the vertex measurements."""
    @property
    def vertex_counts(self) -> NDArray[np.uint32]:
        """``(num_vertices,)`` numbers of measurements of every vertex."""
    @property
    def edge_means(self) -> NDArray[np.float64]:
        """``(num_edges, d_e)`` running means of the edge measurements, in creation order."""
    @property
    def edge_counts(self) -> NDArray[np.uint32]:
        """``(num_edges,)`` numbers of measurements of every edge, in creation order."""
    @property
    def last_visits(self) -> NDArray[np.uintp] | None:
        """``(num_vertices,)`` the step of every vertex's last visit (0: the start).

        ``None`` without ``odometry_drift`` (docs/model.md 8.10).
        """
    @property
    def junction_means(self) -> tuple[NDArray[np.float64], ...] | None:
        """Per vertex, its mean junction angles in the frame of its slot 0, one per slot.

        ``None`` without ``junction_sd`` (docs/model.md 8.11).
        """
    @property
    def headings(self) -> NDArray[np.float64] | None:
        """``(num_vertices, 2)``: per vertex, the direction of its slot 0 and its variance.

        The direction is in the odometry frame (rad, in ``[-pi, pi)``); the variance is
        ``inf`` until the start is revisited.

        ``None`` without ``heading`` (docs/model.md 8.13).
        """
    def key(
        self,
    ) -> tuple[tuple[tuple[tuple[int, int] | None, ...], ...], int, int]:
        """``(slots, vertex, arrival_edge)``: the identity of map and state, hashable."""
    def to_networkx(self) -> nx.MultiGraph[int]:
        """The map as a ``networkx.MultiGraph`` (see ``topo_slam.export.to_networkx``)."""

@final
class TopoSlam:
    """Multi-hypothesis topological SLAM on edge-ordered graphs (Tully et al., IROS 2009).

    ``TopoSlam(initial_degree, initial_vertex_measurement, *, edge_noise, vertex_noise,
    ...)`` starts at a place with ``initial_degree`` corridors. A noise is a variance, a
    diagonal or a covariance matrix; every other keyword has the default of
    ``TopoSlam.default_options()`` (the paper's tests), and ``TopoSlam.options`` gives
    them all back.
    """

    def __new__(
        cls,
        initial_degree: int,
        initial_vertex_measurement: ArrayLike,
        *,
        edge_noise: ArrayLike,
        vertex_noise: ArrayLike,
        gate: float | None = 16.0,
        posterior_threshold: float = 1e-6,
        degree_test: bool = True,
        allow_self_loops: bool = False,
        planarity: bool = True,
        min_face: int | None = None,
        max_hypotheses: int | None = None,
        on_limit: Literal["keep_best", "raise"] = "keep_best",
        p_slip: float = 0.0,
        likelihood: Literal["paper", "predictive"] = "paper",
        edge_prior: tuple[ArrayLike, ArrayLike] | None = None,
        vertex_prior: tuple[ArrayLike, ArrayLike] | None = None,
        revival: int | None = None,
        collapse: float | None = None,
        prior: Literal["bic", "none", "arrival"] = "bic",
        new_place: float | tuple[float, float] = (1.0, 1.0),
        prune_mass: float = 0.0,
        outlier_rate: float = 0.0,
        outlier_scale: float = 10.0,
        threads: int | None = None,
        odometry_drift: tuple[float, float] | None = None,
        layout_radius: float | None = None,
        junction_sd: float | None = None,
        heading: bool = False,
        initial_odometry: ArrayLike | None = None,
        initial_distance: float | None = None,
        initial_junction_angles: ArrayLike | None = None,
    ) -> TopoSlam:
        """Start at a place with ``initial_degree`` corridors and its measurement."""
    def step(
        self,
        u: int,
        degree: int,
        edge_measurement: ArrayLike,
        vertex_measurement: ArrayLike,
        *,
        odometry: ArrayLike | None = None,
        distance: float | None = None,
        junction_angles: ArrayLike | None = None,
    ) -> StepReport:
        """One step: leave by offset ``u``, arrive at a place of ``degree`` corridors.

        ``u`` counts slots from the one the robot arrived by; the edge and the place are
        measured on the way. ``odometry`` ``(x, y, theta)`` and ``distance`` on arrival are
        read with ``odometry_drift``, ``junction_angles`` (``degree`` of them,
        counter-clockwise from the corridor arrived by) with ``junction_sd``.
        """
    def run(
        self,
        us: Sequence[int] | NDArray[np.integer[Any]],
        degrees: Sequence[int] | NDArray[np.integer[Any]],
        edge_measurements: ArrayLike,
        vertex_measurements: ArrayLike,
        *,
        odometry: ArrayLike | None = None,
        distance: ArrayLike | None = None,
        junction_angles: ArrayLike | None = None,
    ) -> list[StepReport]:
        """Whole sequences, one row per step, in one call with the GIL released.

        Every row is checked first. Ctrl-C stops the run within a step, leaving the tracker
        at the last completed step. When a step fails (or Ctrl-C stops the run), the
        exception's ``reports`` attribute holds the reports of the steps that completed.
        ``odometry`` ``(K, 3)``, ``distance`` ``(K,)`` and ``junction_angles`` (every step's,
        one after another) are as in ``step``.
        """
    def hypotheses(self, top: int | None = None) -> list[Hypothesis]:
        """Leaves, most probable first; ``top`` keeps only the first ``top``.

        Ties are in tree order, the order Algorithm 1 creates them: earlier parents first,
        a new vertex before loop closures, closures by vertex then slot.
        """
    def log_posteriors(self) -> NDArray[np.float64]:
        """The leaves' log-posteriors, most probable first.

        They are those of ``hypotheses()``, in its order, without building the leaves' maps,
        so they are cheap for every leaf of a large tree.
        """
    def best(self) -> Hypothesis:
        """The most probable leaf."""
    def __len__(self) -> int:
        """Number of leaves."""
    def save(self, path: str | os.PathLike[str]) -> None:
        """Save the whole tracker (tree, options, step count) to ``path``.

        The format is the versioned checkpoint of docs/checkpoint-format.md. The file is
        written beside its destination and renamed over it, so a failed save never leaves
        half a file in place of a good one.
        """
    @staticmethod
    def load(path: str | os.PathLike[str], *, threads: int | None = None) -> TopoSlam:
        """A tracker saved by ``save``.

        A truncated, damaged or newer-version file raises ``ValueError``. ``threads`` is
        as in the constructor (checkpoints do not record it: it never changes results).
        """
    def __reduce__(self) -> tuple[Any, tuple[bytes]]:
        """Pickling and ``copy.deepcopy`` go through the checkpoint format."""
    @staticmethod
    def _from_checkpoint(data: bytes) -> TopoSlam:
        """A tracker from checkpoint bytes (what unpickling calls)."""
    @property
    def k(self) -> int:
        """Steps taken."""
    @property
    def num_nodes(self) -> int:
        """Nodes alive in the tree: the leaves, the dormant branches and their ancestors."""
    def memory(self) -> dict[str, int]:
        """The tracker's memory: its tree's nodes and bytes, and every byte it holds.

        ``nodes`` are the tree's nodes alive, ``live_bytes`` what they use and
        ``allocated_bytes`` what is allocated for the tree, reuse margins included;
        ``held_bytes`` is everything the tracker holds: the tree, the buffers it keeps from
        step to step, its leaves, dormant set and measurement history.
        """
    @property
    def options(self) -> _Options:
        """Every constructor keyword with this tracker's value, as a new dict.

        ``TopoSlam(initial_degree, initial_vertex_measurement, **slam.options)`` builds a
        tracker with the same options. A noise comes back as its variance (a float) or its
        covariance matrix (a diagonal one too), a prior as ``(mean, covariance)`` with the
        mean an array, an unset option as ``None``.
        """
    @staticmethod
    def default_options() -> _DefaultOptions:
        """The constructor's defaults: every keyword of ``options`` but the two noises.

        A new dict on every call; the noises have no default.
        """
    @property
    def gate(self) -> float | None:
        """The gate on squared Mahalanobis distances, or ``None`` when disabled."""
    @property
    def posterior_threshold(self) -> float:
        """The posterior threshold (``0`` when disabled)."""
    @property
    def degree_test(self) -> bool:
        """Whether the degree test is on."""
    @property
    def allow_self_loops(self) -> bool:
        """Whether loop closures onto the current vertex are made."""
    @property
    def planarity(self) -> bool:
        """Whether the edge-ordered planarity test is on."""
    @property
    def min_face(self) -> int | None:
        """The face test's shortest face, or ``None`` when the test is off."""
    @property
    def max_hypotheses(self) -> int | None:
        """At most this many leaves after a step, or ``None``."""
    @property
    def p_slip(self) -> float:
        """Probability of a wrong turn (leaving by a neighbouring slot)."""
    @property
    def prior(self) -> Literal["bic", "none", "arrival"]:
        """The map prior: ``"bic"``, ``"none"`` or ``"arrival"``."""
    @property
    def new_place(self) -> float | tuple[float, float]:
        """The arrival prior's chance of a new place: ``p``, or ``(a, b)`` Beta pseudo-counts."""
    @property
    def prune_mass(self) -> float:
        """Leaves dropped per step while their posterior mass stays at most this (0: off)."""
    @property
    def outlier_rate(self) -> float:
        """Probability that a revisited element is measured as an outlier (0: off)."""
    @property
    def outlier_scale(self) -> float:
        """The outliers' spread: their covariance is ``outlier_scale**2`` times the inliers'."""
    @property
    def likelihood(self) -> Literal["paper", "predictive"]:
        """The likelihood model."""
    @property
    def revival(self) -> int | None:
        """Dropped branches kept for revival, or ``None`` when revival is off."""
    @property
    def collapse(self) -> float | None:
        """Revive also when the best leaf's log-likelihood gain in a step is below ``-collapse``.

        ``None`` when off.
        """
    @property
    def num_dormant(self) -> int:
        """Dormant branches kept for revival now."""
    @property
    def threads(self) -> int | None:
        """Threads a large step uses (``None``: one per core); results do not depend on it."""
    @property
    def on_limit(self) -> Literal["keep_best", "raise"]:
        """What a step that would exceed ``max_hypotheses`` does."""
    @property
    def odometry_drift(self) -> tuple[float, float] | None:
        """``(translation, heading)`` odometry drift per square root metre, or ``None`` (off)."""
    @property
    def layout_radius(self) -> float | None:
        """The layout term's radius in metres, or ``None`` (off)."""
    @property
    def junction_sd(self) -> float | None:
        """The sd of a measured corridor direction in radians, or ``None`` (off)."""
    @property
    def heading(self) -> bool:
        """Whether a revisit scores the heading of the place's slot 0 (docs/model.md 8.13)."""
    @property
    def initial_odometry(self) -> NDArray[np.float64] | None:
        """The start's odometry pose ``(x, y, theta)``, or ``None`` without ``odometry_drift``."""
    @property
    def initial_distance(self) -> float | None:
        """The start's distance counter, or ``None`` without ``odometry_drift``."""
    @property
    def initial_junction_angles(self) -> NDArray[np.float64] | None:
        """The start's junction angles, or ``None`` without ``junction_sd``."""
    @property
    def edge_dim(self) -> int | None:
        """Dimension of edge measurements (``None`` until a noise, prior or first step fixes it)."""
    @property
    def vertex_dim(self) -> int:
        """Dimension of vertex measurements."""

def genus(slots: Sequence[Sequence[tuple[int, int] | None]]) -> int:
    """Genus of a rotation system in the ``Hypothesis.slots`` form: 0 iff edge-ordered planar.

    Summed over its connected components; unexplored slots are stubs.
    """

def is_planar(slots: Sequence[Sequence[tuple[int, int] | None]]) -> bool:
    """Whether a rotation system in the ``Hypothesis.slots`` form is planar with its order."""
