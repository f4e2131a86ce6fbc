"""The planning NLP: B-spline flat outputs, the flatness map at collocation instants, IPOPT.

Reads top to bottom as CasADi's examples do: decision variables (free control points, and the
inverse duration when it is free), objective (snap, time, thrust, formation, the robots' jerk,
path tracking), dynamics (the flatness map: one CasADi Function per instant, mapped over the
instants), path constraints (one family per module in :mod:`cableplan.planner.constraints`),
boundary conditions (rest at start and goal: the first and last ``order + 1`` control points
coincide), initial guess, solve.

The NLP is built once; :meth:`Planner.solve` can be called again with a new start/goal (they
are NLP parameters) and warm-starts from the previous solution.
"""
from __future__ import annotations

import contextlib
import copy
import functools
import io
import logging
import os
import sys
import time

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..bspline import BSplineBasis
from ..errors import EquilibriumError, InfeasibleError, ProblemError
from ..flatness import ParametricSystem
from ..plan import Plan
from .callbacks import FEASIBLE_TOL, FROZEN_WINDOW, STATIONARY_REL, Progress
from .constraints import FAMILIES
from .derivatives import ConstraintDerivatives
from .initial_guess import ruckig_guess, straight_guess, toppra_guess
from .instant import instant_function
from .objective import FORMATION_LENGTH, JERK_REF
from .paths import path_displacement

__all__ = ["Planner", "solve", "resolve_segments"]

log = logging.getLogger("cableplan")
log.addHandler(logging.NullHandler())

PATH_WEIGHT = 1.0e4  # weight of mean squared path error (m^-2), relative to a unit snap term
#: IPOPT's linear-solver options of the fixed-duration solves: MUMPS's QAMD ordering, made
#: for quasi-dense rows; the KKT systems here have few variables and many rows that each
#: depend on all of them (s91: 54 variables, 1360 rows).  Measured per iteration against
#: MUMPS's automatic choice: scripts/bench_linear_solver.py, results/linear_solver.md
LINEAR_SOLVER = {"mumps_pivot_order": 6}
#: row screening of the objective-Hessian solves (``solver.screen_rows``, off by default; see
#: Planner.run and results/row_screening.md): rows of these families
#: (distances, m) farther than SCREEN_KEEP_M from their bound at the initial point are left
#: out of the NLP; after the solve, every left-out row closer than SCREEN_ADD_M to its bound
#: goes back in and the solve is repeated from its point, up to SCREEN_ROUNDS screened solves,
#: then one with every row.  IPOPT's cost per iteration is mostly MUMPS's factorization, which
#: grows with the rows (generated problems with obstacles: 3000-10000 rows, most of them
#: obstacle and floor distances of points far from any obstacle or the floor)
SCREEN_FAMILIES = ("collision", "floor")
SCREEN_KEEP_M = 0.15
SCREEN_ADD_M = 0.02
SCREEN_ROUNDS = 3
#: guarded row screening of the feasible SQP (Planner._fsqp_screened): the obstacle and floor
#: rows farther than FSQP_SCREEN_KEEP_M (m) from their bound at the start are left out of its
#: QPs, and every iterate is checked against them: one within SCREEN_ADD_M (or past it)
#: stops the run, which restarts from the last iterate that met every row with the rows near
#: it put back, up to FSQP_SCREEN_ROUNDS screened runs, then every row
#: ... only for a problem with obstacles: a row's removal can change the solve's path (DAQP's
#: steps differ in the last digits), which pays when the QPs shrink a lot.  Measured on the
#: generated suite: with obstacles, 56-87 % of the rows left out at the start (s92 29 -> 16 s,
#: s10 5.0 -> 2.9 s, s78 3.6 -> 1.7 s); without (the floor rows only, 27-46 % left out), no
#: problem faster, and s79 0.9 -> 3.2 s, a7_sideways 2.0 -> 5.0 s
FSQP_SCREEN_KEEP_M = 0.15
FSQP_SCREEN_ROUNDS = 3
FSQP_SCREEN = True
#: the feasible SQP (CasADi's ``feasiblesqpmethod``, a trust-region SQP whose iterates all
#: meet the constraints: each step is made feasible again by inner iterations on the
#: linearized rows) with the objective's Hessian and DAQP QPs: the ladder's first attempt when
#: the initial point meets every row (``solver.feasible_sqp``).  An interior point leaves a
#: feasible guess on its first steps, and on an anchored chain (derivative order 10-14) it
#: did not come back (IPOPT's first step on s37: 1.5 cm in the control points, tension
#: -0.2 N).  The ladder with and without it: scripts/bench_feasible_sqp.py,
#: results/feasible_sqp.md
FSQP_OPTIONS = {"qpsol": "daqp", "qpsol_options": {"error_on_fail": False},
                "hessian_approximation": "exact", "print_iteration": False,
                "print_header": False, "print_status": False}
