"""The dense check of a solve's result, and its refinement with more collocation instants.

The NLP imposes its rows at the collocation instants; the dense check looks at a grid ten
times denser.  An accepted plan that exceeds a limit between instants is re-solved: first with
the instants of the dense grid where a row is exceeded added to the same grid, warm-started
from the solution's multipliers (a few iterations for a narrow peak), then, if needed, on twice
the instants plus the exceeded ones, cold.  A plan is never reported solved while a violation
remains.
"""
from __future__ import annotations

import time

import numpy as np

from ..plan import Plan, dense_check
from .nlp import FSQP_MAX_ITER

__all__ = ["finish", "exceeded_instants", "map_multipliers"]


def finish(planner, plan: Plan, start, goal, hover, refine: int, deadline=None) -> Plan:
    """The dense check of a solve's result; an accepted plan that violates a limit
    between collocation instants is re-solved with more instants (up to ``refine``
    times).  Sets ``success`` and ``status`` (and remembers a success for warm starts)."""
    chk = dense_check(plan)
    plan.info["check"] = chk
    fam = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
    violated = any(chk[k] > 0 for k in fam) or not chk["finite"]
    ok = plan.info.get("ipopt_success", False)
    if ok and violated and refine > 0 and (deadline is None
                                           or time.perf_counter() < deadline):
        exceeded = exceeded_instants(planner, plan)
        lam = getattr(plan, "lam", None)
        if lam is not None and exceeded.size and not plan.info.get("refined_warm"):
            # first, the same instants plus those of the dense grid where a row of the NLP
            # (with its margin) is exceeded, warm-started from the solution's multipliers
            # (the old instants' rows keep theirs): a few iterations when the violation is
            # a narrow peak (measured: c1_min_time's 6.27 rad/s body-rate peak)
            tau2 = np.union1d(planner.tau, exceeded)
            warm = True
        else:
            # twice as many instants plus the exceeded ones, cold: a narrow peak between
            # instants (seen: a 40 ms body-rate peak between instants 19 ms apart) gets
            # an instant of its own
            N2 = 2 * planner.N
            tau2 = np.union1d((np.arange(N2) + 0.5) / N2, exceeded)
            warm = False
        finer = type(planner)(planner.problem, tau=tau2, progress=planner.progress,
                        segments=planner.segments)
        finer._scale = planner._scale
        x0 = finer._pack(plan.coeffs, plan.duration)
        fp = None
        if plan.info.get("method") == "feasible SQP":
            # a feasible SQP's plan is re-solved by it too, from the plan projected onto the
            # finer grid's rows (the new instants' rows are the ones it breaks)
            # (when the projection fails, IPOPT's warm re-solve below: measured on generated
            # s91, it solved in 16 iterations where the feasible SQP from the attempt's own
            # start, projected onto the finer grid, ran out of its 150)
            xf = finer.project_feasible(x0, finer.parameters(start, goal, hover,
                                                             plan.duration))
            if xf is not None:
                fp = finer.run(xf, start, goal, hover, plan.duration, "objective",
                               deadline=deadline, method="fsqp",
                               max_iter=min(FSQP_MAX_ITER, planner.problem.solver["max_iter"]))
                warm = False
        if fp is None:
            lam2 = map_multipliers(finer, planner, lam) if warm else None
            fp = finer.run(x0, start, goal, hover, plan.duration, plan.info["hessian"],
                           lam=lam2, deadline=deadline, stall=True)
        fp.info["refined_warm"] = warm
        fp = finer.finish(fp, start, goal, hover, refine - 1, deadline)
        fp.info["solve_time_s"] += plan.info["solve_time_s"]
        fp.info["iterations"] += plan.info["iterations"]
        fp.info["refined_from_samples"] = planner.N
        fp.info.setdefault("refinements", []).insert(0, {
            "samples": planner.N, "iterations": plan.info["iterations"],
            "status": plan.info["status"], "binding": chk["binding"]})
        return fp
    if ok and not violated:
        plan.info.update(status="solved", success=True)
        x = getattr(plan, "x", None)
        if x is not None:
            planner._last = (x, *plan.lam)
    elif ok:
        plan.info.update(status=f"dense check failed: {chk['binding']}", success=False)
    else:
        plan.info.update(success=False)
    plan.info["binding"] = chk["binding"] if not plan.info["success"] else None
    return plan


def exceeded_instants(planner, plan, n: int | None = None) -> np.ndarray:
    """Normalized instants of a dense grid where some NLP row exceeds its bounds."""
    n = n or plan.info["check"]["grid_points"]
    tau = np.linspace(0.0, 1.0, n)[1:-1]
    Ms = planner.basis.taylor_matrices(tau, planner.K)
    Y = np.concatenate([(M @ plan.coeffs[q]).T for q in planner.outputs for M in Ms])
    yaw = np.array([planner.problem.yaw[r.name] for r in planner.problem.system.robots])
    G = np.asarray(planner.derivs.row_function.map(tau.size)(
        Y, np.full((1, tau.size), 1.0 / plan.duration), np.repeat(yaw[:, None], tau.size, 1),
        np.repeat(planner.theta[:, None], tau.size, 1)))
    lb, ub = planner.instant_rows
    bad = np.any((G < lb[:, None]) | (G > ub[:, None]) | ~np.isfinite(G), axis=0)
    idx = np.flatnonzero(bad)
    if idx.size > planner.N:  # a long stretch: every few of its instants is enough
        idx = idx[np.linspace(0, idx.size - 1, planner.N).astype(int)]
    return tau[idx]


def map_multipliers(planner, coarse, lam):
    """(lam_x, lam_g) of ``coarse``'s solution on this planner's instants (a superset of
    coarse's): the shared instants keep their rows' multipliers, the new ones start at 0."""
    lam_x, lam_g = lam
    m = coarse.m
    out = np.zeros(planner.ng)
    idx = np.searchsorted(planner.tau, coarse.tau)
    if not np.allclose(planner.tau[np.clip(idx, 0, planner.N - 1)], coarse.tau, atol=1e-12):
        return None
    G = np.asarray(lam_g[:m * coarse.N]).reshape(coarse.N, m)
    out[:m * planner.N].reshape(planner.N, m)[idx] = G
    out[m * planner.N:] = lam_g[m * coarse.N:]  # waypoint rows, same order
    return np.asarray(lam_x, float), out
