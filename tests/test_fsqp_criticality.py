"""The feasible SQP's end judged by the QP model of the whole NLP (Planner.criticality, see
nlp.FSQP_CRITICAL_REL): a stopped run (jammed, time limit, trust region too small) at a
first-order optimum counts as converged; a reported success that a step along the model's
direction beats (a point meeting every row with a lower objective) does not.

Checked against IPOPT (exact Hessian, run to its own tolerance: its optimum has no predicted
decrease) and against the objective and rows evaluated at the points returned.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from cableplan.generator import generate_problem
from cableplan.planner import Planner
from cableplan.planner.ladder import first_point
from cableplan.planner.nlp import FSQP_CRITICAL_REL
from cableplan.problem import parse_problem

from conftest import ANCHORED_A4


@pytest.fixture(scope="module")
def anchored():
    """The anchored chain's planner, its feasible start (the guess, projected onto the rows)
    and the feasible SQP's plan from there."""
    d = copy.deepcopy(ANCHORED_A4)
    d.setdefault("solver", {}).update(compile=False, stationary=0.0)
    pl = Planner(parse_problem(d))
    start, goal, hover, T, x0, _ = first_point(pl)
    p = pl.parameters(start, goal, hover, T)
    x = x0 if pl.feasible(x0, p) else pl.project_feasible(x0, p)
    assert x is not None
    a = pl.run(x, start, goal, hover, T, "objective", max_iter=150, method="fsqp")
    assert a.info["ipopt_success"], a.info["status"]
    return pl, (start, goal, hover, T), p, x, a


def test_no_predicted_decrease_at_ipopts_optimum_and_much_at_the_guess(anchored):
    pl, (start, goal, hover, T), p, x, a = anchored
    b = pl.run(a.x, start, goal, hover, T, "exact", max_iter=300)
    assert b.info["ipopt_success"], b.info["status"]
    rel_b, _ = pl.criticality(b.x, p)
    rel_a, _ = pl.criticality(a.x, p)
    rel_x, d = pl.criticality(x, p)
    assert rel_b < 1e-5 and rel_a < 1e-5, (rel_a, rel_b)
    assert a.info["criticality"] == pytest.approx(rel_a)
    assert rel_x > 0.1, rel_x  # the guess: far from an optimum
    assert d.shape == x.shape and np.abs(d).max() > 1e-3


def test_a_stopped_run_at_the_optimum_has_converged_and_at_the_guess_has_not(anchored):
    pl, _, p, x, a = anchored
    at_opt = pl._fsqp_checked({"x": a.x.copy(), "ok": False, "f": a.info["objective"],
                               "status": "jammed (the objective unchanged over 25 "
                                         "iterations)", "iterations": 30}, p, resume=False)
    assert at_opt["ok"] and "first-order optimum" in at_opt["status"], at_opt["status"]
    at_guess = pl._fsqp_checked({"x": x.copy(), "ok": False, "f": float(pl.f_fun(x, p)),
                                 "status": "time limit", "iterations": 30}, p, resume=False)
    assert not at_guess["ok"] and at_guess["status"] == "time limit"
    assert at_guess["criticality"] > FSQP_CRITICAL_REL


def test_a_success_beaten_by_a_step_along_the_model_is_overturned(anchored):
    pl, _, p, x, a = anchored
    f0 = float(pl.f_fun(x, p))
    out = pl._fsqp_checked({"x": x.copy(), "ok": True, "f": f0, "status": "Solve_Succeeded",
                            "iterations": 3}, p, resume=False)
    assert not out["ok"] and out["status"].startswith("stopped short of an optimum")
    # the point returned meets every row and is better by more than the tolerance
    assert pl.feasible(out["x"], p)
    assert float(pl.f_fun(out["x"], p)) == pytest.approx(out["f"])
    assert out["f"] < f0 * (1 - FSQP_CRITICAL_REL)
    # a real success stands
    ok = pl._fsqp_checked({"x": a.x.copy(), "ok": True, "f": a.info["objective"],
                           "status": "Solve_Succeeded", "iterations": 4}, p)
    assert ok["ok"] and ok["status"] == "Solve_Succeeded"


