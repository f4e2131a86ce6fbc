"""The exact Lagrangian Hessian of the fixed-duration planning NLP, instant by instant.

The rows at collocation instant k are ``g_k(y_k)`` with ``y_k = D_k x + c_k`` linear in the
decision variables ``x`` (B-spline basis rows), and so are the objective's nonlinear terms
(formation: the robots' relative positions; thrust: the robots' thrusts; jerk: the robots'
jerks).  The rest of the
objective (snap, time, path) is quadratic in ``x``.  So the Hessian of the Lagrangian
``lam_f f + lam_g^T g`` is

    lam_f H_quad + sum_k D_k^T H_k D_k,   H_k = d2/dy2 [lam_k^T g_k + lam_f phi_k](y_k),

with ``H_k`` one small symmetric matrix per instant (the instant's Taylor coefficients, 30-180
of them) from CasADi's symbolic second derivative of the flatness map at one instant, mapped
over the instants, and ``D_k`` constant.  CasADi's own Hessian of the NLP differentiates the
whole mapped graph twice instead: measured on generated s91 (n = 6, order 10, 80 instants,
54 variables) 0.26 s per Hessian against 12.5 ms for the per-instant one compiled.  Interpreted, the per-instant Hessian is no faster than CasADi's (larger
problems: slower), so only the compiled one replaces CasADi's.  The library
(:mod:`cableplan.compiled`) is built in the background the first time a planner needs the
exact Hessian (gcc takes 10-60 s on it, longer than an attempt's budget); until it is cached,
CasADi's Hessian serves.
"""
from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import casadi as ca
import numpy as np

from ..compiled import compile_functions
from .objective import FORMATION_LENGTH, instant_blocks

__all__ = ["ExactHessian"]

log = logging.getLogger("cableplan")
_SOURCE_DIGEST = hashlib.sha1(Path(__file__).read_bytes()).hexdigest()
#: per-instant Hessians larger than this (CasADi instructions) are not compiled: gcc -O1 took
#: 28 s on generated s91's 197 000 (n = 6, order 10) and more than 8 minutes on s93's
#: 2.07 million (n = 12, order 14)
MAX_INSTRUCTIONS = 800_000


def load_instant_library(planner, key: str, name: str, instant, pending: bool,
                         wait: bool = False, what: str = "Hessian"):
    """A per-instant Function's compiled library (in the ``cableplan_hessian`` cache):
    ``(function, pending)``, ``function`` None while it is not cached.  Not for planners
    without compiled constraint derivatives (``compile: false``, ``expand``), nor for a
    function over MAX_INSTRUCTIONS (gcc would take minutes); otherwise a missing library's
    compile is started in the background (``wait``: compiled now), and while ``pending`` is
    not looked for again until it is there.  ``instant``: builds the Function (called only
    when needed)."""
    if (not planner.compile_mode or planner.problem.solver["expand"]
            or not planner.derivs.compiled):
        return None, pending
    from ..compiled import _path
    cached = _path("cableplan_hessian", key).is_file()
    if pending and not cached and not wait:
        return None, True
    if not cached and instant().n_instructions() > MAX_INSTRUCTIONS:
        return None, False
    try:
        lib = compile_functions("cableplan_hessian", lambda: [instant()], wait=wait,
                                key=key, names=[name])
    except Exception as exc:  # no compiler, read-only cache, an earlier failure
        log.info("planner: no compiled %s (%s)", what, exc)
        return None, pending
    if lib.get("pending"):
        return None, True
    return lib[name], False


