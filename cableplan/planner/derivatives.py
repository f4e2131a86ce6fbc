"""Exact constraint derivatives of the planning NLP, per instant and (optionally) compiled.

Every constraint row at collocation instant k is ``g_k(y_k)`` with ``y_k`` the instant's
Taylor coefficients of the flat outputs, and ``y_k = D_k x + c_k(p)`` is linear in the decision
variables (B-spline basis rows).  So the NLP's constraint Jacobian is, block by block,

    dg_k/dx = (dg_k/dy)(y_k) D_k,

with ``dg_k/dy`` from CasADi's symbolic differentiation of the flatness map at one instant
and ``D_k`` a constant.  One CasADi Function computes ``(dg/dy D)^T`` for one instant; it is
mapped over the instants and, when a C compiler is available, generated to C and compiled
once (:mod:`cableplan.compiled`): c1 with 80 instants, about 2.5 ms per Jacobian instead of
22 ms through CasADi's AD of the whole graph.  Only the columns of x that reach an instant (the B-spline
support) are kept, so paths with many control points stay sparse.

The Lagrangian's curvature ``D_k^T (d2/dy2 lam_k^T g_k) D_k`` (for the warm-start SQP) is
evaluated only at instants whose multipliers are non-zero, by forward-over-reverse AD.
"""
from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import casadi as ca
import numpy as np

from ..compiled import compile_functions

__all__ = ["ConstraintDerivatives"]

log = logging.getLogger("cableplan")
_SOURCE_DIGEST = hashlib.sha1(Path(__file__).read_bytes()).hexdigest()


