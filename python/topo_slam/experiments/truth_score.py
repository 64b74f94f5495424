"""The score of the true hypothesis, computed from the world and the walk alone.

A run that ends with a wrong map fails either by a *search error* (the truth was pruned,
yet the model scores it above the best map found) or by a *model error* (a map found
scores at least as high as the truth). Telling them apart needs the truth's score even
after the tracker dropped it: :func:`truth_score` follows the path actually driven and
adds up the model's terms (``docs/model.md`` sections 5, 8.2, 8.3, 8.7, 8.10, 8.11 and
8.13) for the one hypothesis that is true (section 7.4), without any tracker.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from topo_slam.options import DEFAULTS
from topo_slam.revisits import (
    heading_revisit,
    junction_d2,
    odometry_d2,
    odometry_residual,
    rotate_junction,
    slot_zero_direction,
    step_moments,
    wrap_angle,
)
from topo_slam.simulation.odometry import junction_angles_by_time
from topo_slam.simulation.walk import Walk
from topo_slam.simulation.world import World

__all__ = ["leaves_above", "truth_score"]


def _matrix(noise: Any, dim: int) -> np.ndarray:
    a = np.asarray(noise, dtype=np.float64)
    if a.ndim == 0:
        return float(a) * np.eye(dim)
    if a.ndim == 1:
        return np.diag(a)
    return a


def _log_pdf(z: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> float:
    r = z - mean
    logdet = np.linalg.slogdet(2.0 * math.pi * cov)[1]
    return -0.5 * float(r @ np.linalg.solve(cov, r)) - 0.5 * logdet


class _Kind:
    """The statistics of one kind of element (edges or vertices) along the true path."""

    def __init__(self, noise: np.ndarray, prior: Any, predictive: bool):
        self.noise, self.predictive = noise, predictive
        self.prior = None
        if prior is not None:
            self.prior = (np.asarray(prior[0], float), _matrix(prior[1], noise.shape[0]))
        self.mean: dict[int, np.ndarray] = {}
        self.count: dict[int, int] = {}
        self.seen: list[np.ndarray] = []  # every measurement so far, for a fitted prior

    def observe(self, element: int, z: np.ndarray) -> float:
        """Add ``z`` of ``element``; its log-likelihood increment."""
        self.seen.append(z)
        if element in self.count:
            m, mu = self.count[element], self.mean[element]
            cov = (1.0 + 1.0 / m) * self.noise
            r = z - mu
            d2 = float(r @ np.linalg.solve(cov, r))
            inc = -0.5 * d2
            if self.predictive:
                inc -= 0.5 * np.linalg.slogdet(2.0 * math.pi * cov)[1]
            self.mean[element] = mu + (z - mu) / (m + 1)
            self.count[element] = m + 1
            return inc
        self.mean[element], self.count[element] = z.copy(), 1
        if not self.predictive:
            return 0.0
        if self.prior is not None:
            return _log_pdf(z, *self.prior)
        pooled = np.array(self.seen)
        mu0 = pooled.mean(axis=0)
        dev = pooled - mu0
        return _log_pdf(z, mu0, dev.T @ dev / len(pooled) + self.noise)


class _Geometry:
    """The odometry (``docs/model.md`` 8.10), junction-shape (8.11) and heading (8.13) terms
    along the true path, per world vertex: its last visit, the world slot it was found by,
    its mean angles in that slot's frame, its slot 0's heading state."""

    def __init__(self, walk: Walk, opt: Mapping[str, Any], predictive: bool):
        self.walk, self.predictive = walk, predictive
        v0, a0 = int(walk.true_vertices[0]), int(walk.true_slots[0])
        self.drift = opt["odometry_drift"]
        self.radius = opt["layout_radius"]
        if self.drift is not None:
            if walk.odometry is None:
                raise ValueError("odometry_drift needs the walk's odometry and distance")
            self.odometry = np.asarray(walk.odometry, float)
            self.distance = np.asarray(walk.distance, float)
            self.moments = step_moments(self.odometry, self.distance)
            self.last = {v0: 0}
        self.sd = opt["junction_sd"]
        if self.sd is not None:
            if walk.junction_angles is None:
                raise ValueError("junction_sd needs the walk's junction angles")
            self.angles = junction_angles_by_time(walk)
            self.first = {v0: a0}
            self.mean = {v0: np.asarray(self.angles[0], float)}
        self.heading = None
        if opt["heading"]:
            turns = self.drift is not None and self.drift[1] ** 2 >= sys.float_info.min
            if not turns or self.sd is None:
                raise ValueError(
                    "heading needs odometry_drift with a heading drift > 0 and junction_sd"
                )
            self.heading = {v0: (wrap_angle(float(self.odometry[0, 2]) + math.pi), math.inf)}

    def _revisit(self, x: int, k: int):
        """``(d2, log N(r; 0, Sigma))`` of a revisit of ``x`` at time ``k``."""
        r, di, t = odometry_residual(self.odometry, self.distance, self.moments, self.last[x], k)
        cov = self.drift[0] ** 2 * di + self.drift[1] ** 2 * t
        d2 = odometry_d2((r, di, t), self.drift)
        return d2, -0.5 * d2 - 0.5 * np.linalg.slogdet(2.0 * math.pi * cov)[1], r, cov

    def observe(self, k: int, w: int, slot: int, count: int, visited: list[int]) -> float:
        """The terms of arriving at world vertex ``w`` by world ``slot`` at time ``k``,
        ``count`` earlier measurements of ``w`` (0: a new place), ``visited`` the places
        known (``w`` last if new)."""
        out = 0.0
        # The heading's term is added after the junction's; it reads the last visit first.
        heading = 0.0 if self.heading is None else self._heading(self.heading, k, w, slot, count)
        if self.drift is not None:
            if count:
                d2, log_density, _, _ = self._revisit(w, k)
                out += log_density if self.predictive else -0.5 * d2
            else:
                if self.predictive:
                    length = float(self.distance[k] - self.distance[k - 1])
                    out += -math.log(math.pi * length**2)
                if self.radius is not None:
                    rho2 = self.radius**2
                    for x in visited[:-1]:
                        _, _, r, cov = self._revisit(x, k)
                        s = cov + rho2 * np.eye(2)
                        q = float(r @ np.linalg.solve(s, r))
                        out += math.log1p(-rho2 / math.sqrt(np.linalg.det(s)) * math.exp(-0.5 * q))
            self.last[w] = k
        if self.sd is not None:
            angles = np.asarray(self.angles[k], float)
            deg = len(angles)
            if count:
                rotated = rotate_junction(angles, (slot - self.first[w]) % deg)
                d2 = junction_d2(rotated, self.mean[w], count, self.sd)
                out += -0.5 * d2
                if self.predictive:
                    var = (1.0 + 1.0 / count) * self.sd**2
                    out -= 0.5 * ((deg - 1) * math.log(2.0 * math.pi * var) + math.log(deg))
                self.mean[w] = self.mean[w] + (rotated - self.mean[w]) / (count + 1)
            else:
                self.first[w], self.mean[w] = slot, angles
                if self.predictive:
                    out += math.lgamma(deg) - (deg - 1) * math.log(2.0 * math.pi)
        return out + heading

    def _heading(self, states: dict, k: int, w: int, slot: int, count: int) -> float:
        """8.13's term of arriving at ``w`` by world ``slot`` at time ``k``; ``states`` per
        world vertex its slot 0's ``(direction, variance)``."""
        theta = float(self.odometry[k, 2])
        uniform = -math.log(2.0 * math.pi) if self.predictive else 0.0
        if not count:  # found by the slot arrived by: its slot 0
            states[w] = (wrap_angle(theta + math.pi), 0.0)
            return uniform
        angles = self.angles[k]
        phi, v = slot_zero_direction(theta, angles, (slot - self.first[w]) % len(angles), self.sd)
        drift = self.drift[1] ** 2 * float(self.distance[k] - self.distance[self.last[w]])
        d2, s, states[w] = heading_revisit(states[w], phi, v, drift)
        if not math.isfinite(s):  # the start's first revisit: nothing to compare
            return uniform
        return -0.5 * d2 - (0.5 * math.log(2.0 * math.pi * s) if self.predictive else 0.0)


