"""The objective's formation and jerk terms: the formation's reference and the Gauss-Newton
Hessian of the objective-Hessian solvers (the terms themselves are built in
:meth:`Planner._build`)."""
from __future__ import annotations

import hashlib
import inspect

import casadi as ca
import numpy as np

__all__ = ["objective_hessian", "formation_ref", "taylor_jacobian", "instant_blocks",
           "FORMATION_LENGTH", "JERK_REF", "JerkHessian"]

FORMATION_LENGTH = 0.05  # m: a formation deviation of this size costs objective.formation
#: m/s^3: the robots' jerk of this size (root mean square over the instants, summed over the
#: robots) costs objective.jerk
JERK_REF = 1.0


def taylor_jacobian(Ytau, X, P) -> ca.DM:
    """d vec(Ytau) / dX, sparse: constant, because the instants' Taylor coefficients Ytau
    are linear in the decision variables X (P: the NLP's parameters Ytau is built from)."""
    J = ca.Function("JY", [X, P], [ca.jacobian(ca.vec(Ytau), X)])
    return ca.sparsify(J(np.zeros(X.numel()), np.zeros(P.numel())))


def instant_blocks(planner, Hs) -> ca.MX:
    """``sum_k JY_k^T H_k JY_k``: per-instant blocks ``Hs`` (ny, ny N) in the instants' Taylor
    coefficients, as a matrix in X (JY: :func:`taylor_jacobian`, constant)."""
    Ytau, X, P = planner._deriv_args[:3]
    JY = taylor_jacobian(Ytau, X, P)
    blocks = ca.diagcat(*ca.horzsplit(Hs, planner.inst.size1_in(0)))
    return ca.mtimes([JY.T, blocks, JY])


def at_instants(planner, fun) -> ca.MX:
    """``fun`` (y, s, yaw, theta) -> (r, c) mapped over the planner's instants: (r, c N)."""
    Ytau, _, _, s, yawp, TP, _ = planner._deriv_args
    N = planner.N
    return fun.map(N)(Ytau, ca.repmat(s, 1, N), ca.repmat(yawp, 1, N), ca.repmat(TP, 1, N))


def objective_hessian(planner):
    """The objective's Hessian in X: exact for the snap/time/thrust/path terms, Gauss-Newton
    for the formation and jerk terms (no second derivatives of the flatness chain)."""
    X = planner.nlp["x"]
    gn = []  # (per-instant residual Function of (y, s, yaw, theta), weight of its |.|^2)
    if planner._form_resid is not None:
        gn.append((lambda *a: planner.inst(*a)[2],
                   planner._form_weight / FORMATION_LENGTH ** 2))
    if planner._jerk_weight is not None:
        gn.append((planner.inst_jerk, planner._jerk_weight))
    if not gn:
        return ca.hessian(planner.nlp["f"], X)[0]
    # J^T J instant by instant: a residual r_k depends on X only through the instant's
    # Taylor coefficients y_k = JY_k X (JY constant), so J^T J = sum_k JY_k^T (A_k^T A_k)
    # JY_k with A_k = d r / d y at instant k (a small SX Jacobian, mapped over the instants)
    ytau = ca.SX.sym("y", planner.inst.size1_in(0))
    ss, yw = ca.SX.sym("s"), ca.SX.sym("yaw", planner.inst.size1_in(2))
    th = ca.SX.sym("theta", planner.inst.size1_in(3))
    AtA = 0
    for fun, weight in gn:
        A = ca.jacobian(fun(ytau, ss, yw, th), ytau)
        AtA = AtA + 2 * weight * ca.mtimes(A.T, A)
    M = at_instants(planner, ca.Function("AtA", [ytau, ss, yw, th], [AtA]))  # (ny, ny N)
    return ca.hessian(planner._f_base, X)[0] + instant_blocks(planner, M)


