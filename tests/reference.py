"""Pure-Python reference implementation of the multi-hypothesis topological SLAM model.

Written only from ``/work/shared/MODEL.md`` (sections 1-6) and the paper (Tully, Kantor,
Choset, Werner 2009: Algorithm 1, Eq. 4-5, section V). It is deliberately small, plain and
slow: every hypothesis holds a full, independent copy of its map in Python lists, and the
expansion follows Algorithm 1 literally. The fast engine is checked against it.

Section references "MODEL §n" point to MODEL.md.
"""

import math

import numpy as np


class TrackingLost(RuntimeError):
    """No leaf survives a step; the Reference is left exactly as before the step."""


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


def as_vector(z):
    """A measurement (float or 1-D sequence) as a 1-D float array."""
    return np.atleast_1d(np.asarray(z, dtype=float)).astype(float).copy()


def mahalanobis2(z, mu, count, noise):
    """MODEL §4.2 / Eq. 5: d^2 = (z - mu)^T C^-1 (z - mu), with C = (1 + 1/M) R."""
    r = z - mu
    c = (1.0 + 1.0 / count) * noise
    return float(r @ np.linalg.solve(c, r))


def is_planar(slots):
    """MODEL §4.3, the FULL check of an explored rotation system.

    ``slots[x][s]`` is None (unexplored, a pendant stub that only keeps its place in the
    cyclic order) or the twin ``(w, t)``. Faces are the orbits of
    ``phi(x, s) = (w, succ_w(t))`` over explored half-edges, where ``(w, t)`` is the twin
    of ``(x, s)`` and ``succ_w(t)`` is the next explored slot after ``t`` in increasing
    cyclic order at ``w`` (``t`` itself if it is the only one). The map is connected, so it
    is planar iff ``V - E + F == 2``, V counting vertices with at least one explored slot.
    """
    half_edges = []
    for x in range(len(slots)):
        for s in range(len(slots[x])):
            if slots[x][s] is not None:
                half_edges.append((x, s))
    if not half_edges:
        return True

    def succ(w, t):
        d = len(slots[w])
        for i in range(1, d + 1):
            c = (t + i) % d
            if slots[w][c] is not None:
                return c
        raise AssertionError("unreachable: slot t itself is explored")

    def phi(x, s):
        w, t = slots[x][s]
        return (w, succ(w, t))

    seen = set()
    faces = 0
    for h in half_edges:
        if h in seen:
            continue
        faces += 1
        cur = h
        while cur not in seen:
            seen.add(cur)
            cur = phi(*cur)

    vertices = 0
    for x in range(len(slots)):
        if any(slot is not None for slot in slots[x]):
            vertices += 1
    edges = len(half_edges) // 2
    return vertices - edges + faces == 2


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
        return RefHypothesis(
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
        )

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


def _log_normalise(values):
    """Log-sum-exp normalisation: subtract the max, exponentiate, sum, take the log."""
    m = max(values)
    total = 0.0
    for v in values:
        total += math.exp(v - m)
    lse = m + math.log(total)
    return [v - lse for v in values]


