"""Analytic flat-output curves with exact derivatives, as references for the simulator.

The paper's simulations prescribe the outputs by formulas: (a1) the output on a circle,
(b) a quintic polynomial move.  A *path* here is a callable ``path(t, K) -> (K+1, N, 3)``
returning the position of one output point and its first K time derivatives at the instants
``t`` (s), in m, m/s, ...  :class:`OutputReference` pushes such paths through the exact flatness
map and follows the simulator's reference protocol (``system, flatmap, duration,
output_derivs(t), sample(t)``).  :class:`StartAtRest` makes the first instant a rest state,
for the paper's "initialized on the circle at zero speed".
"""
from __future__ import annotations

import math

import numpy as np

from ..plan import constant_yaw_derivs

__all__ = ["circle_path", "quintic_path", "blend_path", "OutputReference", "StartAtRest"]

_PLANES = {"z": (0, 1), "x": (1, 2), "y": (2, 0)}


def circle_path(center, radius: float, frequency: float, phase: float = 0.0, axis: str = "z"):
    """p(t) = c + r (cos(wt + phase) e_i + sin(wt + phase) e_j), w = 2 pi frequency.

    Parameters
    ----------
    center : (3,) m.  radius : m.  frequency : Hz.  phase : rad.
    axis : normal of the circle's plane (``z``: the circle lies in x-y).
    Defined for every t (no start or end): the paper's a1 output.
    """
    c = np.asarray(center, float)
    w = 2.0 * math.pi * float(frequency)
    i, j = _PLANES[axis]

    def path(t, K):
        t = np.atleast_1d(np.asarray(t, float))
        out = np.zeros((K + 1, t.size, 3))
        for k in range(K + 1):
            a = w * t + phase + k * math.pi / 2
            out[k, :, i] = radius * w ** k * np.cos(a)
            out[k, :, j] = radius * w ** k * np.sin(a)
        out[0] += c
        return out

    return path


def blend_path(start, displacement, duration: float, blend):
    """Rest-to-rest move p(t) = p0 + d s(t / T) for a polynomial blend s, s(0) = 0, s(1) = 1.

    At rest at ``start`` (3,) m before t = 0 and at ``start + displacement`` after T s.
    ``blend`` is a :class:`numpy.polynomial.Polynomial` in u = t / T.
    """
    p0 = np.asarray(start, float)
    d = np.asarray(displacement, float)
    T = float(duration)

    def path(t, K):
        t = np.atleast_1d(np.asarray(t, float))
        u = np.clip(t / T, 0.0, 1.0)
        inside = (t > 0) & (t < T)
        out = np.zeros((K + 1, t.size, 3))
        q = blend
        for k in range(K + 1):
            s = q(u) * T ** (-k)
            if k:
                s = s * inside
            out[k] = s[:, None] * d[None, :]
            q = q.deriv()
        out[0] += p0
        return out

    return path


def quintic_path(start, displacement, duration: float):
    """Rest-to-rest quintic move p(t) = p0 + d (10 u^3 - 15 u^4 + 6 u^5), u = t / T.

    At rest at ``start`` (3,) m before t = 0 and at ``start + displacement`` after T s.  Its
    third and fourth derivatives jump at both ends (the quintic's, as in the paper's case b).
    """
    return blend_path(start, displacement, duration,
                      np.polynomial.Polynomial([0, 0, 0, 10, -15, 6]))


class OutputReference:
    """Flat outputs given by analytic paths, pushed through the exact map (jets).

    Parameters
    ----------
    flatmap : :class:`~cableplan.flatness.FlatMap` of the planning system.
    paths : {output point: path callable}; every output of ``flatmap`` needs one.
    duration : s, the reference's duration (the simulator's default run length).
    yaw : {robot name: rad} constant yaws (default 0).
    problem : optional :class:`~cableplan.problem.Problem` (limits for ``plan.dense_check``).
    """

    def __init__(self, flatmap, paths: dict, duration: float, yaw=None, problem=None):
        missing = [q for q in flatmap.outputs if q not in paths]
        if missing:
            raise ValueError(f"paths: no path for output points {missing}")
        self.flatmap = flatmap
        self.system = flatmap.system
        self.paths = {q: paths[q] for q in flatmap.outputs}
        self.duration = float(duration)
        self.yaw = {r.name: float((yaw or {}).get(r.name, 0.0)) for r in self.system.robots}
        self.problem = problem
        self.info = {}

    def output_derivs(self, t):
        """({point: (order+1, N, 3)}, {robot: (order+1, N)}) exact derivatives at t (s)."""
        t = np.atleast_1d(np.asarray(t, float))
        K = self.flatmap.order
        return ({q: p(t, K) for q, p in self.paths.items()},
                constant_yaw_derivs(self.yaw, K, t.size))

    def sample(self, t) -> dict:
        """Every quantity at t (layout of ``FlatMap.evaluate``) plus ``t``."""
        t = np.atleast_1d(np.asarray(t, float))
        out = self.flatmap.evaluate(*self.output_derivs(t))
        out["t"] = t
        return out


class StartAtRest:
    """A reference whose instants t <= 0 are the rest state at its outputs' t = 0 positions.

    The simulator starts from the reference's first sample, so wrapping a moving reference
    starts the system at rest with the outputs where the reference has them: the paper's a1
    initial condition ("on the circle, but with zero speed": an initial velocity error).
    Everything else is the wrapped reference's.
    """

    def __init__(self, reference):
        self.reference = reference
        self.flatmap = reference.flatmap
        self.system = reference.system
        self.duration = reference.duration
        self.problem = getattr(reference, "problem", None)
        self.info = getattr(reference, "info", {})
        pts, _ = reference.output_derivs(np.array([0.0]))
        self._rest = self.flatmap.static_state({q: d[0, 0] for q, d in pts.items()})

    def output_derivs(self, t):
        return self.reference.output_derivs(t)

    def sample(self, t) -> dict:
        t = np.atleast_1d(np.asarray(t, float))
        S = self.reference.sample(t)
        early = t <= 0.0
        if early.any():
            _replace(S, self._rest, early)
        S["t"] = t
        return S


def _replace(S: dict, rest: dict, mask: np.ndarray):
    for k, v in S.items():
        if k == "t":
            continue
        if isinstance(v, dict):
            _replace(v, rest[k], mask)
        elif isinstance(v, np.ndarray) and k in rest and v.ndim >= 1 and v.shape[0] == mask.size:
            v[mask] = rest[k][0]