#: its optimality tolerance (at least): with IPOPT's default 1e-8, s37 took 150 iterations to
#: the optimum it reached in 24 at 1e-6
FSQP_OPTIM_TOL = 1e-6
#: iterations of a feasible-SQP solve (measured from the guess on the generated problems:
#: mostly 1-60, up to 110; generated s21, an anchored chain of order 12 round a sphere, 348
#: with the jam's resume: its run stopped at 150 had a feasible, not optimal, point and the
#: ladder's later IPOPT attempts from the guess failed).  Its iterates all meet the rows, so
#: a long run costs time only; FSQP_SHARE of the time left bounds it
FSQP_MAX_ITER = 400
#: a feasible-SQP run's end is judged by the QP model of the whole NLP at its point
#: (Planner.criticality: the objective's decrease that the QP on every row, linearized there,
#: predicts within a box of FSQP_CRITICAL_BOX_M, relative to the objective; zero exactly at a
#: first-order optimum).  A run stopped otherwise (jammed, time limit, trust region too
#: small, iteration cap) at a point that meets every row where the prediction is at most
#: FSQP_CRITICAL_REL (the stationary test's relative objective change, callbacks.
#: STATIONARY_REL) has converged: measured, generated s27's finer grids jammed for 25
#: iterations at 5e-5 (the ladder then spent the rest of 60 s on other attempts; now solved
#: in 3 s).  CasADi's feasible SQP reports success when its trust region's model decrease is
#: below its optimality tolerance (absolute), which a radius shrunk by rejected steps also
#: gives: a success where the prediction is larger and a fraction of the model's step (1, 1/2,
#: ... 1/2^FSQP_CRITICAL_HALVINGS) meets every row and lowers the objective by more than
#: FSQP_CRITICAL_REL is overturned, at that better point.  Measured at the 107 successes on
#: 96 generated problems: median 6e-7, p90 7e-5, seven above 1e-3 (s65 0.02, s53 0.08, s30
#: 0.15, s57 0.17, s29 0.46, s92 0.997, s21 0.9999), on none of which such a step exists
#: (the rows' curvature, which the model leaves out: on s29 no fraction down to 1/100 of the
#: step met every row with 1 m or 1 cm boxes): those successes stand, and
#: ``info['criticality']`` reports the prediction
FSQP_CRITICAL_REL = STATIONARY_REL
FSQP_CRITICAL_BOX_M = 1.0
FSQP_CRITICAL_HALVINGS = 10
#: a failed feasible-SQP run (jammed, time limit, trust region too small, iteration cap, or
#: a success overturned, see above) that ends at a point meeting every row, not at a
#: first-order optimum, is resumed from there on every row for up to FSQP_RESUME_ITER
#: iterations (within the run's own cap: the attempt's iterations stay within
#: ``solver.max_iter``) with DAQP's primal tolerance at FSQP_RESUME_PRIMAL_TOL, below the
#: feasibility tolerance its inner iterations must reach (callbacks.FEASIBLE_TOL, 1e-7;
#: DAQP's default is 1e-6, so a correction that must bring a row within 1e-7 of its bound can
#: stall at 1e-6:
#: measured, generated s27's inner iterations stuck at 1.2e-6 of infeasibility until the
#: step was rejected).  The resumed run replaces the failed one when it ends with a success
#: that stands (the test of a first run); otherwise its end point, feasible and lower, is
#: kept as the failed run's (measured: generated s21's taut detour, a success overturned at
#: 0.876 of the guess's objective, resumed 101 iterations to 0.0016, a success predicting
#: 0.115 that no step realizes; a first-order optimum alone was required before, and the run
#: was thrown away).
#: Measured: s55 jammed at 0.875 of the guess's objective (prediction 0.87), resumed 62
#: iterations to 0.1116 (7e-4): 60 s at the limit -> 11.7 s; resumed screened, as its first
#: run, it stopped at 0.116 with 0.034 after 219.  Not the default tolerance: from the guess,
#: s65 crept from 0.110 to 0.087 over 150 iterations without converging (3 s before, then
#: 60 s at the limit), a7_sideways 138 -> 147 iterations.  A reported success that stands is
#: not resumed: s57's (0.17) would go from 0.0194 to 0.01604 in 8 iterations and s30's
#: from 0.0431 to 0.0359, but s92's (0.997) ran 38 iterations to the attempt's deadline
#: without converging (17 -> 48 s)
FSQP_RESUME_ITER = FSQP_MAX_ITER
FSQP_RESUME_PRIMAL_TOL = 1e-9
#: Gauss-Newton steps of the projection of an initial point onto the rows' feasible set
#: (Planner.project_feasible) before the feasible SQP, and how far inside (m of control-point
#: motion along a row's gradient) it asks the violated and nearly active rows to come
PROJECT_STEPS = 10
PROJECT_PUSH_M = 1e-5
#: (only the violated rows?, push in m) in the order tried (see project_feasible)
PROJECT_PUSHES = ((False, PROJECT_PUSH_M), (True, PROJECT_PUSH_M / 10),
                  (True, PROJECT_PUSH_M / 100))


def _unit_rows(J):
    """(row norms, their inverses (1 for a zero row), the rows scaled to unit gradients) of a
    constraint Jacobian: DAQP's tolerances are then metres of control-point motion for every
    family (the body-rate rows' gradients are 1e3-1e4 times the others')."""
    norm = np.sqrt(np.asarray(ca.sum2(J * J)).ravel())
    w = 1.0 / np.where(norm > 0, norm, 1.0)
    return norm, w, ca.mtimes(ca.diag(ca.DM(w)), J)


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


