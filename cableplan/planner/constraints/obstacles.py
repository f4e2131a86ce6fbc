"""Obstacle avoidance for every robot, every cable point and points along every segment.

Smooth formulations for the NLP: spheres by squared distance; vertical cylinders and
axis-aligned boxes as a *conservative* soft maximum of the separating half-space distances
(log-sum-exp minus log(m)/beta never exceeds the true maximum, so the NLP constraint implies
the exact one).  The dense check uses exact signed distances.
"""
from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .base import SEGMENT_FRACTIONS, Constraint, segment_samples

__all__ = ["ObstacleConstraint", "signed_distance"]

BETA = 300.0  # 1/m, sharpness of the soft maximum (conservative by at most log(6)/BETA = 6 mm)


def _norm(V):
    """Euclidean norm over the last axis (np.linalg.norm's result, without its overhead)."""
    return np.sqrt(np.einsum("...i,...i->...", V, V))


def signed_distance(ob, X: np.ndarray) -> np.ndarray:
    """Exact signed distance (m, negative inside) of points X (..., 3) to an obstacle."""
    if ob.type == "sphere":
        return _norm(X - np.asarray(ob.center)) - ob.radius
    if ob.type == "cylinder":
        dxy = _norm(X[..., :2] - np.asarray(ob.center)) - ob.radius
        dz = np.maximum(ob.z[0] - X[..., 2], X[..., 2] - ob.z[1])
        out = np.hypot(np.maximum(dxy, 0), np.maximum(dz, 0))
        return np.where((dxy <= 0) & (dz <= 0), np.maximum(dxy, dz), out)
    lo, hi = np.asarray(ob.lo), np.asarray(ob.hi)
    q = np.maximum(lo - X, X - hi)
    inside = q.max(axis=-1)
    return np.where(inside <= 0, inside, _norm(np.maximum(q, 0)))


#: numbers of each obstacle type in ObstacleConstraint.params (the code is generated once per
#: layout of obstacle types, so moving or resizing an obstacle reuses a compiled library)
PARAM_SIZES = {"sphere": 4, "cylinder": 5, "box": 6}


def _numbers(ob) -> list:
    if ob.type == "sphere":
        return [*ob.center, ob.radius]
    if ob.type == "cylinder":
        return [*ob.center, ob.radius, *ob.z]
    return [*ob.lo, *ob.hi]


def _scaled(ob, s: float):
    """The obstacle shrunk (s < 1) about its centre: radii, a cylinder's height, a box's
    half-extents."""
    import dataclasses
    if s == 1.0:
        return ob
    if ob.type == "sphere":
        return dataclasses.replace(ob, radius=s * ob.radius)
    if ob.type == "cylinder":
        zc, zh = 0.5 * (ob.z[0] + ob.z[1]), 0.5 * (ob.z[1] - ob.z[0])
        return dataclasses.replace(ob, radius=s * ob.radius, z=(zc - s * zh, zc + s * zh))
    c, h = 0.5 * (np.asarray(ob.lo) + np.asarray(ob.hi)), 0.5 * (np.asarray(ob.hi) - np.asarray(ob.lo))
    return dataclasses.replace(ob, lo=tuple(c - s * h), hi=tuple(c + s * h))


