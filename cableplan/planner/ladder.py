"""The recovery ladder of a cold solve, and its honest verdict.

A cold solve tries strategies in order until one gives a plan that passes the dense check, all
within ``solver.time_limit`` seconds (each IPOPT run is stopped at its share of what is left):

1. the primary guess: the quasi-static motion (straight, or the front end's detour when the
   straight motion runs into an obstacle), or the path's curve / the waypoints' minimum-snap
   spline / ``initial``; with the objective's Hessian (cheap; stopped when its iterates
   diverge from the equilibrium manifold, see callbacks.DIVERGED);
2. the same guess with the exact Hessian (when 1 used the objective's and did not solve);
3. with obstacles: the front end's detour (when 1 went straight), the obstacle homotopy
   (obstacles and clearances grown from a quarter of their size to full size, each solve warm
   started from the last), another detour (another seed, larger margins);
4. twice the collocation instants, from the best point so far;
5. more B-spline segments, from the guess.

Every attempt is recorded (``plan.info['attempts']``: strategy, status, iterations, time, the
dense check's violation score and binding limit).  When no strategy converges but some
candidate (an attempt's last point, or the guess itself) passes the dense check, that plan is
returned as solved but ``optimal: false``.  Otherwise the verdict is ``not_found`` with the
best candidate's largest violations: the guess is a candidate too, so the figure reported is
never that of a diverged iterate.  ``infeasible`` (a proof) is decided before the ladder, by the
rest-state checks (:meth:`Planner._boundaries`).
"""
from __future__ import annotations

import sys
import time

import numpy as np

from ..plan import Plan, dense_check
from .guide import Guide, violation_score
from .nlp import FSQP_MAX_ITER

__all__ = ["solve_cold", "primary_guess", "first_point", "HOMOTOPY"]

#: iterations of an objective-Hessian attempt (those that converge: mostly 5-60; generated
#: s89, a class c chain round a sphere in 1.16x its shortest duration, 206 from the taut
#: detour on one machine, and 44 from another's front-end path).  An IPOPT run stopped by its
#: cap cannot be continued: warm or cold from its end point, the objective Hessian diverged
#: within 8 iterations and the exact one ran to the time limit (s89), so a cap that cuts a
#: converging run loses it.  Measured with 100: on the suite runs only s38, s89 and s101
#: reached it, all then at the time limit.  s89 stays fragile: with interpreted derivatives
#: (other last digits) its run from the same guess was still short of convergence at 250
FIRST_CAP = 250
#: an exact-Hessian attempt whose iterations average more than this (s) is stopped and the
#: ladder goes on with IPOPT's limited-memory Hessian (n = 12 with four robots: 16 s each)
SLOW_ITERATION_S = 2.0
HOMOTOPY = (0.25, 0.5, 0.75, 1.0)  # obstacle sizes of the homotopy
#: the feasible SQP's share of the time left (the other attempts get half): its iterates all
#: meet the rows, so stopping it early only loses, and in the suite runs no attempt after a
#: failed feasible SQP solved (generated s92, n 12 with four robots: it converges after
#: 27-31 s of its 30 s half, and in two suite runs stopped at its 37th iteration of 39)
FSQP_SHARE = 0.75
#: the share of the time left of the first IPOPT attempt from the primary guess (the others:
#: half).  Measured: generated s89 (its primary guess misses rows, so IPOPT first) needs
#: 203 iterations, 24-29 s, from its guess, about half of what is left after its 11 s of
#: front end and build; on a loaded machine the half was cut at 173-194 iterations and the
#: problem ended not found or not optimal at the limit.  In the suite and unseen-seed runs no
#: later attempt solved a problem whose first IPOPT attempt ran to its deadline
FIRST_SHARE = 0.75


