"""The exact Lagrangian Hessian of the free-duration NLP (:mod:`.mintime`), instant by instant.

The free-duration NLP makes s = 1/T one more variable.  The instants' Taylor coefficients
``y_k`` are in normalized time and do not depend on s (s scales them inside the per-instant
function), so ``z_k = (y_k, s)`` is a constant matrix ``Z_k`` times the variables ``(x, s)``
and the Hessian of the Lagrangian is, as for the fixed duration (:mod:`.hessian`),

    lam_f d2 f_quad + sum_k Z_k^T H_k Z_k,   H_k = d2/dz2 [lam_k^T g_k + lam_f phi_k](z_k),

with ``H_k`` from CasADi's symbolic second derivative of the flatness map at one instant, in
``(y, s)``, compiled once per topology (:mod:`cableplan.compiled`, in the background the first
time; until then CasADi's Hessian of the whole free NLP serves).  Measured on c1_min_time
(scripts/bench_free_hessian.py, results/free_hessian.md): the exact-Hessian solves 8.2 s ->
2.5 s, the whole solve 13.4 s -> 7.7 s, the same duration to 10 digits and the same
iterations.  Not with a thrust term (its weight T / N depends on s): CasADi's Hessian serves.

Its own module: editing it does not invalidate the fixed-duration Hessian's compiled
libraries, whose key holds :mod:`.hessian`'s whole source; this one's key holds the
per-instant function and the source of the method that differentiates it.
"""
from __future__ import annotations

import hashlib
import inspect

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .hessian import load_instant_library
from .objective import FORMATION_LENGTH, taylor_jacobian

__all__ = ["FreeDurationHessian"]