def _smooth_outside(kind, q, p, clearance):
    """Scalar expression >= 0 implies the point p is outside the obstacle (numbers ``q``, see
    :func:`_numbers`) grown by ``clearance``."""
    if kind == "sphere":
        return ca.sumsqr(p - q[0:3]) - (q[3] + clearance) ** 2
    if kind == "cylinder":
        dxy = ca.sqrt((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + 1e-12)
        terms = [dxy - q[2] - clearance, q[3] - clearance - p[2], p[2] - q[4] - clearance]
    else:
        terms = []
        for i in range(3):
            terms += [q[i] - clearance - p[i], p[i] - q[3 + i] - clearance]
    return _soft_max(ca.vertcat(*terms))


def _soft_max(v):
    """Conservative soft maximum of the half-space distances ``v``: log-sum-exp minus
    log(m)/BETA, never above the true maximum.  Shifted by the largest term: exp never
    overflows (a point 2.4 m out of a box's half-space gave exp(300 * 2.4) = inf, a NaN
    Jacobian and IPOPT's Invalid_Number_Detected on generated problems) nor underflows to
    log(0) deep inside; the shift cancels exactly in the value and in the derivative (the
    softmax weights)."""
    top = ca.mmax(v)
    return top + ca.log(ca.sum1(ca.exp(BETA * (v - top)))) / BETA - np.log(v.numel()) / BETA


class ObstacleConstraint(Constraint):
    family, unit = "collision", "m"
    # m kept free at the collocation instants and segment samples for the dips between them
    # (measured: with 5 mm, 3 of 12 generated and shipped obstacle problems exceeded a
    # clearance between instants by microns and were re-solved on a finer grid, 14-34
    # iterations more; with 8 mm none)
    margin = 8e-3

    @property
    def active(self):
        return bool(self.problem.obstacles)

    def _clearances(self):
        s = self.problem.system
        rob = set(s.robot_points)
        pts = [(q, self.problem.clearance_robot if q in rob else self.problem.clearance_cable)
               for q in range(1, s.n + 1)]
        return pts

    def params(self, scale: float = 1.0):
        """The obstacles' numbers and the clearances (with the margin); ``scale`` < 1 shrinks
        every obstacle about its centre and the clearances with it (the obstacle homotopy
        of the recovery ladder grows them back to 1)."""
        out = [x for ob in self.problem.obstacles for x in _numbers(_scaled(ob, scale))]
        return np.array(out + [scale * self.problem.clearance_robot + self.margin,
                               scale * self.problem.clearance_cable + self.margin], float)

    def structure(self):
        return tuple(ob.type for ob in self.problem.obstacles)

    def bounds(self):
        n = self.problem.system.n
        k = len(self.problem.obstacles) * (n + len(SEGMENT_FRACTIONS) * (n - 1))
        return [0.0] * k, [np.inf] * k

    def rows(self, J, p=None):
        s = self.problem.system
        p = ca.DM(self.params()) if p is None else p
        cl_robot, cl_cable = p[p.numel() - 2], p[p.numel() - 1]
        rob = set(s.robot_points)
        ex = []
        P = {q: J["P"][q].c[0] for q in range(1, s.n + 1)}
        off = 0
        for ob in self.problem.obstacles:
            k = PARAM_SIZES[ob.type]
            q_ob = p[off:off + k]
            off += k
            for q in range(1, s.n + 1):
                ex.append(_smooth_outside(ob.type, q_ob, P[q], cl_robot if q in rob else cl_cable))
            for f in SEGMENT_FRACTIONS:
                for q in range(1, s.n):
                    x = (1 - f) * P[q] + f * P[q + 1]
                    ex.append(_smooth_outside(ob.type, q_ob, x, cl_cable))
        lb, ub = self.bounds()
        assert len(lb) == len(ex)
        return ex, lb, ub

    def worst(self, S):
        best = (0.0, self.family)
        P = S["p"]
        pts = np.concatenate([P, segment_samples(P)], axis=-2)  # the points, then along
        cl = self._cl_all  # the segments (each with its clearance)
        for k, ob in enumerate(self.problem.obstacles):
            v = max(0.0, float((cl - signed_distance(ob, pts)).max()))
            if v > best[0]:
                best = (v, f"obstacles[{k}] ({ob.type}; penetration {v:.3g} m incl. clearance)")
        return best

    @functools.cached_property
    def _cl_all(self) -> np.ndarray:
        """The clearance of each point :meth:`worst` checks: the cable points' (a robot's
        point its own), then the cable's along every segment (``segment_samples``' order)."""
        n = self.problem.system.n
        along = (n - 1) * len(SEGMENT_FRACTIONS)
        return np.array([c for _, c in self._clearances()]
                        + [self.problem.clearance_cable] * along)

    def violation(self, S):
        return self.worst(S)[0]
