"""IPOPT's Hessian of the Lagrangian for the homotopy cost of the identification.

``exact``: forward differences of the exact adjoint gradient, one per coordinate of (theta, one
window's initial state), all windows perturbed at once; ``mixed``: exact in theta, Gauss-Newton
in the initial states.
"""
from __future__ import annotations

__all__ = ["fd_hessian"]


def _window_hessian(win_res, win_data, X0m, xscale, theta0, nth, nd, mixed, h, hj):
    """The Hessian block (nth + nd, nth + nd) of one window's sum of squared residuals as a
    CasADi Function of (z, d_j, the window's measured state, the window's data)."""
    import casadi as ca

    nx = X0m.shape[0]
    zt = ca.MX.sym("zt", nth)
    dj = ca.MX.sym("dj", nd)
    x0m = ca.MX.sym("x0m", nx)
    data_s = [ca.MX.sym(f"data{i}", v.shape[0], win_res.size2_in(2 + i)) for i, v in
              enumerate(win_data)]

    def resid(zv, dv):
        return ca.vec(win_res(theta0 * ca.exp(zv), x0m + (xscale * dv if nd else 0), *data_s))

    eye_t = ca.DM.eye(nth)
    eye_d = ca.DM.eye(nd)
    if mixed:
        gt = ca.Function("gt", [zt, dj, x0m, *data_s],
                         [ca.gradient(ca.sumsqr(resid(zt, dj)), zt)])
        g0 = gt(zt, dj, x0m, *data_s)
        Htt = ca.horzcat(*[(gt(zt + h * eye_t[:, i], dj, x0m, *data_s) - g0) / h
                           for i in range(nth)])
        Htt = (Htt + Htt.T) / 2
        if nd:
            r0 = resid(zt, dj)
            J = ca.horzcat(*([(resid(zt + hj * eye_t[:, i], dj) - r0) / hj for i in range(nth)]
                             + [(resid(zt, dj + hj * eye_d[:, i]) - r0) / hj
                                for i in range(nd)]))
            GN = 2 * (J.T @ J)
            Hj = ca.blockcat([[Htt, GN[:nth, nth:]], [GN[nth:, :nth], GN[nth:, nth:]]])
        else:
            Hj = Htt
    else:
        xv = ca.vertcat(zt, dj)
        g = ca.Function("g", [zt, dj, x0m, *data_s],
                        [ca.gradient(ca.sumsqr(resid(zt, dj)), xv)])
        g0 = g(zt, dj, x0m, *data_s)
        cols = [(g(zt + h * eye_t[:, i], dj, x0m, *data_s) - g0) / h for i in range(nth)]
        cols += [(g(zt, dj + h * eye_d[:, i], x0m, *data_s) - g0) / h for i in range(nd)]
        Hj = ca.horzcat(*cols)
        Hj = (Hj + Hj.T) / 2
    return ca.Function("window_hessian", [zt, dj, x0m, *data_s], [Hj])


def fd_hessian(win_res, win_data, mapped, X0m, xscale, theta0, nth, nd, nw, r_aux, z, Ef0,
               Ea0, mixed=False, h=1e-5, hj=1e-6):
    """IPOPT's ``hess_lag`` from forward differences.

    The free-running term is a sum over windows, each depending on theta and its own initial
    state ``d_j``, so every window's (nth + nd)^2 block comes from perturbing (theta, d_j) inside
    a per-window Function mapped over the windows (in threads).  ``mixed=False``: forward
    differences of the exact (adjoint) gradient in all nth + nd coordinates.  ``mixed=True``:
    exact in theta (nth gradient differences) and Gauss-Newton (J^T J, J from forward differences
    of the window's simulation) in the blocks of the initial states, which costs about a third.
    The auxiliary term depends on theta only (nth gradient differences).  Blocks are symmetrized
    and assembled sparse.

    Parameters
    ----------
    win_res : CasADi Function, one window's weighted residuals of (theta, x0, *window data).
    win_data : list of arrays, the window data of every window side by side (columns).
    mapped : callable ``(Function, count) -> Function`` mapping over windows (threads).
    X0m : (nx, nw) measured initial state of every window.
    xscale : (nx,) scale of the initial-state corrections d (m, m/s).
    theta0 : (nth,) the initial guess; theta = theta0 exp(z).
    nd : nx when the initial states are unknowns, else 0.
    r_aux : MX, the auxiliary (one-step) residuals as an expression of ``z``.
    Ef0, Ea0 : the two cost terms at the initial guess (normalizers).
    """
    import casadi as ca

    wh = _window_hessian(win_res, win_data, X0m, xscale, theta0, nth, nd, mixed, h, hj)
    whm = mapped(wh, nw)
    ga = ca.Function("aux_gradient", [z], [ca.gradient(ca.sumsqr(r_aux), z)])
    eye_t = ca.DM.eye(nth)

    xx = ca.MX.sym("x", nth + nd * nw)
    lamp = ca.MX.sym("lam")
    lf = ca.MX.sym("lam_f")
    lg = ca.MX.sym("lam_g", 0)
    zc = xx[:nth]
    D = ca.reshape(xx[nth:], nd, nw) if nd else ca.MX(0, nw)
    Hall = whm(zc, D, X0m, *win_data)                      # (nth + nd, (nth + nd) nw)
    m = nth + nd
    blocks = [Hall[:, j * m:(j + 1) * m] for j in range(nw)]
    Htt = sum(b[:nth, :nth] for b in blocks[1:]) + blocks[0][:nth, :nth]
    a0 = ga(zc)
    Ha = ca.horzcat(*[(ga(zc + h * eye_t[:, i]) - a0) / h for i in range(nth)])
    Ha = (Ha + Ha.T) / 2
    sf = 1.0 / (lamp * Ef0)
    sa = 1.0 / ((1 - lamp) * Ea0)
    top = sf * Htt + sa * Ha
    if nd:
        Htd = ca.horzcat(*[b[:nth, nth:] for b in blocks])
        H = ca.blockcat([[top, sf * Htd],
                         [sf * Htd.T, sf * ca.diagcat(*[b[nth:, nth:] for b in blocks])]])
    else:
        H = top
    return ca.Function("hess_lag", [xx, lamp, lf, lg], [ca.triu(lf * H)],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