def formation_ref(planner, start, goal) -> np.ndarray:
    """The reference formation at the instants (flattened like ``form_ref``): the robots'
    positions relative to the first robot at rest at the start and at the goal, blended
    by 10 s^3 - 15 s^4 + 6 s^5 of the normalized time s (constant with a free goal)."""
    robots = planner.problem.system.robots
    if len(robots) < 2:
        return np.zeros(0)

    def rel(outputs, which):
        Pr = planner._check_rest(outputs, which)["p"][0]
        return np.concatenate([Pr[r.point - 1] - Pr[robots[0].point - 1]
                               for r in robots[1:]])

    a = rel(start, "start")
    b = rel(goal, "goal") if goal is not None else a
    u = planner.tau
    blend = u ** 3 * (10 - 15 * u + 6 * u ** 2)
    return (a[:, None] + (b - a)[:, None] * blend[None, :]).ravel(order="F")


class JerkHessian:
    """The exact Hessian in X of the objective's jerk term, instant by instant, for the
    warm-start SQP (callbacks.LagrangianHessian): ``w sum_k JY_k^T d2|j(y_k)|^2/dy2 JY_k``.
    CasADi's Hessian of the whole mapped term goes through the flatness map at every
    instant: 46 ms a call on c1 (the rest of the objective's Hessian 0.05 ms), the warm
    re-solve 22 -> 167 ms.  The per-instant Hessian is compiled (its own library, cached
    like the others) and serves once it is there; until then, and for per-instant Hessians
    over hessian.MAX_INSTRUCTIONS (gcc would take minutes: generated s93's has 2.1 million
    instructions, s38's 0.65 million), it serves interpreted."""

    def __init__(self, planner):
        self.pl = planner
        inst = planner.inst_jerk
        code = inspect.getsource(JerkHessian._instant)
        self.key = f"{inst.serialize()}|{code}"
        self.name = f"cp_hj_{hashlib.sha1(self.key.encode()).hexdigest()[:10]}"
        self._lib_fn = None
        self._assembled = {}
        self.pending = False
        self._fn = None

    def _instant(self) -> ca.Function:
        """(y, s, yaw, theta) -> d2 |jerk|^2 / dy2 at one instant (ny x ny; built once)."""
        if self._fn is not None:
            return self._fn
        pl = self.pl
        y, s = ca.SX.sym("y", pl.inst.size1_in(0)), ca.SX.sym("s")
        yaw, th = ca.SX.sym("yaw", pl.inst.size1_in(2)), ca.SX.sym("theta", pl.inst.size1_in(3))
        H = ca.hessian(ca.sumsqr(pl.inst_jerk(y, s, yaw, th)), y)[0]
        self._fn = ca.Function(self.name, [y, s, yaw, th], [H])
        return self._fn

    def function(self, wait: bool = False) -> ca.Function | None:
        """(X, P) -> the term's Hessian with the compiled per-instant Hessian, when cached
        (else None; a background compile is started, with compiled constraint derivatives;
        ``wait``: compiled now, gcc about 14 s on c1; see hessian.load_instant_library)."""
        if self._lib_fn is None:
            from .hessian import load_instant_library
            self._lib_fn, self.pending = load_instant_library(
                self.pl, self.key, self.name, self._instant, self.pending, wait=wait,
                what="jerk Hessian")
            if self._lib_fn is None:
                return None
        return self.assemble(True)

    def assemble(self, compiled: bool) -> ca.Function:
        """The mapped, assembled Hessian, with the compiled or the interpreted per-instant
        one."""
        if compiled not in self._assembled:
            pl = self.pl
            hk = self._lib_fn if compiled else self._instant()
            H = pl._jerk_weight * instant_blocks(pl, at_instants(pl, hk))
            self._assembled[compiled] = ca.Function("hess_jerk", [pl.nlp["x"], pl.nlp["p"]],
                                                    [H])
        return self._assembled[compiled]