class _Ladder:
    def __init__(self, planner, start, goal, hover, T, refine, before=()):
        self.pl = planner
        self.problem = planner.problem
        self.start, self.goal, self.hover, self.T = start, goal, hover, T
        self.refine = refine
        self.t0 = time.perf_counter()
        # the guide's preparation (front end, segment choice) when the planner was built
        # counts against the first cold solve's budget
        spent = getattr(planner, "_unbilled_s", 0.0)
        planner._unbilled_s = 0.0
        self.deadline = self.t0 + max(float(self.problem.solver["time_limit"]) - spent,
                                      0.05 * float(self.problem.solver["time_limit"]))
        self.attempts = []
        self.candidates = []  # (score, plan, strategy): every plan looked at
        self.solved = None
        self.exact_slow = False  # the exact Hessian proved too slow: limited-memory instead
        for p in before:
            self._record(p.info["attempts"][0]["strategy"], p)

    # -- bookkeeping ----------------------------------------------------------------------
    def remaining(self) -> float:
        return self.deadline - time.perf_counter()

    def share(self, last: bool = False, fraction: float = 0.5) -> float:
        """Deadline of the next attempt: ``fraction`` (half) of what is left (all of it for
        the last)."""
        now = time.perf_counter()
        return self.deadline if last else now + max(fraction * (self.deadline - now), 0.0)

    def _score(self, plan) -> float:
        chk = plan.info.get("check") or dense_check(plan)
        plan.info["check"] = chk
        return violation_score(chk, self.problem.tension_min)

    def _record(self, strategy, plan, time_s=None):
        score = self._score(plan)
        self.attempts.append({
            "strategy": strategy, "status": plan.info.get("status", "unknown"),
            "iterations": int(plan.info.get("iterations", 0)),
            "time_s": float(plan.info.get("solve_time_s", 0.0) if time_s is None else time_s),
            "violation": None if not np.isfinite(score) else float(score),
            "binding": plan.info["check"].get("binding")})
        if plan.info.get("screening"):
            self.attempts[-1]["screening"] = plan.info["screening"]
        for k in ("criticality", "resumed"):  # the feasible SQP's (see Planner._fsqp_checked)
            if plan.info.get(k) is not None:
                self.attempts[-1][k] = plan.info[k]
        self.candidates.append((score, plan, strategy))
        if plan.info.get("success") and self.solved is None:
            self.solved = plan
        if self.pl.progress:
            a = self.attempts[-1]
            print(f"  attempt {len(self.attempts)}: {strategy}: {a['status']} "
                  f"({a['iterations']} iterations, {a['time_s']:.2f} s)", file=sys.stderr,
                  flush=True)
        return plan

    def note_guess(self, strategy, planner, C):
        """The guess itself as a candidate plan (its dense check, no solve)."""
        plan = Plan(self.problem, planner.basis, C, self.T,
                    info={"samples": planner.N, "status": "initial guess", "iterations": 0,
                          "solve_time_s": 0.0, "ipopt_success": False, "method": "guess",
                          "segments": planner.segments, "degree": planner.degree,
                          "compiled_derivatives": planner.derivs.compiled})
        score = self._score(plan)
        self.candidates.append((score, plan, f"{strategy} (the guess itself)"))

    def from_guess(self, note, strategy, planner, C, hessians, cap=None, first_share=0.5):
        """The guess ``C`` as a candidate (``note``), then the feasible SQP from it (see
        feasible_first) and an attempt per Hessian of ``hessians`` (the first capped at
        ``cap`` iterations and given ``first_share`` of the time left), all named after
        ``strategy``; returns the guess, packed."""
        self.note_guess(note, planner, C)
        x = planner._pack(C, self.T)
        self.feasible_first(strategy, planner, x)
        for i, h in enumerate(hessians):
            self.attempt(f"{strategy}, {h} Hessian", planner, x, h,
                         max_iter=cap if i == 0 else None,
                         fraction=first_share if i == 0 else 0.5)
        return x

    def feasible_first(self, strategy, planner, x0):
        """The feasible SQP from ``x0`` when it meets every row, or does once projected onto
        them (a detour a few mm inside an obstacle's margin), before any IPOPT attempt from
        that guess: its iterates stay feasible (see nlp.FSQP_OPTIONS).  For every guess of
        the ladder, not only the first (measured: on generated s21 and s38, anchored chains
        of order 12, the taut detour's guess meets every row and IPOPT diverged from it in
        1-3 iterations; the feasible SQP from it jams, and both stay at the time limit).
        Not with ``solver.hessian`` other than objective, ``solver.feasible_sqp`` false, or
        for the free-duration search's first plan, which decides the free NLP's local
        optimum (from the feasible SQP's, c1_min_time ends at 1.632 s, from IPOPT's at
        1.605 s)."""
        prob = self.problem
        if (prob.solver["hessian"] != "objective" or not prob.solver["feasible_sqp"]
                or planner.strict_stationary or self.remaining() <= 0
                or self.solved is not None):
            return None
        p0 = planner.parameters(self.start, self.goal, self.hover, self.T)
        xf = x0 if planner.feasible(x0, p0) else planner.project_feasible(x0, p0)
        if xf is None:
            return None
        return self.attempt(f"{strategy}{'' if xf is x0 else ', projected'}, feasible SQP",
                            planner, xf, "objective", method="fsqp",
                            max_iter=min(FSQP_MAX_ITER, prob.solver["max_iter"]))

    def hessian(self, hessian: str) -> str:
        """The Hessian an attempt asking for ``hessian`` gets: limited-memory for the exact
        one once it proved too slow."""
        return "lbfgs" if hessian == "exact" and self.exact_slow else hessian

    def attempt(self, strategy, planner, x0, hessian, lam=None, theta=None, max_iter=None,
                last=False, finish=True, method="ipopt", fraction=0.5):
        """One solve of the ladder, recorded; an objective-Hessian solve stops when it
        diverges (see callbacks.DIVERGED), an exact-Hessian one when it is too slow.
        ``method`` "fsqp": the feasible SQP (see nlp.FSQP_OPTIONS) instead of IPOPT.
        ``fraction``: an IPOPT run's share of the time left."""
        if self.remaining() <= 0 or self.solved is not None:
            return None
        if method == "fsqp":
            plan = planner.run(x0, self.start, self.goal, self.hover, self.T, "objective",
                               max_iter=max_iter, deadline=self.share(last, FSQP_SHARE),
                               method="fsqp", screen=True)
            plan = planner.finish(plan, self.start, self.goal, self.hover, self.refine,
                                  self.deadline)
            return self._record(strategy, plan)
        if self.hessian(hessian) != hessian:
            hessian, strategy = "lbfgs", strategy.replace("exact Hessian",
                                                          "limited-memory Hessian")
        plan = planner.run(x0, self.start, self.goal, self.hover, self.T, hessian, lam=lam,
                           max_iter=max_iter, deadline=self.share(last, fraction), theta=theta,
                           stall=not last,
                           slow_s=SLOW_ITERATION_S if hessian == "exact" else None,
                           diverge=hessian == "objective",
                           screen=hessian == "objective" and self.problem.solver["screen_rows"])
        if str(plan.info.get("status", "")).startswith("slow"):
            plan.info.setdefault("success", False)
            self._record(strategy, plan)
            self.exact_slow = True
            return self.attempt(strategy, planner, x0, "exact", lam=lam, theta=theta,
                                max_iter=max_iter, last=last, finish=finish)
        if finish:
            plan = planner.finish(plan, self.start, self.goal, self.hover, self.refine,
                                  self.deadline)
        else:
            plan.info.setdefault("success", False)
        return self._record(strategy, plan)

    # -- the result -----------------------------------------------------------------------
    def result(self) -> Plan:
        total_it = sum(a["iterations"] for a in self.attempts)
        total_t = time.perf_counter() - self.t0
        if self.solved is not None:
            plan = self.solved
            plan.info.update(verdict="solved", optimal=True)
        else:
            feasible = [c for c in self.candidates if c[0] <= 0.0]
            if feasible:
                # prefer an optimizer's point over the bare guess, then the lower snap
                _, plan, strategy = min(feasible, key=lambda c: (
                    c[1].info.get("method") == "guess", c[1].info.get("snap", np.inf)))
                plan.info.update(
                    verdict="solved", optimal=False, success=True,
                    status=f"solved (feasible, not optimal: from {strategy}; no attempt "
                           "converged within solver.time_limit)", binding=None)
            else:
                score, plan, strategy = min(self.candidates, key=lambda c: c[0])
                binding = plan.info["check"].get("binding") or "unknown"
                plan.info.update(
                    verdict="not_found", optimal=False, success=False,
                    status=f"not found: the best attempt ({strategy}) violates {binding}",
                    binding=binding)
        plan.info["attempts"] = self.attempts
        plan.info["iterations"] = total_it
        plan.info["solve_time_s"] = total_t
        return plan