class ConstraintDerivatives:
    """``g(x, p)`` and its sparse Jacobian as CasADi MX expressions, from the per-instant map.

    Parameters
    ----------
    inst : Function (y, s, yaw, theta) -> (rows, ...) for one instant.
    Ytau : MX (ny, N), the instants' Taylor coefficients, linear in ``X``.
    X, P : the NLP's decision variables and parameters (MX symbols).
    s, yaw : MX expressions of the inverse duration and the yaws (in terms of P).
    theta : MX symbol of the numbers in the code (cable, robots, obstacles).
    extra_rows : MX rows appended after the instants' (waypoints; linear in X).
    compile : True: generate C and compile (cached; waits for gcc); "auto": use the cached
        library, or compile it in the background and use the virtual machine meanwhile;
        False: the virtual machine.  Falls back to the virtual machine when compiling fails.
    on_compile : callback(lib path) before gcc runs.
    """

    def __init__(self, inst, Ytau, X, P, s, yaw, theta, extra_rows=None, compile="auto",
                 on_compile=None):
        ny, N = Ytau.shape
        nx = X.numel()
        self.N, self.nx = N, nx
        y = ca.SX.sym("y", ny)
        ss = ca.SX.sym("s")
        yw = ca.SX.sym("yaw", inst.size1_in(2))
        th = ca.SX.sym("theta", inst.size1_in(3))
        gi = inst(y, ss, yw, th)[0]
        m = gi.numel()
        self.m = m

        # constant D_k blocks: y is linear in X
        JY = ca.Function("JY", [X, P], [ca.jacobian(ca.vec(Ytau), X)])(
            np.zeros(nx), np.zeros(P.numel()))
        JY = np.asarray(ca.densify(JY)).reshape(N, ny, nx)
        support = [np.flatnonzero(np.any(JY[k] != 0, axis=0)) for k in range(N)]
        w = max(1, max(len(c) for c in support))
        cols = np.zeros((N, w), dtype=int)
        for k, c in enumerate(support):
            have = set(c.tolist())
            pad = [j for j in range(nx) if j not in have][:w - len(c)]
            cols[k] = np.concatenate([c, pad]).astype(int)
        self.cols = cols
        self.D = np.stack([JY[k][:, cols[k]] for k in range(N)])  # (N, ny, w)
        self.w = w

        # the compiled library is keyed by the instant function (its serialization: the whole
        # expression graph, numbers symbolic) and this file's source (how fg/fj derive from it)
        key = f"{inst.serialize()}|w={w}|{_SOURCE_DIGEST}"
        tag = hashlib.sha1(key.encode()).hexdigest()[:10]
        names = [f"cp_g_{tag}", f"cp_jd_{tag}", f"cp_js_{tag}"]
        self._y, self._s, self._yaw, self._th, self._gi = y, ss, yw, th, gi
        self._hv = None

        def build():
            D = ca.SX.sym("D", ny, w)
            jd = ca.mtimes(ca.jacobian(gi, y), D).T  # (w, m)
            return [ca.Function(names[0], [y, ss, yw, th], [gi]),
                    ca.Function(names[1], [y, ss, yw, th, D], [jd]),
                    # d(rows)/ds: the free-duration NLP's column of s = 1/T
                    ca.Function(names[2], [y, ss, yw, th], [ca.jacobian(gi, ss)])]

        self.compiled = False
        self.pending = False  # compiling in the background (compile="auto", not cached yet)
        self.library = None  # path of the compiled library (one per topology, see module doc)
        fg = fj = fs = None
        if compile:
            try:
                lib = compile_functions("cableplan_instant", build, on_compile=on_compile,
                                        wait=compile is True, key=key, names=names)
                self.library = lib["library"]
                if lib.get("pending"):
                    self.pending = True
                else:
                    fg, fj, fs = lib[names[0]], lib[names[1]], lib[names[2]]
                    self.compiled = True
            except Exception as exc:  # no compiler, read-only cache, gcc error
                log.warning("planner: compiling the constraint derivatives failed (%s); "
                            "using CasADi's virtual machine (slower)", exc)
        if fg is None:
            fg, fj, fs = build()
        self.row_function = fg  # (y, s, yaw, theta) -> one instant's rows

        S = ca.repmat(s, 1, N)
        YW = ca.repmat(yaw, 1, N)
        TH = ca.repmat(theta, 1, N)
        g = ca.vec(fg.map(N)(Ytau, S, YW, TH))
        JDt = fj.map(N)(Ytau, S, YW, TH, ca.DM(np.concatenate(list(self.D), axis=1)))  # (w, m N)
        # d(rows)/ds (m N, 1); the waypoint rows do not depend on s
        self.jac_s = ca.vec(fs.map(N)(Ytau, S, YW, TH))

        # sparse Jacobian: instant rows from JDt, waypoint rows constant
        rows = np.repeat(np.arange(m * N), w)
        colsf = np.repeat(cols, m, axis=0).ravel()
        vals_idx = np.arange(m * N * w)
        parts = [ca.vec(JDt)]
        nrow = m * N
        if extra_rows is not None and extra_rows.numel() > 0:
            Je = ca.Function("Je", [X, P], [ca.jacobian(extra_rows, X)])(
                np.zeros(nx), np.zeros(P.numel()))
            Je = np.asarray(ca.densify(Je))
            er, ec = np.nonzero(Je)
            rows = np.concatenate([rows, nrow + er])
            colsf = np.concatenate([colsf, ec])
            vals_idx = np.concatenate([vals_idx, m * N * w + np.arange(er.size)])
            parts.append(ca.DM(Je[er, ec]))
            g = ca.vertcat(g, extra_rows)
            self.jac_s = ca.vertcat(self.jac_s, ca.MX(extra_rows.numel(), 1))
            nrow += extra_rows.numel()
        self.g = g
        if len(parts) == 1 and w == nx and np.all(cols == np.arange(nx)):
            self.jac = JDt.T  # every instant sees every column: dense, no gather needed
            return
        order = np.lexsort((rows, colsf))
        colind = np.concatenate([[0], np.cumsum(np.bincount(colsf, minlength=nx))]).astype(int)
        sp = ca.Sparsity(nrow, nx, colind.tolist(), rows[order].astype(int).tolist())
        self.jac = ca.MX(sp, ca.vertcat(*parts)[vals_idx[order].tolist()])

    def library_ready(self) -> bool:
        """The background compile has finished (the library is in the cache)."""
        return self.pending and Path(self.library).is_file()

    # -- curvature for the SQP --------------------------------------------------------------
    def _curvature_function(self):
        if self._hv is None:
            lam = ca.SX.sym("lam", self.m)
            D = ca.SX.sym("D", self._y.numel(), self.w)
            grad = ca.gradient(ca.dot(lam, self._gi), self._y)
            HD = ca.jtimes(grad, self._y, D)
            self._hv = ca.Function("curvature", [self._y, self._s, self._yaw, self._th, lam, D],
                                   [ca.mtimes(D.T, HD)])
        return self._hv

    def curvature(self, Y: np.ndarray, s: float, yaw: np.ndarray, theta: np.ndarray,
                  lam_g: np.ndarray,
                  rel: float = 1e-6) -> np.ndarray:
        """Sum over instants of D_k^T (d2/dy2 lam_k^T g_k) D_k (nx, nx); instants whose
        multipliers are all below ``rel`` times the largest are skipped (interior-point
        multipliers of inactive rows are ~1e-7, not 0)."""
        hv = self._curvature_function()
        lam = np.asarray(lam_g[:self.m * self.N]).reshape(self.N, self.m)
        big = np.abs(lam).max(axis=1)
        H = np.zeros((self.nx, self.nx))
        thr = rel * max(1e-300, big.max(initial=0.0))
        for k in np.flatnonzero(big > thr):
            Hk = np.asarray(hv(Y[:, k], s, yaw, theta, lam[k], self.D[k]))
            c = self.cols[k]
            H[np.ix_(c, c)] += Hk
        return H