def _slip_log_prob(p: float, degree: int, slip: int) -> float:
    if p == 0.0 or degree == 1:
        return 0.0
    if slip == 0:
        return math.log(1.0 - p)
    return math.log(p) if degree == 2 else math.log(p / 2.0)


def truth_score(
    world: World,
    walk: Walk,
    options: Mapping[str, Any],
    *,
    edge_noise: Any,
    vertex_noise: Any,
    steps: int | None = None,
) -> tuple[float, float]:
    """``(log_likelihood, log_prior)`` of the true hypothesis after ``steps`` steps of
    ``walk`` (default: all) under the tracker ``options`` (``TopoSlam`` keywords; missing
    ones take their defaults): what the tracker's leaf for the truth would report as
    ``log_likelihood`` and ``log_prior``, whether or not the tracker kept it."""
    opt = dict(DEFAULTS)
    opt.update(options)
    n = len(walk) if steps is None else int(steps)
    if not 0 <= n <= len(walk):
        raise ValueError(f"steps must be in 0..{len(walk)}, got {steps}")
    if opt["outlier_rate"] > 0:
        raise ValueError("truth_score does not follow the outlier mixture: give outlier_rate=0")
    predictive = opt["likelihood"] == "predictive"
    z0 = np.asarray(walk.initial_vertex_measurement, float)
    edges = _Kind(
        _matrix(edge_noise, walk.edge_measurements.shape[1]), opt["edge_prior"], predictive
    )
    vertices = _Kind(_matrix(vertex_noise, z0.shape[0]), opt["vertex_prior"], predictive)
    v0 = int(walk.true_vertices[0])
    vertices.mean[v0], vertices.count[v0] = z0.copy(), 1
    vertices.seen.append(z0)
    explored: set[tuple[int, int]] = set()  # world slots the truth's map has explored
    visited = [v0]
    log_lik = arrival = 0.0
    slips = np.zeros(len(walk), np.int64) if walk.slips is None else walk.slips
    geometry = _Geometry(walk, opt, predictive)
    for i in range(n):
        v, a = int(walk.true_vertices[i]), int(walk.true_slots[i])
        w = int(walk.true_vertices[i + 1])
        deg = world.degree(v)
        beta = (a + int(walk.us[i]) + int(slips[i])) % deg
        if (v, beta) not in explored and opt["prior"] == "arrival":
            arrival += _arrival_term(
                world, opt, visited, explored, v, beta, int(walk.degrees[i]), w
            )
        twin_vertex, twin_slot = world.rotation[v][beta]
        explored.add((v, beta))
        explored.add((int(twin_vertex), int(twin_slot)))
        if w not in vertices.count:
            visited.append(w)
        z_e = np.asarray(walk.edge_measurements[i], float)
        log_lik += edges.observe(world.edge_id(v, beta), z_e)
        count = vertices.count.get(w, 0)
        log_lik += vertices.observe(w, np.asarray(walk.vertex_measurements[i], float))
        log_lik += geometry.observe(i + 1, w, int(walk.true_slots[i + 1]), count, visited)
        if opt["p_slip"] > 0.0:
            log_lik += _slip_log_prob(opt["p_slip"], deg, int(slips[i]))
    if opt["prior"] == "bic":
        return log_lik, -len(visited) * math.log(n) if n > 0 else 0.0
    return log_lik, arrival


