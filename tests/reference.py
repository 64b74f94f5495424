"""Pure-Python reference implementation of the multi-hypothesis topological SLAM model.

Written only from ``/work/shared/MODEL.md`` (sections 1-6), the paper (Tully, Kantor,
Choset, Werner 2009: Algorithm 1, Eq. 4-5, section V) and ``docs/beyond-the-paper.md``
(the options ``p_slip``, ``likelihood``/``edge_prior``/``vertex_prior``, ``revival`` and
``collapse``, whose defaults reproduce the paper). It is deliberately small, plain and slow: every
hypothesis holds a full, independent copy of its map in Python lists, and the expansion
follows Algorithm 1 literally. The fast engine is checked against it.

Section references "MODEL §n" point to MODEL.md, "BEYOND" to docs/beyond-the-paper.md.
"""

import math

import numpy as np

from tests.reference_geometry import (
    GeometryRecord,
    StepInputs,
    as_vector,
    check_geometry_options,
    copy_geometry,
    geometry_record,
    heading_filter,
    heading_measurement_variance,
    junction_d2,
    junction_log_det,
    junction_new_log_density,
    layout_term,
    new_place_log_density,
    odometry_residual,
    rotate_junction,
    slot_zero_direction,
    wrap,
)
from tests.reference_planarity import closed_face_lengths, is_planar


class TrackingLost(RuntimeError):
    """No leaf survives a step (and revival, if on, could not save it); the Reference,
    dormant set and history included, is left exactly as before the step."""


class LimitExceeded(RuntimeError):
    """A step would exceed max_hypotheses with on_limit="raise"; nothing changes."""


def noise_matrix(noise, dim):
    """MODEL §2: a scalar variance means var * I; a 1-D sequence is the diagonal; a 2-D
    (dim, dim) array is the covariance itself."""
    a = np.asarray(noise, dtype=float)
    if a.ndim == 0:
        return float(a) * np.eye(dim)
    if a.ndim == 1:
        return np.diag(a)
    return a.copy()


def mahalanobis2(z, mu, count, noise):
    """MODEL §4.2 / Eq. 5: d^2 = (z - mu)^T C^-1 (z - mu), with C = (1 + 1/M) R."""
    r = z - mu
    c = (1.0 + 1.0 / count) * noise
    return float(r @ np.linalg.solve(c, r))


def log_det_2pi(cov):
    """log det(2 pi cov) of a symmetric positive definite matrix."""
    sign, logdet = np.linalg.slogdet(2.0 * math.pi * cov)
    assert sign > 0, "covariance is not positive definite"
    return float(logdet)


def gaussian_logpdf(z, mean, cov):
    """log N(z; mean, cov) = -1/2 r^T cov^-1 r - 1/2 log det(2 pi cov), r = z - mean."""
    r = z - mean
    return -0.5 * float(r @ np.linalg.solve(cov, r)) - 0.5 * log_det_2pi(cov)


class RefHypothesis:
    """One leaf: graph + state + measurement statistics + log-likelihood (MODEL §1).

    Every hypothesis owns full copies of all its lists.
    """

    def __init__(
        self,
        slots,
        vertex,
        arrival_edge,
        vertex_means,
        vertex_counts,
        edges,
        edge_means,
        edge_counts,
        log_likelihood=0.0,
        log_posterior=0.0,
        log_arrival=0.0,
    ):
        self.slots = [list(row) for row in slots]
        self.vertex = vertex
        self.arrival_edge = arrival_edge
        self.vertex_means = [as_vector(m) for m in vertex_means]
        self.vertex_counts = list(vertex_counts)
        self.edges = [tuple(e) for e in edges]
        self.edge_means = [as_vector(m) for m in edge_means]
        self.edge_counts = list(edge_counts)
        self.log_likelihood = float(log_likelihood)
        self.log_posterior = float(log_posterior)
        # MODEL "Arrival prior": the sum of log P(decision) over this map's arrivals
        # through unexplored slots (0 unless prior="arrival").
        self.log_arrival = float(log_arrival)
        # The log-likelihood of the leaf this one was expanded from (set by a pass; not
        # copied): the collapse test reads it (BEYOND, "Revival when the fit collapses").
        self.parent_log_likelihood = None
        # docs/model.md 8.10 / 8.11 / 8.13, None when off: per vertex the step of its last
        # visit, its mean junction angles in the frame of its slot 0, and its slot 0's
        # filtered direction in the odometry frame with its variance, (mh, P).
        self.last_visit = None
        self.junction_means = None
        self.heading = None

    @property
    def degrees(self):
        return [len(row) for row in self.slots]

    @property
    def num_vertices(self):
        return len(self.slots)

    @property
    def posterior(self):
        return math.exp(self.log_posterior)

    def key(self):
        """Hashable identity of map + state."""
        graph = tuple(tuple(row) for row in self.slots)
        return (graph, self.vertex, self.arrival_edge)

    def copy(self):
        clone = RefHypothesis(
            self.slots,
            self.vertex,
            self.arrival_edge,
            self.vertex_means,
            self.vertex_counts,
            self.edges,
            self.edge_means,
            self.edge_counts,
            self.log_likelihood,
            self.log_posterior,
            self.log_arrival,
        )
        copy_geometry(self, clone)
        return clone

    def edge_of_slot(self, x, s):
        """Index of the edge that holds slot (x, s) at either end (linear search)."""
        for i, (a, b, c, d) in enumerate(self.edges):
            if (a, b) == (x, s) or (c, d) == (x, s):
                return i
        raise KeyError((x, s))

    def __repr__(self):
        return (
            f"RefHypothesis(state=({self.vertex}, {self.arrival_edge}), "
            f"slots={self.slots}, log_likelihood={self.log_likelihood}, "
            f"log_posterior={self.log_posterior})"
        )


