"""Free duration (``task.duration: {min, max}``): the duration is a decision variable.

1. A feasible plan at some duration: the cold-solve ladder at the init method's estimate,
   raised by 1.5x until a plan is found (or the maximum is reached).
2. From it, the NLP with the inverse duration ``s = 1/T`` as one more decision variable
   (bounds 1/max..1/min), IPOPT with the exact Hessian.  Started from a feasible point it
   converges to a KKT point of the real problem (time + snap + thrust objective), so the
   answer does not depend on how a search happened to classify trials (the earlier outer
   search found 1.744 s or 1.880 s on c1_min_time depending on the numerical path).
3. The fixed-duration NLP at that duration from that point, with the dense check and the
   refinement: the plan returned is checked like every other.
4. The shorter check: a fixed-duration solve at 95 % of the duration, from the time-scaled
   plan.  It is not a proof of optimality (the NLP is not convex); when it succeeds, the free
   NLP runs again from there (at most twice), so the answer is at least locally minimal in
   time to within 5 %.  ``plan.info['shorter_check']`` reports it.
"""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..plan import dense_check

from .callbacks import Progress
from .ladder import solve_cold

__all__ = ["solve_free_duration", "free_hessian", "SHORTER"]

SHORTER = 0.95  # the shorter check's fraction of the found duration
SHORTER_CAP = 60  # iterations of the shorter check's solve
REFINE_ROUNDS = 3  # dense-check rounds that add the exceeded instants to the free NLP


