"""The robot-tracking fit: output splines whose exact flatness map puts the robots on a path.

The quasi-static guess fits the flat outputs to rest shapes; on a sensitive chain a
micrometre of fitting error in the outputs moves the robots by centimetres (measured: c3
carried round a thin cylinder in 6 s, the rest-shape fit asked 144 N of one robot), and rest
shapes are not the moving shapes.  This fit turns the sensitivity around: it adjusts the free
control points so that the robots that the *exact* map computes from the outputs (with their
derivatives, so every inertial and damping force is in) follow the robot path of the guess:
Levenberg-Marquardt on the robots' position error at a set of instants, the Jacobian from
CasADi's AD of the map.  The start and goal (rest) control points stay fixed.  Measured on
that c3 case: the robots' RMS error from 83 mm to 1.2 mm in 30 iterations, and the guess
then met every limit.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..jets import Jet

__all__ = ["track_robots"]


def _robot_function(problem):
    """SX Function (tau-Taylor coefficients of the outputs (ny,), s = 1/T) -> the robots'
    positions (3 nR,) at one instant, by the exact map (cached on the flat map)."""
    fm = problem.flatmap
    f = getattr(fm, "_robot_positions_fn", None)
    if f is not None:
        return f
    K, outs = fm.order, list(fm.outputs)
    ytau = ca.SX.sym("ytau", 3 * (K + 1) * len(outs))
    s = ca.SX.sym("s")
    pts = {q: Jet([ytau[3 * (K + 1) * i + 3 * k: 3 * (K + 1) * i + 3 * k + 3] * s ** k
                   for k in range(K + 1)]) for i, q in enumerate(outs)}
    yaws = {r.name: Jet([ca.SX(0.0)] * (K + 1)) for r in problem.system.robots}
    J = fm.jets(pts, yaws)
    f = ca.Function("robot_positions", [ytau, s],
                    [ca.vertcat(*[J["P"][r.point].c[0] for r in problem.system.robots])])
    fm._robot_positions_fn = f
    return f


def _residual(problem, basis, order, tau, T, start, goal):
    """(Function x -> (error, Jacobian), nfree): the robots' position error at ``tau``."""
    outs = list(problem.flatmap.outputs)
    r = order + 1
    nfree = basis.size - 2 * r
    X = ca.MX.sym("x", 3 * nfree * len(outs))
    target = ca.MX.sym("target", 3 * len(problem.system.robots), tau.size)
    Bk = [ca.DM(M) for M in basis.taylor_matrices(tau, order)]
    blocks = []
    for i, q in enumerate(outs):
        free = ca.reshape(X[3 * nfree * i: 3 * nfree * (i + 1)], nfree, 3)
        C = ca.vertcat(ca.repmat(ca.DM(start[q]).T, r, 1), free,
                       ca.repmat(ca.DM(goal[q]).T, r, 1))
        for k in range(order + 1):
            blocks.append(ca.mtimes(Bk[k], C).T)
    Y = ca.vertcat(*blocks)
    R = _robot_function(problem).map(tau.size)(Y, ca.DM.ones(1, tau.size) / T)
    e = ca.vec(R - target)
    return ca.Function("track", [X, target], [e, ca.jacobian(e, X)]), nfree


def track_robots(problem, basis, order: int, C0: dict, robots: np.ndarray, tau: np.ndarray,
                 T: float, max_iter: int = 30, tol: float = 2e-4):
    """Control points {point: (basis.size, 3)} whose exact map puts the robots on ``robots``
    (N, nR, 3) at normalized instants ``tau`` (N,), starting from ``C0`` (whose first and
    last ``order + 1`` control points, the rest states, are kept).

    Returns (coeffs, info): ``info['rms_m']`` the robots' RMS position error before and after,
    ``info['iterations']``.  Stops at an RMS error below ``tol`` m or when the error stops
    decreasing; never returns a worse fit than ``C0``.
    """
    outs = list(problem.flatmap.outputs)
    r = order + 1
    start = {q: C0[q][0] for q in outs}
    goal = {q: C0[q][-1] for q in outs}
    F, nfree = _residual(problem, basis, order, np.asarray(tau, float), float(T), start, goal)
    target = np.transpose(np.asarray(robots, float), (1, 2, 0)).reshape(-1, len(tau))
    x = np.concatenate([C0[q][r:r + nfree].ravel(order="F") for q in outs])

    def ev(x):
        e, J = F(x, target)
        e = np.asarray(e).ravel()
        if not np.all(np.isfinite(e)):
            return np.inf, e, None
        return float(e @ e), e, J

    cost, e, J = ev(x)
    cost0, lam, it = cost, 1e-3, 0
    for it in range(1, max_iter + 1):
        if not np.isfinite(cost) or np.sqrt(cost / e.size) < tol:
            break
        Jd = np.asarray(ca.densify(J))
        A, g = Jd.T @ Jd, Jd.T @ e
        d2 = np.maximum(np.diag(A), 1e-300)
        improved = False
        for _ in range(12):
            try:
                step = -np.linalg.solve(A + lam * np.diag(d2), g)
            except np.linalg.LinAlgError:
                lam *= 4.0
                continue
            c1, e1, J1 = ev(x + step)
            if c1 < cost:
                improved = c1 < 0.999 * cost
                x, cost, e, J = x + step, c1, e1, J1
                lam = max(lam / 3.0, 1e-9)
                break
            lam *= 4.0
        if not improved:
            break
    out = {}
    for i, q in enumerate(outs):
        C = np.array(C0[q], float, copy=True)
        C[r:r + nfree] = x[3 * nfree * i: 3 * nfree * (i + 1)].reshape(nfree, 3, order="F")
        out[q] = C
    n = max(e.size, 1)
    if not np.isfinite(cost) or cost > cost0:
        return {q: np.array(C0[q], float) for q in outs}, {
            "rms_m": (float(np.sqrt(cost0 / n)), float(np.sqrt(cost0 / n))), "iterations": it}
    return out, {"rms_m": (float(np.sqrt(cost0 / n)), float(np.sqrt(cost / n))),
                 "iterations": it}
