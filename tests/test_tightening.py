"""What the planner does when a solve's plan is nearly right: a row of the NLP a little past its
bound between collocation instants (re-solved with that row tightened), a projection onto the
rows that cannot push every nearly active row inside (pushes only the violated ones), a
feasible SQP that stops accepting steps (stopped).

Checked against independent numbers: the rows' limits against the problem's own limits, the
excess on the dense grid against the plan sampled by :meth:`Plan.sample`, the projection on a
two-variable system solved by hand.
"""
from __future__ import annotations

import copy
import types
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from cableplan.planner import Planner
from cableplan.planner import callbacks as cbm
from cableplan.planner.constraints.thrust import ThrustConstraint
from cableplan.planner.constraints.tilt import TiltConstraint
from cableplan.planner.nlp import PROJECT_PUSH_M
from cableplan.planner.refine import row_excess
from cableplan.problem import load_problem

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


@pytest.fixture(scope="module")
def c1():
    prob = load_problem(PROBLEMS / "c1_rest_to_rest.yaml")
    planner = Planner(prob)
    plan = planner.solve()
    assert plan.success
    return prob, planner, plan


def test_the_rows_limits_are_the_problems_own_limits(c1):
    prob, planner, _ = c1
    lb, ub = planner.instant_rows
    lb0, ub0 = planner.limit_rows
    fam = np.array(planner.row_family)
    robots = prob.system.robots
    # thrust rows: [thrust_min, thrust_max] of each robot, the NLP's a margin inside
    th = np.flatnonzero(fam == "thrust")
    np.testing.assert_allclose(lb0[th], [r.thrust_min for r in robots])
    np.testing.assert_allclose(ub0[th], [r.thrust_max for r in robots])
    # tilt rows: cos(tilt) >= cos(tilt_max)
    tl = np.flatnonzero(fam == "tilt")
    np.testing.assert_allclose(lb0[tl], [np.cos(r.tilt_max) for r in robots])
    fin = np.isfinite(lb0)
    assert np.all(lb[fin] >= lb0[fin]) and np.all(ub[np.isfinite(ub0)] <= ub0[np.isfinite(ub0)])
    assert np.any(lb[fin] > lb0[fin])  # the margins are there
    # the families' margins are untouched (class attributes, no instance copy left)
    for c in planner.families:
        assert "margin" not in vars(c)
    assert ThrustConstraint.margin == 0.005 and TiltConstraint.margin == 0.002


def test_the_row_excess_is_how_far_the_sampled_plan_goes_past_a_bound(c1):
    """With cf1's thrust bound set at the 90 % quantile of the plan's thrust, the excess is
    the sampled thrust's peak above that level; every other row keeps its own (zero for a
    plan that passed the dense check with its margins, within the dense grid)."""
    _, planner, plan = c1
    fam = np.array(planner.row_family)
    n = 801
    S = plan.sample(np.linspace(0.0, plan.duration, n))
    thrust = S["robots"]["cf1"]["thrust"][1:-1]
    level = float(np.quantile(thrust, 0.9))
    first = np.flatnonzero(fam == "thrust")[0]
    base_lo, base_hi = row_excess(planner, plan, n=n)
    lb, ub = (b.copy() for b in planner.instant_rows)
    ub[first] = level
    saved = planner.instant_rows
    planner.instant_rows = (lb, ub)
    try:
        lo, hi = row_excess(planner, plan, n=n)
    finally:
        planner.instant_rows = saved
    assert hi[first] == pytest.approx(thrust.max() - level, rel=1e-6, abs=1e-9)
    others = np.arange(fam.size) != first
    np.testing.assert_array_equal(lo, base_lo)
    np.testing.assert_array_equal(hi[others], base_hi[others])
    assert np.all(lo >= 0) and np.all(hi >= 0)


def _toy(lb, ub):
    """A planner-shaped stand-in for :meth:`Planner.project_feasible`: two variables, the
    rows g = (x0 + x1, x0 + x1) with the bounds ``lb``, ``ub``."""
    x = ca.MX.sym("x", 2)
    g = ca.vertcat(x[0] + x[1], x[0] + x[1])
    fake = types.SimpleNamespace(
        nx=2, _proj=None, lbg=np.asarray(lb, float), ubg=np.asarray(ub, float),
        lbx=-np.inf * np.ones(2), ubx=np.inf * np.ones(2),
        jac_g=ca.Function("jac_g", [x, ca.MX.sym("p", 0)], [g, ca.jacobian(g, x)]))
    fake._margins_of = lambda gv: Planner._margins_of(fake, gv)
    return fake