def _arrival_term(world, opt, visited, explored, v, beta, degree, w) -> float:
    """log P(decision) of the truth leaving ``v`` by its unexplored world slot ``beta``
    (``docs/model.md`` section 8.7), its map being the ``visited`` places and the
    ``explored`` world slots."""
    compatible = 0
    for x in visited:
        if x == v and not opt["allow_self_loops"]:
            continue
        if opt["degree_test"] and world.degree(x) != degree:
            continue
        compatible += sum(
            1 for s in range(world.degree(x)) if (x, s) not in explored and (x, s) != (v, beta)
        )
    new = w not in visited
    if compatible == 0:
        return 0.0 if new else -math.inf
    n_vertices = len(visited)
    n_edges = len(explored) // 2
    place = opt["new_place"]
    if isinstance(place, (int, float)):
        p = float(place)
    else:
        a, b = place
        p = (a + n_vertices - 1) / (a + b + n_edges)
    return math.log(p) if new else math.log(1.0 - p) - math.log(compatible)


def leaves_above(slam, score: float, margin: float = 1e-6) -> int:
    """How many of ``slam``'s leaves score (``log_likelihood + log_prior``) above ``score``
    by more than ``margin``, from their log-posteriors, without building their maps.

    Without slips (``p_slip=0``) a leaf's score is the model's score of its map and state
    whatever else the search kept, so with ``score`` the truth's (:func:`truth_score`), one
    more than this is a lower bound on the truth's rank among all maps the model allows.
    The margin allows for the engine and :func:`truth_score` adding the same terms in
    other orders."""
    best = slam.best()
    shift = best.log_likelihood + best.log_prior - best.log_posterior
    return int(np.count_nonzero(slam.log_posteriors() + shift > score + margin))
