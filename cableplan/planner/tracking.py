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
    """SX Function (tau-Taylor coefficients of the outputs (ny,), s = 1/T) -> (the robots'
    positions (3 nR,), their Jacobian in the coefficients (3 nR, ny)) at one instant, by the
    exact map and SX's AD (cached on the flat map)."""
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
    R = ca.vertcat(*[J["P"][r.point].c[0] for r in problem.system.robots])
    f = ca.Function("robot_positions", [ytau, s], [R, ca.jacobian(R, ytau)])
    fm._robot_positions_fn = f
    return f


def _residual(problem, basis, order, tau, T, start, goal):
    """(function x, target -> (error, Jacobian), nfree): the robots' position error at
    ``tau``.

    The outputs' Taylor coefficients at the instants are affine in the free control points
    ``x`` (Y = Y0 + D x, D from the spline's Taylor matrices); the robots' positions and
    their Jacobian in Y come from one SX function mapped over the instants, and the error's
    Jacobian is their product with D, exactly (the chain rule through a linear map).  The
    same numbers (1e-11 relative) as the MX Jacobian of the whole residual it replaces,
    which took 94 ms an evaluation on a 9-point, 2-robot cable of derivative order 12
    (suite seed 89) where this takes 7 ms."""
    outs = list(problem.flatmap.outputs)
    r = order + 1
    nfree = basis.size - 2 * r
    nR = len(problem.system.robots)
    N, nq = tau.size, len(outs)
    ny = 3 * (order + 1) * nq
    Bk = basis.taylor_matrices(tau, order)  # [(N, size)] per k
    # Y[i, 3 (K+1) iq + 3 k + c] = sum_j Bk[k][i, j] C_q[j, c];  x[3 nfree iq + nfree c + j]
    # holds C_q[r + j, c] (column-major blocks, as the callers lay them out)
    Y0 = np.zeros((N, ny))
    D = np.zeros((N, ny, 3 * nfree * nq))
    for iq, q in enumerate(outs):
        fixed = np.zeros((basis.size, 3))
        fixed[:r] = start[q]
        fixed[basis.size - r:] = goal[q]
        for k in range(order + 1):
            row = 3 * (order + 1) * iq + 3 * k
            Y0[:, row:row + 3] = Bk[k] @ fixed
            for c in range(3):
                col = 3 * nfree * iq + nfree * c
                D[:, row + c, col:col + nfree] = Bk[k][:, r:r + nfree]
    fmap = _robot_function(problem).map(N)
    srow = np.full((1, N), 1.0 / float(T))

    def F(x, target):
        Y = Y0 + D @ x  # (N, ny)
        R, JR = fmap(Y.T, srow)  # (3 nR, N), (3 nR, ny N)
        e = (np.asarray(R) - target).T.ravel()  # instant by instant, as ca.vec of (3 nR, N)
        JR = np.asarray(JR).reshape(3 * nR, N, ny).transpose(1, 0, 2)  # (N, 3 nR, ny)
        return e, np.matmul(JR, D).reshape(N * 3 * nR, -1)

    return F, nfree


def _snap_residual(basis, order: int, C0: dict, outs) -> tuple[np.ndarray, np.ndarray]:
    """(A, c) with the outputs' snap (the integral of the squared 4th derivative in tau, the
    planner's snap term up to its constant factor) = |A x + c|^2 + const, ``x`` the free
    control points in track_robots' layout (C0's rest control points fixed): per output and
    coordinate x^T G x + 2 b^T x + const with G = L L^T the Gram block of the free points,
    so A = L^T (block diagonal) and c = L^-1 b."""
    r = order + 1
    nfree = basis.size - 2 * r
    G = basis.gram(4)
    Gff = G[r:r + nfree, r:r + nfree]
    L = np.linalg.cholesky(0.5 * (Gff + Gff.T))
    nb = 3 * len(outs)
    A = np.zeros((nb * nfree, nb * nfree))
    c = np.zeros(nb * nfree)
    for iq, q in enumerate(outs):
        fixed = np.array(C0[q], float, copy=True)
        fixed[r:r + nfree] = 0.0
        for k in range(3):
            i = (3 * iq + k) * nfree
            A[i:i + nfree, i:i + nfree] = L.T
            c[i:i + nfree] = np.linalg.solve(L, G[r:r + nfree] @ fixed[:, k])
    return A, c


