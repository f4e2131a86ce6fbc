"""The planning NLP: B-spline flat outputs, the flatness map at collocation instants, IPOPT.

Reads top to bottom as CasADi's examples do: decision variables (free control points, and the
inverse duration when it is free), objective (snap, time, thrust, path tracking), dynamics (the
flatness map: one CasADi Function per instant, mapped over the instants), path constraints (one
family per module in :mod:`cableplan.planner.constraints`), boundary conditions (rest at start
and goal: the first and last ``order + 1`` control points coincide), initial guess, solve.

The NLP is built once; :meth:`Planner.solve` can be called again with a new start/goal (they
are NLP parameters) and warm-starts from the previous solution.
"""
from __future__ import annotations

import logging
import sys
import time

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..bspline import BSplineBasis
from ..errors import EquilibriumError, InfeasibleError, ProblemError
from ..flatness import ParametricSystem
from ..jets import Jet
from ..plan import Plan, dense_check
from .constraints import FAMILIES
from .derivatives import ConstraintDerivatives
from .initial_guess import ruckig_guess, straight_guess, toppra_guess
from .paths import path_displacement

__all__ = ["Planner", "solve", "resolve_segments"]

log = logging.getLogger("cableplan")
log.addHandler(logging.NullHandler())

SQP_MAX_ITER = 12  # warm re-solves beyond this fall back to IPOPT
PATH_WEIGHT = 1.0e4  # weight of mean squared path error (m^-2), relative to a unit snap term


def resolve_segments(problem) -> tuple[int, int]:
    """(degree, segments) from the solver options and the derivative order."""
    K = problem.flatmap.order
    deg = problem.solver["degree"]
    deg = K + 1 if deg == "auto" else int(deg)
    seg = problem.solver["segments"]
    # auto: 12 intervals, or enough for 3 free control points when rest at both ends needs more
    # (3 free control points per coordinate); a prescribed path needs many more (12)
    if seg == "auto":
        seg = K + 13 if problem.path is not None else max(12, K + 4)
        if problem.path is not None and problem.path["type"] in ("circle", "figure8"):
            # a periodic curve needs knot spans well below its period (a basis function spans
            # degree + 1 of them): on a1_circle, K + 13 = 21 intervals left 6-10 cm of error
            # mid-circle; 3 (K + 1) + 13 = 40 leave about 1 cm
            seg = 3 * (K + 1) + 13
    seg = int(seg)
    free = seg + deg - 2 * (K + 1)
    if free < 1:
        raise ProblemError("solver.segments", f"at least {2 * (K + 1) - deg + 1} B-spline "
                           f"intervals for degree {deg} (rest at both ends fixes "
                           f"{2 * (K + 1)} control points)", seg)
    return deg, seg


def _sparse_dm(M: np.ndarray) -> ca.DM:
    S = sp.csc_matrix(np.where(np.abs(M) < 1e-300, 0.0, M))
    return ca.DM(ca.Sparsity(S.shape[0], S.shape[1], S.indptr.tolist(), S.indices.tolist()),
                 S.data.tolist())


class _Progress(ca.Callback):
    """Per-iteration progress line on stderr (iteration, objective, constraint violation)."""

    def __init__(self, nx, ng, np_, lbg, ubg, stream=None):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.np_ = nx, ng, np_
        self.lbg, self.ubg = lbg, ubg
        self.stream = stream
        self.it = 0
        self.construct("progress", {})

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
        print(f"  iter {self.it:4d}  objective {f:12.6g}  infeasibility {viol:9.3g}",
              file=self.stream or sys.stderr, flush=True)
        self.it += 1
        return [0]


class _LagrangianHessian(ca.Callback):
    """Exact Hessian of the Lagrangian for the warm-start SQP: the objective's (CasADi) plus
    the constraints' curvature at the instants with non-zero multipliers
    (:meth:`ConstraintDerivatives.curvature`); eigenvalues clipped at a small positive floor
    when the sum is not positive definite (the QP solver needs a convex QP)."""

    def __init__(self, planner):
        ca.Callback.__init__(self)
        X, Pp = planner.nlp["x"], planner.nlp["p"]
        self.pl = planner
        self.nx, self.np_ = X.numel(), Pp.numel()
        self.Hf = ca.Function("hess_f", [X, Pp], [ca.hessian(planner.nlp["f"], X)[0]])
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
        H = lam_f * np.asarray(self.Hf(x, p))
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