class ExactHessian:
    """``hess_lag`` Functions of a :class:`~cableplan.planner.nlp.Planner`'s fixed-duration
    NLP: :meth:`function` gives the current best one (compiled when cached)."""

    def __init__(self, planner):
        self.pl = planner
        inst = planner.inst
        ny = inst.size1_in(0)
        self.ny = ny
        self.formation = planner._form_resid is not None
        self.thrust = planner.problem.objective["thrust"] > 0
        self.jerk = planner._jerk_weight is not None
        nrel = inst.size1_out(2)
        nR = inst.size1_out(1)
        self._sizes = (ny, inst.size1_in(2), inst.size1_in(3), inst.size1_out(0), nrel, nR)
        key = (f"{inst.serialize()}|formation={self.formation}|thrust={self.thrust}|"
               + (f"jerk={planner.inst_jerk.serialize()}|" if self.jerk else "")
               + _SOURCE_DIGEST)
        self.key = key
        self.name = f"cp_h_{hashlib.sha1(key.encode()).hexdigest()[:10]}"
        self._functions = {}  # compiled? -> hess_lag Function
        self.library = None
        self.pending = False
        self.compiled = False
        self._lib_fn = None
        self._fn = None
        mode = planner.compile_mode
        if mode and not planner.problem.solver["expand"]:
            self._load(start=False)

    # -- the per-instant Hessian -------------------------------------------------------------
    def _instant(self) -> ca.Function:
        """(y, s, yaw, theta, lam, a, b, ref, hover, c) -> d2/dy2 [lam^T g + a |rel - ref|^2 +
        b |thrust - hover|^2 + c |jerk|^2] at one instant (ny x ny, symmetric)."""
        if self._fn is None:
            self._fn = self._build_instant()
        return self._fn

    def _build_instant(self) -> ca.Function:
        ny, nyaw, nth, m, nrel, nR = self._sizes
        y, s = ca.SX.sym("y", ny), ca.SX.sym("s")
        yaw, th = ca.SX.sym("yaw", nyaw), ca.SX.sym("theta", nth)
        lam = ca.SX.sym("lam", m)
        a, b = ca.SX.sym("a"), ca.SX.sym("b")
        ref, hover = ca.SX.sym("ref", nrel), ca.SX.sym("hover", nR)
        c = ca.SX.sym("c")
        g, thrust, rel = self.pl.inst(y, s, yaw, th)
        phi = ca.dot(lam, g)
        if self.formation:
            phi += a * ca.sumsqr(rel - ref)
        if self.thrust:
            phi += b * ca.sumsqr(thrust - hover)
        if self.jerk:
            phi += c * ca.sumsqr(self.pl.inst_jerk(y, s, yaw, th))
        H = ca.hessian(phi, y)[0]
        return ca.Function(self.name, [y, s, yaw, th, lam, a, b, ref, hover, c], [H])

    def _load(self, start: bool):
        """The compiled library when cached; with ``start``, a background compile of it when
        not (and no compile is running or failed)."""
        try:
            lib = compile_functions("cableplan_hessian", lambda: [self._instant()],
                                    wait=False, key=self.key, names=[self.name]) \
                if start or self._cached() else None
        except Exception as exc:  # no compiler, read-only cache, an earlier failure
            log.info("planner: no compiled exact Hessian (%s)", exc)
            lib = None
        if lib is None:
            return
        self.library = lib["library"]
        if lib.get("pending"):
            self.pending = True
        else:
            self._lib_fn = lib[self.name]
            self.compiled, self.pending = True, False

    def _cached(self) -> bool:
        from ..compiled import _path
        return _path("cableplan_hessian", self.key).is_file()

    def refresh(self):
        """Use the compiled library once its background compile has finished; start that
        compile the first time the exact Hessian is asked for."""
        # only for topologies whose constraint Jacobian is compiled (a run that has to
        # compile that library first does not start a second gcc beside it)
        if (self.compiled or not self.pl.compile_mode or self.pl.problem.solver["expand"]
                or not self.pl.derivs.compiled):
            return
        if self.pending and not Path(self.library).is_file():
            return
        if not self.pending and not self._cached():
            if self._instant().n_instructions() > MAX_INSTRUCTIONS:
                return  # gcc would take minutes: CasADi's Hessian serves
        self._load(start=True)

    # -- the NLP's hess_lag ------------------------------------------------------------------
    def function(self) -> ca.Function | None:
        """``hess_lag`` (x, p, lam_f, lam_g) -> triu of the Lagrangian's Hessian with the
        compiled per-instant Hessian, when it is cached (else None: CasADi's own Hessian of
        the NLP serves, and a background compile is started)."""
        self.refresh()
        if not self.compiled:
            return None
        if True not in self._functions:
            self._functions[True] = self._assemble(self._lib_fn)
        return self._functions[True]

    def interpreted(self) -> ca.Function:
        """The same ``hess_lag`` with the per-instant Hessian in CasADi's virtual machine (for
        the tests; as a solver's Hessian it is no faster than CasADi's AD of the whole graph:
        measured 0.03-0.84 s against 0.14-0.40 s per Hessian on generated s7, s39, s55, s93)."""
        if False not in self._functions:
            self._functions[False] = self._assemble(self._instant())
        return self._functions[False]

    def _assemble(self, hk: ca.Function) -> ca.Function:
        pl = self.pl
        N = pl.N
        m = self._sizes[3]
        Ytau, X, _, s, yawp, TP, _ = pl._deriv_args
        pp = pl.nlp["p"]
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", pl.nlp["g"].sparsity())
        LAM = ca.reshape(lam_g[:m * N], m, N)
        w = pl.problem.objective
        a = lam_f * (pl._form_weight / FORMATION_LENGTH ** 2 if self.formation else 0.0)
        b = lam_f * (w["thrust"] / (s * N) if self.thrust else 0.0)
        c = lam_f * (pl._jerk_weight if self.jerk else 0.0)
        ref = pl.form_ref if self.formation else ca.MX(self._sizes[4], N)
        Hs = hk.map(N)(Ytau, ca.repmat(s, 1, N), ca.repmat(yawp, 1, N), ca.repmat(TP, 1, N),
                       LAM, ca.repmat(a, 1, N), ca.repmat(b, 1, N), ref,
                       ca.repmat(pl.hover, 1, N), ca.repmat(c, 1, N))  # (ny, ny N)
        H = instant_blocks(pl, Hs)
        fq = pl._f_quad
        if fq is not None:
            H = H + lam_f * ca.hessian(fq, X)[0]
        return ca.Function("nlp_hess_l", [X, pp, lam_f, lam_g], [ca.triu(H)],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