def test_an_end_short_of_an_optimum_is_resumed_to_one(anchored):
    """A run jammed at the guess is resumed (DAQP's primal tolerance below the feasibility
    tolerance) and ends at the feasible SQP's optimum; its iterations are added."""
    pl, _, p, x, a = anchored
    f0 = float(pl.f_fun(x, p))
    out = pl._fsqp_checked({"x": x.copy(), "ok": False, "f": f0, "iterations": 30,
                            "status": "jammed (the objective unchanged over 25 iterations)"},
                           p)
    assert out["ok"] and "resumed from jammed" in out["status"], out["status"]
    assert out["criticality"] <= FSQP_CRITICAL_REL
    assert out["iterations"] == 30 + out["resumed"]["iterations"] > 30
    assert pl.feasible(out["x"], p)
    assert out["f"] == pytest.approx(a.info["objective"], rel=1e-3)
    # the resumed runs have a solver of their own, DAQP's tolerance changed
    assert pl.fsqp_solver(50, None, tight=True) is not pl.fsqp_solver(50, None)


def test_an_infeasible_stop_is_left_alone(anchored):
    pl, _, p, x, a = anchored
    far = a.x + 0.05
    assert not pl.feasible(far, p)
    out = pl._fsqp_checked({"x": far, "ok": False, "f": 0.0, "status": "time limit",
                            "iterations": 1}, p)
    assert not out["ok"] and "criticality" not in out and "resumed" not in out


@pytest.mark.extended  # about 26 s: the default run stays under 10 min on 2 cores
def test_generated_anchored_chain_whose_finer_grid_jams_at_its_optimum():
    """Generated suite s27 (class a, n 8, derivative order 14): the plan on 80 instants
    exceeds a limit between them, and the feasible SQP on the finer grid stops jammed (the
    objective unchanged for 25 iterations) at a first-order optimum.  Counted as converged
    it is solved in one attempt (before: every ladder attempt, to the 60 s limit)."""
    d = generate_problem(27, "suite").problem
    d["solver"] = {**d.get("solver", {}), "compile": False, "time_limit": 60}
    prob = parse_problem(d)
    plan = Planner(prob).solve()
    assert plan.info["verdict"] == "solved" and plan.info["optimal"], plan.info["status"]
    assert len(plan.info["attempts"]) == 1 and plan.info["iterations"] < 150
    assert plan.info["refinements"], "the 80-instant plan was refined"
    assert "first-order optimum" in plan.info["ipopt_status"], plan.info["ipopt_status"]
    assert plan.info["criticality"] <= FSQP_CRITICAL_REL
    chk = plan.check()
    assert all(chk[k] == 0.0 for k in ("thrust", "tilt", "tension", "body_rate",
                                       "separation", "floor")), chk
    S = plan.sample(np.linspace(0, plan.duration, 4000))
    assert S["tension"].min() >= prob.tension_min


def test_a_resumed_run_short_of_an_optimum_keeps_its_lower_point(anchored):
    """A resume cut by the attempt's iteration cap (one iteration left) ends at a point
    that meets every row with a lower objective, not at an optimum: the failed run keeps
    that point (before, the resumed run was dropped unless it reached an optimum)."""
    pl, _, p, x, a = anchored
    f0 = float(pl.f_fun(x, p))
    out = pl._fsqp_checked({"x": x.copy(), "ok": False, "f": f0, "iterations": 30,
                            "status": "jammed (the objective unchanged over 25 iterations)"},
                           p, max_iter=31)
    assert out["resumed"]["iterations"] == 1
    assert not out["ok"] and "resumed to objective" in out["status"], out["status"]
    assert out["f"] < f0 and out["f"] == pytest.approx(out["resumed"]["f"])
    assert pl.feasible(out["x"], p)
    assert float(pl.f_fun(out["x"], p)) == pytest.approx(out["f"])
    assert out["criticality"] == out["resumed"]["criticality"] > FSQP_CRITICAL_REL


def test_the_ladder_gives_any_feasible_guess_to_the_feasible_sqp(anchored):
    """The ladder's feasible_first: a guess that meets the rows gets a feasible-SQP attempt
    (recorded as one, its plan checked densely); a point that neither meets them nor can be
    projected onto them gets none."""
    from cableplan.planner.ladder import _Ladder
    pl, (start, goal, hover, T), p, x, a = anchored
    L = _Ladder(pl, start, goal, hover, T, refine=2)
    plan = L.feasible_first("a test guess", pl, x)
    assert plan is not None and L.attempts[-1]["strategy"] == "a test guess, feasible SQP"
    assert plan.info["method"] == "feasible SQP" and plan.info["success"]
    # the same optimum as the plain run's (the attempt screens rows and may refine)
    assert plan.info["objective"] == pytest.approx(a.info["objective"], rel=1e-2)
    assert all(plan.info["check"][k] == 0.0 for k in ("thrust", "tilt", "tension"))
    n = len(L.attempts)
    L.solved = None
    far = x + 5.0
    assert not pl.feasible(far, p) and pl.project_feasible(far, p) is None
    assert L.feasible_first("far away", pl, far) is None and len(L.attempts) == n