class Reference:
    """The hypothesis tree's leaves, expanded and pruned one step at a time."""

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
        max_hypotheses=None,
        on_limit="keep_best",
    ):
        self.max_hypotheses = max_hypotheses
        self.on_limit = on_limit
        self.edge_noise = edge_noise
        self.vertex_noise = vertex_noise
        self.gate = gate
        self.posterior_threshold = posterior_threshold
        self.degree_test = degree_test
        self.allow_self_loops = allow_self_loops
        self.planarity = planarity
        self.k = 0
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

    def sorted_leaves(self):
        """MODEL §6: most probable first; ties keep Algorithm-1 order (stable sort)."""
        return sorted(self.leaves, key=lambda h: -h.log_posterior)

    # --- Algorithm 1 (MODEL §3) ----------------------------------------------------

    def _expand(self, parent, u, degree):
        """Yield (child, revisited_edge, revisited_vertex) for one leaf, in Algorithm-1
        order. revisited_edge is an edge index or None (new edge); revisited_vertex is a
        vertex or None (new vertex). The child's graph and state are set; its statistics
        are not yet updated."""
        v = parent.vertex
        beta = (parent.arrival_edge + u) % len(parent.slots[v])
        twin = parent.slots[v][beta]

        if twin is not None:
            # Explored departure slot: one child, moved to the twin slot.
            child = parent.copy()
            child.vertex, child.arrival_edge = twin
            yield child, parent.edge_of_slot(v, beta), twin[0]
            return

        n = parent.num_vertices

        # (1) New vertex N with `degree` slots, slot 0 twinned with (v, beta).
        child = parent.copy()
        child.slots.append([None] * degree)
        child.slots[n][0] = (v, beta)
        child.slots[v][beta] = (n, 0)
        child.edges.append((v, beta, n, 0))
        child.vertex, child.arrival_edge = n, 0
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
                yield child, None, x

    # --- One step ----------------------------------------------------------------

    def step(self, u, degree, edge_measurement, vertex_measurement):
        big_k = self.k + 1
        z_e = as_vector(edge_measurement)
        z_v = as_vector(vertex_measurement)
        r_e = noise_matrix(self.edge_noise, len(z_e))
        r_v = noise_matrix(self.vertex_noise, len(z_v))

        counts = {
            "created": 0,
            "pruned_degree": 0,
            "pruned_gate": 0,
            "pruned_planarity": 0,
            "pruned_posterior": 0,
            "pruned_limit": 0,
            "leaves": 0,
        }
        survivors = []

        # Work only on copies (children); self.leaves is untouched until the end.
        for parent in self.leaves:
            for child, old_edge, old_vertex in self._expand(parent, u, degree):
                counts["created"] += 1
                d2s = []  # d^2 of the revisited elements (MODEL §4.2, §5)

                # Edge statistics (MODEL §5): new edge starts at (z_e, 1).
                if old_edge is None:
                    child.edge_means.append(z_e.copy())
                    child.edge_counts.append(1)
                else:
                    mu = child.edge_means[old_edge]
                    m = child.edge_counts[old_edge]
                    d2s.append(mahalanobis2(z_e, mu, m, r_e))
                    child.edge_means[old_edge] = mu + (z_e - mu) / (m + 1)
                    child.edge_counts[old_edge] = m + 1

                # Vertex statistics (MODEL §5): new vertex starts at (z_v, 1).
                if old_vertex is None:
                    child.vertex_means.append(z_v.copy())
                    child.vertex_counts.append(1)
                else:
                    mu = child.vertex_means[old_vertex]
                    m = child.vertex_counts[old_vertex]
                    d2s.append(mahalanobis2(z_v, mu, m, r_v))
                    child.vertex_means[old_vertex] = mu + (z_v - mu) / (m + 1)
                    child.vertex_counts[old_vertex] = m + 1

                # Eq. 4-5, MODEL §5: child = parent + sum of -d^2/2 (new elements add 0).
                for d2 in d2s:
                    child.log_likelihood += -0.5 * d2

                # Test 1, degree (MODEL §4.1).
                if self.degree_test and len(child.slots[child.vertex]) != degree:
                    counts["pruned_degree"] += 1
                    continue
                # Test 2, gate (MODEL §4.2): strictly greater is pruned.
                if self.gate is not None and any(d2 > self.gate for d2 in d2s):
                    counts["pruned_gate"] += 1
                    continue
                # Test 3, planarity (MODEL §4.3), full check.
                if self.planarity and not is_planar(child.slots):
                    counts["pruned_planarity"] += 1
                    continue
                survivors.append(child)

        if not survivors:
            raise TrackingLost(f"tracking lost at step {big_k}: no leaf survives")

        # Test 4, posterior (MODEL §4.4, §5): BIC prior -N log K, log-sum-exp.
        unnormalised = [h.log_likelihood - h.num_vertices * math.log(big_k) for h in survivors]
        log_post = _log_normalise(unnormalised)
        if self.posterior_threshold > 0:
            log_tau = math.log(self.posterior_threshold)
            kept = []
            kept_log_post = []
            for h, lp in zip(survivors, log_post):
                if lp < log_tau:
                    counts["pruned_posterior"] += 1
                else:
                    kept.append(h)
                    kept_log_post.append(lp)
            if not kept:
                raise TrackingLost(
                    f"tracking lost at step {big_k}: posterior test removed every leaf"
                )
            survivors = kept
            log_post = _log_normalise(kept_log_post)
        # Limit (beyond MODEL.md, the engine's max_hypotheses): keep the most probable,
        # ties in Algorithm-1 order, in Algorithm-1 order; renormalise.
        if self.max_hypotheses is not None and len(survivors) > self.max_hypotheses:
            if self.on_limit == "raise":
                raise LimitExceeded(f"step {big_k} exceeds max_hypotheses")
            ranked = sorted(range(len(survivors)), key=lambda i: -log_post[i])
            best = sorted(ranked[: self.max_hypotheses])
            counts["pruned_limit"] = len(survivors) - len(best)
            survivors = [survivors[i] for i in best]
            log_post = _log_normalise([log_post[i] for i in best])
        for h, lp in zip(survivors, log_post):
            h.log_posterior = lp

        counts["leaves"] = len(survivors)
        # Commit.
        self.leaves = survivors
        self.k = big_k
        return counts