def _motion_strategy(motion) -> str:
    if motion.kind != "detour":
        return "quasi-static, straight"
    return "quasi-static, taut detour (front end)" if motion.taut else \
        "quasi-static, detour (front end)"


def _rows_met(planner, start, goal, hover, T):
    """C -> whether the control points ``C`` meet every row of the planner's NLP (for
    Guide.smoothed)."""
    p = planner.parameters(start, goal, hover, T)
    return lambda C: planner.feasible(planner._pack(C, T), p)


def primary_guess(planner, start, goal, T, initial=None, hover=None):
    """The ladder's first initial point: (guide, motion, strategy, C0).

    ``guide``: the planner's own (when built for this start and goal) or a new one, None for
    path and waypoint problems and a free goal; ``motion``: the quasi-static motion the guess
    follows (None for ``initial``, the minimum-snap guess); ``C0``: the output splines'
    control points.  Sets the planner's snap scale from C0 (see Planner.set_scale)."""
    prob = planner.problem
    own = planner.guide is not None and _same(start, planner.guide.start) and \
        _same(goal, planner.guide.goal)
    guide = planner.guide if own else None
    if guide is None and planner.path is None and not prob.waypoints and goal is not None:
        guide = Guide(prob, start, goal, progress=planner.progress)
        guide.primary = guide.motion("straight")
        if guide.blocked and prob.solver["init"] != "straight":
            # the shortcut detour, or the taut one when the shortcut's guess breaks a limit
            # (as the planner's own guide chooses, see Guide.detour)
            guide.primary = guide.detour(planner.degree, planner.segments, planner.K, T,
                                         planner.N) or guide.primary
    motion = None
    if initial is not None:
        strategy, C0 = "initial plan", _on_basis(initial, planner, start, goal)
    elif guide is None or prob.solver["init"] == "straight":
        _, C0 = planner._guess(start, goal, T)
        strategy = "minimum-snap guess"
    else:
        motion = guide.primary
        # the snap scale from the fit before smoothing: the objective's terms keep the
        # balance they have without it (the jerk term is absolute)
        planner.set_scale(guide.guess(motion, planner.basis, planner.K, T, planner.N)[0],
                          start, goal, T)
        if hover is None:
            _, _, hover = planner._boundaries(start, goal)
        C0, _, how = guide.smoothed(motion, planner.basis, planner.K, T, planner.N,
                                    _rows_met(planner, start, goal, hover, T))
        strategy = f"{_motion_strategy(motion)} ({how})"
    planner.set_scale(C0, start, goal, T)
    return guide, motion, strategy, C0


