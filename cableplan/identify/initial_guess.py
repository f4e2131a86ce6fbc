"""The initial guess of the identification: an equation-error least-squares fit.

The equations of motion are linear in (stiffness, damping); smoothing both sides with one
Gaussian kernel keeps them exact while averaging out the noise.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import nnls

from ..errors import ProblemError
from .prepare import Prepared

__all__ = ["equation_error_guess"]


def equation_error_guess(prep: Prepared, masses, rest, gravity, n_damp, sigma=0.2):
    """Initial guess: least squares (non-negative) of the equations of motion, which are linear
    in (k, c): m a + m g e_z = sum_s k_s G_s(p) - c v.  Both sides are convolved with the same
    Gaussian kernel K (``sigma`` s), which keeps the equation exact (K * a = K'' * p, K * v =
    K' * p) while averaging out the noise; the regressors G_s are computed from the raw positions.
    Returns (k, c) or raises ProblemError."""
    from scipy.ndimage import gaussian_filter1d

    P, dt = prep.P, prep.dt
    N, n = P.shape[:2]
    sg = max(sigma / dt, 1.0)
    A = gaussian_filter1d(P, sg, axis=0, order=2, mode="nearest") / dt ** 2
    V = gaussian_filter1d(P, sg, axis=0, order=1, mode="nearest") / dt
    d = P[:, 1:] - P[:, :-1]                           # (N, n-1, 3)
    L = np.linalg.norm(d, axis=-1, keepdims=True)
    G = gaussian_filter1d((1 - rest[None, :, None] / L) * d, sg, axis=0, mode="nearest")
    ni = n - 2
    edge = int(math.ceil(4 * sg))
    use = prep.ok_state.copy()
    use[:edge] = use[N - edge:] = False
    if use.sum() < 10:
        use = prep.ok_state
    nth = n - 1 + n_damp
    rows, rhs = [], []
    for i in range(ni):                                # inner point i+2 (0-based index p)
        p = i + 1
        Phi = np.zeros((N, 3, nth))
        Phi[:, :, p - 1] = -G[:, p - 1]                # segment p-1 (joining p-1, p) on point p
        Phi[:, :, p] = G[:, p]                         # segment p (joining p, p+1)
        Phi[:, :, n - 1 + (0 if n_damp == 1 else i)] = -V[:, p]
        b = A[:, p] + np.array([0, 0, gravity])
        rows.append(Phi[use].reshape(-1, nth) / masses[p])
        rhs.append(b[use].ravel())
    Phi = np.vstack(rows)
    b = np.concatenate(rhs)
    scale = np.maximum(np.linalg.norm(Phi, axis=0), 1e-300)
    sol, _ = nnls(Phi / scale, b)
    sol = sol / scale
    k, c = sol[:n - 1], sol[n - 1:]
    k = np.where(k > 0, k, np.nan)
    if not np.isfinite(k).any():
        raise ProblemError("data", "recorded motion from which the stiffness "
                           "can be estimated (the equation-error fit found none)")
    k = np.where(np.isfinite(k), k, np.nanmedian(k))
    c = np.maximum(c, 1e-6)
    return k, c
