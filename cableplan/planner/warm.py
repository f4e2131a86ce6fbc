"""Warm re-solves: the SQP from the previous primal-dual solution (then warm IPOPT).

After a small change of the start, goal or duration, CasADi's ``sqpmethod`` with DAQP QPs and
the exact Lagrangian Hessian (:class:`.callbacks.LagrangianHessian`) converges in a few
iterations from the last solution; when it does not, warm-started IPOPT takes over, and when
that fails too the planner runs the cold ladder.
"""
from __future__ import annotations

import logging
import sys
import time

import casadi as ca
import numpy as np

from ..plan import Plan
from .callbacks import LagrangianHessian

__all__ = ["sqp_solver", "solve_warm", "SQP_MAX_ITER"]

log = logging.getLogger("cableplan")

SQP_MAX_ITER = 12  # warm re-solves beyond this fall back to IPOPT


def sqp_solver(planner):
    """The warm re-solve: CasADi's SQP (sqpmethod) with DAQP (a dual active-set QP solver),
    the exact Lagrangian Hessian (:class:`LagrangianHessian`) and the per-instant
    Jacobian.  From the previous solution it converges quadratically: measured on c1 after
    a 5 cm goal change, 3 iterations, 27 ms, against IPOPT's 14-19 iterations
    (interior-point warm starts are weak).  qpOASES was as fast but prints a banner."""
    if planner._sqp is None:
        X, Pp, f = planner.nlp["x"], planner.nlp["p"], planner.nlp["f"]
        planner._hess_cb = LagrangianHessian(planner)
        g, jac = ((planner.derivs.g, planner.derivs.jac) if planner.derivs.compiled else
                  (planner.nlp["g"], ca.jacobian(planner.nlp["g"], X)))
        jac_fg = ca.Function("nlp_jac_fg", [X, Pp], [f, ca.gradient(f, X), g, jac],
                             ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])
        planner._sqp = ca.nlpsol(
            "warm_sqp", "sqpmethod", planner.nlp,
            {"hess_lag": planner._hess_cb, "jac_fg": jac_fg, "qpsol": "daqp",
             "qpsol_options": {"error_on_fail": False},
             "max_iter": SQP_MAX_ITER, "tol_pr": 1e-9, "tol_du": planner.problem.solver["tol"],
             "print_time": False, "print_iteration": False, "print_header": False,
             "print_status": False, "error_on_fail": False})
    return planner._sqp


def solve_warm(planner, start, goal, hover, T, refine) -> Plan:
    """A warm re-solve: SQP from the previous primal-dual solution; IPOPT (warm) if it
    fails (measured on the duration search of c1_min_time: SQP between durations 5-40 %
    apart failed every time, the active set changes too much)."""
    x0, lam_x, lam_g = planner._last
    p_all = planner.parameters(start, goal, hover, T)
    args = dict(x0=x0, p=p_all, lbx=planner.lbx, ubx=planner.ubx, lbg=planner.lbg,
                ubg=planner.ubg, lam_x0=lam_x, lam_g0=lam_g)
    t0 = time.perf_counter()
    try:
        sqp = sqp_solver(planner)
        sol = sqp(**args)
        st = sqp.stats()
    except RuntimeError as exc:  # a failed Hessian callback or QP plugin: use IPOPT
        log.warning("warm SQP failed (%s); IPOPT from the previous solution", exc)
        sol, st = None, {"return_status": "error"}
    iters = int(st.get("iter_count", 0))
    ok = bool(st.get("success", False)) and st.get("return_status") == "Solve_Succeeded"
    if ok:
        x = np.asarray(sol["x"]).ravel()
        info = {"status": "Solve_Succeeded", "ipopt_success": True,
                "ipopt_status": "Solve_Succeeded", "iterations": iters,
                "solve_time_s": time.perf_counter() - t0, "objective": float(sol["f"]),
                "method": "sqp", "hessian": "exact", "warm_start": True}
        plan = planner._plan(x, start, goal, T, info)
        plan.x = x
        plan.lam = (np.asarray(sol["lam_x"]).ravel(),
                    np.asarray(sol["lam_g"]).ravel())
    else:
        if planner.progress:
            print(f"  warm SQP: {st.get('return_status')} after {iters} iterations; "
                  "IPOPT from the previous solution", file=sys.stderr, flush=True)
        plan = planner.run(x0, start, goal, hover, T, "objective", lam=(lam_x, lam_g))
        plan.info["iterations"] += iters
        plan.info["solve_time_s"] = time.perf_counter() - t0
    plan = planner.finish(plan, start, goal, hover, refine)
    plan.info["attempts"] = [{"strategy": f"warm re-solve ({plan.info['method']})",
                              "status": plan.info["status"],
                              "iterations": plan.info["iterations"],
                              "time_s": plan.info["solve_time_s"]}]
    if plan.success:
        plan.info["verdict"] = "solved"
    return plan