def test_a_projection_whose_push_conflicts_pushes_only_the_violated_rows():
    """Row 1 (x0 + x1 >= 1) is violated by 5e-7 (more than FEASIBLE_TOL, less than DAQP's
    primal tolerance, 1e-6); row 2
    (x0 + x1 <= 1 + PUSH/2) is nearly active.  Pushing both PROJECT_PUSH_M inside is
    infeasible, the plain linearized step is within DAQP's tolerance of where it starts
    (measured: it returned the point unmoved), so the projection pushes row 1 alone, less
    far, and lands between the two bounds."""
    push = PROJECT_PUSH_M
    fake = _toy([1.0, -np.inf], [np.inf, 1.0 + push / 2])
    x0 = np.array([0.5, 0.5 - 5e-7])
    x = Planner.project_feasible(fake, x0, np.zeros(0))
    assert x is not None
    s = x.sum()
    assert 1.0 <= s <= 1.0 + push / 2
    # the smallest move: along the rows' common gradient (1, 1)
    d = x - x0
    assert d[0] == pytest.approx(d[1], rel=1e-6)


def test_a_projection_with_no_feasible_step_gives_up():
    fake = _toy([1.0, -np.inf], [np.inf, 0.5])  # x0 + x1 >= 1 and <= 0.5
    assert Planner.project_feasible(fake, np.array([0.5, 0.5 - 1e-3]), np.zeros(0)) is None


def _progress(history):
    cb = types.SimpleNamespace(history=history)
    return cbm.Progress._frozen(cb)


def test_a_feasible_sqp_is_jammed_only_when_its_objective_has_not_moved_for_the_window():
    w = cbm.FROZEN_WINDOW
    moving = [(1.0 - 0.01 * k, 0.0) for k in range(5)]
    frozen = moving + [(0.95, 0.0)] * (w + 1)
    assert _progress(frozen)
    assert not _progress(moving + [(0.95, 0.0)] * w)  # one iteration short
    assert not _progress(frozen[:-1] + [(0.95 * (1 - 1e-9), 0.0)])  # it moved
    assert not _progress(frozen[:-3] + [(0.95, 1e-3)] + frozen[-2:])  # infeasible on the way


def test_a_tension_dip_between_instants_is_fixed_by_tightening_the_row():
    """Generated suite seed 79 (an anchored chain): the feasible SQP's plan dips 4.5 % under
    tension_min between two instants.  The same NLP with that row's bound raised by twice
    the dip converges in a few iterations to a plan that passes the dense check, with about
    the same objective."""
    from cableplan.generator import generate_problem
    from cableplan.plan import dense_check
    from cableplan.planner.ladder import first_point
    from cableplan.planner.nlp import FSQP_MAX_ITER
    from cableplan.planner.refine import tightened_resolve
    from cableplan.problem import parse_problem

    d = copy.deepcopy(generate_problem(79, "suite").problem)
    d.setdefault("solver", {})["compile"] = False
    # without the robots' jerk term (with it, the default, this plan does not dip)
    d.setdefault("objective", {})["jerk"] = 0.0
    pl = Planner(parse_problem(d))
    start, goal, hover, T, x0, _ = first_point(pl)
    p = pl.parameters(start, goal, hover, T)
    assert pl.feasible(x0, p)
    plan = pl.run(x0, start, goal, hover, T, "objective", method="fsqp", max_iter=FSQP_MAX_ITER)
    chk = dense_check(plan)
    plan.info["check"] = chk
    assert plan.info["ipopt_success"]
    tmin = pl.problem.tension_min
    assert 0 < chk["tension"] < 0.1 * tmin, chk["binding"]  # a small dip
    lo, hi = row_excess(pl, plan)
    fam = np.array(pl.row_family)
    assert "tension" in set(fam[(lo > 0) | (hi > 0)])  # (a tilt row eats into its margin)
    lbg0 = pl.lbg.copy()
    fixed = tightened_resolve(pl, plan, start, goal, hover)
    assert fixed is not None and fixed.info["success"]
    np.testing.assert_array_equal(pl.lbg, lbg0)  # the NLP's own bounds are back
    after = dense_check(fixed)
    assert all(after[k] == 0 for k in ("thrust", "tilt", "tension", "separation", "floor"))
    S = fixed.sample(np.linspace(0.0, fixed.duration, 1501))
    assert S["tension"].min() >= tmin  # independently sampled
    assert fixed.info["objective"] == pytest.approx(plan.info["objective"], rel=1e-3)
    r = fixed.info["refinements"][0]["tightened"]
    assert r[-1]["status"] == "solved" and r[-1]["iterations"] < 20