def first_point(planner):
    """(start, goal, hover, T, x0, strategy) of a cold solve of the planner's own problem:
    its boundaries and the ladder's first initial point, packed (for benchmarks and tests
    that run the first attempt alone)."""
    start, goal, hover = planner._boundaries(None, None)
    T = planner.problem.duration
    _, _, strategy, C0 = primary_guess(planner, start, goal, T, hover=hover)
    return start, goal, hover, T, planner._pack(C0, T), strategy


def solve_cold(planner, start, goal, hover, T, refine, initial=None, before=()):
    """Run the ladder for one fixed-duration problem; returns the final Plan (see module)."""
    prob = planner.problem
    L = _Ladder(planner, start, goal, hover, T, refine, before)
    hess_user = prob.solver["hessian"]

    # 1. the primary guess
    guide, motion, strategy, C0 = primary_guess(planner, start, goal, T, initial, hover)
    rows = _rows_met(planner, start, goal, hover, T)  # for the smoothed detours below
    # the objective's Hessian first (no second derivatives of the flatness map: each
    # iteration ~10x cheaper than the exact one; measured on generated problems with a shape
    # change: s8 59 -> 33 iterations, s31 4.8 -> 1.6 s, s73 2.6 -> 0.4 s); its iterates may
    # leave the equilibrium manifold (an anchored chain, c3_thin_cylinder's detour): the
    # attempt then stops as diverged and the exact Hessian takes over from the same guess
    # (every objective-Hessian attempt capped at FIRST_CAP, and never above max_iter)
    cap = min(FIRST_CAP, prob.solver["max_iter"]) if hess_user == "objective" else None
    # (2. the exact Hessian from the same guess when the user's is the objective's)
    both = (hess_user, "exact") if hess_user == "objective" else (hess_user,)
    # first of all, when the guess meets every row: the feasible SQP (see feasible_first)
    x0 = L.from_guess(strategy, strategy, planner, C0, both, cap, FIRST_SHARE)

    # 3. obstacles (or another limit broken at rest on the straight way): detour, homotopy,
    # another detour
    if guide is not None and guide.detour_useful:
        if motion is None or motion.kind == "straight":
            det = guide.motion("detour") if L.solved is None and L.remaining() > 0 else None
            if det is not None:
                C, _, how = guide.smoothed(det, planner.basis, planner.K, T, planner.N, rows)
                L.from_guess(_motion_strategy(det), f"{_motion_strategy(det)} ({how})",
                             planner, C, both, cap)
        elif motion.kind == "detour" and guide.straight is not None:
            if not motion.taut and L.solved is None and L.remaining() > 0:
                det = guide.motion("taut")  # the shortcut path's plan failed: the taut one
                if det is not None:
                    C, _, how = guide.smoothed(det, planner.basis, planner.K, T, planner.N, rows)
                    L.from_guess(_motion_strategy(det), f"{_motion_strategy(det)} ({how})",
                                 planner, C, (hess_user,), cap)
            C, _, _ = guide.guess(guide.straight, planner.basis, planner.K, T, planner.N)
            L.from_guess("quasi-static, straight through", "quasi-static, straight through",
                         planner, C, (hess_user,), cap)
        if L.solved is None and L.remaining() > 0 and prob.obstacles:
            _homotopy(L, planner, x0, hess_user)
        if L.solved is None and L.remaining() > 0:
            det = guide.motion("detour", seed=1)
            if det is not None:
                C, _, _ = guide.smoothed(det, planner.basis, planner.K, T, planner.N, rows)
                L.from_guess("another detour (seed 1)", "another detour (seed 1, wider margins)",
                             planner, C, ("exact",))

    # 4. more instants, from the best point so far
    if L.solved is None and L.remaining() > 0:
        best = min(L.candidates, key=lambda c: c[0])[1]
        finer = fallback_planner(planner, samples=2 * planner.N, segments=planner.segments)
        finer._scale = planner._scale
        L.attempt(f"{2 * planner.N} instants, exact Hessian", finer,
                  finer._pack(best.coeffs, T), "exact")

    # 5. more segments, from the guess
    if L.solved is None and L.remaining() > 0 and planner.path is None:
        more = fallback_planner(planner, segments=planner.segments + 8)
        more._scale = None
        if motion is not None:
            C, _, _ = guide.guess(motion, more.basis, more.K, T, more.N)
        else:
            _, C = more._guess(start, goal, T)
        more.set_scale(C, start, goal, T)
        L.note_guess(f"{more.segments} segments", more, C)
        L.attempt(f"{more.segments} segments, exact Hessian", more, more._pack(C, T),
                  "exact", last=True)
    return L.result()


