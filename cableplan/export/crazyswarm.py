"""Crazyswarm piecewise polynomials (``NAME.poly.csv``) within the Crazyflie's limits.

Each piece is the unique degree-7 polynomial that matches the plan's exact position, velocity,
acceleration and jerk at both of its ends (8 conditions, 8 coefficients), so joints are
continuous up to jerk and both ends are at rest.  Boundaries are chosen adaptively: the piece
with the largest error (position, velocity, acceleration against the dense reference, each
relative to its bound) is split at its worst instant until every bound holds.  The firmware's
4 KB trajectory memory holds 31 pieces; a longer result is written as several trajectories
(``NAME.part1.poly.csv``, ...) that chain.
"""
from __future__ import annotations

import io
import math

import numpy as np

__all__ = ["fit_pieces", "poly_text", "BOUNDS", "MAX_PIECES", "POLY_COLUMNS"]

MAX_PIECES = 31
#: position m, velocity m/s, acceleration m/s^2
BOUNDS = (2e-3, 2e-2, 0.2)
POLY_COLUMNS = ["duration"] + [f"{a}^{k}" for a in ("x", "y", "z", "yaw") for k in range(8)]


def _hermite7(d0: np.ndarray, d1: np.ndarray, h: float) -> np.ndarray:
    """Ascending coefficients (8,) of p on [0, h] with p^(k)(0) = d0[k], p^(k)(h) = d1[k], k<4."""
    A = np.zeros((8, 8))
    for k in range(4):
        for j in range(k, 8):
            c = math.factorial(j) / math.factorial(j - k)
            if j == k:
                A[k, j] = c
            A[4 + k, j] = c * h ** (j - k)
    return np.linalg.solve(A, np.concatenate([d0, d1]))


def _eval(c: np.ndarray, s: np.ndarray, nu: int) -> np.ndarray:
    """nu-th derivative of ascending polynomial c at local times s."""
    out = np.zeros_like(s)
    for j in range(nu, len(c)):
        out += c[j] * math.factorial(j) / math.factorial(j - nu) * s ** (j - nu)
    return out


def fit_pieces(sample, t0: float, t1: float, yaw: float = 0.0, bounds=BOUNDS,
               max_total: int = 4 * MAX_PIECES, grid: int = 200, safety: float = 0.9):
    """Adaptive degree-7 pieces of a robot's trajectory.

    ``sample(t) -> (N, 4, 3)``: position, velocity, acceleration, jerk at times t (exact).
    Returns (pieces, errors): pieces = list of (t_start, duration, coeffs (4, 8)) and the
    achieved maxima (pos, vel, acc).
    """
    knots = list(np.linspace(t0, t1, 3))

    def piece(a, b):
        D = sample(np.array([a, b]))
        c = np.array([_hermite7(D[0, :, i], D[1, :, i], b - a) for i in range(3)])
        s = np.linspace(a, b, grid)
        ref = sample(s)
        err = [np.abs(np.stack([_eval(c[i], s - a, nu) for i in range(3)], -1) - ref[:, nu]).max(1)
               for nu in range(3)]
        # fit to safety x the bounds: the check grid can miss a peak between its points
        rel = np.max([e / (safety * bnd) for e, bnd in zip(err, bounds)], axis=0)
        return c, rel, s, [e.max() for e in err]

    cache = {}
    while True:
        worst, worst_k = 0.0, None
        for k in range(len(knots) - 1):
            key = (knots[k], knots[k + 1])
            if key not in cache:
                cache[key] = piece(*key)
            r = cache[key][1].max()
            if r > worst:
                worst, worst_k = r, k
        if worst <= 1.0 or len(knots) - 1 >= max_total:
            break
        a, b = knots[worst_k], knots[worst_k + 1]
        c, rel, s, _ = cache[(a, b)]
        # split at the worst instant, kept away from the ends
        m = float(np.clip(s[int(np.argmax(rel))], a + 0.25 * (b - a), b - 0.25 * (b - a)))
        knots.insert(worst_k + 1, m)
    pieces, errs = [], np.zeros(3)
    for a, b in zip(knots[:-1], knots[1:]):
        c, _, _, e = cache[(a, b)]
        yaw_c = np.zeros(8)
        yaw_c[0] = yaw
        pieces.append((a, b - a, np.vstack([c, yaw_c])))
        errs = np.maximum(errs, e)
    return pieces, errs


def poly_text(pieces) -> str:
    buf = io.StringIO()
    buf.write(",".join(POLY_COLUMNS) + "\n")
    for _, dur, c in pieces:
        row = np.concatenate([[dur], c.ravel()])
        if not np.all(np.isfinite(row)):
            raise ValueError("non-finite polynomial coefficients: refusing to export")
        buf.write(",".join("%.12g" % v for v in row) + "\n")
    return buf.getvalue()
