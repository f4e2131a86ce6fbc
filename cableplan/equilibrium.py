"""Rest configurations: from robot positions (statics solve) or from output positions (the map).

Users give start and goal by robot positions because the chain is extremely sensitive: a 0.1 mm
change in the spacing of two output points moves the robots by centimetres.  The statics are
solved as the minimum of the potential energy (gravity + springs) over the free points, with an
analytic gradient and Hessian, so the result is the *stable* rest shape to machine precision.

:class:`Statics` is the reusable solver: a damped Newton method on the energy (the Hessian
shifted until positive definite, a backtracking line search), warm-started from a nearby rest
shape.  Along a path of robot positions (:meth:`Statics.along`) each shape starts from the
previous one (continuation), which is how the planner's quasi-static initial guess and its
collision-free front end follow the equilibrium manifold.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs
from scipy.optimize import minimize

from .errors import EquilibriumError
from .model import CableSystem

__all__ = ["Statics", "equilibrium_from_robots", "equilibrium_from_outputs", "check_tensions",
           "rest_state"]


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


class Statics:
    """The potential energy of a cable with its robot points held, and its stable minimum.

    Parameters
    ----------
    system : the cable and robots (the robots' points are the held ones).

    Notes
    -----
    Energy ``E(P) = g sum_i m_i z_i + sum_s k_s (|d_s| - l_s)^2 / 2`` over the free points (the
    robots' own mass does not move them: they are held).  Gradient and Hessian are assembled
    from the segments' 3x3 blocks (vectorized); the solve is Newton's method with a Hessian
    shifted to be positive definite and a backtracking line search on ``E``, so every step
    descends and the result is a local minimum (a stable rest shape).
    """

    def __init__(self, system: CableSystem):
        self.system = system
        n = system.n
        self.held = [r.point - 1 for r in system.robots]  # 0-based, in robot order
        self.free = np.array([i for i in range(n) if i not in self.held], dtype=int)
        self.anchor = (None if system.anchor is None
                       else np.asarray(system.anchor.position, float))
        a, b, k, l = [], [], [], []
        if system.anchor is not None:
            a.append(-1), b.append(0), k.append(system.anchor.stiffness)
            l.append(system.anchor.rest_length)
        for s in range(n - 1):
            a.append(s), b.append(s + 1), k.append(system.stiffness[s])
            l.append(system.rest_lengths[s])
        self.sa, self.sb = np.array(a), np.array(b)
        self.k, self.l = np.array(k, float), np.array(l, float)
        self.weight = system.gravity * np.asarray(system.masses, float)
        # the constant force on each point the springs balance: its weight (m g e3) at rest;
        # in a moving frame, m (g e3 + a) + c v (see :meth:`solve`'s ``loads``)
        loads = np.zeros((n, 3))
        loads[:, 2] = self.weight
        self.loads = loads
        self._eye3 = np.eye(3)
        # position in the free-variable vector of each segment end (-1: held or anchor)
        idx = -np.ones(n + 1, dtype=int)
        idx[self.free] = np.arange(self.free.size)
        self._ia = np.where(self.sa >= 0, idx[np.maximum(self.sa, 0)], -1)
        self._ib = idx[self.sb]
        # incidence of the segments on the free points: grad = inc^T dE/dd
        self._inc = np.zeros((self.sa.size, self.free.size))
        for s, (ia_, ib_) in enumerate(zip(self._ia, self._ib)):
            if ib_ >= 0:
                self._inc[s, ib_] += 1.0
            if ia_ >= 0:
                self._inc[s, ia_] -= 1.0
        # where each segment's 3x3 block lands in the free points' Hessian (flat indices)
        m = self.free.size
        rows, signs, segs = [], [], []
        ij = np.arange(3)
        for s, (ia_, ib_) in enumerate(zip(self._ia, self._ib)):
            for u, v, sg in ((ia_, ia_, 1.0), (ib_, ib_, 1.0), (ia_, ib_, -1.0), (ib_, ia_, -1.0)):
                if u >= 0 and v >= 0:
                    r_ = (3 * u + ij)[:, None] * (3 * m) + (3 * v + ij)[None, :]
                    rows.append(r_.ravel())
                    signs.append(np.full(9, sg))
                    segs.append(s)
        self._hess_layout = ((np.concatenate(rows) if rows else np.zeros(0, int)),
                             (np.concatenate(signs) if signs else np.zeros(0)),
                             np.array(segs, dtype=int))

    # -- energy ---------------------------------------------------------------------------
    @property
    def loads(self) -> np.ndarray:
        return self._loads

    @loads.setter
    def loads(self, value):
        self._loads = np.asarray(value, float)
        self._loads_free = self._loads[self.free]
        self._load_scale = max(1.0, float(np.abs(self._loads).max()))

    def _positions(self, P):
        """(S, 3) segment vectors d_s = P[b] - P[a] (the anchor for a = -1): the segments are
        the chain's, in order (b = a + 1)."""
        d = P[1:] - P[:-1]
        if self.anchor is None:
            return d
        return np.concatenate([(P[0] - self.anchor)[None], d])

    def energy(self, P: np.ndarray, hessian: bool = True):
        """(E, grad (3 m,), H (3 m, 3 m) or None) over the m free points of positions P (n, 3)."""
        d = self._positions(P)
        L = np.sqrt(np.einsum("ij,ij->i", d, d))
        stretch = L - self.l
        E = float(np.einsum("ij,ij->", self._loads_free, P[self.free])) + 0.5 * float(
            self.k @ (stretch * stretch))
        kt = self.k * (1.0 - self.l / L)
        gs = kt[:, None] * d  # dE/d(d_s)
        grad = self._inc.T @ gs + self._loads_free
        if not hessian:
            return E, grad.ravel(), None
        Hd = (self.k * self.l / L ** 3)[:, None, None] * (d[:, :, None] * d[:, None, :])
        Hd += kt[:, None, None] * self._eye3
        idx, sign, seg = self._hess_layout
        m = self.free.size
        H = np.bincount(idx, weights=sign * Hd.reshape(-1, 9)[seg].ravel(),
                        minlength=9 * m * m)
        return E, grad.ravel(), H.reshape(3 * m, 3 * m)

    # -- solve ----------------------------------------------------------------------------
    def _fixed(self, robot_positions) -> dict:
        out = {}
        for r in self.system.robots:
            if r.name not in robot_positions:
                raise EquilibriumError(f"no position given for robot {r.name}")
            out[r.point - 1] = np.asarray(robot_positions[r.name], float)
        return out

    def solve(self, robot_positions: dict, guess: np.ndarray | None = None,
              tol: float = 1e-10, max_iter: int = 60, loads=None) -> np.ndarray:
        """Stable rest positions (n, 3) with the robots at ``robot_positions``
        ({name: (3,)}), Newton from ``guess`` (n, 3) or from a sagging line.

        ``loads`` (n, 3): the force each point's springs must balance, N (default its weight
        ``m g e3``; the quasi-dynamic guess passes ``m (g e3 + a) + c v``, the shape that
        moves with accelerations ``a``).  Raises EquilibriumError when the statics do not
        converge or the shape found is unstable.  No tension check here (see
        :func:`check_tensions`).
        """
        if loads is not None:
            saved = self.loads
            self.loads = np.asarray(loads, float)
            try:
                return self.solve(robot_positions, guess, tol, max_iter)
            finally:
                self.loads = saved
        fixed = self._fixed(robot_positions)
        P = (_initial_guess(self.system, fixed) if guess is None
             else np.array(guess, float, copy=True))
        for i, p in fixed.items():
            P[i] = p
        if self.free.size == 0:
            return P
        scale = self._load_scale
        H = self._newton(P, tol * scale, max_iter)
        if H is None:  # a hard start (a far guess): scipy's trust region, then Newton again
            P = self._trust_region(P if guess is not None else
                                   _initial_guess(self.system, fixed))
            H = self._newton(P, tol * scale, max_iter)
        if H is None or not np.all(np.isfinite(P)):
            raise EquilibriumError("the statics did not converge: no rest shape for these "
                                   "robot positions")
        # stable: the Hessian positive definite (its Cholesky exists, a few microseconds),
        # or semi-definite to rounding (the eigenvalues, only when the Cholesky fails)
        if dpotrf(H)[1] != 0 and np.linalg.eigvalsh(H).min() < -1e-9:
            raise EquilibriumError("the rest shape for these robot positions is unstable")
        return P

    def _newton(self, P, gtol, max_iter):
        """In place: damped Newton on the free points; the energy's Hessian at the converged
        P when |grad| <= gtol, else None.  A trial point's energy is evaluated with its
        gradient and Hessian: accepted (nearly always the full step), they are the next
        iteration's, one evaluation per Newton step instead of two."""
        free = self.free
        E, g, H = self.energy(P)
        for _ in range(max_iter):
            gn = np.abs(g).max()
            if not np.isfinite(gn):
                return None
            if gn <= gtol:
                return H
            shift = 0.0
            for _ in range(30):  # LAPACK's Cholesky directly (scipy's wrappers cost more
                c, info = dpotrf(H + shift * np.eye(H.shape[0]) if shift else H)  # than it)
                if info == 0:
                    break
                shift = max(2.0 * shift, 1e-6 * max(1.0, np.abs(H).max()))
            else:
                return None
            step = -dpotrs(c, g)[0].reshape(-1, 3)
            x0 = P[free].copy()
            t, slope = 1.0, float(g @ step.ravel())
            while t > 1e-10:
                P[free] = x0 + t * step
                E1, g1, H1 = self.energy(P)
                if np.isfinite(E1) and E1 <= E + 1e-4 * t * slope + 1e-15 * abs(E):
                    break
                t *= 0.5
            else:
                P[free] = x0
                return None
            E, g, H = E1, g1, H1
        return H if np.abs(g).max() <= gtol else None

    def _trust_region(self, P):
        free = self.free

        def unpack(x):
            Q = P.copy()
            Q[free] = x.reshape(-1, 3)
            return Q

        cache = {}

        def f(x):
            key = x.tobytes()
            if key not in cache:
                cache.clear()
                cache[key] = self.energy(unpack(x))
            return cache[key]

        res = minimize(lambda x: f(x)[0], P[free].ravel(), jac=lambda x: f(x)[1],
                       hess=lambda x: f(x)[2], method="trust-exact",
                       options={"gtol": 1e-13, "maxiter": 2000})
        return unpack(res.x)

    def along(self, robot_path: np.ndarray, guess: np.ndarray | None = None,
              loads=None) -> np.ndarray:
        """Rest shapes (N, n, 3) along robot positions ``robot_path`` (N, nR, 3), robots in
        ``system.robots`` order; each solve starts from the previous shape (continuation).
        ``loads``: (N, n, 3) per sample (see :meth:`solve`), default the weights.

        A step that does not converge from the previous shape is split in two (up to 6
        times), so a coarse path still follows one branch of the equilibrium manifold.
        """
        names = [r.name for r in self.system.robots]
        out = np.zeros((len(robot_path), self.system.n, 3))
        prev_R, prev_P = None, guess
        for i, R in enumerate(np.asarray(robot_path, float)):
            W = None if loads is None else loads[i]
            if prev_P is None:
                out[i] = prev_P = self.solve(dict(zip(names, R)), loads=W)
            else:
                out[i] = prev_P = self._continue(prev_R, prev_P, R, names, 0, W)
            prev_R = R
        return out

    def _continue(self, R0, P0, R1, names, depth, W=None):
        try:
            return self.solve(dict(zip(names, R1)), guess=P0 + self._shift(R0, R1, P0),
                              max_iter=40, loads=W)
        except EquilibriumError:
            if depth >= 6 or R0 is None:
                raise
            Rm = 0.5 * (R0 + R1)
            Pm = self._continue(R0, P0, Rm, names, depth + 1, W)
            return self._continue(Rm, Pm, R1, names, depth + 1, W)

    def _shift(self, R0, R1, P0):
        """Predictor: move the free points with the mean displacement of the robots."""
        if R0 is None:
            return 0.0
        return (np.asarray(R1) - np.asarray(R0)).mean(axis=0)[None, :] * \
            np.isin(np.arange(self.system.n), self.free)[:, None]


def rest_state(system: CableSystem, P: np.ndarray) -> dict:
    """The rest state of shapes ``P`` (N, n, 3) (or (n, 3)) in :meth:`FlatMap.evaluate`'s layout
    (the quantities the limits read): ``p``, ``tension`` (N, S) and, per robot, ``thrust``,
    ``thrust_vector``, ``tilt`` and a zero ``omega``.

    At rest each robot's thrust vector balances its weight and the springs' pull (eq. 2a with
    no acceleration): ``f_q = m̄_q g e3 - F_q + F_{q-1}``.
    """
    P = np.asarray(P, float)
    if P.ndim == 2:
        P = P[None]
    N = P.shape[0]
    F, F0 = system.segment_forces(P)  # F[:, s-1]: force of segment s on point s
    out = {"p": P, "tension": system.tensions(P), "robots": {}}
    g = system.gravity
    for r in system.robots:
        q = r.point
        f = np.zeros((N, 3))
        f[:, 2] = system.point_mass_total(q) * g
        if q <= system.n - 1:
            f -= F[:, q - 1]
        if q >= 2:
            f += F[:, q - 2]
        elif F0 is not None:
            f -= F0
        thrust = np.linalg.norm(f, axis=1)
        out["robots"][r.name] = {
            "thrust": thrust, "thrust_vector": f,
            "tilt": np.arccos(np.clip(f[:, 2] / np.maximum(thrust, 1e-300), -1.0, 1.0)),
            "omega": np.zeros((N, 3))}
    return out


def equilibrium_from_robots(system: CableSystem, robot_positions: dict,
                            tension_min: float | None = 0.0) -> np.ndarray:
    """Stable rest positions (n, 3) of every point with the robots held at given positions.

    ``robot_positions`` maps robot name -> (3,) position.  Raises EquilibriumError when the
    statics have no solution or a segment's tension is below ``tension_min``.
    """
    P = Statics(system).solve(robot_positions)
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