def _free_solver(planner, exact: bool = False):
    """IPOPT on the planner's NLP with s = 1/T moved from the parameters to the variables;
    limited-memory Hessian, warm-started from the fixed-duration solution (measured on
    c1_min_time: 81 iterations, 3.3 s, against 148 iterations, 18.6 s with the exact Hessian
    from CasADi's AD, on the loaded 2-core machine)."""
    cache = getattr(planner, "_free_nlp", None)
    if cache is None:
        cache = planner._free_nlp = {}
    # with the exact Hessian: the per-instant one in (y, s), compiled, when cached (see
    # .hessian_free; else CasADi's AD of the whole graph)
    hess = free_hessian(planner).function() if exact and not \
        planner.problem.solver["expand"] else None
    key = (exact, planner.derivs.compiled, hess is not None)
    if key not in cache:
        X, pp, f, g = planner.nlp["x"], planner.nlp["p"], planner.nlp["f"], planner.nlp["g"]
        F = ca.Function("fg", [X, pp], [f, g])
        nx = X.numel()
        Xe = ca.MX.sym("Xe", nx + 1)
        pe = ca.MX.sym("pe", pp.numel())
        i = planner.npar - 1  # s is the last of P, the first block of the parameters
        fe, ge = F(Xe[:nx], ca.vertcat(pe[:i], Xe[nx], pe[i + 1:]))
        prob = planner.problem
        # a callback of its own (one more variable; kept alive on the planner); no stop on
        # a stationary objective here: the answer must be IPOPT's converged point
        if getattr(planner, "_free_cb", None) is None:
            planner._free_cb = Progress(nx + 1, planner.ng, pp.numel(), planner.lbg,
                                        planner.ubg, verbose=planner.progress)
            planner._free_cb.stop_when_stationary = False
        ipopt = {"print_level": 0, "max_iter": prob.solver["max_iter"],
                 "tol": prob.solver["tol"], "mu_strategy": "adaptive", "sb": "yes",
                 "warm_start_init_point": "yes", "mu_init": 1e-4,
                 "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6}
        if not exact:
            ipopt["hessian_approximation"] = "limited-memory"
        opts = {"ipopt": ipopt, "print_time": False, "error_on_fail": False,
                "show_eval_warnings": False, "iteration_callback": planner._free_cb}
        if hess is not None:
            opts["hess_lag"] = hess
        if planner.derivs.compiled:
            # the compiled per-instant Jacobian with the column of s (measured on
            # c1_min_time: CasADi's AD of the graph took 51 ms per Jacobian, half of the
            # limited-memory solve's time)
            dv = planner.derivs
            gjs = ca.Function("nlp_jac_gs", [X, pp], [dv.g, dv.jac, dv.jac_s])
            gj, J, Js = gjs(Xe[:nx], ca.vertcat(pe[:i], Xe[nx], pe[i + 1:]))
            opts["jac_g"] = ca.Function("nlp_jac_g", [Xe, pe], [gj, ca.horzcat(J, Js)],
                                        ["x", "p"], ["g", "jac_g_x"])
        cache[key] = ca.nlpsol("planner_free_T", "ipopt",
                               {"x": Xe, "p": pe, "f": fe, "g": ge}, opts)
    return cache[key]


def free_hessian(planner):
    """The planner's :class:`.hessian_free.FreeDurationHessian` (built once)."""
    h = getattr(planner, "_free_hess", None)
    if h is None:
        from .hessian_free import FreeDurationHessian
        h = planner._free_hess = FreeDurationHessian(planner)
    return h


def _canonical(v: np.ndarray, digits: int = 8) -> np.ndarray:
    """``v`` rounded to ``digits`` significant digits: the free NLP then starts from the same
    numbers whether the first solve ran compiled or interpreted (they differ by ~1e-12), so
    it lands on the same local optimum (measured on c1_min_time without rounding: 1.6012 s
    compiled, 1.5988 s interpreted; rounded, with the free NLP's own Jacobian compiled or
    CasADi's AD, 1.604614606103 s both, to 3e-13 s)."""
    v = np.asarray(v, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.where(v != 0, np.floor(np.log10(np.abs(v))), 0.0)
    scale = 10.0 ** (digits - 1 - e)
    return np.where(np.isfinite(v) & (v != 0), np.round(v * scale) / scale, v)


def _free_solve(planner, plan, start, goal, hover, deadline, exact=False):
    """(T, x, info) of the free-duration NLP from a feasible ``plan`` (warm: its multipliers)."""
    prob = planner.problem
    lo, hi = prob.duration_bounds
    solver = _free_solver(planner, exact)
    x0 = _canonical(np.concatenate([planner._pack(plan.coeffs, plan.duration),
                                    [1.0 / plan.duration]]))
    lbx = np.concatenate([planner.lbx, [1.0 / hi]])
    ubx = np.concatenate([planner.ubx, [1.0 / lo]])
    p = planner.parameters(start, goal, hover, plan.duration)
    args = dict(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=planner.lbg, ubg=planner.ubg)
    lam = getattr(plan, "lam", None)
    if lam is not None and lam[1].size == planner.ng:
        args.update(lam_x0=_canonical(np.concatenate([lam[0], [0.0]])),
                    lam_g0=_canonical(lam[1]))
    cb = planner._free_cb
    cb.reset(deadline)
    t0 = time.perf_counter()
    sol = solver(**args)
    cb.deadline = None
    st = solver.stats()
    x = np.asarray(sol["x"]).ravel()
    status = "time limit" if cb.stopped else st.get("return_status", "unknown")
    name = "exact" if exact else "limited-memory"
    info = {"strategy": f"free-duration NLP (s = 1/T a variable), {name} Hessian",
            "status": status, "iterations": int(st.get("iter_count", 0)),
            "time_s": time.perf_counter() - t0, "success": bool(st.get("success", False)),
            "duration_s": float(1.0 / x[-1])}
    lam_out = (np.asarray(sol["lam_x"]).ravel()[:-1], np.asarray(sol["lam_g"]).ravel())
    return float(1.0 / x[-1]), x[:-1], info, lam_out


def _fixed(planner, start, goal, hover, T, x0, refine, deadline, label):
    """A capped fixed-duration solve from x0 (objective Hessian), dense-checked."""
    t0 = time.perf_counter()
    plan = planner.run(x0, start, goal, hover, T, "objective", deadline=deadline,
                       max_iter=SHORTER_CAP)
    plan = planner.finish(plan, start, goal, hover, refine, deadline)
    att = {"strategy": f"{label} at {T:.4g} s", "status": plan.info["status"],
           "iterations": plan.info["iterations"], "time_s": time.perf_counter() - t0}
    return plan, att


def solve_free_duration(planner, start, goal, hover, refine):
    """The free-duration solve (see the module); returns the final Plan."""
    prob = planner.problem
    lo, hi = prob.duration_bounds
    t_start = time.perf_counter()
    deadline = t_start + float(prob.solver["time_limit"])
    attempts, trials = [], []
    T, _ = planner._timing(start, goal, None)
    T = float(np.clip(T, lo, hi))
    while True:
        # the first feasible plan is the free NLP's start and decides its local optimum: its
        # solves stop on the stricter stationary test (measured on c1_min_time: the looser one
        # of the objective-Hessian solves stopped the plan at 2.08 s after 5 iterations, and
        # the free NLP then found 1.632 s instead of 1.605 s)
        planner.strict_stationary = True
        try:
            plan = solve_cold(planner, start, goal, hover, T, refine=1)
        finally:
            planner.strict_stationary = False
        attempts += [dict(a, strategy=f"{a['strategy']} at {T:.4g} s")
                     for a in plan.info["attempts"]]
        trials.append({"duration_s": T, "feasible": bool(plan.success)})
        if plan.success or T >= hi or time.perf_counter() > deadline:
            break
        T = min(hi, 1.5 * T)
    if not plan.success:
        plan.info.update(attempts=attempts, duration_search=trials,
                         solve_time_s=time.perf_counter() - t_start)
        return plan
    best, check, pl = plan, None, planner
    for _ in range(2):
        cand, pl = _free_descent(pl, best, start, goal, hover, deadline, attempts, trials)
        if cand is None:
            break
        best = cand
        # the shorter check: the same shape 5 % faster, then the fixed-duration NLP (capped)
        Ts = SHORTER * best.duration
        if Ts < lo:
            check = {"duration_s": Ts, "feasible": None, "status": "below task.duration.min"}
            break
        short, att = _fixed(pl, start, goal, hover, Ts, pl._pack(best.coeffs, Ts),
                            0, deadline, "shorter check")
        attempts.append(att)
        check = {"duration_s": Ts, "feasible": bool(short.success),
                 "status": short.info["status"]}
        if not short.success:
            break
        best = short  # shorter is feasible: descend again from there
    best.info.update(attempts=attempts, duration_search=trials, shorter_check=check,
                     verdict="solved", optimal=True,
                     iterations=sum(a.get("iterations", 0) for a in attempts),
                     solve_time_s=time.perf_counter() - t_start)
    return best


def _free_descent(pl, best, start, goal, hover, deadline, attempts, trials):
    """The free-duration NLP from ``best`` (limited-memory, then an exact-Hessian polish),
    its dense check, and, while a limit is exceeded between collocation instants, the same on
    a planner with those instants added (warm: the old instants keep their multipliers).
    Returns (plan or None, the planner of the last round)."""
    for rnd in range(REFINE_ROUNDS + 1):
        if rnd == 0:
            Tf, xf, info, lam = _free_solve(pl, best, start, goal, hover, deadline)
            attempts.append(dict(info, samples=pl.N))
            trials.append({"duration_s": Tf, "feasible": None, "free_nlp": info["status"]})
            if not info["success"]:
                return None, pl
            warm = pl._plan(xf, start, goal, Tf, {})
            warm.lam = lam
        else:  # after added instants the last point is close: the exact Hessian directly
            warm = best
        # polish with the exact Hessian from there: the limited-memory run's end point
        # depends on round-off (compiled or interpreted derivatives); Newton's does not
        Tp, xp, infop, lamp = _free_solve(pl, warm, start, goal, hover, deadline, exact=True)
        attempts.append(dict(infop, samples=pl.N))
        if infop["success"]:
            Tf, xf, lam = Tp, xp, lamp
            trials.append({"duration_s": Tf, "feasible": None, "free_nlp": infop["status"]})
        elif rnd > 0:
            return None, pl
        cand = pl._plan(xf, start, goal, Tf, {
            "status": "solved", "ipopt_success": True, "ipopt_status": infop["status"],
            "iterations": 0, "solve_time_s": 0.0, "objective": float("nan"),
            "method": "ipopt (free duration)", "hessian": "exact", "warm_start": True})
        cand.x, cand.lam = xf, lam
        chk = dense_check(cand)
        cand.info["check"] = chk
        fam = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
        if chk["finite"] and all(chk[k] <= 0 for k in fam):
            cand.info.update(success=True, binding=None)
            return cand, pl
        exceeded = pl._exceeded_instants(cand)
        if rnd == REFINE_ROUNDS or exceeded.size == 0:
            break
        finer = type(pl)(pl.problem, tau=np.union1d(pl.tau, exceeded), progress=pl.progress,
                         segments=pl.segments)
        finer._scale = pl._scale
        mapped = finer._map_multipliers(pl, lam)
        best = finer._plan(xf, start, goal, Tf, {})
        best.lam = mapped
        attempts.append({"strategy": f"dense check at {Tf:.4g} s: {chk['binding']}; "
                         f"{exceeded.size} instants added", "status": "refine",
                         "iterations": 0, "time_s": 0.0})
        pl = finer
    return None, pl
