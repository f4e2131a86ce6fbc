"""Rest configurations: from robot positions (statics solve) or from output positions (the map).

Users give start and goal by robot positions because the chain is extremely sensitive: a 0.1 mm
change in the spacing of two output points moves the robots by centimetres.  The statics are
solved as the minimum of the potential energy (gravity + springs) over the free points, with an
analytic gradient and Hessian, so the result is the *stable* rest shape to machine precision.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from .errors import EquilibriumError
from .model import CableSystem

__all__ = ["equilibrium_from_robots", "equilibrium_from_outputs", "check_tensions"]


def _segments(system: CableSystem):
    """(a, b, k, l) per segment, point indices 0-based, -1 = anchor."""
    segs = []
    if system.anchor is not None:
        segs.append((-1, 0, system.anchor.stiffness, system.anchor.rest_length))
    for s in range(system.n - 1):
        segs.append((s, s + 1, system.stiffness[s], system.rest_lengths[s]))
    return segs


def _initial_guess(system: CableSystem, fixed: dict) -> np.ndarray:
    """Points between known ones on a sagging line; free ends hanging straight down."""
    n = system.n
    P = np.full((n, 3), np.nan)
    for i, p in fixed.items():
        P[i] = p
    known = sorted(fixed)
    for a, b in zip(known[:-1], known[1:]):
        length = sum(system.rest_lengths[a:b])
        chord = np.linalg.norm(P[b] - P[a])
        sag = 0.5 * np.sqrt(max(length ** 2 - chord ** 2, 0.0))
        for i in range(a + 1, b):
            u = (i - a) / (b - a)
            P[i] = (1 - u) * P[a] + u * P[b] - np.array([0, 0, 4 * sag * u * (1 - u)])
    first, last = known[0], known[-1]
    for i in range(first - 1, -1, -1):
        P[i] = P[i + 1] - np.array([0.0, 0.0, system.rest_lengths[i] * 1.01])
    for i in range(last + 1, n):
        P[i] = P[i - 1] - np.array([0.0, 0.0, system.rest_lengths[i - 1] * 1.01])
    return P


def equilibrium_from_robots(system: CableSystem, robot_positions: dict,
                            tension_min: float | None = 0.0) -> np.ndarray:
    """Stable rest positions (n, 3) of every point with the robots held at given positions.

    ``robot_positions`` maps robot name -> (3,) position.  Raises EquilibriumError when the
    statics have no solution or a segment's tension is below ``tension_min``.
    """
    fixed = {}
    for r in system.robots:
        if r.name not in robot_positions:
            raise EquilibriumError(f"no position given for robot {r.name}")
        fixed[r.point - 1] = np.asarray(robot_positions[r.name], float)
    free = [i for i in range(system.n) if i not in fixed]
    P0 = _initial_guess(system, fixed)
    anchor = None if system.anchor is None else np.asarray(system.anchor.position, float)
    segs = _segments(system)
    g = system.gravity
    m = system.masses
    idx = {i: j for j, i in enumerate(free)}

    def unpack(x):
        P = P0.copy()
        if free:
            P[free] = x.reshape(-1, 3)
        return P

    def pos(P, i):
        return anchor if i == -1 else P[i]

    def energy(x):
        P = unpack(x)
        E = g * float(np.dot(m[free], P[free, 2])) if free else 0.0
        grad = np.zeros((len(free), 3))
        H = np.zeros((3 * len(free), 3 * len(free)))
        for a, b, k, l in segs:
            d = pos(P, b) - pos(P, a)
            L = np.linalg.norm(d)
            E += 0.5 * k * (L - l) ** 2
            gb = k * (1.0 - l / L) * d
            Hd = k * ((1.0 - l / L) * np.eye(3) + (l / L ** 3) * np.outer(d, d))
            for i, sgn in ((b, 1.0), (a, -1.0)):
                if i in idx:
                    grad[idx[i]] += sgn * gb
            for i, si in ((a, -1.0), (b, 1.0)):
                for j, sj in ((a, -1.0), (b, 1.0)):
                    if i in idx and j in idx:
                        H[3 * idx[i]:3 * idx[i] + 3, 3 * idx[j]:3 * idx[j] + 3] += si * sj * Hd
        for i in free:
            grad[idx[i], 2] += g * m[i]
        return E, grad.ravel(), H

    if free:
        cache = {}

        def f(x):
            key = x.tobytes()
            if key not in cache:
                cache.clear()
                cache[key] = energy(x)
            return cache[key]

        res = minimize(lambda x: f(x)[0], P0[free].ravel(), jac=lambda x: f(x)[1],
                       hess=lambda x: f(x)[2], method="trust-exact",
                       options={"gtol": 1e-13, "maxiter": 2000})
        x = res.x
        # polish with Newton steps on the gradient (machine precision matters here)
        for _ in range(5):
            _, gr, H = energy(x)
            try:
                x = x - np.linalg.solve(H, gr)
            except np.linalg.LinAlgError:
                break
        _, gr, H = energy(x)
        scale = g * max(m.max(), 1e-12)
        if not np.all(np.isfinite(x)) or np.abs(gr).max() > 1e-8 * max(scale, 1.0):
            raise EquilibriumError("the statics did not converge: no rest shape for these "
                                   "robot positions")
        if np.linalg.eigvalsh(H).min() < -1e-9:
            raise EquilibriumError("the rest shape for these robot positions is unstable")
        P = unpack(x)
    else:
        P = P0
    if tension_min is not None:
        check_tensions(system, P, tension_min)
    return P


def check_tensions(system: CableSystem, P: np.ndarray, tension_min: float):
    T = system.tensions(P)
    first = 0 if system.anchor is not None else 1
    worst = int(np.argmin(T))
    if T[worst] < tension_min:
        raise EquilibriumError(
            f"at rest, segment {worst + first} has tension {T[worst]:.4g} N < tension_min "
            f"{tension_min:g} N: move the robots further apart (or lower tension_min)")


def equilibrium_from_outputs(flatmap, output_positions: dict,
                             tension_min: float | None = 0.0) -> np.ndarray:
    """Rest positions (n, 3) for given output point positions (the map with zero derivatives)."""
    missing = [q for q in flatmap.outputs if q not in output_positions]
    if missing:
        raise EquilibriumError(f"no position given for output point(s) {missing}")
    with np.errstate(all="ignore"):
        st = flatmap.static_state(output_positions)
    P = st["p"][0]
    if not np.all(np.isfinite(P)):
        raise EquilibriumError("no rest shape for these output positions (a zero force)")
    if tension_min is not None:
        check_tensions(flatmap.system, P, tension_min)
    return P