class FreeDurationHessian:
    """``hess_lag`` of a :class:`~cableplan.planner.nlp.Planner`'s free-duration NLP
    (variables ``(x, s)``, the parameters with s's slot unused, see mintime._free_solver)."""

    def __init__(self, planner):
        self.pl = planner
        inst = planner.inst
        self.ny = inst.size1_in(0)
        self.formation = planner._form_resid is not None
        self.thrust = planner.problem.objective["thrust"] > 0
        self.jerk = planner._jerk_weight is not None
        self._sizes = (self.ny, inst.size1_in(2), inst.size1_in(3), inst.size1_out(0),
                       inst.size1_out(2))
        # the library's key: the per-instant function and the code that differentiates it
        # (not this file's whole source: a comment edited elsewhere here would make every
        # cached library miss)
        code = inspect.getsource(FreeDurationHessian._build_instant)
        self.key = (f"{inst.serialize()}|formation={self.formation}|"
                    + (f"jerk={planner.inst_jerk.serialize()}|" if self.jerk else "") + code)
        self.name = f"cp_hf_{hashlib.sha1(self.key.encode()).hexdigest()[:10]}"
        self._fn = None
        self._lib_fn = None
        self.pending = False
        self._functions = {}

    def _build_instant(self) -> ca.Function:
        """(y, s, yaw, theta, lam, a, ref, c) -> d2/d(y, s)2 [lam^T g + a |rel - ref|^2 +
        c |jerk|^2] at one instant ((ny + 1) x (ny + 1), symmetric; s last)."""
        ny, nyaw, nth, m, nrel = self._sizes
        y, s = ca.SX.sym("y", ny), ca.SX.sym("s")
        yaw, th = ca.SX.sym("yaw", nyaw), ca.SX.sym("theta", nth)
        lam = ca.SX.sym("lam", m)
        a = ca.SX.sym("a")
        ref = ca.SX.sym("ref", nrel)
        c = ca.SX.sym("c")
        g, _, rel = self.pl.inst(y, s, yaw, th)
        phi = ca.dot(lam, g)
        if self.formation:
            phi += a * ca.sumsqr(rel - ref)
        if self.jerk:
            phi += c * ca.sumsqr(self.pl.inst_jerk(y, s, yaw, th))
        H = ca.hessian(phi, ca.vertcat(y, s))[0]
        return ca.Function(self.name, [y, s, yaw, th, lam, a, ref, c], [H])

    def instant(self) -> ca.Function:
        """The per-instant Hessian (built once)."""
        if self._fn is None:
            self._fn = self._build_instant()
        return self._fn

    def function(self) -> ca.Function | None:
        """The free NLP's ``hess_lag`` (xe, pe, lam_f, lam_g) with the compiled per-instant
        Hessian, when cached (else None: CasADi's Hessian serves; a background compile is
        started).  None too with a thrust term (its weight T / N depends on s)."""
        if self.thrust or not self._ready():
            return None
        if True not in self._functions:
            self._functions[True] = self.assemble(self._lib_fn)
        return self._functions[True]

    def interpreted(self) -> ca.Function:
        """The same ``hess_lag`` with the per-instant Hessian interpreted (for the tests)."""
        if False not in self._functions:
            self._functions[False] = self.assemble(self.instant())
        return self._functions[False]

    def _ready(self) -> bool:
        if self._lib_fn is None:
            self._lib_fn, self.pending = load_instant_library(
                self.pl, self.key, self.name, self.instant, self.pending,
                what="free-duration Hessian")
        return self._lib_fn is not None

    def assemble(self, hk: ca.Function) -> ca.Function:
        """sum_k Z_k^T H_k Z_k + lam_f d2 f_quad (see the module) with the per-instant
        Hessian ``hk``."""
        pl = self.pl
        N, ny = pl.N, self.ny
        m = self._sizes[3]
        Ytau, X, P, _, yawp, TP, _ = pl._deriv_args
        pp = pl.nlp["p"]
        nx = X.numel()
        i = pl.npar - 1  # s's slot in the parameters (see mintime._free_solver)
        Xe = ca.MX.sym("Xe", nx + 1)
        pe = ca.MX.sym("pe", pp.numel())
        pe_s = ca.vertcat(pe[:i], Xe[nx], pe[i + 1:])
        ref = pl.form_ref if self.formation else ca.MX(self._sizes[4], N)
        parts = ca.Function("free_parts", [X, pp], [Ytau, yawp, TP, ref, pl._f_quad])
        Yt, yw, th, rf, fq = parts(Xe[:nx], pe_s)
        se = Xe[nx]
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", pl.nlp["g"].sparsity())
        LAM = ca.reshape(lam_g[:m * N], m, N)
        a = lam_f * (pl._form_weight / FORMATION_LENGTH ** 2 if self.formation else 0.0)
        c = lam_f * (pl._jerk_weight if self.jerk else 0.0)
        Hs = hk.map(N)(Yt, ca.repmat(se, 1, N), ca.repmat(yw, 1, N), ca.repmat(th, 1, N),
                       LAM, ca.repmat(a, 1, N), rf, ca.repmat(c, 1, N))
        # (ny + 1, (ny + 1) N)
        from .nlp import _sparse_dm
        JY = sp.csr_matrix(np.asarray(ca.densify(taylor_jacobian(Ytau, X, P))))  # (ny N, nx)
        # Z: per instant, its ny rows of JY (no s column), then the row of s
        es = sp.csr_matrix(([1.0], ([0], [nx])), shape=(1, nx + 1))
        rows = []
        for k in range(N):
            rows += [sp.hstack([JY[k * ny:(k + 1) * ny], sp.csr_matrix((ny, 1))]), es]
        Z = _sparse_dm(sp.vstack(rows).tocsc())
        blocks = ca.diagcat(*ca.horzsplit(Hs, ny + 1))
        H = ca.mtimes([Z.T, blocks, Z]) + lam_f * ca.hessian(fq, Xe)[0]
        return ca.Function("nlp_hess_free", [Xe, pe, lam_f, lam_g], [ca.triu(H)],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
