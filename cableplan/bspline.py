"""Clamped B-splines in normalized time tau = t / T in [0, 1].

A flat output is ``x(tau) = sum_i C[i] B_i(tau)`` with ``len(C) = segments + degree``.
Derivatives come from the basis exactly (scipy's BSpline with ``nu``), never from differences.
Time derivatives are ``d^k x / dt^k = T**-k d^k x / dtau^k``.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import BSpline

__all__ = ["BSplineBasis"]


class BSplineBasis:
    """Clamped, uniform-interior B-spline basis of ``degree`` with ``segments`` intervals."""

    def __init__(self, degree: int, segments: int):
        if degree < 1 or segments < 1:
            raise ValueError("degree and segments must be >= 1")
        self.degree = int(degree)
        self.segments = int(segments)
        p = self.degree
        inner = np.linspace(0.0, 1.0, self.segments + 1)
        self.knots = np.concatenate([np.zeros(p), inner, np.ones(p)])
        self.size = self.segments + p
        self._eye = BSpline(self.knots, np.eye(self.size), p, extrapolate=False)
        self._last = (None, None)  # the last grid's derivative matrices (dense checks repeat it)

    def matrix(self, tau, nu: int = 0) -> np.ndarray:
        """(N, size) values of the ``nu``-th tau-derivative of every basis function."""
        tau = np.clip(np.atleast_1d(np.asarray(tau, float)), 0.0, 1.0)
        if nu > self.degree:
            return np.zeros((tau.size, self.size))
        M = self._eye(tau, nu=nu)
        return np.nan_to_num(M)

    def derivative_matrices(self, tau, order: int) -> list[np.ndarray]:
        """``[matrix(tau, k) for k = 0..order]``, remembered for the last grid asked."""
        tau = np.ascontiguousarray(np.atleast_1d(np.asarray(tau, float)))
        key = (tau.tobytes(), order)
        if self._last[0] != key:
            self._last = (key, [self.matrix(tau, k) for k in range(order + 1)])
        return self._last[1]

    def taylor_matrices(self, tau, order: int) -> list[np.ndarray]:
        """``[B_k(tau) / k!]`` for k = 0..order: Taylor coefficients in tau of the spline."""
        return [self.matrix(tau, k) / math.factorial(k) for k in range(order + 1)]

    def gram(self, nu: int) -> np.ndarray:
        """Exact ``int_0^1 B_nu(tau)^T B_nu(tau) dtau`` by Gauss-Legendre on each interval."""
        npts = max(1, self.degree - nu + 1)
        xg, wg = np.polynomial.legendre.leggauss(npts)
        G = np.zeros((self.size, self.size))
        edges = np.linspace(0.0, 1.0, self.segments + 1)
        for a, b in zip(edges[:-1], edges[1:]):
            x = 0.5 * (b - a) * xg + 0.5 * (a + b)
            B = self.matrix(x, nu)
            G += (B.T * (0.5 * (b - a) * wg)) @ B
        return G

    def evaluate(self, coeffs: np.ndarray, tau, nu: int = 0) -> np.ndarray:
        """Values (N, ...) of the ``nu``-th tau-derivative of a spline with ``coeffs`` (size, ...)."""
        M = self.matrix(tau, nu)
        return np.tensordot(M, coeffs, axes=(1, 0))

    def min_snap(self, start, goal, rest_order: int, nu: int = 4, through=()):
        """Control points (size, d) minimizing int |x^(nu)|^2 with rest at both ends.

        ``through``: (tau, value) pairs the spline must pass (waypoints), exactly.
        """
        start, goal = np.atleast_1d(start), np.atleast_1d(goal)
        r = rest_order + 1
        G = self.gram(nu)
        C = np.zeros((self.size, start.size))
        C[:r], C[self.size - r:] = start, goal
        free = slice(r, self.size - r)
        Gff = G[free, free]
        rhs = -G[free] @ C
        A = [self.matrix(tw, 0)[0] for tw, _ in through]
        if A:
            A = np.array(A)
            b = np.array([v for _, v in through]) - A @ C
            Af = A[:, free]
            nf = Gff.shape[0]
            # normalise the Gram block (its entries grow like (degree * segments)^(2 nu)):
            # unscaled, lstsq's cut-off dropped the O(1) waypoint rows and missed them
            gs = float(np.abs(Gff).max()) or 1.0
            KKT = np.block([[Gff / gs, Af.T], [Af, np.zeros((len(A), len(A)))]])
            sol = np.linalg.lstsq(KKT, np.vstack([rhs / gs, b]), rcond=None)[0]
            C[free] = sol[:nf]
        else:
            C[free] = np.linalg.solve(Gff, rhs)
        return C

    def rest_fit(self, tau, values, start, goal, rest_order: int, goal_free=False):
        """Least-squares control points through samples ``values`` (N, d) with the first and
        last ``rest_order + 1`` control points fixed at ``start``/``goal`` (rest at both ends).

        With ``goal_free`` the last ``rest_order + 1`` points are equal but their value is fit.
        """
        values = np.asarray(values, float)
        M = self.matrix(tau, 0)
        r = rest_order + 1
        nfree = self.size - 2 * r
        if nfree < 0:
            raise ValueError("too few control points for rest at both ends")
        C = np.zeros((self.size, values.shape[1]))
        C[:r] = start
        if goal_free:
            A = np.hstack([M[:, r:self.size - r], M[:, self.size - r:].sum(1, keepdims=True)])
            rhs = values - M[:, :r].sum(1, keepdims=True) * np.asarray(start)[None]
            sol = np.linalg.lstsq(A, rhs, rcond=None)[0]
            C[r:self.size - r] = sol[:-1]
            C[self.size - r:] = sol[-1]
            return C
        C[self.size - r:] = goal
        rhs = values - M[:, :r].sum(1, keepdims=True) * np.asarray(start)[None] \
            - M[:, self.size - r:].sum(1, keepdims=True) * np.asarray(goal)[None]
        if nfree:
            C[r:self.size - r] = np.linalg.lstsq(M[:, r:self.size - r], rhs, rcond=None)[0]
        return C
