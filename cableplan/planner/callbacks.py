"""CasADi callbacks of the planner: per-iteration progress and deadline, and the warm SQP's
exact Lagrangian Hessian."""
from __future__ import annotations

import sys
import time

import casadi as ca
import numpy as np

__all__ = ["Progress", "LagrangianHessian", "STATIONARY_WINDOW", "STATIONARY_REL"]

#: a solve that stays feasible while its objective moves less than STATIONARY_REL (relative;
#: ``solver.stationary`` of a problem) over STATIONARY_WINDOW iterations has converged: the
#: objective-only Hessian converges linearly and creeps (measured on c1 round a sphere: 0.1 %
#: of objective over 20 iterations), and two front-end paths of one problem differ by more
#: (0.6 % there).  Measured against 10 iterations at 1e-4 on 13 generated and shipped
#: problems: the same plans within 1.5e-4 of objective but on one anchored chain, 2.2 % (168
#: iterations to 23), and 5-19 fewer iterations on eight of them
STATIONARY_WINDOW = 5  # iterations
STATIONARY_REL = 1e-3
#: exact- and limited-memory-Hessian solves converge fast near an optimum, and a plateau there
#: is slow progress far from one (measured: the paper's class b cable turning 90 deg stopped at
#: 10x the objective IPOPT reached later): they keep the stricter test, a tenth of the relative
#: change over 10 iterations
EXACT_WINDOW = 10
EXACT_FACTOR = 0.1
FEASIBLE_TOL = 1e-7  # largest constraint violation (in the rows' units) that counts as feasible
STALL_MIN = 200  # iterations before a ladder attempt may be called stalled
STALL_WINDOW = 150  # ... when its best infeasibility over this many did not halve
#: an attempt asked to stop on divergence stops when its constraint violation (in the rows'
#: units: N, m, rad/s) exceeds this and DIVERGED_FACTOR times its first iterate's (the
#: ladder's objective-Hessian attempts: those that converged stayed below 0.2; a
#: three-robot cable that left the equilibrium manifold reached 3.2 at iteration 1 and 300 at
#: 3, then spent 100 iterations there)
DIVERGED = 1.0
DIVERGED_FACTOR = 100.0
#: a feasible-SQP solve whose objective has not moved at all (relative FROZEN_REL) over
#: FROZEN_WINDOW iterations is jammed: no step accepted (measured: generated s55, the
#: objective unchanged to the last digit from iteration 30 to the cap of 150, 27 s, where the
#: exact Hessian from that point went on from 0.87 to 0.17).  On 12 generated problems that
#: converge, the longest such run was 6 iterations followed by progress, and 12 at the end,
#: before the solver's own convergence test stopped it
FROZEN_WINDOW = 25
FROZEN_REL = 1e-12


