"""Limits at rest: is the cable's rest shape for given robot positions acceptable?

Used by the quasi-static initial guess (does the straight motion's sequence of rest shapes hit an
obstacle?) and by the collision-free front end (its state validity).  A robot configuration is
valid when the statics converge to a stable shape and that shape meets every limit of the
problem *tightened by a margin* (:func:`tightened`): a plan of finite speed deviates from its
rest shapes, so the geometric path keeps room for the dynamics.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..equilibrium import Statics, rest_state
from ..errors import EquilibriumError
from .constraints import FAMILIES

__all__ = ["RestChecker", "tightened", "MARGINS"]

#: how much the front end tightens each limit (the NLP then uses the true limits)
MARGINS = {
    "clearance": 0.03,   # m added to the robots' and the cable's clearances
    "thrust": 0.10,      # fraction of thrust_max kept free
    "tilt": np.radians(8.0),  # rad
    "tension": 3.0,      # tension_min multiplied by this (and at least 2 mN)
    "separation": 0.03,  # m added to robot_separation_min
    "floor": 0.03,       # m above the floor
}


def tightened(problem, scale: float = 1.0):
    """A copy of ``problem`` whose limits are tightened by ``scale`` x :data:`MARGINS`."""
    m = {k: v * scale for k, v in MARGINS.items()}
    robots = tuple(dataclasses.replace(
        r, thrust_max=r.thrust_max * (1.0 - m["thrust"]),
        tilt_max=max(r.tilt_max - m["tilt"], 0.5 * r.tilt_max)) for r in problem.system.robots)
    system = dataclasses.replace(problem.system, robots=robots)
    tmin = max(problem.tension_min * (1.0 + (MARGINS["tension"] - 1.0) * scale),
               problem.tension_min + 2e-3 * scale)
    return dataclasses.replace(
        problem, system=system,
        clearance_robot=problem.clearance_robot + m["clearance"],
        clearance_cable=problem.clearance_cable + m["clearance"],
        tension_min=tmin,
        floor=None if problem.floor is None else problem.floor + m["floor"],
        robot_separation_min=(None if problem.robot_separation_min is None
                              else problem.robot_separation_min + m["separation"]))


#: families that constrain a rest shape (body rates are zero at rest)
_STATIC = ("thrust", "tilt", "tension", "collision", "separation", "floor")
#: solved rest shapes remembered for warm starts (the oldest half dropped when full)
MEMORY = 4096
#: states of a motion whose limits are checked together (:meth:`RestChecker.motion_valid`)
CHUNK = 6


def _blend_weights(system) -> np.ndarray:
    """(n, nR) weights moving each cable point with the robots: a point between two held
    points (or the anchor and a held point) moves by the linear blend of their displacements
    along the chain, a point beyond the last held one moves with it.  The robots' points of
    a warm start moved so are exact, and its statics need fewer Newton steps than from a
    rigid shift by the robots' mean displacement (measured on a two-robot class-c search:
    3.5 instead of 4.0 Hessians per solve)."""
    n = system.n
    handles = sorted((r.point - 1, j) for j, r in enumerate(system.robots))
    if system.anchor is not None:
        handles = [(-1, None)] + handles
    W = np.zeros((n, len(system.robots)))
    for i in range(n):
        below = [h for h in handles if h[0] <= i]
        above = [h for h in handles if h[0] >= i]
        if not below:
            a = b = above[0]
        elif not above:
            a = b = below[-1]
        else:
            a, b = below[-1], above[0]
        u = 0.0 if a[0] == b[0] else (i - a[0]) / (b[0] - a[0])
        if a[1] is not None:
            W[i, a[1]] += 1.0 - u
        if b[1] is not None:
            W[i, b[1]] += u
    return W


class RestChecker:
    """Rest shapes and their limits for robot configurations of one problem.

    Parameters
    ----------
    problem : the Problem.
    scale : margin scale (0: the problem's own limits; 1: :data:`MARGINS`).
    """

    def __init__(self, problem, scale: float = 1.0):
        self.problem = problem
        self.system = problem.system
        self.statics = Statics(problem.system)
        self.names = [r.name for r in problem.system.robots]
        self.limits = tightened(problem, scale) if scale > 0 else problem
        fams = [c(self.limits) for c in FAMILIES]
        self.families = [c for c in fams if c.active and c.family in _STATIC]
        self.calls = 0
        self.repeats = 0
        self._decided = {}  # configuration bytes -> valid
        # solved shapes, for warm starts from the nearest configuration solved before (OMPL
        # checks a motion's states in bisection order, and extends trees from old nodes)
        # (column-major buffer: the nearest-neighbour scan is a few vector operations per
        # coordinate, a fifth of the time of a row-wise max over a (k, 3 nR) array)
        self._R = np.zeros((3 * len(self.names), MEMORY))
        self._P = []
        self._W = _blend_weights(problem.system)

    def _nearest(self, R):
        k = len(self._P)
        if not k:
            return None
        r = R.ravel()
        d = np.abs(self._R[0, :k] - r[0])
        for j in range(1, r.size):
            np.maximum(d, np.abs(self._R[j, :k] - r[j]), out=d)
        i = int(np.argmin(d))
        if d[i] > 0.3:
            return None
        return self._P[i] + self._W @ (R - self._R[:, i].reshape(R.shape))

    def _remember(self, R, P):
        if len(self._P) >= MEMORY:  # keep the newest half
            h = MEMORY // 2
            self._R[:, :h] = self._R[:, h:]
            self._P = self._P[h:]
        self._R[:, len(self._P)] = R.ravel()
        self._P.append(P)

    def shape(self, R: np.ndarray, guess: np.ndarray | None = None):
        """Rest shape (n, 3) for robot positions R (nR, 3), or None when the statics fail."""
        R = np.asarray(R, float).reshape(len(self.names), 3)
        if guess is None:
            guess = self._nearest(R)
        try:
            # the balance to 1e-6 N (x the largest load): positions to ~1e-7 m, far inside
            # the margins; one Newton step fewer than 1e-8 from a warm start
            P = self.statics.solve(dict(zip(self.names, R)), guess=guess, max_iter=40,
                                   tol=1e-6)
        except EquilibriumError:
            if guess is None:
                return None
            try:
                P = self.statics.solve(dict(zip(self.names, R)))
            except EquilibriumError:
                return None
        self._remember(R, P)
        return P

    def violations(self, P: np.ndarray) -> dict:
        """{family: (violation, where)} of rest shape(s) P ((n, 3) or (N, n, 3))."""
        S = rest_state(self.system, P)
        return {c.family: c.worst(S) for c in self.families}

    def worst(self, P) -> tuple[float, str | None]:
        """(largest violation in each family's unit, its description); (0, None) when valid."""
        best = (0.0, None)
        for v, where in self.violations(P).values():
            if v > best[0]:
                best = (v, where)
        return best

    def motion_valid(self, A, B, n: int) -> bool:
        """The straight motion from A to B ((nR, 3) each) is valid at its states
        A + (B - A) k / n, k = 1..n (A itself is taken as checked, as OMPL does).

        The end B is decided first (:meth:`valid`, as OMPL's discrete motion validator does:
        a motion into an obstacle usually ends in it).  The states between are then solved
        in order from A, each statics solve warm-started from the previous state's shape
        (continuation), and their limits checked CHUNK states at a time on the stacked
        shapes, stopping at the first chunk that breaks one: the families' checks cost
        about the same for a stack of shapes as for one (measured: 0.25 ms for 10 against
        0.21 ms for 1 on a one-robot free-end problem), where they were two thirds of a
        state's check.  Every state solved counts in ``calls``; a chunk's states are
        remembered as decided when the chunk is valid."""
        A, B = np.asarray(A, float), np.asarray(B, float)
        if not self.valid(B):
            return False
        if n <= 1:
            return True
        R_prev, P_prev = A, self._nearest(A)
        if P_prev is None:
            P_prev = self.shape(A)
            if P_prev is None:
                return False
        batch, keys = [], []
        for k in range(1, n):
            R = A + (B - A) * (k / n)
            key = R.tobytes()
            known = self._decided.get(key)
            if known is False:
                self.repeats += 1
                return False
            if known is None:
                self.calls += 1
            else:
                self.repeats += 1
            P = self.shape(R, guess=P_prev + self._W @ (R - R_prev))
            if P is None:
                self._decide(key, False)
                return False
            if known is None:
                batch.append(P)
                keys.append(key)
            R_prev, P_prev = R, P
            if len(batch) >= CHUNK or (k == n - 1 and batch):
                if self.worst(np.stack(batch))[0] > 0.0:
                    return False
                for kk in keys:
                    self._decide(kk, True)
                batch, keys = [], []
        return True

    def _decide(self, key, ok: bool):
        if len(self._decided) >= 16 * MEMORY:
            self._decided.clear()
        self._decided[key] = ok

    def valid(self, R) -> bool:
        """The robots at R (nR, 3) leave a stable rest shape meeting every tightened limit.

        Remembered per configuration (bitwise): a search checks a quarter of its states more
        than once (measured: 1,695 of 6,522 on a generated free-end problem; OMPL checks a
        motion's end state again as a tree node), and a repeat is answered as first decided.
        ``calls`` counts the states decided, ``repeats`` the answers from memory."""
        R = np.asarray(R, float)
        key = R.tobytes()
        known = self._decided.get(key)
        if known is not None:
            self.repeats += 1
            return known
        self.calls += 1
        P = self.shape(R)
        ok = P is not None and self.worst(P)[0] <= 0.0
        self._decide(key, ok)
        return ok
