"""The feasible SQP (``solver.feasible_sqp``, default on): the ladder's first attempt when the
initial point meets every row, or does once projected onto them.

Checked against physics and against IPOPT: the plan meets every limit on an independent dense
evaluation; every iterate the solver reported met every row (the property the method exists
for: an anchored chain's guess is feasible and interior-point steps left it); its point is a
local optimum IPOPT (exact Hessian, run to its own tolerance) does not improve on; the
projection moves an infeasible guess onto the rows by a small step and gives up (None) when no
small step can.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from cableplan.errors import ProblemError
from cableplan.generator import generate_problem
from cableplan.planner import Planner
from cableplan.planner.callbacks import FEASIBLE_TOL
from cableplan.planner.ladder import first_point
from cableplan.problem import parse_problem

from conftest import ANCHORED_A4


def _anchored(**solver):
    d = copy.deepcopy(ANCHORED_A4)
    d.setdefault("solver", {}).update(compile=False, **solver)
    return parse_problem(d)


def _feasible_start(pl):
    """The ladder's first point, projected onto the rows when it is not on them (this
    chain's guess is 2 cm short on a few rows)."""
    start, goal, hover, T, x0, _ = first_point(pl)
    p = pl.parameters(start, goal, hover, T)
    x = x0 if pl.feasible(x0, p) else pl.project_feasible(x0, p)
    assert x is not None and pl.feasible(x, p)
    return start, goal, hover, T, x


def test_its_iterates_all_meet_every_row():
    pl = Planner(_anchored())
    start, goal, hover, T, x0 = _feasible_start(pl)
    plan = pl.run(x0, start, goal, hover, T, "objective", max_iter=150, method="fsqp")
    assert plan.info["ipopt_success"] and plan.info["method"] == "feasible SQP"
    hist = pl._callback(None).history
    assert len(hist) >= 2
    assert max(v for _, v in hist) <= FEASIBLE_TOL, hist
    assert plan.info["objective"] < hist[0][0]  # it moved, downhill


def test_the_ladder_solves_the_anchored_chain_with_it_and_the_plan_meets_the_limits():
    prob = _anchored()
    plan = Planner(prob).solve()
    first = plan.info["attempts"][0]
    assert first["strategy"].endswith("feasible SQP") and first["status"] == "solved", first
    assert plan.success and plan.info["verdict"] == "solved" and plan.info["optimal"]
    S = plan.sample(np.linspace(0, plan.duration, 3000))
    assert S["tension"].min() >= prob.tension_min
    th = S["robots"]["r4"]["thrust"]
    assert th.max() <= 0.6 and th.min() >= 0.0
    assert S["robots"]["r4"]["tilt"].max() <= np.radians(45)


def test_ipopt_does_not_improve_on_its_optimum():
    """From the feasible SQP's point, exact-Hessian IPOPT run to its tolerance (no stationary
    stop) ends at the same objective: the point is a local optimum, not an early stop."""
    pl = Planner(_anchored(stationary=0.0))
    start, goal, hover, T, x0 = _feasible_start(pl)
    a = pl.run(x0, start, goal, hover, T, "objective", max_iter=150, method="fsqp")
    assert a.info["ipopt_success"], a.info["status"]
    b = pl.run(a.x, start, goal, hover, T, "exact", max_iter=300)
    assert b.info["ipopt_success"], b.info["status"]
    assert b.info["objective"] == pytest.approx(a.info["objective"], rel=1e-4)


def test_projection_onto_the_rows():
    """A generated detour guess a few mm inside an obstacle's margin is moved onto the rows by
    a step of about that size; a guess no small step can mend gives None."""
    d = generate_problem(28, "suite").problem
    d["solver"] = {**d.get("solver", {}), "compile": False}  # the generator's segments kept
    pl = Planner(parse_problem(d))
    start, goal, hover, T, x0, _ = first_point(pl)
    p = pl.parameters(start, goal, hover, T)
    short = -pl._margins(x0, p).min()
    assert short > 1e-3  # the guess is infeasible (collision rows)
    x = pl.project_feasible(x0, p)
    assert x is not None and pl.feasible(x, p)
    assert np.abs(x - x0).max() < 0.1
    # every free control point 3 m up: far outside what linearized steps mend
    far = x0 + 3.0
    assert pl.project_feasible(far, p, steps=2) is None


def test_the_ladder_projects_an_infeasible_guess_first():
    d = generate_problem(28, "suite").problem
    d["solver"] = {**d.get("solver", {}), "compile": False}
    plan = Planner(parse_problem(d)).solve()
    first = plan.info["attempts"][0]
    assert first["strategy"].endswith("projected, feasible SQP"), first
    assert plan.success and plan.check()["collision"] == 0.0


def test_option_off_gives_ipopt_and_bad_values_are_refused():
    plan = Planner(_anchored(feasible_sqp=False)).solve()
    assert all("feasible SQP" not in a["strategy"] for a in plan.info["attempts"])
    d = copy.deepcopy(ANCHORED_A4)
    d["solver"] = {"feasible_sqp": "yes"}
    with pytest.raises(ProblemError, match="solver.feasible_sqp"):
        parse_problem(d)


def test_nothing_reaches_stdout(capfd):
    """CasADi's feasiblesqpmethod prints debug lines whatever its options: silenced."""
    pl = Planner(_anchored())
    capfd.readouterr()
    start, goal, hover, T, x0 = _feasible_start(pl)
    pl.run(x0, start, goal, hover, T, "objective", max_iter=150, method="fsqp")
    out = capfd.readouterr().out
    assert out == "", out[:200]


def test_generated_anchored_two_robot_chain():
    """Generated suite s37 (class a, n 6, two robots, derivative order 10): the guess meets
    every limit and IPOPT's attempts all left it (each ran to the time limit in the suite
    benchmark); the feasible SQP solves it from the guess, and the plan meets every limit."""
    d = generate_problem(37, "suite").problem
    d["solver"] = {**d.get("solver", {}), "compile": False, "time_limit": 60}
    plan = Planner(parse_problem(d)).solve()
    first = plan.info["attempts"][0]
    assert first["strategy"].endswith(", feasible SQP") and first["status"] == "solved", first
    assert plan.info["verdict"] == "solved" and plan.info["optimal"]
    chk = plan.check()
    assert all(chk[k] == 0.0 for k in ("thrust", "tilt", "tension", "body_rate", "floor")), chk