class Progress(ca.Callback):
    """Per-iteration hook of every IPOPT solve of a planner: a progress line on stderr
    (iteration, objective, constraint violation) when ``verbose``, and a deadline: past
    ``deadline`` (a ``time.perf_counter()`` value) the solve stops (User_Requested_Stop), which
    bounds each attempt of the recovery ladder.  It also remembers the last iterate
    (``last_x``), so a stopped attempt still has its point."""

    def __init__(self, nx, ng, np_, lbg, ubg, stream=None, verbose=True):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.np_ = nx, ng, np_
        self.lbg, self.ubg = lbg, ubg
        self.stream = stream
        self.verbose = verbose
        self.it = 0
        self.stop_when_stationary = True
        self.stationary_rel = STATIONARY_REL
        self.reset()  # deadline, stop flags, history: (objective, infeasibility) per iteration
        self.construct("progress", {})

    def reset(self, deadline=None, stall=False, slow_s=None, diverge=False, linear=True):
        """Before a solve: its deadline, whether to stop it when stalled, when its
        iterations take more than ``slow_s`` s on average or (``diverge``) when it leaves the
        feasible region far behind (see DIVERGED), a fresh history.  ``linear``: an
        objective-Hessian solve (the stationary test of STATIONARY_WINDOW iterations; else
        EXACT_WINDOW and EXACT_FACTOR)."""
        self.deadline, self.stopped, self.stationary = deadline, False, False
        self.linear = linear
        self.stop_when_diverged, self.diverged = diverge, False
        self.stop_when_stalled, self.stalled = stall, False
        self.stop_when_frozen, self.frozen = False, False
        self.guard, self.guarded = None, False
        self.slow_s, self.slow, self.t_start = slow_s, 0.0, time.perf_counter()
        self.last_x, self.history = None, []

    def _stalled(self) -> bool:
        """Still infeasible after STALL_MIN iterations, and the best infeasibility of the last
        STALL_WINDOW iterations not half the best before them: the attempt is going nowhere
        (measured: a free-end cable with a raised tension_min, 1000 exact-Hessian iterations
        twice, 42 s, before more segments solved it in 11), so the ladder moves on."""
        h = self.history
        if len(h) < max(STALL_MIN, STALL_WINDOW + 1) or h[-1][1] <= FEASIBLE_TOL:
            return False
        recent = min(v for _, v in h[-STALL_WINDOW:])
        before = min(v for _, v in h[:-STALL_WINDOW])
        return recent > 0.5 * before

    def _frozen(self) -> bool:
        """Feasible, and the objective exactly where it was FROZEN_WINDOW iterations ago."""
        h = self.history
        if len(h) <= FROZEN_WINDOW:
            return False
        f1, f0 = h[-1][0], h[-1 - FROZEN_WINDOW][0]
        feasible = all(v <= FEASIBLE_TOL for _, v in h[-FROZEN_WINDOW - 1:])
        return feasible and abs(f0 - f1) <= FROZEN_REL * max(abs(f1), 1e-3)

    def _diverged(self) -> bool:
        """The last iterate violates the constraints by more than DIVERGED and more than
        DIVERGED_FACTOR times the first iterate did."""
        h = self.history
        return bool(h) and h[-1][1] > max(DIVERGED, DIVERGED_FACTOR * h[0][1])

    def _stationary(self) -> bool:
        """Feasible and the objective moved less than ``stationary_rel`` (relative) over the
        last STATIONARY_WINDOW iterations: IPOPT's long tails on these problems (measured: c1
        over a sphere, within 2e-4 of the final objective at iteration 15 of 89) are
        stopped."""
        h = self.history
        w, rel = ((STATIONARY_WINDOW, self.stationary_rel) if self.linear else
                  (EXACT_WINDOW, EXACT_FACTOR * self.stationary_rel))
        if len(h) <= w:
            return False
        f1, v1 = h[-1]
        f0, _ = h[-1 - w]
        feasible = all(v <= FEASIBLE_TOL for _, v in h[-w:])
        return feasible and abs(f0 - f1) <= rel * max(abs(f1), 1e-3)

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n in ("f",):
            return ca.Sparsity.scalar()
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        if n == "lam_p":
            return ca.Sparsity.dense(self.np_)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        g = np.asarray(arg[ca.nlpsol_out().index("g")]).ravel()
        f = float(arg[ca.nlpsol_out().index("f")])
        viol = float(np.max(np.concatenate([[0.0], self.lbg - g, g - self.ubg])))
        if self.verbose:
            print(f"  iter {self.it:4d}  objective {f:12.6g}  infeasibility {viol:9.3g}",
                  file=self.stream or sys.stderr, flush=True)
        self.last_x = np.asarray(arg[ca.nlpsol_out().index("x")]).ravel().copy()
        self.history.append((f, viol))
        self.it += 1
        if self.deadline is not None and time.perf_counter() > self.deadline:
            self.stopped = True
            return [1]
        if self.stop_when_stationary and self._stationary():
            self.stationary = True
            return [1]
        if self.stop_when_diverged and self._diverged():
            self.diverged = True
            return [1]
        if self.guard is not None and self.guard(self.last_x, f):
            self.guarded = True
            return [1]
        if self.stop_when_frozen and self._frozen():
            self.frozen = True
            return [1]
        if self.stop_when_stalled and self._stalled():
            self.stalled = True
            return [1]
        if self.slow_s is not None and len(self.history) >= 3:
            per = (time.perf_counter() - self.t_start) / (len(self.history) - 1)
            if per > self.slow_s:
                self.slow = per
                return [1]
        return [0]


class LagrangianHessian(ca.Callback):
    """Exact Hessian of the Lagrangian for the warm-start SQP: the objective's (CasADi; its
    jerk term instant by instant, :class:`.objective.JerkHessian`) plus
    the constraints' curvature at the instants with non-zero multipliers
    (:meth:`ConstraintDerivatives.curvature`); eigenvalues clipped at a small positive floor
    when the sum is not positive definite (the QP solver needs a convex QP)."""

    def __init__(self, planner):
        ca.Callback.__init__(self)
        X, Pp = planner.nlp["x"], planner.nlp["p"]
        self.pl = planner
        self.nx, self.np_ = X.numel(), Pp.numel()
        # the jerk term's Hessian instant by instant (compiled once cached, see JerkHessian)
        self.jerk = None
        f = planner.nlp["f"]
        if planner._jerk_weight is not None:
            from .objective import JerkHessian
            self.jerk, f = JerkHessian(planner), planner._f_nojerk
        self.Hf = ca.Function("hess_f", [X, Pp], [ca.hessian(f, X)[0]])
        self.construct("lagrangian_hessian", {})

    def get_n_in(self):
        return 4

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ("x", "p", "lam_f", "lam_g")[i]

    def get_name_out(self, i):
        return "hess_gamma_x_x"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense((self.nx, self.np_, 1, self.pl.ng)[i])

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.nx, self.nx)

    def eval(self, arg):
        pl = self.pl
        x, p = np.asarray(arg[0]).ravel(), np.asarray(arg[1]).ravel()
        lam_f, lam_g = float(arg[2]), np.asarray(arg[3]).ravel()
        H = np.asarray(self.Hf(x, p))
        if self.jerk is not None:
            hj = self.jerk.function() or self.jerk.assemble(False)
            H = H + np.asarray(hj(x, p))
        H = lam_f * H
        nout, nR = len(pl.outputs), len(pl.problem.system.robots)
        Y = np.asarray(pl.Ytau_fun(x, p))
        H += pl.derivs.curvature(Y, p[pl.npar - 1], p[6 * nout:6 * nout + nR],
                                 p[p.size - pl.theta.size:], lam_g)
        H = 0.5 * (H + H.T)
        if not np.all(np.isfinite(H)):
            raise RuntimeError("non-finite Lagrangian Hessian")
        try:
            np.linalg.cholesky(H)
        except np.linalg.LinAlgError:
            ev, V = np.linalg.eigh(H)
            floor = 1e-8 * max(1.0, np.abs(ev).max())
            H = (V * np.maximum(ev, floor)) @ V.T
        return [H]
