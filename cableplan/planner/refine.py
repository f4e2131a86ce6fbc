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

__all__ = ["finish", "exceeded_instants", "map_multipliers", "row_excess",
           "tightened_resolve"]

#: a row exceeded by e between instants is re-solved with its bound e times this inward
TIGHTEN_FACTOR = 2.0
TIGHTEN_ROUNDS = 3
#: ... only when every row's excess is at most this many times its own margin (the NLP's
#: distance inside the problem's limit): a dip of the size the margin is there for; a peak
#: far past it (generated s8: a robot's tilt 7 deg over between instants, 60 margins) wants
#: an instant of its own
TIGHTEN_MAX_MARGINS = 4.0
#: dense-grid neighbours on either side of each exceeded instant given to a refinement
REFINE_NEIGHBOURS = 1
#: the feasible SQP's re-solves (finer grid, tightened rows) screen their rows as its first
#: run does (see nlp.FSQP_SCREEN_KEEP_M): on the finer grids most of their time was the QPs
#: on every row (generated s8: 1.3 of 2.0 s at 176 instants)
REFINE_SCREEN = True


def finish(planner, plan: Plan, start, goal, hover, refine: int, deadline=None) -> Plan:
    """The dense check of a solve's result; an accepted plan that violates a limit
    between collocation instants is re-solved with more instants (up to ``refine``
    times).  Sets ``success`` and ``status`` (and remembers a success for warm starts)."""
    chk = dense_check(plan)
    plan.info["check"] = chk
    fam = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
    violated = any(chk[k] > 0 for k in fam) or not chk["finite"]
    ok = plan.info.get("ipopt_success", False)
    in_time = deadline is None or time.perf_counter() < deadline
    if (ok and violated and refine > 0 and in_time and chk["finite"]
            and not plan.info.get("tightened") and getattr(plan, "x", None) is not None):
        tight = tightened_resolve(planner, plan, start, goal, hover, deadline)
        if tight is not None:
            return tight
    if ok and violated and refine > 0 and (deadline is None
                                           or time.perf_counter() < deadline):
        # the instants where a row is exceeded and their dense-grid neighbours first (a narrow
        # peak, given only its own instants, moves to the side: generated s65's body rate,
        # 21 rad/s between instants against 9.5, went on for three refinements and failed;
        # with the neighbours, one refinement); when that solve fails, the exceeded instants
        # alone (generated s53: the feasible SQP on the denser grid jammed)
        finer, fp = _refined(planner, plan, start, goal, hover, deadline, REFINE_NEIGHBOURS)
        if not fp.info["ipopt_success"] and REFINE_NEIGHBOURS and (
                deadline is None or time.perf_counter() < deadline):
            first = fp
            finer, fp = _refined(planner, plan, start, goal, hover, deadline, 0)
            fp.info["iterations"] += first.info["iterations"]
            fp.info["solve_time_s"] += first.info["solve_time_s"]
            fp.info["neighbours_failed"] = {"samples": first.info["samples"],
                                            "iterations": first.info["iterations"],
                                            "status": first.info["status"]}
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


def _refined(planner, plan, start, goal, hover, deadline, neighbours: int):
    """(finer planner, plan): ``plan`` re-solved on more instants (see :func:`finish`), not
    yet checked."""
    exceeded = exceeded_instants(planner, plan, neighbours=neighbours)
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
        xf = finer.project_feasible(x0, finer.parameters(start, goal, hover, plan.duration))
        if xf is not None:
            fp = finer.run(xf, start, goal, hover, plan.duration, "objective",
                           deadline=deadline, method="fsqp", screen=REFINE_SCREEN,
                           max_iter=min(FSQP_MAX_ITER, planner.problem.solver["max_iter"]))
            warm = False
    if fp is None:
        lam2 = map_multipliers(finer, planner, lam) if warm else None
        # stopped when it diverges, as the ladder's objective-Hessian attempts are (measured:
        # generated s21, the feasible SQP's plan not projectable onto the finer grid, this
        # re-solve's constraint violation went from 0.24 to 41 and on for the 56 s left)
        fp = finer.run(x0, start, goal, hover, plan.duration, plan.info["hessian"],
                       lam=lam2, deadline=deadline, stall=True,
                       diverge=plan.info["hessian"] == "objective")
    fp.info["refined_warm"] = warm
    return finer, fp


