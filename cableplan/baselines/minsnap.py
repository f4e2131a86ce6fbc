"""Minimum-snap flat outputs without constraints: what a generic trajectory tool gives.

A minimum-snap polynomial (mav_trajectory_generation style) from the start to the goal rest
positions of the flat outputs, with velocity, acceleration and jerk zero at both ends: over one
segment the minimizer of the integral of the squared snap is the degree-7 polynomial

    p(t) = p0 + (p1 - p0) (35 u^4 - 84 u^5 + 70 u^6 - 20 u^7),  u = t / T.

It knows nothing of the cable: pushed through cableplan's exact map it gives the robots'
references, which :func:`cableplan.plan.dense_check` then holds against the problem's limits
(thrust, tilt, tension, collision, separation, floor, body rate).
"""
from __future__ import annotations

import numpy as np

from ..problem import rest_positions
from .outputs import OutputReference, blend_path

__all__ = ["min_snap_coefficients", "min_snap_path", "MinSnapReference"]


def min_snap_coefficients() -> np.ndarray:
    """Ascending coefficients (8,) of the rest-to-rest minimum-snap blend s(u), s(0)=0, s(1)=1.

    Derived from the Euler-Lagrange condition s^(8) = 0 with s', s'', s''' zero at both ends.
    """
    A = np.zeros((8, 8))
    b = np.zeros(8)
    for k in range(4):              # derivative k at u = 0 and u = 1
        for j in range(k, 8):
            c = np.prod(np.arange(j - k + 1, j + 1)) if k else 1.0
            if j == k:
                A[k, j] = c
            A[4 + k, j] = c
    b[4] = 1.0
    return np.linalg.solve(A, b)


def min_snap_path(start, goal, duration: float):
    """Path callable ``path(t, K) -> (K+1, N, 3)`` of the minimum-snap move, at rest outside."""
    d = np.asarray(goal, float) - np.asarray(start, float)
    return blend_path(start, d, duration, np.polynomial.Polynomial(min_snap_coefficients()))


class MinSnapReference(OutputReference):
    """The minimum-snap outputs of a rest-to-rest ``problem`` through the exact map.

    ``dense_check(reference, samples=...)`` (:mod:`cableplan.plan`) reports its violations.
    """

    def __init__(self, problem, duration: float | None = None):
        if problem.goal is None:
            raise ValueError("a rest-to-rest problem (start and goal) is needed")
        T = float(duration or problem.duration)
        fm = problem.flatmap
        P0 = rest_positions(problem, problem.start)
        P1 = rest_positions(problem, problem.goal)
        paths = {q: min_snap_path(P0[q - 1], P1[q - 1], T) for q in fm.outputs}
        super().__init__(fm, paths, T, yaw=problem.yaw, problem=problem)
        self.info = {"samples": problem.solver["samples"]}
