"""An analytic reference: flat outputs moving rest to rest along a smooth polynomial.

It follows the reference protocol the simulator takes (the planner's ``Plan`` has the same
members)::

    reference.system, reference.flatmap, reference.duration
    reference.output_derivs(t) -> ({point: (order+1, N, 3)}, {robot: (order+1, N)})
    reference.sample(t)        -> flatmap.evaluate(*output_derivs(t))

Every output point moves from its start to its goal position as ``p(t) = p0 + (p1 - p0) s(t/T)``
with the smoothstep ``s`` whose first ``order`` derivatives vanish at both ends: the normalized
incomplete beta function ``s = I_tau(order+1, order+1)``, a polynomial of degree 2 order + 1.
So every robot quantity the flatness map needs (up to the torque, ``order`` derivatives) starts
and ends at rest, with no jump.  Outside [0, T] the outputs are at rest.
"""
from __future__ import annotations

import numpy as np
from numpy.polynomial import Polynomial

from ..plan import constant_yaw_derivs

__all__ = ["AnalyticReference", "smoothstep"]


def smoothstep(order: int) -> Polynomial:
    """Polynomial s(tau), s(0) = 0, s(1) = 1, derivatives 1..order zero at 0 and 1."""
    m = order
    base = Polynomial([0, 1]) ** m * Polynomial([1, -1]) ** m
    s = base.integ()
    return s / s(1.0)


class AnalyticReference:
    """Rest-to-rest move of the flat outputs (see the module docstring).

    Parameters
    ----------
    flatmap : :class:`~cableplan.flatness.FlatMap` of the planning system.
    start, goal : {output point: (3,)} rest positions in m.
    duration : s.
    yaw : {robot name: rad} constant yaws (default 0).
    """

    def __init__(self, flatmap, start: dict, goal: dict, duration: float, yaw=None):
        self.flatmap = flatmap
        self.system = flatmap.system
        self.duration = float(duration)
        if not self.duration > 0:
            raise ValueError("duration must be > 0")
        self.start = {q: np.asarray(start[q], float) for q in flatmap.outputs}
        self.goal = {q: np.asarray(goal[q], float) for q in flatmap.outputs}
        self.yaw = {r.name: float((yaw or {}).get(r.name, 0.0)) for r in self.system.robots}
        K = flatmap.order
        s = smoothstep(K)
        self._polys = [s.deriv(k) if k else s for k in range(K + 1)]

    def output_derivs(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        K = self.flatmap.order
        T = self.duration
        tau = np.clip(t / T, 0.0, 1.0)
        inside = (t > 0) & (t < T)
        S = np.stack([self._polys[k](tau) * T ** (-k) * (inside if k else 1.0)
                      for k in range(K + 1)])  # (K+1, N)
        pts = {}
        for q in self.flatmap.outputs:
            d = (self.goal[q] - self.start[q])[None, None, :] * S[:, :, None]
            d[0] += self.start[q]
            pts[q] = d
        return pts, constant_yaw_derivs(self.yaw, K, t.size)

    def sample(self, t) -> dict:
        t = np.atleast_1d(np.asarray(t, float))
        out = self.flatmap.evaluate(*self.output_derivs(t))
        out["t"] = t
        return out

    @classmethod
    def from_robots(cls, flatmap, start_robots: dict, displacement, duration: float,
                    yaw=None) -> "AnalyticReference":
        """Start at the stable rest shape for given robot positions, translate it rigidly.

        A rest shape is invariant under translation, so the goal is the start shifted by
        ``displacement`` (3,) m.
        """
        from ..equilibrium import equilibrium_from_robots
        P = equilibrium_from_robots(flatmap.system, start_robots)
        d = np.asarray(displacement, float)
        start = {q: P[q - 1] for q in flatmap.outputs}
        goal = {q: P[q - 1] + d for q in flatmap.outputs}
        return cls(flatmap, start, goal, duration, yaw)