def dense_rows(planner, plan, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The instant rows of the NLP on a dense grid of ``n`` instants (the dense check's by
    default; the end points left out, where the rest conditions hold): (tau, G), G of shape
    (m, len(tau))."""
    n = n or plan.info["check"]["grid_points"]
    tau = np.linspace(0.0, 1.0, n)[1:-1]
    Ms = planner.basis.taylor_matrices(tau, planner.K)
    Y = np.concatenate([(M @ plan.coeffs[q]).T for q in planner.outputs for M in Ms])
    yaw = np.array([planner.problem.yaw[r.name] for r in planner.problem.system.robots])
    G = np.asarray(planner.derivs.row_function.map(tau.size)(
        Y, np.full((1, tau.size), 1.0 / plan.duration), np.repeat(yaw[:, None], tau.size, 1),
        np.repeat(planner.theta[:, None], tau.size, 1)))
    return tau, G


def row_excess(planner, plan, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """How far each instant row goes past its lower and upper bound on the dense grid
    (the largest excess over the grid, in the row's units; 0 where it stays inside)."""
    _, G = dense_rows(planner, plan, n)
    lb, ub = planner.instant_rows
    lo = np.max(np.maximum(lb[:, None] - G, 0.0), axis=1)
    hi = np.max(np.maximum(G - ub[:, None], 0.0), axis=1)
    return np.where(np.isfinite(lo), lo, 0.0), np.where(np.isfinite(hi), hi, 0.0)


def tightened_resolve(planner, plan, start, goal, hover, deadline=None) -> Plan | None:
    """A converged plan that breaks a limit between its instants, re-solved on the same
    instants with the offending rows tightened: each row whose value on the dense grid
    goes past its bound by e gets its bound moved inward by TIGHTEN_FACTOR * e at every
    instant, warm-started from the plan (the feasible SQP from the plan projected onto the
    tightened rows, or IPOPT from the plan's multipliers); up to TIGHTEN_ROUNDS times, each
    round adding the excess of the last round's plan.  Only for excesses of at most
    TIGHTEN_MAX_MARGINS times the row's own margin, and a tightening of at most a quarter of
    the row's range.  Returns the first re-solved plan that converges and passes the dense
    check, else None (and the caller refines the grid instead).

    Why: a smooth dip between instants (the tension of an anchored chain's segment 2 %
    under tension_min between instants 0.75 s apart: generated s21, s27, s79) is a matter of
    the bound, not of the grid: on s79 the same NLP with the bound 1e-4 N higher converged
    in 4 iterations, where a finer grid's solve is a new NLP (on s21 and s27 it stalled for
    150 iterations).

    A try that fails still counts: its iterations and time are added to ``plan``'s, and its
    rounds are listed in ``plan.info['tightening']``."""
    t0 = time.perf_counter()
    rounds = []
    fp = _tighten_rounds(planner, plan, start, goal, hover, deadline, rounds)
    spent = time.perf_counter() - t0
    its = sum(r["iterations"] for r in rounds)
    if fp is None:
        if rounds:
            plan.info["iterations"] += its
            plan.info["solve_time_s"] += spent
            plan.info["tightening"] = rounds
        return None
    fp.info["solve_time_s"] = plan.info["solve_time_s"] + spent
    fp.info["iterations"] = plan.info["iterations"] + its
    fp.info.setdefault("refinements", []).insert(0, {
        "samples": planner.N, "iterations": plan.info["iterations"],
        "status": plan.info["status"], "binding": plan.info["check"]["binding"],
        "tightened": rounds})
    return fp


def _tighten_rounds(planner, plan, start, goal, hover, deadline, rounds) -> Plan | None:
    """The rounds of :func:`tightened_resolve`, each solve recorded in ``rounds``; the plan
    that passed, or None."""
    lb, ub = planner.instant_rows
    lb0, ub0 = planner.limit_rows
    # each row's margin (in its units): how far inside the problem's limit the NLP keeps it
    with np.errstate(invalid="ignore"):
        mlo = np.where(np.isfinite(lb) & np.isfinite(lb0), lb - lb0, 0.0)
        mhi = np.where(np.isfinite(ub) & np.isfinite(ub0), ub0 - ub, 0.0)
    m, N = planner.m, planner.N
    dlb, dub = np.zeros_like(lb), np.zeros_like(ub)
    width = ub - lb
    last = plan
    for _ in range(TIGHTEN_ROUNDS):
        if deadline is not None and time.perf_counter() >= deadline:
            return None
        lo, hi = row_excess(planner, last)
        if not (lo.any() or hi.any()) or np.any(lo > TIGHTEN_MAX_MARGINS * mlo) \
                or np.any(hi > TIGHTEN_MAX_MARGINS * mhi):
            return None  # a peak far past the margin: the finer grid's case
        dlb = dlb + np.where(np.isfinite(lb), TIGHTEN_FACTOR * lo, 0.0)
        dub = dub + np.where(np.isfinite(ub), TIGHTEN_FACTOR * hi, 0.0)
        if np.any(np.isfinite(width) & (dlb + dub > width / 4)):
            return None
        saved = planner.lbg.copy(), planner.ubg.copy()
        # in place: the solvers' progress callbacks hold these arrays
        planner.lbg[:m * N] += np.tile(dlb, N)
        planner.ubg[:m * N] -= np.tile(dub, N)
        try:
            p = planner.parameters(start, goal, hover, plan.duration)
            if plan.info.get("method") == "feasible SQP":
                x0 = planner.project_feasible(last.x, p)
                if x0 is None:
                    return None
                fp = planner.run(x0, start, goal, hover, plan.duration, "objective",
                                 deadline=deadline, method="fsqp", screen=REFINE_SCREEN,
                                 max_iter=min(FSQP_MAX_ITER, planner.problem.solver["max_iter"]))
                # (a run stopped by its trust region at a feasible point counts when it is
                # at a first-order optimum: Planner.criticality, measured on s27: 5e-5)
            else:
                fp = planner.run(last.x, start, goal, hover, plan.duration,
                                 plan.info["hessian"], lam=last.lam, deadline=deadline,
                                 stall=True)
        finally:
            planner.lbg[:], planner.ubg[:] = saved
        rounds.append({"iterations": fp.info["iterations"], "status": fp.info["status"],
                       "tightened_rows": int(np.count_nonzero(dlb) + np.count_nonzero(dub))})
        if not fp.info["ipopt_success"]:
            return None
        fp.info["tightened"] = True
        fp = finish(planner, fp, start, goal, hover, 0, deadline)
        rounds[-1]["status"] = fp.info["status"]
        if fp.info.get("success"):
            return fp
        last = fp
    return None


def exceeded_instants(planner, plan, n: int | None = None, neighbours: int = 0) -> np.ndarray:
    """Normalized instants of a dense grid where some NLP row exceeds its bounds, and
    ``neighbours`` dense-grid instants on either side of each."""
    tau, G = dense_rows(planner, plan, n)
    lb, ub = planner.instant_rows
    bad = np.any((G < lb[:, None]) | (G > ub[:, None]) | ~np.isfinite(G), axis=0)
    hit = bad.copy()
    for k in range(1, neighbours + 1):
        bad[k:] |= hit[:-k]
        bad[:-k] |= hit[k:]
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