def _sparse_dm(M) -> ca.DM:
    """A numpy array (entries below 1e-300 dropped) or a scipy sparse matrix (explicit zeros
    dropped) as a sparse CasADi DM."""
    if sp.issparse(M):
        S = sp.csc_matrix(M)
        S.eliminate_zeros()
    else:
        S = sp.csc_matrix(np.where(np.abs(M) < 1e-300, 0.0, M))
    return ca.DM(ca.Sparsity(S.shape[0], S.shape[1], S.indptr.tolist(), S.indices.tolist()),
                 S.data.tolist())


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
                 tau=None, segments: int | None = None, compile=None):
        self.problem = problem
        # solver.compile, or the caller's choice (the ladder's fallback planners never wait
        # for gcc: see ladder.fallback_planner)
        self.compile_mode = problem.solver["compile"] if compile is None else compile
        self.fm = problem.flatmap
        self.K = self.fm.order
        self.progress = progress
        self._statics = {}  # rest states already solved/checked (re-solves keep their start)
        self.outputs = list(self.fm.outputs)
        self.duration_free = problem.free_duration
        self.path = problem.path
        self.goal_free = problem.goal is None
        if self.duration_free and (problem.waypoints or self.path):
            raise ProblemError("task.duration", "a fixed duration with waypoints or a path "
                               "(their times are absolute)")
        self.families = [c(problem) for c in FAMILIES]
        self.families = [c for c in self.families if c.active]
        self.degree, self.segments = resolve_segments(problem)
        self.guide = None
        t0 = time.perf_counter()
        if segments is not None:
            self.segments = int(segments)
        elif (problem.solver["segments"] == "auto" and self.path is None
              and not problem.waypoints):
            self._prepare_guide()
        self.guide_time_s = time.perf_counter() - t0
        self._unbilled_s = self.guide_time_s
        self.basis = BSplineBasis(self.degree, self.segments)
        self.r = self.K + 1
        self.nfree = self.basis.size - 2 * self.r
        if tau is not None:
            self.tau = np.unique(np.clip(np.asarray(tau, float), 1e-9, 1 - 1e-9))
            self.N = self.tau.size
        else:
            self.N = int(samples or problem.solver["samples"])
            self.tau = (np.arange(self.N) + 0.5) / self.N
        self._last = None
        self._scale = None
        # every solve on the exact Hessian's stationary test (see callbacks.Progress): the
        # free-duration search's first plan, whose point decides its local optimum
        self.strict_stationary = False
        self._cb = {}  # the iteration callbacks: one per row subset (None: every row)
        self._solvers = {}
        self._exact_h = None
        self._H_obj = None  # the objective Hessian's upper triangle (MX), built once
        self._build()

    def _prepare_guide(self):
        """The cold solve's starting motions and the segment count they need (see
        :mod:`.guide`); a rest state that breaks a limit raises InfeasibleError here."""
        from .guide import Guide
        prob = self.problem
        start, goal, _ = self._boundaries(None, None)
        self.guide = Guide(prob, start, goal, progress=self.progress)
        motion = self.guide.motion("straight")
        T = prob.duration
        if T is None:  # free duration: the init method's estimate
            T = float(np.clip(self._timing(start, goal, None)[0], *prob.duration_bounds))
        if self.guide.blocked and prob.solver["init"] != "straight":
            motion = self.guide.detour(self.degree, self.segments, self.K, T,
                                       int(prob.solver["samples"])) or motion
        seg, _ = self.guide.choose_segments(motion, self.K, self.degree, self.segments, T,
                                            int(prob.solver["samples"]))
        self.segments = max(self.segments, seg)
        self.guide.primary = motion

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
        prob, K, N = self.problem, self.K, self.N
        nout, nR = len(self.outputs), len(prob.system.robots)

        # per-instant map: tau-Taylor coefficients, inverse duration, yaws -> constraint rows,
        # thrusts and the robots' positions relative to the first robot (the formation term
        # of the objective).  The cable's, robots' and obstacles' numbers are symbols too
        # (theta, an NLP parameter): the Function depends on the structure only, so it is
        # built once per structure (cached, see .instant) and a compiled library serves every
        # edit of masses, stiffness, obstacles, ...
        inst = instant_function(prob, self.families)
        self.instant_source = inst.source
        theta_vals = [ParametricSystem(prob.system).values(prob.system)]
        lb, ub, self.row_family = [], [], []
        self.param_offsets = {}  # family -> (offset, size) of its numbers in theta
        off = theta_vals[0].size
        for c, count in zip(self.families, inst.counts):
            pv = np.asarray(c.params(), float)
            self.param_offsets[c.family] = (off, pv.size)
            off += pv.size
            theta_vals.append(pv)
            lo, hi = c.bounds()
            if not len(lo) == len(hi) == count:  # pragma: no cover - a family's bug
                raise RuntimeError(f"{c.family}: {len(lo)} bounds for {count} rows")
            lb += list(lo)
            ub += list(hi)
            self.row_family += [c.family] * count
        self.theta = np.concatenate(theta_vals)
        self.inst = inst.function
        self.inst_jerk = inst.jerk
        self.inst_map = self.inst.map(N)
        self.m = self.inst.size1_out(0)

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
        G, TH, REL = self.inst_map(Ytau, ca.repmat(s, 1, N), ca.repmat(yawp, 1, N),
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
        f_quad = f  # the terms quadratic in X (snap, time; path below): see .hessian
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
            f_quad = f_quad + PATH_WEIGHT * err / N
        else:
            self.ref = ca.MX.sym("ref", 0, 0)
        # formation: mean squared deviation of the robots' relative positions from the
        # reference formation (start to goal, minimum-jerk blend), per FORMATION_LENGTH^2;
        # its Hessian in the objective-Hessian solvers is the Gauss-Newton one
        self.form_ref = ca.MX.sym("form_ref", REL.size1(), N)
        self._form_resid = None
        self._f_base = f  # the objective without the formation and jerk terms
        self._f_quad = f_quad
        if w["formation"] > 0 and nR > 1:
            self._form_resid = ca.vec(REL - self.form_ref) / FORMATION_LENGTH
            self._form_weight = w["formation"] / N
            f += self._form_weight * ca.sumsqr(self._form_resid)

        # jerk: the robots' mean squared jerk over the instants, per JERK_REF^2; its
        # Hessian in the objective-Hessian solvers is the Gauss-Newton one, as formation's
        self._jerk_weight = None
        self._f_nojerk = f
        if w["jerk"] > 0:
            JK = self.inst_jerk.map(N)(Ytau, ca.repmat(s, 1, N), ca.repmat(yawp, 1, N),
                                       ca.repmat(TP, 1, N))
            self._jerk_weight = w["jerk"] / (N * JERK_REF ** 2)
            f += self._jerk_weight * ca.sumsqr(JK)

        # waypoints (fixed duration): p_q(t_w) = position
        gw = []
        for wp in prob.waypoints:
            B0 = self.basis.matrix(wp["t"] / prob.duration, 0)
            gw.append(ca.mtimes(ca.DM(B0), C[wp["point"]]).T - ca.DM(wp["position"]))
        g_all = ca.vertcat(ca.vec(G), *gw)
        self.lbg = np.concatenate([np.tile(lb, N), np.zeros(3 * len(gw))])
        self.ubg = np.concatenate([np.tile(ub, N), np.zeros(3 * len(gw))])
        self.nx, self.ng = nx, g_all.numel()
        pp = ca.vertcat(P, self.snap_scale, self.hover, ca.vec(self.ref), ca.vec(self.form_ref),
                        TP)
        self.nlp = {"x": X, "p": pp, "f": f, "g": g_all}
        self.Ytau_fun = ca.Function("Ytau", [X, pp], [Ytau])
        self.C_fun = ca.Function("C", [X, P], [ca.horzcat(*[C[q] for q in self.outputs])])
        self.instant_rows = (np.array(lb), np.array(ub))
        # the rows' bounds at the problem's own limits (each family's margin set to 0): how
        # far inside them the NLP keeps its rows at the instants (see refine.tightened_resolve)
        self.limit_rows = tuple(np.array(v) for v in _limit_bounds(self.families))
        # the rows row screening may leave out (see SCREEN_FAMILIES), in g's order
        self.screenable = np.concatenate([
            np.tile([f in SCREEN_FAMILIES for f in self.row_family], N),
            np.zeros(3 * len(gw), bool)])
        self.lbx = -np.inf * np.ones(nx)
        self.ubx = np.inf * np.ones(nx)
        # with the objective-only Hessian, a first attempt capped at 100 iterations; the
        # exact-Hessian retry (see _solve_fixed) gets the full max_iter
        self._deriv_args = (Ytau, X, P, s, yawp, TP, ca.vertcat(*gw) if gw else None)
        self._setup_derivatives(self.compile_mode)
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
        self.g_fun = ca.Function("nlp_g", [X, pp], [self.derivs.g], ["x", "p"], ["g"])
        self._solvers = {}
        self._sqp = None
        self._fsqp = {}
        self._proj = None

    def _refresh_derivatives(self):
        """Switch to the compiled library once its background compile has finished."""
        if self.derivs.library_ready():
            self._setup_derivatives(True)

    def _callback(self, rows=None):
        # one callback shared by every solver (one per row subset of the screened ones):
        # IPOPT keeps only a reference, and a freed callback stops the solver that used it at
        # iteration 0 (User_Requested_Stop)
        key = None if rows is None else _rows_key(rows)
        if key not in self._cb:
            lbg, ubg = self._row_bounds(rows)
            cb = Progress(self.nx, lbg.size, self.nlp["p"].numel(), lbg, ubg,
                          verbose=self.progress)
            rel = self.problem.solver["stationary"]
            cb.stationary_rel = rel
            cb.stop_when_stationary = rel > 0  # 0: IPOPT's own tolerance only
            self._cb[key] = cb
        return self._cb[key]

    def solver(self, hessian: str = "objective", warm: bool = False,
               max_iter: int | None = None, rows=None):
        """The IPOPT solver with the ``hessian`` ("objective": the objective's own Hessian,
        convex, no curvature of the constraints; "exact": the Lagrangian's; "lbfgs": IPOPT's
        limited-memory approximation, for when the exact one is too slow), built once.
        ``rows``: the indices of the rows of g to keep (row screening; not with "exact")."""
        hc = None
        if hessian == "exact" and not self.problem.solver["expand"]:
            self.exact_hessian.refresh()
            hc = self.exact_hessian.compiled
        key = (hessian, warm, max_iter, self.derivs.compiled, hc,
               None if rows is None else _rows_key(rows))
        if key not in self._solvers:
            self._solvers[key] = self._make_solver(warm, max_iter, exact=hessian == "exact",
                                                   lbfgs=hessian == "lbfgs", rows=rows)
        return self._solvers[key]

    def _make_solver(self, warm: bool, max_iter: int | None = None, exact: bool = False,
                     lbfgs: bool = False, rows=None):
        prob = self.problem
        if rows is not None and exact:
            raise ValueError("row screening is for the objective or limited-memory Hessian")
        ipopt = {"print_level": 0, "max_iter": max_iter or prob.solver["max_iter"],
                 "tol": prob.solver["tol"],
                 "mu_strategy": "adaptive", "sb": "yes", "acceptable_tol": 1e-6,
                 **LINEAR_SOLVER}
        if warm:
            # measured on c1 (5 cm goal change): mu_init 1e-4 + adaptive took 14-19
            # iterations; mu_init 1e-6 + monotone, 24-26 (interior-point warm starts are weak)
            ipopt.update({"warm_start_init_point": "yes", "mu_init": 1e-4,
                          "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6})
        opts = {"ipopt": ipopt, "print_time": False, "error_on_fail": False}
        nlp = self.nlp
        X, Pp = self.nlp["x"], self.nlp["p"]
        if rows is not None:
            nlp = dict(self.nlp, g=self.nlp["g"][rows.tolist()])
        if prob.solver["expand"]:
            opts["expand"] = True  # SX throughout, CasADi's own derivatives
        elif self.derivs.compiled:
            # interpreted, the per-instant Jacobian is slower than CasADi's AD of the graph
            # (30 ms vs 22 ms on c1): only the compiled one replaces it
            opts["jac_g"] = self.jac_g
            if rows is not None:
                g_all, J_all = self.jac_g(X, Pp)
                r = rows.tolist()
                opts["jac_g"] = ca.Function("nlp_jac_g", [X, Pp], [g_all[r], J_all[r, :]],
                                            ["x", "p"], ["g", "jac_g_x"])
        if lbfgs:
            ipopt["hessian_approximation"] = "limited-memory"
        elif exact and not prob.solver["expand"]:
            # instant by instant and compiled, when cached (see .hessian; s91: 0.26 s per
            # Hessian through CasADi's AD of the whole graph, 12.5 ms compiled)
            h = self.exact_hessian.function()
            if h is not None:
                opts["hess_lag"] = h
        elif not exact:
            # the snap/time/thrust objective's exact Hessian without the constraints' curvature:
            # convex, no regularization, and no second derivatives of the deep flatness chain
            # (measured: fewer iterations than the exact Hessian, each ~2x cheaper)
            lam_f = ca.MX.sym("lam_f")
            lam_g = ca.MX.sym("lam_g", nlp["g"].sparsity())
            if self._H_obj is None:
                self._H_obj = ca.triu(self.objective_hessian())
            opts["hess_lag"] = ca.Function("nlp_hess_l", [X, Pp, lam_f, lam_g],
                                           [lam_f * self._H_obj],
                                           ["x", "p", "lam_f", "lam_g"],
                                           ["triu_hess_gamma_x_x"])
        opts["iteration_callback"] = self._callback(rows)
        opts["show_eval_warnings"] = False
        return ca.nlpsol("planner", "ipopt", nlp, opts)

    def fsqp_solver(self, max_iter: int | None = None, rows=None, tight: bool = False):
        """The feasible SQP (see FSQP_OPTIONS), built once per iteration cap and row subset
        (``rows``: the indices of the rows of g it keeps; None: all): the objective's
        Hessian (symmetric, convex), the per-instant rows and Jacobian when compiled.
        ``tight``: DAQP's primal tolerance at FSQP_RESUME_PRIMAL_TOL."""
        key = (max_iter, self.derivs.compiled, None if rows is None else _rows_key(rows),
               tight)
        if key not in self._fsqp:
            X, Pp = self.nlp["x"], self.nlp["p"]
            nlp = self.nlp if rows is None else dict(self.nlp, g=self.nlp["g"][rows.tolist()])
            lam_f = ca.MX.sym("lam_f")
            lam_g = ca.MX.sym("lam_g", nlp["g"].sparsity())
            H = self.objective_hessian()
            opts = dict(FSQP_OPTIONS, print_time=False, error_on_fail=False,
                        max_iter=max_iter or self.problem.solver["max_iter"],
                        optim_tol=max(self.problem.solver["tol"], FSQP_OPTIM_TOL),
                        feas_tol=FEASIBLE_TOL,
                        iteration_callback=self._callback(rows))
            if tight:
                opts["qpsol_options"] = dict(opts["qpsol_options"],
                                             daqp={"primal_tol": FSQP_RESUME_PRIMAL_TOL})
            opts["hess_lag"] = ca.Function("nlp_hess_l", [X, Pp, lam_f, lam_g], [lam_f * H],
                                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
            if self.derivs.compiled:
                g_all, J_all = self.derivs.g, self.derivs.jac
                if rows is not None:
                    r = rows.tolist()
                    g_all, J_all = g_all[r], J_all[r, :]
                opts["g"] = ca.Function("nlp_g", [X, Pp], [g_all], ["x", "p"], ["g"])
                opts["jac_g"] = ca.Function("nlp_jac_g", [X, Pp], [J_all],
                                            ["x", "p"], ["jac_g_x"])
            with quiet_stdout():
                self._fsqp[key] = ca.nlpsol("planner_fsqp", "feasiblesqpmethod", nlp, opts)
        return self._fsqp[key]

    @functools.cached_property
    def f_fun(self):
        """The NLP's objective as a Function of (x, p)."""
        return ca.Function("nlp_f", [self.nlp["x"], self.nlp["p"]], [self.nlp["f"]])

    def feasible(self, x, p) -> bool:
        """Whether ``x`` meets every row of the NLP (within callbacks.FEASIBLE_TOL), with
        the parameters ``p``."""
        return bool(np.all(self._margins(x, p) >= -FEASIBLE_TOL))

    @functools.cached_property
    def _model_functions(self):
        """(f, its gradient, the objective's Hessian) as one Function of (x, p), and the QP
        solver (DAQP) of :meth:`criticality`."""
        X, Pp, f = self.nlp["x"], self.nlp["p"], self.nlp["f"]
        fgh = ca.Function("nlp_f_grad_hess", [X, Pp],
                          [f, ca.gradient(f, X), self.objective_hessian()])
        qp = ca.conic("planner_criticality", "daqp",
                      {"h": fgh.sparsity_out(2), "a": self.jac_g.sparsity_out(1)},
                      {"error_on_fail": False})
        return fgh, qp

    def criticality(self, x, p):
        """How far ``x`` is from a first-order optimum of the NLP: (rel, d), ``rel`` the
        relative objective decrease the QP model predicts there, min grad f.d + d'Hd/2 (H
        the objective's Hessian, as in the feasible SQP) over the rows linearized at ``x``
        and the variable bounds, |d| <= FSQP_CRITICAL_BOX_M, divided by |f| (at least 1e-3),
        and ``d`` its step.  ``rel`` is zero exactly when the first-order optimality
        conditions hold at ``x`` (d = 0 then solves the QP), inf when the QP fails.  Rows
        scaled to unit gradients (:func:`_unit_rows`), as in :meth:`project_feasible`."""
        fgh, qp = self._model_functions
        f, gf, H = fgh(x, p)
        g, J = self.jac_g(x, p)
        g, gf = np.asarray(g).ravel(), np.asarray(gf).ravel()
        _, w, A = _unit_rows(J)
        box = FSQP_CRITICAL_BOX_M
        sol = qp(h=H, g=gf, a=A, lba=w * (self.lbg - g),
                 uba=w * (self.ubg - g), lbx=np.maximum(self.lbx - x, -box),
                 ubx=np.minimum(self.ubx - x, box))
        d = np.asarray(sol["x"]).ravel()
        if not qp.stats().get("success", False) or not np.all(np.isfinite(d)):
            return np.inf, None
        model = float(gf @ d + 0.5 * d @ np.asarray(ca.mtimes(H, d)).ravel())
        return max(-model, 0.0) / max(abs(float(f)), 1e-3), d

    def _fsqp_checked(self, out, p_all, deadline=None, resume: bool = True,
                      max_iter: int | None = None) -> dict:
        """A feasible-SQP result judged at its point (see FSQP_CRITICAL_REL).  A run stopped
        otherwise (jammed, time limit, trust region too small, iteration cap) at a point that
        meets every row, where the QP model predicts at most FSQP_CRITICAL_REL, has
        converged.  A success where the model predicts more, and a step along the model's
        direction (halved up to FSQP_CRITICAL_HALVINGS times) meets every row and lowers the
        objective by more than FSQP_CRITICAL_REL, has not: it ends at that better point.  (A
        prediction that no such step realizes is the constraints' curvature, which the model
        leaves out; the success stands.)  ``out['criticality']``: the prediction.

        A failed run that ends at a point meeting every row, not at a first-order optimum,
        is then resumed (``resume``, see FSQP_RESUME_ITER) within what is left of the run's
        ``max_iter`` (None: ``solver.max_iter``) and ``deadline``; the resumed run replaces it
        when it ends with a success that stands (as a first run's), else its end point
        replaces the failed run's when lower.  Its iterations count either way;
        ``out['resumed']``: its status, iterations, objective and prediction."""
        out = self._fsqp_judged(out, p_all)
        rel = out.get("criticality")
        left = min(FSQP_RESUME_ITER,
                   (max_iter or self.problem.solver["max_iter"]) - out["iterations"])
        # (a judged point meets every row: _fsqp_judged sets the criticality only there)
        if (not resume or out["ok"] or rel is None or rel <= FSQP_CRITICAL_REL or left < 1
                or (deadline is not None and time.perf_counter() >= deadline)):
            return out
        r2 = self._fsqp_run(out["x"], p_all, left, deadline, tight=True)
        r2 = self._fsqp_judged(r2, p_all)
        rel2 = r2.get("criticality")
        resumed = {"status": r2["status"], "iterations": r2["iterations"], "f": r2["f"],
                   "criticality": rel2}
        if r2["ok"]:  # a success that stands, as a first run's (see _fsqp_judged)
            r2.update(iterations=out["iterations"] + r2["iterations"], resumed=resumed,
                      status=f"{r2['status']} (resumed from {out['status']}, objective "
                             f"{out['f']:.4g}, with DAQP's primal tolerance "
                             f"{FSQP_RESUME_PRIMAL_TOL:g})")
            if "screening" in out:
                r2["screening"] = out["screening"]
            return r2
        out.update(iterations=out["iterations"] + r2["iterations"], resumed=resumed)
        if r2["f"] < out["f"] and self.feasible(r2["x"], p_all):  # still failed, but lower
            out.update(x=r2["x"], f=r2["f"], criticality=rel2,
                       status=f"{out['status']}; resumed to objective {r2['f']:.4g} "
                              f"({r2['status']})")
        return out

    def _fsqp_judged(self, out, p_all) -> dict:
        """The criticality judgement of :meth:`_fsqp_checked` alone."""
        stopped = (out["status"] in ("time limit", "Trust_Region_Radius_Becomes_Too_Small",
                                     "Maximum_Iterations_Exceeded")
                   or out["status"].startswith("jammed"))
        x = out["x"]
        if not (out["ok"] or stopped) or not self.feasible(x, p_all):
            return out
        rel, d = self.criticality(x, p_all)
        out["criticality"] = rel
        if not out["ok"]:
            if rel <= FSQP_CRITICAL_REL:
                out.update(ok=True, status=f"Solve_Succeeded ({out['status']}, at a "
                                           f"first-order optimum: its QP model predicts "
                                           f"{rel:.2g})")
            return out
        if rel <= FSQP_CRITICAL_REL or d is None:
            return out
        f0 = float(self.f_fun(x, p_all))
        step = 1.0
        for _ in range(FSQP_CRITICAL_HALVINGS + 1):
            xs = x + step * d
            fs = float(self.f_fun(xs, p_all))
            if fs < f0 - FSQP_CRITICAL_REL * max(abs(f0), 1e-3) and self.feasible(xs, p_all):
                out.update(x=xs, f=fs, ok=False,
                           status=f"stopped short of an optimum (its QP model predicts "
                                  f"{rel:.2g} of the objective; {step:.3g} of its step meets "
                                  f"every row and lowers the objective by "
                                  f"{(f0 - fs) / max(abs(f0), 1e-3):.2g})")
                break
            step /= 2
        return out

    def project_feasible(self, x0, p, steps: int = PROJECT_STEPS):
        """``x0`` moved onto the feasible set of the rows, or None: Gauss-Newton projection
        steps, each the smallest move of the free control points (Euclidean, m) that meets
        the rows linearized at the current point (a QP, DAQP); for a guess a few mm inside
        the obstacles' margins (the front end's detours, fitted by the spline)."""
        if self._proj is None:
            J = self.jac_g.sparsity_out(1)
            self._proj = ca.conic("planner_projection", "daqp",
                                  {"h": ca.Sparsity.diag(self.nx), "a": J},
                                  {"error_on_fail": False})
        x = np.asarray(x0, float).copy()
        for k in range(steps + 1):  # a step after each check but the last
            g, J = self.jac_g(x, p)
            g = np.asarray(g).ravel()
            if np.all(self._margins_of(g) >= -FEASIBLE_TOL):
                return x
            if k == steps:
                return None
            norm, w, A = _unit_rows(J)  # rows scaled to unit gradients
            lba, uba = w * (self.lbg - g), w * (self.ubg - g)
            # the rows violated or nearly active (with a gradient) are asked to come
            # PROJECT_PUSH_M inside: those the linearized step would leave on their bound
            # are pushed back out by the curvature (measured: c1 with a body-rate limit, the
            # body-rate and tension rows of neighbouring instants taking turns, 1e-3 out)
            wide = uba - lba > 4 * PROJECT_PUSH_M
            lo = wide & (norm > 1e-12) & (-lba < PROJECT_PUSH_M)
            hi = wide & (norm > 1e-12) & (uba < PROJECT_PUSH_M)
            sol = None
            # the push may be more than the rows allow together (measured: generated s27, an
            # anchored chain whose segment-5 tension rows, with its robots' tilt and
            # separation rows nearly active, can come 1e-6 m inside but not 1e-5 m; DAQP:
            # infeasible), then only the violated rows are pushed, less far (the linearized
            # step alone may leave a violation under DAQP's primal tolerance, 1e-6 in these
            # units: 1e-4 N of that tension is 8e-8 m of motion)
            for only_violated, push in PROJECT_PUSHES:
                lp, up = lba.copy(), uba.copy()
                lp[lo & ((lba > 0) | (not only_violated))] += push
                up[hi & ((uba < 0) | (not only_violated))] -= push
                sol = self._proj(h=ca.DM.eye(self.nx), g=np.zeros(self.nx), a=A, lba=lp,
                                 uba=up, lbx=self.lbx - x, ubx=self.ubx - x)
                if self._proj.stats().get("success", False):
                    break
            else:
                return None
            dx = np.asarray(sol["x"]).ravel()
            if not np.all(np.isfinite(dx)):
                return None
            x = x + dx

    @property
    def exact_hessian(self):
        """The exact Lagrangian Hessian, instant by instant (:class:`.hessian.ExactHessian`),
        built the first time an exact-Hessian solver is."""
        if self._exact_h is None:
            from .hessian import ExactHessian
            self._exact_h = ExactHessian(self)
        return self._exact_h

    def objective_hessian(self):
        """The objective's Hessian in X (see :func:`.objective.objective_hessian`)."""
        from .objective import objective_hessian
        return objective_hessian(self)

    def prepare_warm(self) -> float:
        """Build the warm re-solve's SQP now (else the first re-solve does: c1 0.07 s, c3
        0.35 s, mostly the symbolic curvature) and, with the jerk term, compile its Hessian
        (:class:`.objective.JerkHessian`: gcc, once per topology, with ``solver.compile``
        true; in the background with ``auto``); returns the seconds it took."""
        t0 = time.perf_counter()
        self._sqp_solver()
        self.derivs._curvature_function()
        if self._hess_cb.jerk is not None:  # compiled now with compile: true, else started
            self._hess_cb.jerk.function(wait=self.compile_mode is True)
        return time.perf_counter() - t0

    def finish(self, plan: Plan, start, goal, hover, refine: int, deadline=None) -> Plan:
        """The dense check of a solve's result and its refinement (:func:`.refine.finish`)."""
        from .refine import finish
        return finish(self, plan, start, goal, hover, refine, deadline)

    def _exceeded_instants(self, plan, n: int | None = None) -> np.ndarray:
        from .refine import exceeded_instants
        return exceeded_instants(self, plan, n)

    def _map_multipliers(self, coarse, lam):
        from .refine import map_multipliers
        return map_multipliers(self, coarse, lam)

    def _sqp_solver(self):
        from .warm import sqp_solver
        return sqp_solver(self)

    def _solve_warm(self, start, goal, hover, T, refine) -> Plan:
        from .warm import solve_warm
        return solve_warm(self, start, goal, hover, T, refine)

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
    def _timing(self, start, goal, T):
        """(duration, sampler or None) from ``solver.init``: ruckig (jerk-limited, no
        waypoints), toppra (through the waypoints) or straight; with a fixed T only paths
        use the sampler."""
        prob = self.problem
        init = prob.solver["init"]
        if self.path is not None:
            return prob.duration, None
        if init == "ruckig" and not prob.waypoints:
            return ruckig_guess(prob, start, goal, T)
        if init in ("toppra", "ruckig"):
            return toppra_guess(prob, start, goal, T, prob.waypoints)
        T = T or float(np.mean(prob.duration_bounds))
        return T, (lambda t: straight_guess(t, T, start, goal))

    def _guess(self, start, goal, T):
        """(duration, {point: control points}) of the classic guess: the path's own curve, or
        the minimum-snap spline with the same ends (and waypoints), timed by ``solver.init``.
        The quasi-static guess (:mod:`.quasistatic`) is the default of a cold solve; this one
        serves paths, waypoints and ``init: straight``."""
        prob = self.problem
        tfit = np.linspace(0, 1, 400)
        if self.path is not None:
            T = prob.duration
            traj = self._path_ref(start, tfit * T)
            for q in self.outputs:
                traj.setdefault(q, np.repeat(start[q][None], tfit.size, 0))
            C = {q: self.basis.rest_fit(tfit, traj[q], start[q], traj[q][-1], self.K,
                                        goal_free=self.goal_free) for q in self.outputs}
            return T, C
        if T is None or self.duration_free:
            T, _ = self._timing(start, goal, T)
        if self.duration_free:
            T = float(np.clip(T, *prob.duration_bounds))
        C = {}
        for q in self.outputs:
            through = [(w["t"] / T, w["position"]) for w in prob.waypoints if w["point"] == q]
            C[q] = self.basis.min_snap(start[q], goal[q], self.K, through=through)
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
        """Plan rest-to-rest motion between output positions ``start`` and ``goal``
        ({point: (3,)}; default: the problem's).

        ``warm``: re-solve from the last solution (default: when there is one; SQP, then
        IPOPT, then a cold solve).  ``refine``: re-solve up to this many times with more
        collocation instants when the dense check finds a violation.  ``initial``: a plan
        whose splines are the first initial point.  ``duration``: solve for this duration
        (default: the problem's; a free duration is searched, see :mod:`.mintime`).

        A cold solve runs the recovery ladder (:mod:`.ladder`): the quasi-static guess (or the
        front end's detour), then other Hessians, obstacle homotopy, other detours, more
        instants, within ``solver.time_limit``; ``plan.info['attempts']`` lists them and
        ``plan.info['verdict']`` is ``solved`` or ``not_found`` (``infeasible`` is raised
        as InfeasibleError with its proof).
        """
        self._refresh_derivatives()
        start, goal, hover = self._boundaries(start, goal)
        if self.duration_free and duration is None:
            from .mintime import solve_free_duration
            return solve_free_duration(self, start, goal, hover, refine)
        T = float(duration or self.problem.duration)
        warm = (self._last is not None) if warm is None else warm
        from .ladder import solve_cold
        if warm and self._last is not None:
            plan = self._solve_warm(start, goal, hover, T, refine)
            if plan.success:
                return plan
            return solve_cold(self, start, goal, hover, T, refine, initial, before=[plan])
        return solve_cold(self, start, goal, hover, T, refine, initial)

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

    def parameters(self, start, goal, hover, T, theta=None) -> np.ndarray:
        """The NLP's parameter vector for a solve (``theta``: the numbers of the generated
        code, default the problem's; the obstacle homotopy passes shrunk obstacles)."""
        P = self._params(start, goal, T)
        ref = np.zeros((0,))
        if self.path is not None:
            R = self._path_ref(start, self.tau * T)
            ref = np.concatenate([R[q].T for q in self.path["points"]], axis=0).ravel(order="F")
        th = self.theta if theta is None else theta
        return np.concatenate([P, [self._scale], hover, ref, self._formation_ref(start, goal),
                               th])

    def _formation_ref(self, start, goal) -> np.ndarray:
        """The reference formation at the instants (see :func:`.objective.formation_ref`)."""
        from .objective import formation_ref
        return formation_ref(self, start, goal)

    def set_scale(self, C0: dict, start, goal, T):
        """Normalize the snap term by the first initial guess's (objective ~ 1)."""
        if self._scale is None:
            x0 = self._pack(C0, T)
            Pn = self._params(start, goal if goal else {q: C0[q][-1] for q in self.outputs}, T)
            scale = float(self.snap_fun(x0, Pn))
            self._scale = scale if np.isfinite(scale) and scale > 1e-12 else 1.0

    def run(self, x0: np.ndarray, start, goal, hover, T: float, hessian: str = "objective",
            lam=None, max_iter: int | None = None, deadline: float | None = None,
            theta=None, stall: bool = False, slow_s: float | None = None,
            diverge: bool = False, screen: bool = False, method: str = "ipopt") -> Plan:
        """One IPOPT solve from ``x0`` (and multipliers ``lam`` = (lam_x, lam_g): a warm
        start); stops at ``deadline`` (perf_counter seconds).  Returns a Plan (no dense check
        yet) whose ``info`` has ``ipopt_success``, ``status``, ``iterations``, ... and ``x``,
        ``lam`` (for warm starts of the next attempt).  ``stall``: stop when the infeasibility
        stalls (see callbacks.Progress), for the ladder's attempts before its last; ``slow_s``:
        stop after two iterations averaging more than this many seconds (status "slow");
        ``diverge``: stop when the iterates leave the feasible region far behind (status
        "diverged", see callbacks.DIVERGED).

        ``screen`` (a cold solve with the objective's Hessian): row screening, see
        SCREEN_FAMILIES: the rows far from their bounds at ``x0`` are left out, put back when
        the solution comes near them, and the solve repeated warm; at most ``max_iter``
        iterations per solve.  ``info['screening']`` lists the solves (rows kept, iterations,
        status).  When the solves converge, every row the last one was left without is more
        than SCREEN_ADD_M inside its bound, so its multiplier is zero and the point satisfies
        the whole NLP's optimality conditions as well as the screened one's; a screened solve
        that fails ends the loop (its point may break rows it was left without).

        ``method`` "fsqp": the feasible SQP (see FSQP_OPTIONS; the objective's Hessian, from a
        feasible ``x0``, cold) instead of IPOPT; with ``screen`` and obstacles, its guarded
        row screening (see :meth:`_fsqp_screened`; without obstacles every row is kept)."""
        p_all = self.parameters(start, goal, hover, T, theta)
        kw = dict(max_iter=max_iter, deadline=deadline, stall=stall, slow_s=slow_s,
                  diverge=diverge)
        t0 = time.perf_counter()
        if method == "fsqp":
            if screen and FSQP_SCREEN and self.problem.obstacles and self.screenable.any():
                out = self._fsqp_screened(x0, p_all, max_iter, deadline)
            else:
                out = self._fsqp_run(x0, p_all, max_iter, deadline)
            out = self._fsqp_checked(out, p_all, deadline, max_iter=max_iter)
        elif not (screen and hessian == "objective" and lam is None and self.screenable.any()):
            out = self._ipopt(None, x0, p_all, hessian, lam, **kw)
        else:
            out = self._screened(x0, p_all, **kw)
        info = {"status": out["status"], "ipopt_success": out["ok"],
                "ipopt_status": out["status"], "iterations": out["iterations"],
                "solve_time_s": time.perf_counter() - t0, "objective": out["f"],
                "method": ("feasible SQP" if method == "fsqp" else
                           "exact-Hessian IPOPT" if hessian == "exact" else "ipopt"),
                "hessian": hessian, "warm_start": lam is not None}
        for k in ("screening", "criticality", "resumed"):
            if k in out:
                info[k] = out[k]
        plan = self._plan(out["x"], start, goal, T, info)
        plan.x = out["x"]
        plan.lam = out["lam"]
        return plan

    def _row_bounds(self, rows):
        """(lbg, ubg) of the rows ``rows`` of g (None: every row)."""
        return (self.lbg, self.ubg) if rows is None else (self.lbg[rows], self.ubg[rows])

    def _margins(self, x, p) -> np.ndarray:
        """Every row's distance to its nearer bound at ``x`` (negative: violated)."""
        return self._margins_of(np.asarray(self.g_fun(x, p)).ravel())

    def _margins_of(self, g) -> np.ndarray:
        """Every row's distance to its nearer bound for the row values ``g``."""
        with np.errstate(invalid="ignore"):
            m = np.minimum(g - self.lbg, self.ubg - g)
        return np.where(np.isnan(m), -np.inf, m)

    def _screened(self, x0, p_all, max_iter, **kw) -> dict:
        """The screened solves of :meth:`run` (``screen``)."""
        keep = ~self.screenable | (self._margins(x0, p_all) < SCREEN_KEEP_M)
        x, lam, iters, rounds = x0, None, 0, []
        for r in range(SCREEN_ROUNDS + 1):
            full = bool(keep.all()) or r == SCREEN_ROUNDS
            rows = None if full else np.flatnonzero(keep)
            sub = None if lam is None else (lam[0], lam[1] if full else lam[1][rows])
            out = self._ipopt(rows, x, p_all, "objective", sub, max_iter=max_iter, **kw)
            iters += out["iterations"]
            x = out["x"]
            lam = out["lam"]
            rounds.append({"rows": int(keep.sum()), "iterations": out["iterations"],
                           "status": out["status"]})
            if full or not out["ok"]:
                break
            add = ~keep & (self._margins(x, p_all) < SCREEN_ADD_M)
            if not add.any():
                break
            keep |= add
        out.update(iterations=iters, screening=rounds)
        return out

    def _ipopt(self, rows, x0, p_all, hessian, lam, max_iter=None, deadline=None, stall=False,
               slow_s=None, diverge=False) -> dict:
        """One IPOPT run on the rows ``rows`` of g (None: all); the multipliers it returns
        cover every row (zero for those left out)."""
        solver = self.solver(hessian, warm=lam is not None, max_iter=max_iter, rows=rows)
        lbg, ubg = self._row_bounds(rows)
        args = dict(x0=x0, p=p_all, lbx=self.lbx, ubx=self.ubx, lbg=lbg, ubg=ubg)
        if lam is not None:
            args.update(lam_x0=lam[0], lam_g0=lam[1])
        cb = self._callback(rows)
        cb.reset(deadline, stall=stall, slow_s=slow_s, diverge=diverge,
                 linear=hessian == "objective" and not self.strict_stationary)
        sol = solver(**args)
        stats = solver.stats()
        cb.deadline = None
        ok = bool(stats.get("success", False))
        status = stats.get("return_status", "unknown")
        if cb.stationary:
            # feasible and the objective stationary (see callbacks.Progress): converged in
            # practice; the dense check still decides
            ok, status = True, "Solve_Succeeded (objective stationary)"
        elif cb.stopped:
            status = "time limit"
        elif cb.stalled:
            status = "stalled (infeasibility not halved in 150 iterations)"
        elif cb.slow:
            status = f"slow ({cb.slow:.1f} s per iteration)"
        elif cb.diverged:
            status = (f"diverged (constraint violation {cb.history[-1][1]:.3g}, from "
                      f"{cb.history[0][1]:.3g})")
        lam_g = self._full_multipliers(rows, sol["lam_g"])
        return {"x": np.asarray(sol["x"]).ravel(), "ok": ok, "status": status,
                "iterations": int(stats.get("iter_count", 0)), "f": float(sol["f"]),
                "lam": (np.asarray(sol["lam_x"]).ravel(), lam_g)}

    def _full_multipliers(self, rows, lam_g) -> np.ndarray:
        """The multipliers of a solve on the rows ``rows`` of g (None: all) over every row,
        zero for those left out."""
        lam_g = np.asarray(lam_g).ravel()
        if rows is None:
            return lam_g
        full = np.zeros(self.ng)
        full[rows] = lam_g
        return full

    def _fsqp_run(self, x0, p_all, max_iter=None, deadline=None, rows=None,
                  guard=None, tight: bool = False) -> dict:
        """One feasible-SQP run (see FSQP_OPTIONS) from ``x0``, stopped at ``deadline``, on
        the rows ``rows`` of g (None: all; the multipliers returned cover every row, zero for
        those left out).  ``guard``: called with each iterate, stops the run when it returns
        True (status "guard")."""
        solver = self.fsqp_solver(max_iter, rows, tight)
        cb = self._callback(rows)
        # only the deadline stops it: a trust-region step is short while the radius is, so
        # the objective's slow change is no sign of convergence (the stationary test stopped
        # s37 at iteration 5 of 24, objective 4 % above the optimum)
        cb.reset(deadline, linear=True)
        stationary, cb.stop_when_stationary = cb.stop_when_stationary, False
        cb.stop_when_frozen = True  # but a jammed one (callbacks.FROZEN_WINDOW) is stopped
        cb.guard = guard
        lbg, ubg = self._row_bounds(rows)
        try:
            with quiet_stdout():
                sol = solver(x0=x0, p=p_all, lbx=self.lbx, ubx=self.ubx, lbg=lbg, ubg=ubg)
        finally:
            cb.stop_when_stationary = stationary
            cb.stop_when_frozen = False
            cb.deadline = None
            cb.guard = None
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        ok = bool(stats.get("success", False)) and status == "Solve_Succeeded"
        if cb.stopped:
            status = "time limit"
        elif cb.guarded:
            status = "guard"
        elif cb.frozen:
            status = f"jammed (the objective unchanged over {FROZEN_WINDOW} iterations)"
        lam_g = self._full_multipliers(rows, sol["lam_g"])
        return {"x": np.asarray(sol["x"]).ravel(), "ok": ok, "status": status,
                "iterations": int(stats.get("iter_count", 0)), "f": float(sol["f"]),
                "lam": (np.asarray(sol["lam_x"]).ravel(), lam_g)}

    def _fsqp_screened(self, x0, p_all, max_iter=None, deadline=None) -> dict:
        """The feasible SQP with row screening, guarded (see FSQP_SCREEN_KEEP_M): the
        screenable rows (SCREEN_FAMILIES) farther than FSQP_SCREEN_KEEP_M from their bound at
        ``x0`` are left out, and every iterate is checked against them.  When one comes
        within SCREEN_ADD_M of its bound (or past it), the run stops; the rows near its last
        iterate that met every row go back in and the run restarts from that iterate (or from
        the stopping iterate projected onto every row, when it went at most SCREEN_ADD_M past
        a left-out row: its progress kept; a deeper crossing's projection, measured on
        generated s57, 4 cm past, led to a local optimum 6x higher).  A run
        that converges with every left-out row more than SCREEN_ADD_M inside its bound is a
        solution of the whole NLP (those rows' multipliers are zero).  At most
        FSQP_SCREEN_ROUNDS screened runs, then one with every row; each run meets every row
        at its end; ``max_iter`` bounds the iterations of all the runs together.  ``x0``
        must meet every row.  (Only for problems with obstacles, see :meth:`run`.)"""
        keep = ~self.screenable | (self._margins(x0, p_all) < FSQP_SCREEN_KEEP_M)
        x, iters, rounds, out = np.asarray(x0, float), 0, [], None
        budget = int(max_iter or self.problem.solver["max_iter"])  # over all the runs
        for r in range(FSQP_SCREEN_ROUNDS + 1):
            if out is not None and iters >= budget:  # another run was due: not converged
                out.update(ok=False, status="Maximum_Iterations_Exceeded")
                break
            full = bool(keep.all()) or r == FSQP_SCREEN_ROUNDS
            rows = None if full else np.flatnonzero(keep)
            guard = None if full else _ScreenGuard(self, p_all, ~keep, x)
            out = self._fsqp_run(x, p_all, budget - iters, deadline, rows, guard)
            iters += out["iterations"]
            rounds.append({"rows": int(keep.sum()), "iterations": out["iterations"],
                           "status": out["status"]})
            if full:
                break
            m = self._margins(out["x"], p_all)
            broke = np.any(m[~keep] < -FEASIBLE_TOL)
            if out["status"] == "guard" or broke:
                # back to the last iterate that met every row; the rows near it and those
                # that came near the bound (or past it) put back
                retry = out["status"] == "guard" or out["ok"]
                x = guard.last_ok
                if broke and retry and -m[~keep].min() <= SCREEN_ADD_M:
                    # the step that broke a left-out row (a few mm, measured: c1_sphere_low's
                    # fifth step, 9 mm into the sphere's margin) projected back onto every
                    # row keeps the step's progress
                    xp = self.project_feasible(out["x"], p_all)
                    if xp is not None:
                        x = xp
                out.update(x=x, ok=False, f=float(self.f_fun(x, p_all)))
                keep |= (self._margins(x, p_all) < FSQP_SCREEN_KEEP_M) | (m < SCREEN_ADD_M)
                if not retry:  # stopped otherwise (time limit, jammed)
                    break
                continue
            x = out["x"]
            add = ~keep & (m < SCREEN_ADD_M)
            if not out["ok"] or not add.any():
                break
            keep |= m < FSQP_SCREEN_KEEP_M  # (m: the margins at x)
        out.update(iterations=iters, screening=rounds)
        return out

    def _plan(self, x, start, goal, T, info) -> Plan:
        P = self._params(start, goal, T)
        Cm = np.asarray(self.C_fun(x, P))
        coeffs = {q: Cm[:, 3 * i:3 * i + 3] for i, q in enumerate(self.outputs)}
        info = dict(info)
        info.update(build_time_s=self.build_time_s, snap=float(self.snap_fun(x, P)),
                    samples=self.N, compiled_derivatives=self.derivs.compiled,
                    degree=self.degree, segments=self.segments)
        return Plan(self.problem, self.basis, coeffs, T, info=info)


class _ScreenGuard:
    """The guard of a screened feasible-SQP run (:meth:`Planner._fsqp_screened`): checks
    each iterate against the rows left out (``out``, a mask over g), remembers the last
    iterate that met them all (``last_ok``; the run's own rows it meets by construction),
    and stops the run when one of them is within SCREEN_ADD_M of its bound or past it."""

    def __init__(self, planner, p, out, x0):
        self.pl, self.p, self.out = planner, p, out
        self.last_ok, self.last_f, self.hit = np.asarray(x0, float).copy(), None, False

    def __call__(self, x, f=None) -> bool:
        m = self.pl._margins(x, self.p)[self.out]
        low = float(m.min()) if m.size else np.inf
        if low >= -FEASIBLE_TOL:
            self.last_ok, self.last_f = np.asarray(x, float).copy(), f
        self.hit = low < SCREEN_ADD_M
        return self.hit


def _limit_bounds(families) -> tuple[list, list]:
    """The instant rows' (lower, upper) bounds with every family's margin set to 0 (on a
    copy of each family: the planner's own keep theirs)."""
    lb, ub = [], []
    for c in families:
        z = copy.copy(c)
        if hasattr(z, "margin"):
            z.margin = 0 * z.margin
        lo, hi = z.bounds()
        lb += list(lo)
        ub += list(hi)
    return lb, ub


@contextlib.contextmanager
def quiet_stdout():
    """Standard output silenced, at the file descriptor and in Python: CasADi 3.8's
    feasiblesqpmethod prints debug lines (its sparsity pattern, trust-region steps) whatever
    its print options, some through std::cout, some through Python."""
    sys.stdout.flush()
    saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def _rows_key(rows) -> bytes:
    """A hashable key of a row subset (sorted indices)."""
    return np.asarray(rows, np.int64).tobytes()


def solve(problem, progress: bool = False) -> Plan:
    """Build the NLP of ``problem`` and solve it once."""
    return Planner(problem, progress=progress).solve()
