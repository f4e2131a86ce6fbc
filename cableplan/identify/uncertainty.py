"""Standard errors of the identified parameters.

Gauss-Newton covariance of theta with the fitted initial states as nuisance parameters (projected
out per window), corrected for the time correlation of the residuals (Newey-West, Bartlett
window).  Linearized: optimistic for the least observable (stiffest) segment.
"""
from __future__ import annotations

import numpy as np

__all__ = ["hac_cov", "parameter_stderr"]


def hac_cov(J, r, ncols, nth, bandwidth):
    """Sandwich covariance of a least-squares estimate with residuals correlated in time.

    ``J`` (m, nth) and ``r`` (m,) hold the residuals column-major over ``ncols`` samples (each
    sample has m / ncols rows).  Newey-West with a Bartlett kernel of ``bandwidth`` samples.
    """
    rows = J.shape[0] // ncols
    Jt = J.reshape(ncols, rows, nth)
    rt = r.reshape(ncols, rows)
    S = np.einsum("trk,tr->tk", Jt, rt)                     # score per sample (ncols, nth)
    A = J.T @ J
    Om = S.T @ S
    for lag in range(1, int(bandwidth) + 1):
        w = 1.0 - lag / (bandwidth + 1.0)
        G = S[lag:].T @ S[:-lag]
        Om += w * (G + G.T)
    Ai = np.linalg.inv(A)
    return Ai @ Om @ Ai


def parameter_stderr(win_res, win_data, mapped, theta0, zk, X0_hat, xscale, nd: int, nw: int,
                     L: int, dt: float):
    """Standard errors of theta = theta0 exp(zk) (stiffness N/m then damping N s/m), a list.

    Gauss-Newton covariance of the free-running residuals (``win_res`` mapped over the ``nw``
    windows of ``L`` samples) with the fitted initial states ``X0_hat`` (nx, nw) as nuisance
    parameters when ``nd`` (projected out per window), corrected for the time correlation of
    the residuals by :func:`hac_cov` with a Bartlett window of 1 s (``dt`` s per sample).
    Raises ``numpy.linalg.LinAlgError`` when the normal matrix is singular.
    """
    import casadi as ca

    nth = theta0.size
    nx = X0_hat.shape[0]
    z = ca.MX.sym("z", nth)
    theta = theta0 * ca.exp(z)
    theta_hat = theta0 * np.exp(zk)
    xz = ca.MX.sym("x0", nx, nw)
    hj = 1e-6
    Rf = ca.Function("rf", [z, xz], [mapped(win_res, nw)(theta, xz, *win_data)])
    rf = np.array(ca.vec(Rf(zk, X0_hat))).ravel()
    J = np.column_stack([np.array(ca.vec(Rf(zk + hj * np.eye(nth)[i], X0_hat))).ravel()
                         for i in range(nth)])
    J = (J - rf[:, None]) / hj
    rows = rf.size // (L * nw)
    if nd:
        Jd = np.column_stack([np.array(ca.vec(Rf(zk, X0_hat + hj * xscale[i] * np.eye(nx)[
            :, [i]]))).ravel() for i in range(nx)])
        Jd = (Jd - rf[:, None]) / hj
        for j in range(nw):
            blk = slice(j * L * rows, (j + 1) * L * rows)
            A, B = Jd[blk], J[blk]
            J[blk] = B - A @ np.linalg.lstsq(A, B, rcond=None)[0]
    band = max(int(round(1.0 / dt)), 1)
    cov_z = hac_cov(J, rf, L * nw, nth, band)
    return (theta_hat * np.sqrt(np.maximum(np.diag(cov_z), 0))).tolist()
