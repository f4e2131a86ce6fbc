"""The quasi-static initial guess: the flat outputs of rest shapes along the robots' motion.

Straight lines between two rest values of the flat outputs are not rest shapes in between: for
an anchored or free-end chain the outputs' straight path lets a segment go slack and the
chain's inverse then asks for kilonewtons (measured: an anchored n=7 cable, robots on 4 and 7,
0.5 m sideways: IPOPT failed from there even with 30 s).  Here the *robots* move (straight, or
along the path of the collision-free front end), the statics are solved along the motion
(Newton, warm-started from the previous shape: :meth:`Statics.along`), and the flat outputs' rest
positions are fitted by the planner's B-splines with rest at both ends.  The timing is the
rest-to-rest minimum-snap law ``s(tau)`` of the same basis, so a straight robot motion of a
rigidly translated shape is exactly a spline of the basis.

A :class:`Motion` holds the rest shapes as a smooth function of the path parameter
``sigma`` in [0, 1] (a cubic spline through shapes solved on a fine grid), so guesses for
several bases (the segment count is chosen by the guess's quality) cost one statics sweep.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from ..equilibrium import Statics

__all__ = ["Motion", "timing_law", "arc_length_path", "rest_shape"]

GRID = 161  # statics solves along a motion


def timing_law(basis, order: int, tau) -> np.ndarray:
    """s(tau) in [0, 1]: the minimum-snap rest-to-rest scalar spline of ``basis`` with its
    first ``order`` derivatives zero at both ends, sampled at ``tau``."""
    C = basis.min_snap(np.zeros(1), np.ones(1), order)
    return np.clip(basis.evaluate(C, tau)[:, 0], 0.0, 1.0)


def arc_length_path(configs: np.ndarray, smooth: bool = True):
    """sigma -> configuration along the path through ``configs`` (M, nR, 3), sigma the fraction
    of its length (max-norm over the robots' displacements).  ``smooth``: a cubic spline through
    the configurations (C2: the rest shapes along it then vary smoothly, which the flat outputs'
    high derivatives need), else the polyline."""
    X = np.asarray(configs, float)
    seg = np.array([np.abs(X[i + 1] - X[i]).max() for i in range(len(X) - 1)])
    keep = np.concatenate([[True], seg > 1e-9])
    X, seg = X[keep], seg[seg > 1e-9]
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    flat = X.reshape(len(X), -1)
    spline = CubicSpline(cum / cum[-1], flat, axis=0, bc_type="clamped") \
        if smooth and len(X) >= 3 else None

    def at(sigma):
        s = np.clip(np.atleast_1d(np.asarray(sigma, float)), 0.0, 1.0)
        if spline is not None:
            out = spline(s)
        else:
            out = np.stack([np.interp(s * cum[-1], cum, flat[:, j])
                            for j in range(flat.shape[1])], axis=1)
        return out.reshape((s.size,) + X.shape[1:])

    return at


def rest_shape(flatmap, outputs: dict) -> np.ndarray:
    """(n, 3) rest shape for output positions {point: (3,)} (the flatness map at rest)."""
    with np.errstate(all="ignore"):
        return flatmap.static_state(outputs)["p"][0]


class Motion:
    """Rest shapes along a robot motion from one rest state to another.

    Parameters
    ----------
    problem : the Problem.
    P0, P1 : (n, 3) start and goal rest shapes.
    via : (M, nR, 3) robot configurations from start to goal (a front end's path, ends
        included), or None for the straight motion.
    taut : ``via`` is a front end's path pulled taut (see :func:`.frontend.search`).
    """

    def __init__(self, problem, P0: np.ndarray, P1: np.ndarray, via=None, taut=False):
        self.problem = problem
        self.system = problem.system
        self.P0, self.P1 = np.asarray(P0, float), np.asarray(P1, float)
        self.rpts = [r.point - 1 for r in self.system.robots]
        self.via = None if via is None else np.asarray(via, float)
        R0, R1 = self.P0[self.rpts], self.P1[self.rpts]
        d = self.P1 - self.P0
        self.translation = self.via is None and bool(np.abs(d - d.mean(axis=0)).max() <= 1e-9)
        self.kind = "detour" if self.via is not None else "straight"
        self.taut = bool(taut)
        self.rigid = self.translation  # every rest shape a translation of the start's
        if self.translation:
            self._spline = None
            return
        sig = np.linspace(0.0, 1.0, GRID)
        if self.via is None:
            R = R0[None] + sig[:, None, None] * (R1 - R0)[None]
        else:
            R = arc_length_path(self.via)(sig)
        shapes = Statics(self.system).along(R, guess=self.P0)
        shapes[0], shapes[-1] = self.P0, self.P1
        self.sigma, self.shapes = sig, shapes
        self._spline = CubicSpline(sig, shapes, axis=0)
        rel = shapes - shapes.mean(axis=1, keepdims=True)
        self.rigid = bool(np.abs(rel - rel[:1]).max() <= 1e-6)

    def at(self, sigma) -> np.ndarray:
        """(N, n, 3) rest shapes at path parameters ``sigma`` (N,)."""
        sigma = np.clip(np.atleast_1d(np.asarray(sigma, float)), 0.0, 1.0)
        if self._spline is None:
            return self.P0[None] + sigma[:, None, None] * (self.P1 - self.P0)[None]
        return self._spline(sigma)

    def coeffs(self, basis, order: int, outputs, samples: int | None = None) -> dict:
        """Control points {point: (basis.size, 3)} of the outputs' rest positions along the
        motion, timed by :func:`timing_law`, rest at both ends (least squares)."""
        if self.translation:
            return {q: basis.min_snap(self.P0[q - 1], self.P1[q - 1], order) for q in outputs}
        N = samples or max(60, 4 * basis.size)
        tau = np.linspace(0.0, 1.0, N)
        S = self.at(timing_law(basis, order, tau))
        return {q: basis.rest_fit(tau, S[:, q - 1], self.P0[q - 1], self.P1[q - 1], order)
                for q in outputs}

    def robots(self, basis, order: int, tau) -> np.ndarray:
        """(N, nR, 3) the robots' positions along the motion at normalized instants tau."""
        return self.at(timing_law(basis, order, tau))[:, self.rpts]