def track_robots(problem, basis, order: int, C0: dict, robots: np.ndarray, tau: np.ndarray,
                 T: float, max_iter: int = 30, tol: float = 2e-4, smooth: float = 0.0,
                 snap_ref: float | None = None):
    """Control points {point: (basis.size, 3)} whose exact map puts the robots on ``robots``
    (N, nR, 3) at normalized instants ``tau`` (N,), starting from ``C0`` (whose first and
    last ``order + 1`` control points, the rest states, are kept).

    ``smooth`` > 0 adds the outputs' snap to the least squares (see SMOOTH_WEIGHTS in
    guide.py): weighted so that a snap of ``snap_ref`` (default: C0's) counts as much as a
    robots' RMS error of ``sqrt(smooth)`` mm; the fit then trades the robots' distance to
    their path for smoother outputs.

    Returns (coeffs, info): ``info['rms_m']`` the robots' RMS position error before and after,
    ``info['iterations']``, ``info['snap']`` the snap before and after (the units of
    ``snap_ref``).  Stops at an RMS error below ``tol`` m (without ``smooth``) or when the
    least squares stop decreasing; never returns a worse fit than ``C0``.
    """
    outs = list(problem.flatmap.outputs)
    r = order + 1
    start = {q: C0[q][0] for q in outs}
    goal = {q: C0[q][-1] for q in outs}
    F, nfree = _residual(problem, basis, order, np.asarray(tau, float), float(T), start, goal)
    target = np.transpose(np.asarray(robots, float), (1, 2, 0)).reshape(-1, len(tau))
    x = np.concatenate([C0[q][r:r + nfree].ravel(order="F") for q in outs])
    As, cs, mu = None, None, 0.0
    if smooth > 0.0:
        As, cs = _snap_residual(basis, order, C0, outs)
        rs = As @ x + cs
        snap_ref = float(rs @ rs) if snap_ref is None else float(snap_ref)
        mu = smooth * 1e-6 * target.size / max(snap_ref, 1e-300)
        tol = 0.0

    def snap(x):
        if As is None:
            return None
        rs = As @ x + cs
        return float(rs @ rs)

    def ev(x):
        e, J = F(x, target)
        if not np.all(np.isfinite(e)):
            return np.inf, e, None
        if As is not None:
            rs = np.sqrt(mu) * (As @ x + cs)
            return (float(e @ e + rs @ rs), np.concatenate([e, rs]),
                    np.vstack([J, np.sqrt(mu) * As]))
        return float(e @ e), e, J

    x_start = x.copy()

    cost, e, J = ev(x)
    cost0, lam, it = cost, 1e-3, 0
    for it in range(1, max_iter + 1):
        if not np.isfinite(cost) or np.sqrt(cost / e.size) < tol:
            break
        A, g = J.T @ J, J.T @ e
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
    n = max(target.size, 1)

    def rms(x, c):  # the robots' RMS error (the cost itself without smoothing)
        if As is None:
            return float(np.sqrt(c / n))
        e, _ = F(x, target)
        return float(np.sqrt(e @ e / n))

    if not np.isfinite(cost) or cost > cost0:
        x, cost = x_start, cost0
        out = {q: np.array(C0[q], float) for q in outs}
    return out, {"rms_m": (rms(x_start, cost0), rms(x, cost)), "iterations": it,
                 "snap": (snap(x_start), snap(x)), "snap_ref": snap_ref}