def _log_sum_exp(values):
    """Subtract the max, exponentiate, sum, take the log, add the max back."""
    m = max(values)
    total = 0.0
    for v in values:
        total += math.exp(v - m)
    return m + math.log(total)


def _log_normalise(values):
    """Log-sum-exp normalisation: each value minus the log-sum-exp of all."""
    lse = _log_sum_exp(values)
    return [v - lse for v in values]


class DormantBranch:
    """A child dropped by a risky test, kept for revival (BEYOND, "Revival").

    ``score`` is its log-posterior normalised with the normaliser of ``step`` (the step it
    was dropped at); ``serial`` breaks ties (smaller first); ``hypothesis`` is the child
    itself, statistics updated, with ``log_posterior`` set to the score.
    """

    def __init__(self, score, serial, step, hypothesis):
        self.score = score
        self.serial = serial
        self.step = step
        self.hypothesis = hypothesis

    def sort_key(self):
        """Best first: score descending, then serial ascending, the score rounded down to a
        multiple of 2^-30 (docs/model.md 8.4): scores equal in exact arithmetic, summed in
        another order, differ in their last bits and must tie."""
        rank = math.floor(self.score * 2.0**30) if math.isfinite(self.score) else self.score
        return (-rank, self.serial)

    def __repr__(self):
        return (
            f"DormantBranch(score={self.score}, serial={self.serial}, step={self.step}, "
            f"state=({self.hypothesis.vertex}, {self.hypothesis.arrival_edge}))"
        )


class _NoLeaf(Exception):
    """Internal: one pass of a step left no leaf (the message says why)."""


