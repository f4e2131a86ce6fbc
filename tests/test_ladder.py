"""Verdicts and the recovery ladder: proven infeasible, not found, feasible but not optimal.

Every verdict is checked against the problem's own physics: a proof names a limit the rest
state really breaks (recomputed here from the statics), a ``not_found`` reports the violation of
the best candidate the ladder looked at (never a diverged iterate's), a fallback plan meets every
limit on an independent dense evaluation.
"""
from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from cableplan.equilibrium import rest_state
from cableplan.errors import InfeasibleError
from cableplan.planner import Planner
from cableplan.problem import parse_problem, rest_positions

from conftest import ANCHORED_A4

def _problem(**edits):
    d = copy.deepcopy(ANCHORED_A4)
    d["constraints"].pop("floor", None)
    for path, v in edits.items():
        node = d
        keys = path.split(".")
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node.setdefault(k, {})
        node[keys[-1]] = v
    return d


def test_infeasible_is_a_proof_the_rest_state_breaks_the_limit(tmp_path):
    d = _problem(**{"robots.0.thrust_max": 0.3})
    prob = parse_problem(d)
    # independently: the hover thrust of the start rest state
    P = rest_positions(prob, prob.start)
    hover = rest_state(prob.system, P)["robots"]["r4"]["thrust"][0]
    assert hover > 0.3
    with pytest.raises(InfeasibleError, match="thrust_max of r4"):
        Planner(prob).solve()
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(d))
    r = subprocess.run([sys.executable, "-m", "cableplan", "solve", str(f), "--out",
                        str(tmp_path / "out"), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 3, r.stderr
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["verdict"] == "infeasible" and s["attempts"] == []
    assert "thrust_max of r4" in s["proof"] and f"{hover:.4g}" in s["proof"]


def test_not_found_reports_the_best_candidate_not_a_diverged_iterate():
    # a body-rate limit no motion of 6 s can meet (nothing to prove at rest, where it is 0)
    prob = parse_problem(_problem(**{"robots.0.body_rate_max": 0.002,
                                     "solver.time_limit": 6.0}))
    plan = Planner(prob).solve()
    assert not plan.success and plan.info["verdict"] == "not_found"
    assert plan.status.startswith("not found") and "body_rate_max of r4" in plan.status
    att = plan.info["attempts"]
    assert len(att) >= 2 and all({"strategy", "status", "iterations", "time_s"} <= set(a)
                                 for a in att)
    # the figure reported is the best candidate's: no larger than any attempt's, and sane
    w = plan.info["check"]["body_rate"]
    assert np.isfinite(w) and w < 1.0
    scores = [a["violation"] for a in att if a.get("violation") is not None]
    S = plan.sample(np.linspace(0, plan.duration, 2000))
    omega = np.linalg.norm(S["robots"]["r4"]["omega"], axis=1).max()
    assert omega - 0.002 == pytest.approx(w, rel=0.05)
    assert w / 0.1 <= min(scores) + 1e-9


def test_a_feasible_guess_is_returned_when_no_solver_converges():
    prob = parse_problem(_problem(**{"solver.time_limit": 0.05}))
    plan = Planner(prob).solve()
    assert plan.success and plan.info["verdict"] == "solved"
    assert plan.info["optimal"] is False and "not optimal" in plan.status
    # independently of the planner's own check: every limit on a dense grid
    S = plan.sample(np.linspace(0, plan.duration, 3000))
    assert S["tension"].min() >= prob.tension_min
    th = S["robots"]["r4"]["thrust"]
    assert th.max() <= 0.6 and th.min() >= 0.0
    assert S["robots"]["r4"]["tilt"].max() <= np.radians(45)


def _progress_with(history):
    from cableplan.planner.callbacks import Progress
    cb = Progress(1, 1, 0, np.zeros(1), np.zeros(1), verbose=False)
    cb.reset(stall=True)
    cb.history = list(history)
    return cb


def test_stall_rule():
    """Stalled: infeasible after 200 iterations and not halved over the last 150; a slowly
    but steadily falling infeasibility, a feasible iterate or a short run are not."""
    flat = [(1.0, 0.5 + 0.01 * np.sin(k)) for k in range(220)]
    assert _progress_with(flat)._stalled()
    falling = [(1.0, 10.0 * 0.99 ** k) for k in range(400)]  # halves every ~69 iterations
    assert not _progress_with(falling)._stalled()
    assert not _progress_with(flat[:150])._stalled()
    assert not _progress_with(flat + [(1.0, 0.0)])._stalled()


def test_slow_exact_hessian_goes_on_with_limited_memory(monkeypatch):
    """An exact-Hessian attempt slower than SLOW_ITERATION_S per iteration is stopped and the
    ladder goes on with the limited-memory Hessian (here forced with a zero threshold on an
    anchored chain, whose first attempt uses the exact Hessian with ``solver.hessian:
    exact``); the plan still meets every limit."""
    from cableplan.planner import ladder
    monkeypatch.setattr(ladder, "SLOW_ITERATION_S", 0.0)
    d = copy.deepcopy(ANCHORED_A4)
    d.setdefault("solver", {}).update(compile=False, hessian="exact")
    plan = Planner(parse_problem(d)).solve()
    att = plan.info["attempts"]
    assert att[0]["status"].startswith("slow") and "exact Hessian" in att[0]["strategy"]
    assert "limited-memory Hessian" in att[1]["strategy"]
    assert not any("exact Hessian" in a["strategy"] for a in att[1:])
    assert plan.success and plan.info["verdict"] == "solved"
    chk = plan.check()
    assert all(chk[k] == 0.0 for k in ("thrust", "tilt", "tension", "floor"))


def test_initial_plan_on_another_basis_is_refitted():
    """``solve(initial=plan)`` with a plan of another B-spline basis (here 12 segments into a
    planner of 20) starts from the plan fitted onto the planner's basis: the first attempt is
    the initial plan's, and the result meets every limit."""
    d = copy.deepcopy(ANCHORED_A4)
    d.setdefault("solver", {})["compile"] = False
    prob = parse_problem(d)
    first = Planner(prob).solve()
    assert first.success
    pl = Planner(prob, segments=first.basis.segments + 8)
    plan = pl.solve(initial=first)
    assert plan.basis.segments == first.basis.segments + 8
    assert plan.info["attempts"][0]["strategy"].startswith("initial plan")
    assert plan.success and plan.info["verdict"] == "solved"
    chk = plan.check()
    assert all(chk[k] == 0.0 for k in ("thrust", "tilt", "tension", "floor"))


def test_stationary_rule():
    """Converged: feasible over the last STATIONARY_WINDOW (5) iterations and the objective
    moved less than ``stationary_rel`` (relative) over them; an infeasible iterate in the
    window, a larger move, or a short history is not."""
    flat = [(1.0, 0.3)] * 2 + [(f, 0.0) for f in (0.2260, 0.22595, 0.2259, 0.22585, 0.2258,
                                                    0.22578)]
    assert _progress_with(flat)._stationary()  # 2.2e-4 over the last 5: 9.7e-4 relative
    cb = _progress_with(flat)
    cb.stationary_rel = 1e-4
    assert not cb._stationary()
    assert not _progress_with(flat[:-1] + [(0.2259, 1e-3)])._stationary()
    assert not _progress_with(flat[:-1] + [(0.2, 0.0)])._stationary()
    assert not _progress_with(flat[-5:])._stationary()
    assert not _progress_with(flat[:-1])._stationary()  # the 6-th last is 1.0
    # an exact-Hessian solve: a tenth of the change over 10 iterations
    cb = _progress_with([(0.5, 0.0)] * 6 + [(0.2259, 0.0)] * 5)
    cb.linear = False
    assert not cb._stationary()
    cb.history = [(0.22592, 0.0)] + [(0.2259, 0.0)] * 10
    assert cb._stationary()  # 9e-5 relative over 10
    cb.history = [(0.2262, 0.0)] + [(0.2259, 0.0)] * 10
    assert not cb._stationary()  # 1.3e-3


def test_stationary_zero_runs_to_ipopt_tol():
    """``solver.stationary: 0`` turns the stop off: the solve ends on IPOPT's own test."""
    d = copy.deepcopy(ANCHORED_A4)
    d["solver"] = {"compile": False, "stationary": 0}
    planner = Planner(parse_problem(d))
    cb = planner._callback()
    assert not cb.stop_when_stationary
    plan = planner.solve()
    assert plan.success and "stationary" not in plan.info["status"]


def test_divergence_rule():
    """Diverged: the violation above DIVERGED (1, in the rows' units) and above 100 times the
    first iterate's; a start already that far off, or a modest excursion, is not."""
    assert _progress_with([(1.0, 0.0), (1.0, 0.5), (1.0, 3.2)])._diverged()
    assert not _progress_with([(1.0, 0.0), (1.0, 0.19)])._diverged()
    assert not _progress_with([(1.0, 0.05), (1.0, 3.0)])._diverged()
    assert _progress_with([(1.0, 0.05), (1.0, 6.0)])._diverged()
    assert not _progress_with([])._diverged()


def test_a_diverging_objective_hessian_attempt_hands_over_to_the_exact_hessian(monkeypatch):
    """An objective-Hessian attempt that diverges (here: declared diverged at its first
    iterate, the rule itself is tested above) stops, and the exact Hessian from the same guess
    solves the anchored chain; the plan meets every limit on the dense check."""
    from cableplan.planner import callbacks
    monkeypatch.setattr(callbacks.Progress, "_diverged", lambda self: len(self.history) >= 2)
    d = copy.deepcopy(ANCHORED_A4)
    # IPOPT's ladder alone (the feasible SQP, first by default, solves this chain)
    d.setdefault("solver", {}).update(compile=False, feasible_sqp=False)
    plan = Planner(parse_problem(d)).solve()
    att = plan.info["attempts"]
    assert att[0]["status"].startswith("diverged") and "objective Hessian" in att[0]["strategy"]
    assert att[0]["iterations"] <= 2
    assert "exact Hessian" in att[1]["strategy"]
    assert plan.success and plan.info["verdict"] == "solved" and plan.info["optimal"]
    chk = plan.check()
    assert all(chk[k] == 0.0 for k in ("thrust", "tilt", "tension", "floor"))


def test_no_attempt_exceeds_max_iter():
    """``solver.max_iter`` bounds every attempt of the ladder, the later objective-Hessian
    attempts (straight through, after the detour) included."""
    from tests.test_frontend import C1_BLOCKED
    d = copy.deepcopy(C1_BLOCKED)
    d["solver"] = {"compile": False, "max_iter": 3, "time_limit": 8}
    plan = Planner(parse_problem(d)).solve()
    att = plan.info["attempts"]
    assert any("straight through" in a["strategy"] for a in att), att
    assert all(a["iterations"] <= 3 for a in att), att


def test_fallback_planners_never_wait_for_gcc(tmp_path, monkeypatch):
    """With solver.compile: true, building a planner waits for gcc.  The ladder's fallback
    planners (more instants, more segments) are built while the time limit runs, so they must
    not wait: with nothing cached they run interpreted while gcc builds in the background
    (c3_thin_cylinder's more-segments planner waited about 60 s past its time limit)."""
    import time

    from cableplan.planner.ladder import fallback_planner
    d = _problem()
    d.setdefault("solver", {})["compile"] = True
    pl = Planner(parse_problem(d))
    assert pl.derivs.compiled
    monkeypatch.setenv("CABLEPLAN_CACHE", str(tmp_path))  # an empty cache: nothing is built
    monkeypatch.setenv("CABLEPLAN_BACKGROUND_COMPILE", "1")
    t0 = time.monotonic()
    more = fallback_planner(pl, segments=pl.segments + 8)
    finer = fallback_planner(pl, samples=2 * pl.N, segments=pl.segments)
    assert not more.derivs.compiled and more.derivs.pending
    assert not finer.derivs.compiled and finer.derivs.pending
    assert more.compile_mode == finer.compile_mode == "auto"
    assert more.N == pl.N and finer.N == 2 * pl.N and more.segments == pl.segments + 8
    while not (more.derivs.library_ready() and finer.derivs.library_ready()):
        assert time.monotonic() - t0 < 300, "background compile did not finish"
        time.sleep(0.5)


def test_first_guess_with_given_segments_takes_the_taut_detour_when_the_shortcut_breaks():
    """Generated suite s38 (class a, n 7, order 12, ``solver.segments: 32`` given, so the
    planner prepares no guide of its own): the straight motion is blocked, the front end's
    shortcut detour fitted on the 32 segments asks kilonewtons of a robot, its taut detour
    meets every limit.  The ladder's first guess is the taut one, as the planner's own guide
    would choose (Guide.detour); before, the shortcut's guess was used unchecked."""
    from cableplan.generator import generate_problem
    from cableplan.planner.guide import violation_score
    from cableplan.plan import Plan, dense_check
    from cableplan.planner.ladder import primary_guess
    d = generate_problem(38, "suite").problem
    d["solver"] = {**d.get("solver", {}), "compile": False}
    prob = parse_problem(d)
    pl = Planner(prob)
    assert pl.guide is None and pl.segments == 32
    start, goal, _ = pl._boundaries(None, None)
    T = prob.duration
    guide, motion, strategy, C0 = primary_guess(pl, start, goal, T)
    assert guide.blocked and motion.kind == "detour" and motion.taut, strategy
    def score(C):
        plan = Plan(prob, pl.basis, C, T, info={"samples": pl.N})
        return violation_score(dense_check(plan), prob.tension_min)
    assert score(C0) == 0.0  # the taut detour's guess: every limit met on the dense grid
    shortcut = guide.motion("detour")
    Cs, _, _ = guide.guess(shortcut, pl.basis, pl.K, T, pl.N)
    assert score(Cs) > 1e3


@pytest.mark.slow
def test_the_jerk_term_lets_an_order_12_chain_converge_without_swinging_between_instants():
    """Generated suite s38 (anchored, n 7, robots on 4 and 7, order 12, a sphere on the way):
    with snap alone, the feasible SQP from the taut detour met every row at the 80 instants
    but tilted cf2 96 deg midway between two of them (limit 30.1 deg), jammed, and no attempt
    converged in 60 s.  With the default jerk term the same run converges to a first-order
    optimum (its criticality near zero) whose plan passes the dense check on a grid 37x finer
    than the instants, its snap below the guess's."""
    from cableplan.generator import generate_problem
    from cableplan.plan import dense_check
    from cableplan.planner.ladder import first_point
    from cableplan.planner.nlp import FSQP_MAX_ITER
    d = copy.deepcopy(generate_problem(38, "suite").problem)
    d["solver"] = {**d.get("solver", {}), "compile": False}
    prob = parse_problem(d)
    assert prob.objective["jerk"] > 0 and prob.flatmap.order == 12
    pl = Planner(prob)
    start, goal, hover, T, x0, strategy = first_point(pl)
    assert "taut" in strategy
    plan = pl.run(x0, start, goal, hover, T, "objective", method="fsqp",
                  max_iter=FSQP_MAX_ITER)
    assert plan.info["ipopt_success"], plan.info["status"]
    assert plan.info["criticality"] < 1e-2
    chk = dense_check(plan, samples=3000)
    assert all(chk[f] == 0.0 for f in ("thrust", "tilt", "tension", "collision",
                                        "separation", "floor", "body_rate")), chk
    p = pl._params(start, goal, T)
    assert float(pl.snap_fun(plan.x, p)) < float(pl.snap_fun(x0, p))
