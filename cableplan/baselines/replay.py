"""Replay prescribed point trajectories (e.g. the robots') on a cable, and refine a cable.

The paper validates its lumped model by feeding the *measured* robot trajectories to the
simulated model and comparing the outputs with the measured ones (section *Experimental
Results*, Tests A and B).  Here the real continuous cable is stood in for by a finer lumped
cable (:func:`refine_cable`): the same total length, mass and per-segment stiffness (each
segment split into springs in series), so that replaying the planned robot trajectories on it
(:func:`replay`) measures the coarse model's discretization error alone.

:func:`replay` integrates eq. (2d) (springs of eq. 1, viscous damping, gravity) of every point
that is not prescribed, by the classic fixed-step Runge-Kutta 4 method; the prescribed points
follow their given positions at every stage.  It is independent of the planner and of the
simulator (a plain numpy implementation of the model's equations).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import CableSystem, Robot

__all__ = ["refine_cable", "replay", "ReplayResult"]


def refine_cable(system: CableSystem, per_segment: int):
    """A finer cable with the same length, mass, stiffness and damping distribution.

    Each segment s of ``system`` (rest length l_s, stiffness k_s) becomes ``per_segment``
    springs in series of rest length l_s/m and stiffness m k_s.  The cable's total point mass
    is spread with uniform density along the rest length (each fine point carries half of each
    adjacent fine segment), as for the continuous cable the lumped model stands for; damping
    is per unit mass as in the coarse cable (c_i / m_i, mean over the points).  Robots keep
    their names and sit on the fine points where the coarse points were.  An anchor segment is
    not refined (kept as is).

    Returns
    -------
    fine : CableSystem with n_f = (n - 1) per_segment + 1 points.
    index : (n,) int, the fine point (1-based) at each coarse point's place.
    """
    m = int(per_segment)
    if m < 1:
        raise ValueError("per_segment must be >= 1")
    n = system.n
    rest = np.repeat(system.rest_lengths / m, m)
    stiff = np.repeat(system.stiffness * m, m)
    nf = rest.size + 1
    density = system.masses.sum() / system.rest_lengths.sum()          # kg/m
    masses = np.zeros(nf)
    masses[:-1] += 0.5 * density * rest
    masses[1:] += 0.5 * density * rest
    c_per_kg = float(np.mean(system.damping / system.masses))
    index = np.arange(n) * m + 1
    robots = [Robot(name=r.name, point=int(index[r.point - 1]), mass=r.mass,
                    inertia=r.inertia, thrust_max=r.thrust_max, thrust_min=r.thrust_min,
                    tilt_max=r.tilt_max, body_rate_max=r.body_rate_max)
              for r in system.robots]
    fine = CableSystem(masses=masses, rest_lengths=rest, stiffness=stiff,
                       damping=c_per_kg * masses, robots=robots, anchor=system.anchor,
                       gravity=system.gravity)
    return fine, index


@dataclass
class ReplayResult:
    """t (M,) s; P, V (M, n, 3) every point's position (m) and velocity (m/s)."""

    t: np.ndarray
    P: np.ndarray
    V: np.ndarray


def replay(system: CableSystem, held: dict, t: np.ndarray, P0: np.ndarray | None = None,
           V0: np.ndarray | None = None) -> ReplayResult:
    """Integrate the free points of ``system`` while the ``held`` points follow given paths.

    Parameters
    ----------
    system : the cable (robots only name the points; their thrust plays no part).
    held : {point (1-based): callable t (K,) -> positions (K, 3) m, or -> (positions,
        velocities) both (K, 3)}.
    t : (M,) uniform time grid, s; the RK4 step is its spacing.
    P0, V0 : (n, 3) initial positions / velocities; default: the rest shape with the held
        points where they are at t[0] (all held points must be robot points then), at rest.

    Returns
    -------
    :class:`ReplayResult`; a held point's velocity is its path's when the callable gives it,
    else NaN (held velocities do not enter the free points' equations).
    """
    t = np.asarray(t, float)
    h = float(t[1] - t[0])
    if not np.allclose(np.diff(t), h, rtol=1e-9, atol=1e-12):
        raise ValueError("t must be a uniform grid")
    n = system.n
    idx = np.array(sorted(held)) - 1
    free = np.setdiff1d(np.arange(n), idx)
    th = np.concatenate([t, t[:-1] + 0.5 * h])
    order = np.argsort(th, kind="stable")
    H = np.zeros((th.size, idx.size, 3))
    HV = np.full((t.size, idx.size, 3), np.nan)
    for a, q in enumerate(sorted(held)):
        out = held[q](th[order])
        if isinstance(out, tuple):
            out, vel = out
            Vq = np.empty((th.size, 3))
            Vq[order] = np.asarray(vel, float)
            HV[:, a] = Vq[:t.size]
        H[order, a] = np.asarray(out, float)
    Hfull, Hhalf = H[:t.size], H[t.size:]
    if P0 is None:
        from ..equilibrium import equilibrium_from_robots
        by_point = {r.point: r.name for r in system.robots}
        if any(q + 1 not in by_point for q in idx):
            raise ValueError("P0 is needed when held points are not robot points")
        P0 = equilibrium_from_robots(system, {by_point[q + 1]: Hfull[0, a]
                                              for a, q in enumerate(idx)}, tension_min=None)
    P = np.array(P0, float)
    V = np.zeros((n, 3)) if V0 is None else np.array(V0, float)
    k = system.stiffness[:, None]
    rl = system.rest_lengths[:, None]
    c = system.damping[free, None]
    minv = 1.0 / system.masses[free, None]
    g = np.array([0.0, 0.0, system.gravity])
    anc = system.anchor
    apos = None if anc is None else np.asarray(anc.position, float)

    def acc(Pf, Vf, Hk):
        X = np.empty((n, 3))
        X[free] = Pf
        X[idx] = Hk
        d = X[1:] - X[:-1]
        L = np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        F = k * (1.0 - rl / L) * d
        net = np.zeros((n, 3))
        net[:-1] += F
        net[1:] -= F
        if anc is not None:
            d0 = X[0] - apos
            net[0] -= anc.stiffness * (1.0 - anc.rest_length / np.linalg.norm(d0)) * d0
        return (net[free] - c * Vf) * minv - g

    M = t.size
    Pout = np.empty((M, n, 3))
    Vout = np.empty((M, n, 3))
    x, v = P[free].copy(), V[free].copy()
    for j in range(M):
        Pout[j, free], Vout[j, free] = x, v
        if j == M - 1:
            break
        a1 = acc(x, v, Hfull[j])
        x2, v2 = x + 0.5 * h * v, v + 0.5 * h * a1
        a2 = acc(x2, v2, Hhalf[j])
        x3, v3 = x + 0.5 * h * v2, v + 0.5 * h * a2
        a3 = acc(x3, v3, Hhalf[j])
        x4, v4 = x + h * v3, v + h * a3
        a4 = acc(x4, v4, Hfull[j + 1])
        x = x + h / 6.0 * (v + 2 * v2 + 2 * v3 + v4)
        v = v + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
    Pout[:, idx] = Hfull
    Vout[:, idx] = HV
    return ReplayResult(t=t, P=Pout, V=Vout)