class Planner:
    """The planning NLP of one problem, built once and solvable many times.

    Parameters
    ----------
    problem : a validated Problem.
    samples : collocation instants (default: ``solver.samples``), uniformly spaced.
    tau : the collocation instants themselves (normalized time in (0, 1)), instead of
        ``samples``; used by the refinement, which adds the instants where a limit was
        exceeded between collocation instants.
    progress : print per-iteration progress to stderr.
    """

    def __init__(self, problem, samples: int | None = None, progress: bool = False,
                 tau=None):
        self.problem = problem
        self.fm = problem.flatmap
        self.K = self.fm.order
        self.degree, self.segments = resolve_segments(problem)
        self.basis = BSplineBasis(self.degree, self.segments)
        self.r = self.K + 1
        self.nfree = self.basis.size - 2 * self.r
        if tau is not None:
            self.tau = np.unique(np.clip(np.asarray(tau, float), 1e-9, 1 - 1e-9))
            self.N = self.tau.size
        else:
            self.N = int(samples or problem.solver["samples"])
            self.tau = (np.arange(self.N) + 0.5) / self.N
        self.outputs = list(self.fm.outputs)
        self.duration_free = problem.free_duration
        self.path = problem.path
        self.goal_free = problem.goal is None
        if self.duration_free and (problem.waypoints or self.path):
            raise ProblemError("task.duration", "a fixed duration with waypoints or a path "
                               "(their times are absolute)")
        self.families = [c(problem) for c in FAMILIES]
        self.families = [c for c in self.families if c.active]
        self.progress = progress
        self._warm = None
        self._last = None
        self._scale = None
        self._exact = None
        self._statics = {}  # rest states already solved/checked (re-solves keep their start)
        self._build()

    # -- layout --------------------------------------------------------------------------------
    def _x_layout(self):
        nout = len(self.outputs)
        n = 3 * self.nfree * nout
        self.ix_goal = n
        if self.goal_free:
            n += 3 * nout
        return n

    def _build(self):
        t0 = time.perf_counter()
        prob, fm, K, N = self.problem, self.fm, self.K, self.N
        nout, nR = len(self.outputs), len(prob.system.robots)

        # per-instant map: tau-Taylor coefficients, inverse duration, yaws -> constraint rows
        ny = 3 * (K + 1) * nout
        ytau = ca.SX.sym("ytau", ny)
        s_sym = ca.SX.sym("s")
        yaw0 = ca.SX.sym("yaw", nR)
        pts = {}
        for i, q in enumerate(self.outputs):
            off = 3 * (K + 1) * i
            pts[q] = Jet([ytau[off + 3 * k: off + 3 * k + 3] * s_sym ** k for k in range(K + 1)])
        yaws = {r.name: Jet([yaw0[j]] + [0 * yaw0[j]] * K)
                for j, r in enumerate(prob.system.robots)}
        # the cable's, robots' and obstacles' numbers are symbols too (theta, an NLP
        # parameter): the generated code depends on the topology only, so a compiled library
        # serves every edit of masses, stiffness, obstacles, ...
        psys = ParametricSystem(prob.system)
        J = fm.jets(pts, yaws, system=psys)
        theta_parts, theta_vals = [psys.theta], [psys.values(prob.system)]
        rows, lb, ub, self.row_family = [], [], [], []
        for c in self.families:
            pv = c.params()
            pc = ca.SX.sym(f"p_{c.family}", pv.size)
            theta_parts.append(pc)
            theta_vals.append(pv)
            e, l, u = c.rows(J, pc if pv.size else None)
            rows += e
            lb += l
            ub += u
            self.row_family += [c.family] * len(e)
        theta = ca.vertcat(*theta_parts)
        self.theta = np.concatenate(theta_vals)
        thrust = ca.vertcat(*[J["robots"][r.name]["thrust"].c[0] for r in prob.system.robots])
        g_inst = ca.vertcat(*rows)
        self.inst = ca.Function("instant", [ytau, s_sym, yaw0, theta], [g_inst, thrust])
        self.inst_map = self.inst.map(N)
        self.m = g_inst.numel()

        # decision variables and parameters
        nx = self._x_layout()
        X = ca.MX.sym("X", nx)
        npar = 6 * nout + nR + 1
        P = ca.MX.sym("P", npar)
        start = ca.reshape(P[:3 * nout], 3, nout)
        goal = ca.reshape(P[3 * nout:6 * nout], 3, nout)
        yawp = P[6 * nout:6 * nout + nR]
        s = P[6 * nout + nR]  # 1 / duration (a free duration is searched outside the NLP)
        self.npar = npar
        if self.goal_free:
            goal = ca.reshape(X[self.ix_goal:self.ix_goal + 3 * nout], 3, nout)
        r = self.r
        C = {}
        for i, q in enumerate(self.outputs):
            free = ca.reshape(X[3 * self.nfree * i: 3 * self.nfree * (i + 1)], self.nfree, 3)
            C[q] = ca.vertcat(ca.repmat(start[:, i].T, r, 1), free, ca.repmat(goal[:, i].T, r, 1))
        Bk = [_sparse_dm(M) for M in self.basis.taylor_matrices(self.tau, K)]
        blocks = []
        for q in self.outputs:
            for k in range(K + 1):
                blocks.append(ca.mtimes(Bk[k], C[q]).T)
        Ytau = ca.vertcat(*blocks)  # (ny, N)
        TP = ca.MX.sym("theta", self.theta.size)
        G, TH = self.inst_map(Ytau, ca.repmat(s, 1, N), ca.repmat(yawp, 1, N),
                              ca.repmat(TP, 1, N))

        # objective
        G4 = _sparse_dm(self.basis.gram(4))
        snap = 0
        for q in self.outputs:
            for d in range(3):
                snap += ca.bilin(G4, C[q][:, d], C[q][:, d])
        snap = snap * s ** 7
        self.snap_fun = ca.Function("snap", [X, P], [snap])
        self.snap_scale = ca.MX.sym("snap_scale")  # set at first solve (objective ~ 1)
        w = prob.objective
        T = 1 / s
        f = w["snap"] * snap / self.snap_scale
        if w["time"] > 0:
            f += w["time"] * T
        if w["thrust"] > 0:
            self.hover = ca.MX.sym("hover", nR)
            f += w["thrust"] * ca.sumsqr(TH - ca.repmat(self.hover, 1, N)) * T / N
        else:
            self.hover = ca.MX.sym("hover", nR)
        if self.path is not None:
            ref = ca.MX.sym("ref", 3 * len(self.path["points"]), N)
            self.ref = ref
            err = 0
            for i, q in enumerate(self.path["points"]):
                pos = ca.mtimes(Bk[0], C[q]).T
                err += ca.sumsqr(pos - ref[3 * i:3 * i + 3, :])
            f += PATH_WEIGHT * err / N
        else:
            self.ref = ca.MX.sym("ref", 0, 0)

        # waypoints (fixed duration): p_q(t_w) = position
        gw = []
        for wp in prob.waypoints:
            B0 = self.basis.matrix(wp["t"] / prob.duration, 0)
            gw.append(ca.mtimes(ca.DM(B0), C[wp["point"]]).T - ca.DM(wp["position"]))
        g_all = ca.vertcat(ca.vec(G), *gw)
        self.lbg = np.concatenate([np.tile(lb, N), np.zeros(3 * len(gw))])
        self.ubg = np.concatenate([np.tile(ub, N), np.zeros(3 * len(gw))])
        self.nx, self.ng = nx, g_all.numel()
        pp = ca.vertcat(P, self.snap_scale, self.hover, ca.vec(self.ref), TP)
        self.nlp = {"x": X, "p": pp, "f": f, "g": g_all}
        self.Ytau_fun = ca.Function("Ytau", [X, pp], [Ytau])
        self.C_fun = ca.Function("C", [X, P], [ca.horzcat(*[C[q] for q in self.outputs])])
        self.instant_rows = (np.array(lb), np.array(ub))
        self.lbx = -np.inf * np.ones(nx)
        self.ubx = np.inf * np.ones(nx)
        # with the objective-only Hessian, a first attempt capped at 100 iterations; the
        # exact-Hessian retry (see _solve_fixed) gets the full max_iter
        self._deriv_args = (Ytau, X, P, s, yawp, TP, ca.vertcat(*gw) if gw else None)
        self._setup_derivatives(prob.solver["compile"])
        self.build_time_s = time.perf_counter() - t0

    def _setup_derivatives(self, compile):
        """The rows with their Jacobian from the per-instant map (compiled when possible), and
        the solvers that use them."""
        Ytau, X, P, s, yawp, TP, extra = self._deriv_args
        self.derivs = ConstraintDerivatives(self.inst, Ytau, X, P, s, yawp, TP,
                                            extra_rows=extra, compile=compile,
                                            on_compile=self._on_compile)
        pp = self.nlp["p"]
        self.jac_g = ca.Function("nlp_jac_g", [X, pp], [self.derivs.g, self.derivs.jac],
                                 ["x", "p"], ["g", "jac_g_x"])
        cap = 100 if self.problem.solver["hessian"] == "objective" else None
        self.solver = self._make_solver(warm=False, max_iter=min(cap or 10 ** 9,
                                                                 self.problem.solver["max_iter"]))
        self._warm = self._exact = self._sqp = None

    def _refresh_derivatives(self):
        """Switch to the compiled library once its background compile has finished."""
        if self.derivs.library_ready():
            self._setup_derivatives(True)

    def _make_solver(self, warm: bool, max_iter: int | None = None, exact: bool = False):
        prob = self.problem
        ipopt = {"print_level": 0, "max_iter": max_iter or prob.solver["max_iter"],
                 "tol": prob.solver["tol"],
                 "mu_strategy": "adaptive", "sb": "yes", "acceptable_tol": 1e-6}
        if warm:
            # measured on c1 (5 cm goal change): mu_init 1e-4 + adaptive took 14-19
            # iterations; mu_init 1e-6 + monotone, 24-26 (interior-point warm starts are weak)
            ipopt.update({"warm_start_init_point": "yes", "mu_init": 1e-4,
                          "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6})
        opts = {"ipopt": ipopt, "print_time": False, "error_on_fail": False}
        if prob.solver["expand"]:
            opts["expand"] = True  # SX throughout, CasADi's own derivatives
        elif self.derivs.compiled:
            # interpreted, the per-instant Jacobian is slower than CasADi's AD of the graph
            # (30 ms vs 22 ms on c1): only the compiled one replaces it
            opts["jac_g"] = self.jac_g
        if prob.solver["hessian"] == "objective" and not exact:
            # the snap/time/thrust objective's exact Hessian without the constraints' curvature:
            # convex, no regularization, and no second derivatives of the deep flatness chain
            # (measured: fewer iterations than the exact Hessian, each ~2x cheaper)
            X, Pp = self.nlp["x"], self.nlp["p"]
            lam_f = ca.MX.sym("lam_f")
            lam_g = ca.MX.sym("lam_g", self.nlp["g"].sparsity())
            H = ca.triu(ca.hessian(self.nlp["f"], X)[0])
            opts["hess_lag"] = ca.Function("nlp_hess_l", [X, Pp, lam_f, lam_g], [lam_f * H],
                                           ["x", "p", "lam_f", "lam_g"],
                                           ["triu_hess_gamma_x_x"])
        if self.progress:
            # one callback shared by every solver: IPOPT keeps only a reference, and a freed
            # callback stops the solver that used it at iteration 0 (User_Requested_Stop)
            if getattr(self, "_cb", None) is None:
                self._cb = _Progress(self.nx, self.ng, self.nlp["p"].numel(), self.lbg,
                                     self.ubg)
            opts["iteration_callback"] = self._cb
        return ca.nlpsol("planner", "ipopt", self.nlp, opts)

    def prepare_warm(self) -> float:
        """Build the warm re-solve's SQP now (else the first re-solve does: c1 0.07 s, c3
        0.35 s, mostly the symbolic curvature); returns the seconds it took."""
        t0 = time.perf_counter()
        self._sqp_solver()
        self.derivs._curvature_function()
        return time.perf_counter() - t0

    def _sqp_solver(self):
        """The warm re-solve: CasADi's SQP (sqpmethod) with DAQP (a dual active-set QP solver),
        the exact Lagrangian Hessian (:class:`_LagrangianHessian`) and the per-instant
        Jacobian.  From the previous solution it converges quadratically: measured on c1 after
        a 5 cm goal change, 3 iterations, 27 ms, against IPOPT's 14-19 iterations
        (interior-point warm starts are weak).  qpOASES was as fast but prints a banner."""
        if self._sqp is None:
            X, Pp, f = self.nlp["x"], self.nlp["p"], self.nlp["f"]
            self._hess_cb = _LagrangianHessian(self)
            g, jac = ((self.derivs.g, self.derivs.jac) if self.derivs.compiled else
                      (self.nlp["g"], ca.jacobian(self.nlp["g"], X)))
            jac_fg = ca.Function("nlp_jac_fg", [X, Pp], [f, ca.gradient(f, X), g, jac],
                                 ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])
            self._sqp = ca.nlpsol(
                "warm_sqp", "sqpmethod", self.nlp,
                {"hess_lag": self._hess_cb, "jac_fg": jac_fg, "qpsol": "daqp",
                 "qpsol_options": {"error_on_fail": False},
                 "max_iter": SQP_MAX_ITER, "tol_pr": 1e-9, "tol_du": self.problem.solver["tol"],
                 "print_time": False, "print_iteration": False, "print_header": False,
                 "print_status": False, "error_on_fail": False})
        return self._sqp

    def _exceeded_instants(self, plan, n: int | None = None) -> np.ndarray:
        """Normalized instants of a dense grid where some NLP row exceeds its bounds."""
        n = n or plan.info["check"]["grid_points"]
        tau = np.linspace(0.0, 1.0, n)[1:-1]
        Ms = self.basis.taylor_matrices(tau, self.K)
        Y = np.concatenate([(M @ plan.coeffs[q]).T for q in self.outputs for M in Ms])
        yaw = np.array([self.problem.yaw[r.name] for r in self.problem.system.robots])
        G = np.asarray(self.derivs.row_function.map(tau.size)(
            Y, np.full((1, tau.size), 1.0 / plan.duration), np.repeat(yaw[:, None], tau.size, 1),
            np.repeat(self.theta[:, None], tau.size, 1)))
        lb, ub = self.instant_rows
        bad = np.any((G < lb[:, None]) | (G > ub[:, None]) | ~np.isfinite(G), axis=0)
        idx = np.flatnonzero(bad)
        if idx.size > self.N:  # a long stretch: every few of its instants is enough
            idx = idx[np.linspace(0, idx.size - 1, self.N).astype(int)]
        return tau[idx]

    def _on_compile(self, lib):
        if self.progress:
            how = ("" if self.problem.solver["compile"] is True else
                   " in the background for the next runs; this run uses CasADi's virtual machine")
            print(f"  compiling the constraint derivatives to C{how} (once per topology; "
                  f"cached as {lib})", file=sys.stderr, flush=True)

    # -- boundary states --------------------------------------------------------------------------
    def rest_outputs(self, spec) -> dict:
        """Output positions of a rest state given as SPEC's start/goal spec (the statics are
        solved once per spec: re-solves with the problem's own start reuse them)."""
        from ..problem import rest_positions
        def compute():
            P = rest_positions(self.problem, spec)
            return {q: P[q - 1].copy() for q in self.outputs}

        out = self._remember(("spec", repr(spec)), compute)
        return {q: v.copy() for q, v in out.items()}

    def _check_rest(self, outputs: dict, which: str):
        def compute():
            S = self.fm.static_state(outputs)
            for c in self.families:
                v, where = c.worst(S)
                if v > 0:
                    raise InfeasibleError(f"the {which} rest state violates {where}",
                                          limit=where)
            return S

        key = (which, tuple(np.asarray(outputs[q], float).tobytes() for q in self.outputs))
        return self._remember(key, compute)

    def _remember(self, key, compute):
        """``compute()`` once per key (bounded; a raised error is not remembered)."""
        if key not in self._statics:
            if len(self._statics) > 128:
                self._statics.clear()
            self._statics[key] = compute()
        return self._statics[key]

    # -- initial guess -------------------------------------------------------------------------
    def _guess(self, start, goal, T):
        prob = self.problem
        tfit = np.linspace(0, 1, 400)
        init = prob.solver["init"]
        if self.path is not None:
            T = prob.duration
            traj = self._path_ref(start, tfit * T)
            for q in self.outputs:
                traj.setdefault(q, np.repeat(start[q][None], tfit.size, 0))
            goal = {q: traj[q][-1] for q in self.outputs}
        elif init == "ruckig" and not prob.waypoints:
            T, smp = ruckig_guess(prob, start, goal, T)
            traj = smp(tfit * T)
        elif init in ("toppra", "ruckig"):
            T, smp = toppra_guess(prob, start, goal, T, prob.waypoints)
            traj = smp(tfit * T)
        else:
            T = T or float(np.mean(prob.duration_bounds))
            traj = straight_guess(tfit * T, T, start, goal)
        if self.duration_free:
            lo, hi = prob.duration_bounds
            T = float(np.clip(T, lo, hi))
        if self.path is None:
            # the timing/duration came from the init method; the shape is the minimum-snap
            # spline with the same ends (and waypoints): the NLP's own objective, unconstrained
            C = {}
            for q in self.outputs:
                through = [(w["t"] / T, w["position"]) for w in prob.waypoints
                           if w["point"] == q]
                C[q] = self.basis.min_snap(start[q], goal[q], self.K, through=through)
            return T, C
        C = {q: self.basis.rest_fit(tfit, traj[q], start[q], goal[q], self.K,
                                    goal_free=self.goal_free) for q in self.outputs}
        return T, C

    def _path_ref(self, start, t):
        d = path_displacement(self.path, t, self.problem.duration)
        return {q: start[q][None] + d for q in self.path["points"]}

    def _pack(self, C: dict, T: float) -> np.ndarray:
        x = np.zeros(self.nx)
        r = self.r
        for i, q in enumerate(self.outputs):
            x[3 * self.nfree * i: 3 * self.nfree * (i + 1)] = \
                C[q][r:r + self.nfree].ravel(order="F")
            if self.goal_free:
                x[self.ix_goal + 3 * i: self.ix_goal + 3 * i + 3] = C[q][-1]
        return x

    def _params(self, start, goal, T):
        prob = self.problem
        nout = len(self.outputs)
        P = np.zeros(self.npar)
        P[:3 * nout] = np.concatenate([start[q] for q in self.outputs])
        if goal is not None:
            P[3 * nout:6 * nout] = np.concatenate([goal[q] for q in self.outputs])
        P[6 * nout:6 * nout + len(prob.system.robots)] = [prob.yaw[r.name] for r in prob.system.robots]
        P[-1] = 1.0 / T
        return P

    # -- solve ---------------------------------------------------------------------------------
    def solve(self, start: dict | None = None, goal: dict | None = None,
              warm: bool | None = None, refine: int = 3, initial: Plan | None = None,
              duration: float | None = None) -> Plan:
        """Solve for rest-to-rest motion between output positions ``start`` and ``goal``
        ({point: (3,)}; default: the problem's).  ``warm``: reuse the last solution as the
        initial point (default: when there is one).  ``refine``: re-solve up to this many
        times with twice the collocation instants when the dense check finds a violation.
        ``initial``: a plan whose splines are the initial point (instead of the init method).
        ``duration``: solve for this duration (default: the problem's; with a free duration,
        the duration is searched, see :meth:`_solve_free_time`).
        """
        self._refresh_derivatives()
        start, goal, hover = self._boundaries(start, goal)
        if self.duration_free and duration is None:
            return self._solve_free_time(start, goal, hover, refine)
        T = float(duration or self.problem.duration)
        return self._solve_fixed(start, goal, hover, T, warm, refine, initial)

    def _boundaries(self, start, goal):
        prob = self.problem
        try:
            start = start or self.rest_outputs(prob.start)
            goal = goal or (self.rest_outputs(prob.goal) if prob.goal is not None else None)
        except EquilibriumError as exc:
            raise InfeasibleError(str(exc), limit="tension_min") from None
        start = {q: np.asarray(v, float) for q, v in start.items()}
        S0 = self._check_rest(start, "start")
        if goal is not None:
            goal = {q: np.asarray(v, float) for q, v in goal.items()}
            self._check_rest(goal, "goal")
        hover = np.array([S0["robots"][r.name]["thrust"][0] for r in prob.system.robots])
        return start, goal, hover

    def _solve_free_time(self, start, goal, hover, refine):
        """Free duration: search T on [min, max] with the fixed-duration NLP inside.

        Shortening T scales the k-th derivative by T**-k (k up to 7 for body rates), so
        letting IPOPT move T and the splines together diverged on c1_min_time (1000
        iterations, infeasible); an outer search over T is robust: start from the init
        method's duration (raised by 1.5x until feasible), bisect the feasibility edge
        to 2 %, then a golden-section search of the objective between the edge and 2x it.
        """
        prob = self.problem
        lo, hi = prob.duration_bounds
        T0, _ = self._guess(start, goal, None)
        trials, best = [], [None]
        total = {"iterations": 0, "solve_time_s": 0.0}

        # search solves are capped (an infeasible T must not cost 1000 iterations), the
        # exact-Hessian retry too
        cap = min(100, prob.solver["max_iter"])
        solvers = {}

        def make_search_solvers():
            solvers["search"] = self._make_solver(warm=False, max_iter=cap)
            solvers["exact"] = (self._make_solver(warm=False, max_iter=cap, exact=True)
                                if prob.solver["hessian"] == "objective" else None)

        make_search_solvers()

        def evaluate(T):
            if self.derivs.library_ready():  # a background compile finished: switch to it
                self._refresh_derivatives()
                make_search_solvers()
            init = best[0]
            plan = self._solve_fixed(start, goal, hover, T, False, 0, init, solvers["search"],
                                     fallback=solvers["exact"])
            total["iterations"] += plan.info["iterations"]
            total["solve_time_s"] += plan.info["solve_time_s"]
            ok = plan.info.get("ipopt_success", False)
            cost = plan.info["objective"] if ok else np.inf
            trials.append({"duration_s": T, "feasible": bool(ok), "objective": cost
                           if np.isfinite(cost) else None})
            if ok and (best[0] is None or cost < best[0].info["objective"]):
                best[0] = plan
            return cost, plan

        T = float(np.clip(T0, lo, hi))
        cost, plan = evaluate(T)
        while not np.isfinite(cost) and T < hi:
            T = min(hi, 1.5 * T)
            cost, plan = evaluate(T)
        if not np.isfinite(cost):
            plan.info.update(total, duration_search=trials)
            return plan
        feas, infeas = T, None
        if lo < T:
            c_lo, _ = evaluate(lo)
            if np.isfinite(c_lo):
                feas = lo
            else:
                infeas = lo
                while feas - infeas > 0.02 * feas:
                    mid = 0.5 * (feas + infeas)
                    c_mid, _ = evaluate(mid)
                    if np.isfinite(c_mid):
                        feas = mid
                    else:
                        infeas = mid
        # golden section on [feas, upper] when the objective rises again past the edge
        # (snap/thrust weigh in); a time-dominated objective is minimal at the edge itself
        a, b = feas, min(hi, 2.0 * feas)
        c_edge = best[0].info["objective"]
        if b > a * 1.02 and evaluate(min(hi, 1.05 * a))[0] < c_edge:
            gr = (np.sqrt(5) - 1) / 2
            c, d = b - gr * (b - a), a + gr * (b - a)
            fc, fd = evaluate(c)[0], evaluate(d)[0]
            while b - a > 0.02 * a:
                if fc < fd:
                    b, d, fd = d, c, fc
                    c = b - gr * (b - a)
                    fc = evaluate(c)[0]
                else:
                    a, c, fc = c, d, fd
                    d = a + gr * (b - a)
                    fd = evaluate(d)[0]
        plan = best[0]
        final = self._solve_fixed(start, goal, hover, plan.duration, False, refine, plan)
        total["iterations"] += final.info["iterations"]
        total["solve_time_s"] += final.info["solve_time_s"]
        final.info.update(total, duration_search=trials)
        return final

    def _solve_fixed(self, start, goal, hover, T, warm, refine, initial, solver=None,
                     fallback=True) -> Plan:
        """One fixed-duration solve.  ``fallback``: True (retry with the exact Hessian when the
        objective-Hessian solve fails), a solver to retry with, or None (no retry)."""
        prob = self.problem
        warm = (self._last is not None) if warm is None else warm
        if warm and self._last is not None:
            x0, lam_x, lam_g = self._last
            solver = self._warm or self._make_solver(warm=True)
            self._warm = solver
        else:
            if initial is not None:
                C0 = initial.coeffs
            else:
                _, C0 = self._guess(start, goal, T)
            x0 = self._pack(C0, T)
            lam_x = lam_g = None
            solver = solver or self.solver
            if self._scale is None:
                Pn = self._params(start, goal if goal else {q: C0[q][-1] for q in self.outputs},
                                  T)
                scale = float(self.snap_fun(x0, Pn))
                self._scale = scale if scale > 1e-12 else 1.0
        scale = self._scale
        P = self._params(start, goal, T)
        ref = np.zeros((0,))
        if self.path is not None:
            R = self._path_ref(start, self.tau * T)
            ref = np.concatenate([R[q].T for q in self.path["points"]], axis=0).ravel(order="F")
        p_all = np.concatenate([P, [scale], hover, ref, self.theta])
        args = dict(x0=x0, p=p_all, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        if lam_x is not None:
            args.update(lam_x0=lam_x, lam_g0=lam_g)
        t0 = time.perf_counter()
        method, sol, ok, iters = "ipopt", None, False, 0
        if warm and lam_x is not None:
            # a warm re-solve: SQP from the previous primal-dual solution; IPOPT if it fails
            # (measured on the duration search of c1_min_time: SQP between durations 5-40 %
            # apart failed every time, the active set changes too much)
            try:
                sqp = self._sqp_solver()
                sol = sqp(**args)
                st = sqp.stats()
            except RuntimeError as exc:  # a failed Hessian callback or QP plugin: use IPOPT
                log.warning("warm SQP failed (%s); IPOPT from the previous solution", exc)
                sol, st = None, {"return_status": "error"}
            iters = int(st.get("iter_count", 0))
            ok = bool(st.get("success", False)) and st.get("return_status") == "Solve_Succeeded"
            if ok:
                method, stats = "sqp", st
            elif self.progress:
                print(f"  warm SQP: {st.get('return_status')} after {iters} iterations; "
                      "IPOPT from the previous solution", file=sys.stderr, flush=True)
        if not ok:
            sol = solver(**args)
            stats = solver.stats()
            ok = bool(stats.get("success", False))
            iters += int(stats.get("iter_count", -1))
        used_exact = False
        if not ok and fallback is not None and prob.solver["hessian"] == "objective":
            # the objective-only Hessian ignores the constraints' curvature; when IPOPT fails
            # with it (seen on c3_obstacles: order 12, invalid numbers) retry with the exact one
            if fallback is True:
                if self._exact is None:
                    self._exact = self._make_solver(warm=False, exact=True)
                fallback = self._exact
            args.pop("lam_x0", None)
            args.pop("lam_g0", None)
            args["x0"] = x0
            sol = fallback(**args)
            stats = fallback.stats()
            ok = bool(stats.get("success", False))
            iters += int(stats.get("iter_count", -1))
            used_exact = True
        solve_time = time.perf_counter() - t0
        x = np.asarray(sol["x"]).ravel()
        if ok:
            self._last = (x, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        Cm = np.asarray(self.C_fun(x, P))
        coeffs = {q: Cm[:, 3 * i:3 * i + 3] for i, q in enumerate(self.outputs)}
        info = {"status": stats.get("return_status", "unknown"), "ipopt_success": ok,
                "ipopt_status": stats.get("return_status", "unknown"),
                "iterations": iters, "solve_time_s": solve_time, "exact_hessian_fallback": used_exact,
                "build_time_s": self.build_time_s, "objective": float(sol["f"]),
                "snap": float(self.snap_fun(x, P)), "samples": self.N, "warm_start": bool(warm),
                "method": "exact-Hessian IPOPT" if used_exact else method,
                "compiled_derivatives": self.derivs.compiled,
                "degree": self.degree, "segments": self.segments}
        plan = Plan(prob, self.basis, coeffs, T, info=info)
        chk = dense_check(plan)
        plan.info["check"] = chk
        fam = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
        violated = any(chk[k] > 0 for k in fam) or not chk["finite"]
        if ok and violated and refine > 0:
            # twice as many instants, plus those of the dense grid where a row of the NLP
            # (with its margin) is exceeded: a narrow peak between instants (seen: a 40 ms
            # body-rate peak between instants 19 ms apart) gets an instant of its own
            N2 = 2 * self.N
            tau2 = np.union1d((np.arange(N2) + 0.5) / N2, self._exceeded_instants(plan))
            finer = Planner(prob, tau=tau2, progress=self.progress)
            finer._scale = self._scale
            finer_plan = finer._solve_fixed(start, goal, hover, T, False, refine - 1, plan)
            finer_plan.info["solve_time_s"] += solve_time
            finer_plan.info["iterations"] += plan.info["iterations"]
            finer_plan.info["refined_from_samples"] = self.N
            return finer_plan
        if ok and not violated:
            plan.info.update(status="solved", success=True)
        elif ok:
            plan.info.update(status=f"dense check failed: {chk['binding']}", success=False)
        else:
            plan.info.update(status=f"infeasible ({info['status']}): binding limit "
                             f"{chk['binding'] or 'unknown'}", success=False)
        plan.info["binding"] = chk["binding"] if not plan.info["success"] else None
        return plan


def solve(problem, progress: bool = False) -> Plan:
    """Build the NLP of ``problem`` and solve it once."""
    return Planner(problem, progress=progress).solve()
