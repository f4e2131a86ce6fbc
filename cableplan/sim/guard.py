"""The output feedback's feasibility guard: margins of a corrected reference.

A corrected output reference is pushed through the planning model's exact flatness map; its
*margins* say how far it stays inside the limits the plan was made for (each >= 0 when met):

* every segment's tension minus ``tension_min`` (N),
* every robot's ``thrust_max`` minus its thrust and its thrust minus ``thrust_min`` (N),
* every robot's cos(tilt) minus cos(``tilt_max``),
* every pair of robots' distance minus ``separation_min`` (m).

:func:`margins_jets` computes them from the map's jets (symbolic, compiled with the feedback),
:func:`margins_sampled` from a sampled reference (numpy), for the nominal plan.  The guard
accepts a correction when every margin is at least ``min(0, nominal margin)``: a correction
never violates a limit the plan meets, nor makes worse one it already misses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["GuardLimits", "guard_limits", "margins_jets", "margins_sampled"]


@dataclass(frozen=True)
class GuardLimits:
    """Limits of the guard.  tension_min N; thrust_min, thrust_max (nR,) N; cos_tilt_max
    (nR,) cos of the robots' tilt limits; separation_min m (None: not checked, one robot)."""

    tension_min: float
    thrust_min: tuple
    thrust_max: tuple
    cos_tilt_max: tuple
    separation_min: float | None

    @property
    def size(self) -> int:
        """Number of margins for this many robots (segments added by the caller)."""
        nR = len(self.thrust_max)
        return 3 * nR + (nR * (nR - 1) // 2 if self.separation_min is not None else 0)


def guard_limits(reference, tension_min=None, separation_min=None) -> GuardLimits:
    """The guard's limits for ``reference``: the given values, else the plan's problem's
    ``constraints.tension_min`` / ``robot_separation_min``, else 1 mN / 0.1 m."""
    prob = getattr(reference, "problem", None)
    if tension_min is None:
        tension_min = getattr(prob, "tension_min", None)
    if tension_min is None:
        tension_min = 1e-3
    if separation_min is None:
        separation_min = getattr(prob, "robot_separation_min", None)
    if separation_min is None:
        separation_min = 0.1
    robots = reference.system.robots
    return GuardLimits(
        tension_min=float(tension_min),
        thrust_min=tuple(float(r.thrust_min) for r in robots),
        thrust_max=tuple(float(r.thrust_max) for r in robots),
        cos_tilt_max=tuple(math.cos(float(r.tilt_max)) for r in robots),
        separation_min=float(separation_min) if len(robots) > 1 else None)


def _pairs(nR):
    return [(a, b) for a in range(nR) for b in range(a + 1, nR)]


def margins_jets(J: dict, system, limits: GuardLimits):
    """Margins (CasADi column) from the flatness map's jets ``J`` (one instant)."""
    segs = ([0] if system.anchor is not None else []) + list(range(1, system.n))
    out = [J["tension"][g].c[0] - limits.tension_min for g in segs]
    pos = []
    for j, r in enumerate(system.robots):
        R = J["robots"][r.name]
        f = R["thrust"].c[0]
        out += [limits.thrust_max[j] - f, f - limits.thrust_min[j],
                R["zb"].c[0][2] - limits.cos_tilt_max[j]]
        pos.append(J["P"][r.point].c[0])
    if limits.separation_min is not None:
        for a, b in _pairs(len(pos)):
            d = pos[a] - pos[b]
            out.append(ca.sqrt(ca.dot(d, d)) - limits.separation_min)
    return ca.vertcat(*out)


def margins_sampled(S: dict, system, limits: GuardLimits) -> np.ndarray:
    """(N, m) margins of a sampled reference (``FlatMap.evaluate`` / ``Plan.sample``)."""
    cols = [S["tension"] - limits.tension_min]
    pos = []
    for j, r in enumerate(system.robots):
        R = S["robots"][r.name]
        f = R["thrust"]
        cols += [(limits.thrust_max[j] - f)[:, None], (f - limits.thrust_min[j])[:, None],
                 (np.cos(R["tilt"]) - limits.cos_tilt_max[j])[:, None]]
        pos.append(S["p"][:, r.point - 1])
    if limits.separation_min is not None:
        for a, b in _pairs(len(pos)):
            cols.append((np.linalg.norm(pos[a] - pos[b], axis=-1)
                         - limits.separation_min)[:, None])
    return np.concatenate(cols, axis=1)