class Reference:
    """The hypothesis tree's leaves, expanded and pruned one step at a time.

    Beyond the paper (BEYOND), each off by default:

    - ``p_slip``: the robot may leave by a neighbouring slot; every departure is expanded
      and its log-probability added to its children's log-likelihoods.
    - ``likelihood="predictive"``: full Gaussian densities, with the new-element priors
      ``edge_prior`` / ``vertex_prior`` (``(mean, covariance)``, or None: fitted per step).
    - ``revival=B``: up to ``B`` dormant branches (``self.dormant``, best first) are kept
      and revived, with the steps since replayed from ``self.history``, when a step
      leaves no leaf.
    - ``collapse=c`` (needs ``revival``): a step that completed without reviving and
      whose best leaf gained less than ``-c`` in log-likelihood also revives the whole
      dormant set, replayed alongside the step's own leaves.
    - ``odometry_drift=(sigma_t, sigma_theta)``, ``layout_radius=rho`` and
      ``junction_sd=sd`` (docs/model.md 8.10, 8.11): odometry revisits, the layout of new
      places and junction shape, from ``initial_odometry``/``initial_distance``/
      ``initial_junction_angles`` and ``step(..., odometry=, distance=, junction_angles=)``;
      ``heading=True`` (8.13, needs both with a heading drift > 0): the heading of every
      place's slot 0, filtered per vertex.
    """

    def __init__(
        self,
        initial_degree,
        initial_vertex_measurement,
        *,
        edge_noise,
        vertex_noise,
        gate=16.0,
        posterior_threshold=1e-6,
        degree_test=True,
        allow_self_loops=False,
        planarity=False,
        min_face=None,
        max_hypotheses=None,
        on_limit="keep_best",
        p_slip=0.0,
        likelihood="paper",
        edge_prior=None,
        vertex_prior=None,
        revival=None,
        collapse=None,
        prior="bic",
        new_place=(1.0, 1.0),
        prune_mass=0.0,
        outlier_rate=0.0,
        outlier_scale=10.0,
        odometry_drift=None,
        layout_radius=None,
        junction_sd=None,
        heading=False,
        initial_odometry=None,
        initial_distance=0.0,
        initial_junction_angles=None,
    ):
        if min_face is not None:
            if isinstance(min_face, bool) or not isinstance(min_face, int) or min_face < 1:
                raise ValueError(f"min_face must be None or an int >= 1, got {min_face!r}")
            if not planarity:
                raise ValueError("min_face needs planarity=True")
        if prior not in ("bic", "none", "arrival"):
            raise ValueError(f"prior must be 'bic', 'none' or 'arrival', got {prior!r}")
        if isinstance(new_place, (int, float)):
            if not 0.0 < new_place < 1.0:
                raise ValueError(f"new_place must be in (0, 1), got {new_place!r}")
            new_place = float(new_place)
        else:
            a, b = new_place
            if not (a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b)):
                raise ValueError(f"new_place pseudo-counts must be finite and > 0: {new_place!r}")
            new_place = (float(a), float(b))
        if not 0.0 <= prune_mass < 1.0:
            raise ValueError(f"prune_mass must be in [0, 1), got {prune_mass!r}")
        if not 0.0 <= outlier_rate < 1.0:
            raise ValueError(f"outlier_rate must be in [0, 1), got {outlier_rate!r}")
        if not (math.isfinite(outlier_scale) and outlier_scale > 1.0):
            raise ValueError(f"outlier_scale must be finite and > 1, got {outlier_scale!r}")
        if not 0.0 <= p_slip < 1.0:
            raise ValueError(f"p_slip must be in [0, 1), got {p_slip!r}")
        if likelihood not in ("paper", "predictive"):
            raise ValueError(f"likelihood must be 'paper' or 'predictive', got {likelihood!r}")
        if revival is not None and (
            isinstance(revival, bool) or not isinstance(revival, int) or revival < 1
        ):
            raise ValueError(f"revival must be None or an int >= 1, got {revival!r}")
        if collapse is not None:
            if (
                isinstance(collapse, bool)
                or not isinstance(collapse, (int, float))
                or not math.isfinite(collapse)
                or collapse <= 0
            ):
                raise ValueError(f"collapse must be None or a finite float > 0, got {collapse!r}")
            if revival is None:
                raise ValueError("collapse needs revival (got collapse with revival=None)")
            collapse = float(collapse)
        self.max_hypotheses = max_hypotheses
        self.on_limit = on_limit
        self.edge_noise = edge_noise
        self.vertex_noise = vertex_noise
        self.gate = gate
        self.posterior_threshold = posterior_threshold
        self.degree_test = degree_test
        self.allow_self_loops = allow_self_loops
        self.planarity = planarity
        self.min_face = min_face
        self.p_slip = float(p_slip)
        self.likelihood = likelihood
        self.edge_prior = edge_prior
        self.vertex_prior = vertex_prior
        self.revival = revival
        self.collapse = collapse
        self.prior = prior
        self.new_place = new_place
        self.prune_mass = float(prune_mass)
        self.outlier_rate = float(outlier_rate)
        self.outlier_scale = float(outlier_scale)
        self._gate_scale = self.outlier_scale**2 if self.outlier_rate > 0 else 1.0
        self._outliers = (self.outlier_rate, self.outlier_scale) if self.outlier_rate > 0 else None
        self.k = 0
        self.initial_vertex_measurement = as_vector(initial_vertex_measurement)
        # The inputs (u, degree, z_e, z_v) of steps 1..k: the fitted priors and replays
        # read them.
        self.history = []
        # Dormant branches, best first (DormantBranch.sort_key); at most `revival`.
        self.dormant = []
        # The serial number the next dormant candidate gets (never reused).
        self.next_serial = 0
        # Root (paper section III, MODEL §3): one vertex of initial_degree unexplored
        # slots, state (0, 0), vertex 0 stats (z_v0, 1), no edges.
        root = RefHypothesis(
            slots=[[None] * initial_degree],
            vertex=0,
            arrival_edge=0,
            vertex_means=[as_vector(initial_vertex_measurement)],
            vertex_counts=[1],
            edges=[],
            edge_means=[],
            edge_counts=[],
            log_likelihood=0.0,
            log_posterior=0.0,
        )
        self.leaves = [root]
        self._init_geometry(
            check_geometry_options(odometry_drift, layout_radius, junction_sd, heading),
            initial_degree,
            initial_odometry,
            initial_distance,
            initial_junction_angles,
        )

    def sorted_leaves(self):
        """MODEL §6: most probable first; ties keep Algorithm-1 order (stable sort)."""
        return sorted(self.leaves, key=lambda h: -h.log_posterior)

    # --- Algorithm 1 (MODEL §3), with the departures of BEYOND "Wrong turns" -----------

    def departures(self, beta, deg):
        """BEYOND table: ``(slot, log_probability)`` per departure, in order. With
        ``p_slip == 0`` only ``beta``, and its log-probability is None: nothing is added
        to the log-likelihood (the paper, bit for bit)."""
        p = self.p_slip
        if p == 0.0:
            return [(beta, None)]
        if deg == 1:
            return [(beta, math.log(1.0))]
        if deg == 2:
            return [(beta, math.log(1.0 - p)), ((beta + 1) % deg, math.log(p))]
        return [
            (beta, math.log(1.0 - p)),
            ((beta + 1) % deg, math.log(p / 2.0)),
            ((beta - 1) % deg, math.log(p / 2.0)),
        ]

    def _expand(self, parent, u, degree):
        """Yield (child, revisited_edge, revisited_vertex, log_probability) for one leaf:
        all children of the first departure, then of the second, ... (BEYOND), each
        departure expanded in Algorithm-1 order. revisited_edge is an edge index or None
        (new edge); revisited_vertex is a vertex or None (new vertex). The child's graph
        and state are set; its statistics are not yet updated."""
        v = parent.vertex
        deg = len(parent.slots[v])
        beta = (parent.arrival_edge + u) % deg
        for slot, log_prob in self.departures(beta, deg):
            for child, old_edge, old_vertex in self._expand_departure(parent, slot, degree):
                yield child, old_edge, old_vertex, log_prob

    def _arrival_log_probs(self, parent, beta, degree):
        """MODEL "Arrival prior": ``(log P(new place), log P(one closure))`` for a leaf
        leaving by its unexplored slot ``beta``. The compatible closures are the ones
        Algorithm 1 enumerates that the degree test (when on) keeps; with none, the new
        place is certain. ``p`` is given, or the Beta-Bernoulli predictive
        ``(a + n_new) / (a + b + n_new + n_closed)`` with ``n_new = N - 1`` places found
        and ``n_closed = E - N + 1`` loops closed in the leaf's map."""
        v = parent.vertex
        compatible = 0
        for x in range(parent.num_vertices):
            if x == v and not self.allow_self_loops:
                continue
            if self.degree_test and len(parent.slots[x]) != degree:
                continue
            for a in range(len(parent.slots[x])):
                if parent.slots[x][a] is None and not (x == v and a == beta):
                    compatible += 1
        if compatible == 0:
            return 0.0, -math.inf
        if isinstance(self.new_place, float):
            p = self.new_place
        else:
            a, b = self.new_place
            n_new = parent.num_vertices - 1
            n_closed = len(parent.edges) - n_new
            p = (a + n_new) / (a + b + n_new + n_closed)
        return math.log(p), math.log(1.0 - p) - math.log(compatible)

    def _expand_departure(self, parent, beta, degree):
        """Algorithm 1 for one leaf leaving its vertex by slot ``beta``."""
        v = parent.vertex
        twin = parent.slots[v][beta]

        if twin is not None:
            # Explored departure slot: one child, moved to the twin slot.
            child = parent.copy()
            child.vertex, child.arrival_edge = twin
            yield child, parent.edge_of_slot(v, beta), twin[0]
            return

        n = parent.num_vertices
        if self.prior == "arrival":
            ln_new, ln_close = self._arrival_log_probs(parent, beta, degree)
        else:
            ln_new = ln_close = 0.0

        # (1) New vertex N with `degree` slots, slot 0 twinned with (v, beta).
        child = parent.copy()
        child.slots.append([None] * degree)
        child.slots[n][0] = (v, beta)
        child.slots[v][beta] = (n, 0)
        child.edges.append((v, beta, n, 0))
        child.vertex, child.arrival_edge = n, 0
        child.log_arrival += ln_new
        yield child, None, None

        # (2) Loop closures onto every unexplored slot (x, a) of another vertex
        # (and, as an option, of v itself with a != beta: a self-loop).
        for x in range(n):
            if x == v and not self.allow_self_loops:
                continue
            for a in range(len(parent.slots[x])):
                if parent.slots[x][a] is not None:
                    continue
                if x == v and a == beta:
                    continue
                child = parent.copy()
                child.slots[v][beta] = (x, a)
                child.slots[x][a] = (v, beta)
                child.edges.append((v, beta, x, a))
                child.vertex, child.arrival_edge = x, a
                child.log_arrival += ln_close
                yield child, None, x

    # --- Prior (MODEL §5 and "Arrival prior") -------------------------------------------

    def _embeds(self, h):
        """Test 3 (planarity) and, when on, the face test: every closed face has at least
        ``min_face`` edges (docs/model.md 8.14)."""
        if not is_planar(h.slots):
            return False
        return self.min_face is None or all(
            n >= self.min_face for n in closed_face_lengths(h.slots)
        )

    def log_prior(self, h, k):
        """log p(map) at step ``k``: BIC ``-N log k`` (the paper; 0 before the first step),
        0 (``"none"``), or the arrival prior's sum over the map's decisions (``"arrival"``)."""
        if self.prior == "bic":
            return -h.num_vertices * math.log(max(k, 1))  # step 0: the root alone, certain
        if self.prior == "none":
            return 0.0
        return h.log_arrival

    # --- Likelihood (MODEL §5, BEYOND "Likelihood") ------------------------------------

    def _new_element_prior(self, given, measurements, noise):
        """(mu_0, Sigma_0) of a first measurement of a new element: the given prior, or
        fitted to ``measurements`` (all of this kind up to and including this step):
        their mean and their covariance divided by the count, plus the noise R."""
        if given is not None:
            mean, cov = given
            mu0 = as_vector(mean)
            return mu0, noise_matrix(cov, len(mu0))
        z = np.array(measurements, dtype=float)
        mu0 = z.mean(axis=0)
        dev = z - mu0
        return mu0, dev.T @ dev / len(z) + noise

    def _fit(self, d2, d):
        """A revisit's fit at d^2 in d dimensions, the density over the inlier's normaliser:
        -1/2 d^2, or with outliers (docs/model.md 8.12; for the odometry and junction terms
        too) log((1 - w) e^{-d^2/2} + w s^-d e^{-d^2/(2 s^2)})."""
        if self.outlier_rate == 0:
            return -0.5 * d2
        w, s = self.outlier_rate, self.outlier_scale
        return _log_sum_exp(
            [math.log1p(-w) - 0.5 * d2, math.log(w) - d * math.log(s) - 0.5 * d2 / s**2]
        )

    def _revisit_increment(self, d2, count, noise):
        """A revisited element: -1/2 d^2 (paper), or log N(z; mu, C) =
        -1/2 d^2 - 1/2 log det(2 pi C) with C = (1 + 1/M) R (predictive). With outliers
        (docs/model.md 8.12) -1/2 d^2 becomes the mixture's density over the inlier's
        normaliser, log((1 - w) e^{-d^2/2} + w s^-d e^{-d^2/(2 s^2)})."""
        fit = self._fit(d2, len(noise))
        if self.likelihood == "paper":
            return fit
        return fit - 0.5 * log_det_2pi((1.0 + 1.0 / count) * noise)

    # --- One step ----------------------------------------------------------------

    def step(
        self,
        u,
        degree,
        edge_measurement,
        vertex_measurement,
        *,
        odometry=None,
        distance=None,
        junction_angles=None,
    ):
        """Step k + 1. Returns the report: the counts of the final, successful pass of
        this step, plus ``revivals`` (dormant branches revived in this call) and
        ``replayed`` (passes re-run after a revival: every replayed step, counting step
        k + 1 and any replayed step that failed and revived again). On TrackingLost or
        LimitExceeded nothing changes (leaves, k, history, dormant set, serials).

        Revival (BEYOND), as implemented here:
        - Only a successful pass adds its candidates to the dormant set: a pass that
          leaves no leaf adds nothing (when every child failed tests 1-3 there is no
          normaliser to score them with), and nor does a pass that raises.
        - Serial numbers: one counter for the Reference's whole life; a successful pass
          hands them to its candidates in the step's child creation order (leaves in
          order, departures in order, Algorithm-1 order), whatever test dropped them.
        - After every successful pass the dormant set is sorted by (score descending,
          serial ascending) and cut to its first ``revival`` entries.
        - A failed pass revives the first dormant branch (removed from the set; the
          rest, whatever their step, stay) as the only leaf, log-posterior 0, at its
          step j, and the passes j + 1 .. k + 1 follow, each from the previous one's
          survivors, with the recorded inputs. At most ``revival`` revivals per call.

        Collapse (BEYOND, "Revival when the fit collapses"), with ``collapse=c``: after a
        step that completed without reviving, with a non-empty dormant set, whose best
        leaf gained less than ``-c`` (``max(log L(leaf) - log L(parent))`` over the
        step's final leaves), ``_collapse_revival`` revives the whole dormant set. Its
        report: ``revivals`` += the branches revived, ``replayed`` += its passes (failed
        ones included; none runs from no leaf), ``pruned_limit`` += the leaves its limit
        cut, ``leaves`` the leaves after the step. If a replay pass raises LimitExceeded
        it is abandoned: the step's result and report stand as with ``collapse`` off.
        """
        big_k = self.k + 1
        entry = StepInputs((u, degree, as_vector(edge_measurement), as_vector(vertex_measurement)))
        entry.geometry = self._step_geometry(degree, odometry, distance, junction_angles)
        history = self.history + [entry]
        dormant = list(self.dormant)
        serial = self.next_serial
        leaves, m = self.leaves, big_k  # the pass to run is step m from `leaves`
        revivals = 0
        passes = 0
        while True:
            passes += 1
            try:
                survivors, counts, dropped = self._one_step(leaves, m, history)
            except _NoLeaf as lost:
                where = "" if m == big_k else f" (replaying step {m})"
                if self.revival is None or not dormant or revivals == self.revival:
                    raise TrackingLost(f"tracking lost at step {big_k}{where}: {lost}") from None
                # Revive the best dormant branch: the only leaf, at its own step.
                branch = dormant.pop(0)
                revivals += 1
                revived = branch.hypothesis.copy()
                revived.log_posterior = 0.0
                leaves, m = [revived], branch.step + 1
                continue
            if self.revival is not None:
                serial = self._add_dormant(dormant, serial, m, dropped)
            leaves = survivors
            if m == big_k:
                break
            m += 1
        counts["revivals"] = revivals
        counts["replayed"] = passes - 1
        # BEYOND, "Revival when the fit collapses": only after a step that did not revive.
        if self.collapse is not None and revivals == 0 and dormant:
            best_gain = max(h.log_likelihood - h.parent_log_likelihood for h in leaves)
            if best_gain < -self.collapse:
                try:
                    leaves, dormant, serial, revived, replays, cut = self._collapse_revival(
                        leaves, dormant, serial, big_k, history
                    )
                except LimitExceeded:
                    pass  # abandoned: the step's result stands, dormant set included
                else:
                    counts["revivals"] += revived
                    counts["replayed"] += replays
                    counts["pruned_limit"] += cut
                    counts["leaves"] = len(leaves)
        # Commit.
        self.leaves = leaves
        self.k = big_k
        self.history = history
        self.dormant = dormant
        self.next_serial = serial
        return counts

    def _add_dormant(self, dormant, serial, m, dropped):
        """Add a successful pass's candidates (``dropped``, ``(score, child)`` in the
        step's child creation order) to ``dormant`` as dropped at step ``m``, serials
        from ``serial`` on; sort and cut to ``revival``. Returns the next serial."""
        for score, child in dropped:
            child.log_posterior = score
            dormant.append(DormantBranch(score, serial, m, child))
            serial += 1
        dormant.sort(key=DormantBranch.sort_key)
        del dormant[self.revival :]
        return serial

    def _collapse_revival(self, leaves, dormant, serial, big_k, history):
        """BEYOND, "Revival when the fit collapses", after step ``big_k`` completed with
        ``leaves`` and the (non-empty) dormant set ``dormant``. Touches no state of
        ``self`` and none of its arguments but the leaves' log-posteriors, which it sets
        last. Returns ``(leaves, dormant, serial, revivals, replayed, pruned_limit)``;
        raises LimitExceeded (the caller abandons the collapse revival) if a replay pass
        exceeds max_hypotheses with on_limit="raise".

        1. The whole dormant set D (best first) is taken out; the new one starts empty.
        2. For i = j0 .. k - 1 (j0 the earliest step in D): D's branches dropped at step
           i are appended, in D's order, to the replayed leaves, which take step i + 1 as
           a full pass; its drops enter the new dormant set. A pass that leaves no leaf
           empties the replayed leaves and adds nothing. While the replayed leaves are
           empty there is no pass to run (and none is counted). D's branches of step k
           are appended last.
        3. The step's own leaves, then the replayed ones: log L - N log k normalised
           over all; no posterior test; more than max_hypotheses keeps the most
           probable (ties in this order), in this order, renormalised; the others are
           dropped (not dormant) and counted.
        """
        revived = list(dormant)
        dormant = []
        replayed = []
        passes = 0
        for i in range(min(b.step for b in revived), big_k):
            replayed = replayed + [b.hypothesis.copy() for b in revived if b.step == i]
            if not replayed:
                continue  # nothing to replay from (an earlier pass failed)
            passes += 1
            try:
                survivors, _, dropped = self._one_step(replayed, i + 1, history)
            except _NoLeaf:
                replayed = []
                continue
            serial = self._add_dormant(dormant, serial, i + 1, dropped)
            replayed = survivors
        replayed = replayed + [b.hypothesis.copy() for b in revived if b.step == big_k]

        final = list(leaves) + replayed
        log_post = _log_normalise([h.log_likelihood + self.log_prior(h, big_k) for h in final])
        cut = 0
        if self.max_hypotheses is not None and len(final) > self.max_hypotheses:
            ranked = sorted(range(len(final)), key=lambda i: -log_post[i])
            best = sorted(ranked[: self.max_hypotheses])
            cut = len(final) - len(best)
            final = [final[i] for i in best]
            log_post = _log_normalise([log_post[i] for i in best])
        for h, lp in zip(final, log_post):
            h.log_posterior = lp
        return final, dormant, serial, len(revived), passes, cut

    def _one_step(self, leaves, m, history):
        """One full pass of step ``m`` (inputs ``history[m - 1]``) from ``leaves`` at step
        ``m - 1``. Touches no state of ``self``. Returns ``(survivors, counts, dropped)``,
        ``dropped`` the revival candidates as ``(score, child)`` in the step's child
        creation order (all children of the step in Algorithm-1 order, whatever test
        drops them; empty unless revival is on). Raises _NoLeaf if no leaf survives and
        LimitExceeded as the limit says."""
        u, degree, z_e, z_v = history[m - 1]
        r_e = noise_matrix(self.edge_noise, len(z_e))
        r_v = noise_matrix(self.vertex_noise, len(z_v))
        predictive = self.likelihood == "predictive"
        if predictive:
            # BEYOND: one prior per kind and step, shared by every hypothesis.
            edge_prior = self._new_element_prior(self.edge_prior, [h[2] for h in history[:m]], r_e)
            vertex_prior = self._new_element_prior(
                self.vertex_prior,
                [self.initial_vertex_measurement] + [h[3] for h in history[:m]],
                r_v,
            )
        revival = self.revival is not None

        counts = {
            "created": 0,
            "pruned_degree": 0,
            "pruned_gate": 0,
            "pruned_planarity": 0,
            "pruned_posterior": 0,
            "pruned_mass": 0,
            "pruned_limit": 0,
            "leaves": 0,
        }
        survivors = []
        survivor_index = []  # creation index of each survivor
        gated = []  # (creation index, child): gate failures that would pass planarity

        # Work only on copies (children); `leaves` is untouched.
        for parent in leaves:
            for child, old_edge, old_vertex, log_prob in self._expand(parent, u, degree):
                child.parent_log_likelihood = parent.log_likelihood
                index = counts["created"]
                counts["created"] += 1
                d2s = []  # d^2 of the revisited edge and vertex (MODEL §4.2, §5)
                increments = []  # log-likelihood increments, edge first, then vertex

                # Edge statistics (MODEL §5): new edge starts at (z_e, 1).
                if old_edge is None:
                    if predictive:
                        increments.append(gaussian_logpdf(z_e, *edge_prior))
                    child.edge_means.append(z_e.copy())
                    child.edge_counts.append(1)
                else:
                    mu = child.edge_means[old_edge]
                    c = child.edge_counts[old_edge]
                    d2 = mahalanobis2(z_e, mu, c, r_e)
                    d2s.append(d2)
                    increments.append(self._revisit_increment(d2, c, r_e))
                    child.edge_means[old_edge] = mu + (z_e - mu) / (c + 1)
                    child.edge_counts[old_edge] = c + 1

                # Vertex statistics (MODEL §5): new vertex starts at (z_v, 1).
                if old_vertex is None:
                    if predictive:
                        increments.append(gaussian_logpdf(z_v, *vertex_prior))
                    child.vertex_means.append(z_v.copy())
                    child.vertex_counts.append(1)
                else:
                    mu = child.vertex_means[old_vertex]
                    c = child.vertex_counts[old_vertex]
                    d2 = mahalanobis2(z_v, mu, c, r_v)
                    d2s.append(d2)
                    increments.append(self._revisit_increment(d2, c, r_v))
                    child.vertex_means[old_vertex] = mu + (z_v - mu) / (c + 1)
                    child.vertex_counts[old_vertex] = c + 1

                # docs/model.md 8.10, 8.11: odometry, then junction shape.
                geometry_d2s = []
                if self.geometric:
                    more, geometry_d2s = self._geometry_terms(parent, child, old_vertex, m, history)
                    increments += more

                # Eq. 4-5, MODEL §5: child = parent + the increments (edge, then vertex;
                # the paper's new elements add nothing), then + log P(departure) (BEYOND),
                # one addition each, left to right.
                for inc in increments:
                    child.log_likelihood += inc
                if log_prob is not None:
                    child.log_likelihood += log_prob

                # Test 1, degree (MODEL §4.1).
                if self.degree_test and len(child.slots[child.vertex]) != degree:
                    counts["pruned_degree"] += 1
                    continue
                # Test 2, gate (MODEL §4.2): strictly greater is pruned. With outliers
                # (docs/model.md 8.12) every revisited term, the odometry's and the
                # junction's too, is gated by the outliers' component, at gate * s^2.
                if self.gate is not None and any(
                    d2 > self.gate * self._gate_scale for d2 in d2s + geometry_d2s
                ):
                    counts["pruned_gate"] += 1
                    # BEYOND: a revival candidate unless planarity would also drop it.
                    if revival and (not self.planarity or self._embeds(child)):
                        gated.append((index, child))
                    continue
                # Test 3, planarity (MODEL §4.3), full check; with it the face test
                # (docs/model.md 8.14), counted as planarity.
                if self.planarity and not self._embeds(child):
                    counts["pruned_planarity"] += 1
                    continue
                survivors.append(child)
                survivor_index.append(index)

        if not survivors:
            raise _NoLeaf("no leaf survives")

        # Test 4, posterior (MODEL §4.4, §5): BIC prior -N log K, log-sum-exp over the
        # children that passed tests 1-3. This normaliser also scores every revival
        # candidate of the step (BEYOND).
        unnormalised = [h.log_likelihood + self.log_prior(h, m) for h in survivors]
        if all(v == -math.inf for v in unnormalised):
            # MODEL 5.6: nothing to normalise (only junction shapes of another degree
            # with the degree test and the gate off give every child -inf).
            raise _NoLeaf("every hypothesis has zero likelihood")
        lse = _log_sum_exp(unnormalised)
        log_post = [v - lse for v in unnormalised]
        dropped = [(index, h.log_likelihood + self.log_prior(h, m) - lse, h) for index, h in gated]
        first_log_post = list(log_post)  # the scores of survivors cut later
        if self.posterior_threshold > 0:
            log_tau = math.log(self.posterior_threshold)
            kept, kept_index, kept_log_post = [], [], []
            for h, index, lp in zip(survivors, survivor_index, log_post):
                if lp < log_tau:
                    counts["pruned_posterior"] += 1
                    dropped.append((index, lp, h))
                else:
                    kept.append(h)
                    kept_index.append(index)
                    kept_log_post.append(lp)
            if not kept:
                raise _NoLeaf("posterior test removed every leaf")
            survivors, survivor_index, first_log_post = kept, kept_index, kept_log_post
            log_post = _log_normalise(kept_log_post)
        # Bounded-mass pruning (MODEL "prune_mass"): drop the least probable leaves, ties
        # the later in Algorithm-1 order first, while the mass dropped stays <= epsilon;
        # the dropped are revival candidates scored with the first normaliser.
        if self.prune_mass > 0:
            order = sorted(range(len(survivors)), key=lambda i: (log_post[i], -i))
            mass, drop = 0.0, set()
            for i in order:
                if mass + math.exp(log_post[i]) > self.prune_mass:
                    break
                mass += math.exp(log_post[i])
                drop.add(i)
            if drop:
                counts["pruned_mass"] = len(drop)
                for i in sorted(drop):
                    dropped.append((survivor_index[i], first_log_post[i], survivors[i]))
                keep = [i for i in range(len(survivors)) if i not in drop]
                survivors = [survivors[i] for i in keep]
                survivor_index = [survivor_index[i] for i in keep]
                first_log_post = [first_log_post[i] for i in keep]
                log_post = _log_normalise([log_post[i] for i in keep])
        # Limit (beyond MODEL.md, the engine's max_hypotheses): keep the most probable,
        # ties in Algorithm-1 order, in Algorithm-1 order; renormalise. The cut children
        # are revival candidates, scored with the first normaliser.
        if self.max_hypotheses is not None and len(survivors) > self.max_hypotheses:
            if self.on_limit == "raise":
                raise LimitExceeded(f"step {m} exceeds max_hypotheses")
            ranked = sorted(range(len(survivors)), key=lambda i: -log_post[i])
            best = sorted(ranked[: self.max_hypotheses])
            counts["pruned_limit"] = len(survivors) - len(best)
            chosen = set(best)
            for i in range(len(survivors)):
                if i not in chosen:
                    dropped.append((survivor_index[i], first_log_post[i], survivors[i]))
            survivors = [survivors[i] for i in best]
            log_post = _log_normalise([log_post[i] for i in best])
        for h, lp in zip(survivors, log_post):
            h.log_posterior = lp

        counts["leaves"] = len(survivors)
        # Revival candidates in the step's child creation order (creation indices are
        # unique: each child is dropped by one test at most).
        dropped.sort(key=lambda entry: entry[0])
        if not revival:
            dropped = []
        return survivors, counts, [(score, h) for _, score, h in dropped]

    # --- Odometry and junction shape (docs/model.md 8.10, 8.11) -------------------------

    def _init_geometry(
        self,
        options,
        initial_degree,
        initial_odometry,
        initial_distance,
        initial_junction_angles,
    ):
        """Take the checked geometry options and check the start's inputs; give the root
        its last visit (step 0), junction angles and heading state."""
        odometry_drift, layout_radius, junction_sd, self.heading = options
        self.odometry_drift = odometry_drift
        self.layout_radius = layout_radius
        self.junction_sd = junction_sd
        self.geometric = odometry_drift is not None or junction_sd is not None
        self.initial_geometry = geometry_record(
            None, initial_degree, initial_odometry, initial_distance, initial_junction_angles
        )
        self._require_geometry(self.initial_geometry, "the start")
        root = self.leaves[0]
        if odometry_drift is not None:
            root.last_visit = [0]
        if junction_sd is not None:
            root.junction_means = [self.initial_geometry.gaps.copy()]
        if self.heading:
            # 8.13: the start need not face away from a corridor: slot 0's direction is
            # unknown (P = inf) until the root's first revisit.
            root.heading = [(wrap(self.initial_geometry.heading + math.pi), math.inf)]

    def _require_geometry(self, record, when):
        if self.odometry_drift is not None and record.position is None:
            raise ValueError(f"odometry_drift needs the odometry and distance of {when}")
        if self.junction_sd is not None and record.gaps is None:
            raise ValueError(f"junction_sd needs the junction angles of {when}")

    def _step_geometry(self, degree, odometry, distance, junction_angles):
        """The geometry record of step k + 1 (checked; nothing changes on error)."""
        if not self.history:
            previous = self.initial_geometry
        else:  # an entry set by hand (a plain tuple) has no geometry
            previous = getattr(self.history[-1], "geometry", None) or GeometryRecord()
        record = geometry_record(previous, degree, odometry, distance, junction_angles)
        self._require_geometry(record, f"step {self.k + 1}")
        return record

    def _geometry_at(self, history, j):
        """The geometry record of time j (0: the start)."""
        return self.initial_geometry if j == 0 else history[j - 1].geometry

    def _geometry_terms(self, parent, child, old_vertex, m, history):
        """docs/model.md 8.10, 8.11, 8.13 for one child of step m: its increments
        (odometry, junction shape, then heading) and the d^2 of what it revisits (for the
        gate). Updates the child's last visits, junction means and heading states."""
        now = self._geometry_at(history, m)
        predictive = self.likelihood == "predictive"
        increments, d2s = [], []
        if self.odometry_drift is not None:
            if old_vertex is None:
                if predictive:
                    increments.append(new_place_log_density(self._geometry_at(history, m - 1), now))
                if self.layout_radius is not None:
                    total = 0.0
                    for x in range(parent.num_vertices):
                        then = self._geometry_at(history, parent.last_visit[x])
                        total += layout_term(
                            then, now, self.odometry_drift, self.layout_radius, self._outliers
                        )
                    increments.append(total)
                child.last_visit.append(m)
            else:
                then = self._geometry_at(history, parent.last_visit[old_vertex])
                residual, cov = odometry_residual(then, now, self.odometry_drift)
                d2 = float(residual @ np.linalg.solve(cov, residual))
                d2s.append(d2)
                increments.append(
                    self._fit(d2, 2) - (0.5 * log_det_2pi(cov) if predictive else 0.0)
                )
                child.last_visit[old_vertex] = m
        if self.junction_sd is not None:
            gaps = now.gaps
            if old_vertex is None:
                if predictive:
                    increments.append(junction_new_log_density(len(gaps)))
                child.junction_means.append(gaps.copy())
            else:
                mu = parent.junction_means[old_vertex]
                count = parent.vertex_counts[old_vertex]
                if len(mu) != len(gaps):  # only without the degree test: cannot be this place
                    d2s.append(math.inf)
                    increments.append(-math.inf)
                else:
                    rotated = rotate_junction(gaps, child.arrival_edge)
                    d2 = junction_d2(rotated, mu, count, self.junction_sd)
                    d2s.append(d2)
                    inc = self._fit(d2, len(gaps) - 1)
                    if predictive:
                        inc -= 0.5 * junction_log_det(len(gaps), count, self.junction_sd)
                    increments.append(inc)
                    child.junction_means[old_vertex] = mu + (rotated - mu) / (count + 1)
        if self.heading:
            more, d2 = self._heading_term(parent, child, old_vertex, now, history)
            increments += more
            d2s += d2
        return increments, d2s

    def _heading_term(self, parent, child, old_vertex, now, history):
        """docs/model.md 8.13 for one child: ``([increment], [d2])`` (empty lists for what
        it does not add) and the child's heading state updated."""
        predictive = self.likelihood == "predictive"
        if old_vertex is None:  # discovered by its slot 0: its direction is theta + pi
            child.heading.append((wrap(now.heading + math.pi), 0.0))
            return ([-math.log(2.0 * math.pi)] if predictive else []), []
        if len(parent.slots[old_vertex]) != len(now.gaps):  # as the junction term: not it
            return [-math.inf], [math.inf]
        slot = child.arrival_edge
        phi = slot_zero_direction(now.heading, now.gaps, slot)
        variance = heading_measurement_variance(slot, self.junction_sd)
        mean, var = parent.heading[old_vertex]
        if var == math.inf:  # the root's first revisit: nothing to compare
            child.heading[old_vertex] = (wrap(phi), variance)
            return [-math.log(2.0 * math.pi) if predictive else 0.0], [0.0]
        then = self._geometry_at(history, parent.last_visit[old_vertex])
        drift = self.odometry_drift[1] ** 2 * (now.distance - then.distance)
        d2, s, child.heading[old_vertex] = heading_filter((mean, var), phi, variance, drift)
        inc = self._fit(d2, 1)
        if predictive:
            inc -= 0.5 * math.log(2.0 * math.pi * s)
        return [inc], [d2]