def fallback_planner(planner, **kw):
    """Another planner for the same problem (more instants, more segments, ...) that never
    waits for gcc: with ``solver.compile: true`` it uses a cached library or compiles one in
    the background and runs interpreted meanwhile (``auto``).  Measured on c3_thin_cylinder
    with ``compile: true``: the more-segments planner of step 5, built with the time limit
    nearly spent, waited about 60 s for gcc past the limit (solve 224 s, limit 120 s)."""
    mode = planner.compile_mode
    return type(planner)(planner.problem, progress=planner.progress,
                         compile="auto" if mode is True else mode, **kw)


def _on_basis(plan, planner, start, goal) -> dict:
    """``plan``'s output splines as control points of ``planner``'s basis: as they are when
    the bases agree, else fitted (least squares, rest at the planner's start and goal) to the
    plan sampled on a grid four times the planner's control points."""
    b = plan.basis
    if (b.degree, b.segments) == (planner.basis.degree, planner.basis.segments):
        return plan.coeffs
    tau = np.linspace(0.0, 1.0, 4 * planner.basis.size)
    return {q: planner.basis.rest_fit(tau, b.evaluate(plan.coeffs[q], tau), start[q],
                                      None if goal is None else goal[q], planner.K,
                                      goal_free=goal is None)
            for q in planner.outputs}


def _homotopy(L, planner, x0, hessian):
    """Obstacles (and clearances) grown from HOMOTOPY[0] to full size, warm starts."""
    fam = planner.param_offsets.get("collision")
    cons = [c for c in planner.families if c.family == "collision"]
    if fam is None or not cons:
        return
    off, size = fam
    hessian = L.hessian(hessian)
    x, lam = x0, None
    t0, iters = time.perf_counter(), 0
    plan = None
    for s in HOMOTOPY:
        theta = planner.theta.copy()
        theta[off:off + size] = cons[0].params(scale=s)
        if s < 1.0:
            plan = planner.run(x, L.start, L.goal, L.hover, L.T, hessian, lam=lam,
                               deadline=L.share(), theta=theta)
            iters += plan.info["iterations"]
            if not plan.info["ipopt_success"]:
                plan.info["solve_time_s"] = time.perf_counter() - t0
                plan.info["iterations"] = iters
                plan.info.setdefault("success", False)
                L._record(f"obstacle homotopy (stopped at size {s:g})", plan)
                return
            x, lam = plan.x, plan.lam
        else:
            plan = planner.run(x, L.start, L.goal, L.hover, L.T, hessian, lam=lam,
                               deadline=L.share())
            iters += plan.info["iterations"]
            plan = planner.finish(plan, L.start, L.goal, L.hover, L.refine, L.deadline)
            plan.info["solve_time_s"] = time.perf_counter() - t0
            plan.info["iterations"] = iters
            L._record("obstacle homotopy (sizes " + ", ".join(f"{v:g}" for v in HOMOTOPY)
                      + f"), {hessian} Hessian", plan)


def _same(a: dict, b: dict) -> bool:
    if a is None or b is None:
        return a is b
    return set(a) == set(b) and all(np.array_equal(np.asarray(a[q]), np.asarray(b[q]))
                                    for q in a)
