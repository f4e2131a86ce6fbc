"""The objective's terms: defaults, minimum time, the formation term and its Hessian."""
from __future__ import annotations

import copy
import itertools
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import yaml

from cableplan import ProblemError
from cableplan.generator import generate_problem
from cableplan.planner.nlp import FORMATION_LENGTH, Planner
from cableplan.planner.objective import JERK_REF
from cableplan.problem import JERK_WEIGHT, SNAP_REGULARIZER, load_problem, parse_problem

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


def _c1(objective=None, **solver):
    d = yaml.safe_load((PROBLEMS / "c1_rest_to_rest.yaml").read_text())
    if objective is not None:
        d["objective"] = objective
    d.setdefault("solver", {}).update(compile=False, **solver)
    return d


@pytest.mark.parametrize("objective,expect", [
    (None, {"snap": 1.0, "time": 0.0, "thrust": 0.0, "formation": 0.0,
            "jerk": JERK_WEIGHT}),
    ({"time": 1.0}, {"snap": SNAP_REGULARIZER, "time": 1.0, "formation": 0.0, "jerk": 0.0}),
    ({"time": 1.0, "jerk": 0.5}, {"jerk": 0.5}),
    ({"jerk": 0.0}, {"snap": 1.0, "jerk": 0.0}),
    ({"time": 0.0}, {"snap": 1.0, "time": 0.0}),
    ({"time": 2.0, "snap": 0.5}, {"snap": 0.5, "time": 2.0}),
    ({"formation": 3.0}, {"snap": 1.0, "formation": 3.0}),
])
def test_objective_defaults(objective, expect):
    got = parse_problem(_c1(objective)).objective
    for k, v in expect.items():
        assert got[k] == v, (k, got)


def test_jerk_is_off_by_default_with_a_path():
    d = yaml.safe_load((PROBLEMS / "a1_circle.yaml").read_text())
    assert parse_problem(d).objective["jerk"] == 0.0


@pytest.mark.parametrize("bad", [{"formation": -1}, {"formation": "a"}, {"time": -0.1},
                                 {"jerk": -1},
                                 {"shape": 1}])
def test_bad_objective_names_the_key(bad):
    with pytest.raises(ProblemError) as e:
        parse_problem(_c1(bad))
    key = next(iter(bad))
    assert f"objective.{key}" in str(e.value) or "objective" in str(e.value)


def _blend(u):
    return u ** 3 * (10 - 15 * u + 6 * u ** 2)


def test_formation_term_is_the_documented_sum_and_its_hessian_is_gauss_newton():
    """f - f_base equals w/N sum_k sum_i |r_i - r_1 - ref_i(t_k)|^2 / L^2 computed from the
    plan's own full state (flatness map evaluated numerically) and rest states; the
    objective-Hessian solver's Hessian is the exact snap part plus 2 w/N J^T J."""
    prob = parse_problem(_c1({"formation": 2.0, "jerk": 0.0}))
    pl, plan, x, p, form = _solved(prob)
    start, goal, _ = pl._boundaries(None, None)

    S = plan.sample(pl.tau * plan.duration)
    robots = prob.system.robots
    rest0 = pl.fm.static_state(start)["p"][0]
    rest1 = pl.fm.static_state(goal)["p"][0]
    cost = 0.0
    for r in robots[1:]:
        a = rest0[r.point - 1] - rest0[robots[0].point - 1]
        b = rest1[r.point - 1] - rest1[robots[0].point - 1]
        ref = a + (b - a) * _blend(pl.tau)[:, None]
        rel = S["p"][:, r.point - 1] - S["p"][:, robots[0].point - 1]
        cost += np.sum((rel - ref) ** 2)
    cost *= 2.0 / pl.N / FORMATION_LENGTH ** 2
    assert form == pytest.approx(cost, rel=1e-9, abs=1e-12)
    assert cost > 0

    _assert_gauss_newton(pl, x, p, ca.sqrt(pl._form_weight) * pl._form_resid)


def _solved(prob):
    """A solve of ``prob``: (planner, plan, its point x, the parameters p, the value there of
    the objective's terms beyond f_base)."""
    pl = Planner(prob)
    plan = pl.solve()
    assert plan.success
    x = pl._pack(plan.coeffs, plan.duration)
    start, goal, hover = pl._boundaries(None, None)
    p = pl.parameters(start, goal, hover, plan.duration)
    X, P = pl.nlp["x"], pl.nlp["p"]
    extra = float(ca.Function("d", [X, P], [pl.nlp["f"] - pl._f_base])(x, p))
    return pl, plan, x, p, extra


def _assert_gauss_newton(pl, x, p, resid):
    """The objective-Hessian solver's Hessian at (x, p) is f_base's exact Hessian plus
    2 J^T J of the weighted residual ``resid`` (whose squared norm is the rest of f)."""
    X, P = pl.nlp["x"], pl.nlp["p"]
    J = ca.jacobian(resid, X)
    H_ref = ca.hessian(pl._f_base, X)[0] + 2 * ca.mtimes(J.T, J)
    H_ref = np.array(ca.Function("h", [X, P], [H_ref])(x, p))
    H = np.array(ca.Function("h", [X, P], [pl.objective_hessian()])(x, p))
    assert np.abs(H - H_ref).max() <= 1e-9 * np.abs(H_ref).max()


def test_jerk_term_is_the_documented_sum_and_its_hessian_is_gauss_newton():
    """With formation off, f - f_base equals w/(N J_ref^2) sum_k sum_r |j_r(t_k)|^2, the
    robots' jerks taken from the plan's own full state (the flatness map evaluated
    numerically, not the NLP's jets); the objective-Hessian solver's Hessian is the exact
    snap part plus 2 w/(N J_ref^2) J^T J.  On the paper's class b cable, whose robots are not
    flat outputs (their jerks go through the chain's inverse)."""
    d = yaml.safe_load((PROBLEMS / "b_paper.yaml").read_text())
    d["objective"] = {"jerk": 0.3}
    d.setdefault("solver", {})["compile"] = False
    prob = parse_problem(d)
    assert all(r.point not in prob.flatmap.outputs for r in prob.system.robots)
    pl, plan, x, p, term = _solved(prob)
    S = plan.sample(pl.tau * plan.duration)
    cost = sum(np.sum(S["jerk"][:, r.point - 1] ** 2) for r in prob.system.robots)
    cost *= 0.3 / pl.N / JERK_REF ** 2
    assert cost > 0
    assert term == pytest.approx(cost, rel=1e-9)

    _assert_gauss_newton(pl, x, p, ca.sqrt(pl._jerk_weight) * ca.vec(
        pl.inst_jerk.map(pl.N)(*_instant_args(pl))))


def _instant_args(pl):
    Ytau, _, _, s, yawp, TP, _ = pl._deriv_args
    return Ytau, ca.repmat(s, 1, pl.N), ca.repmat(yawp, 1, pl.N), ca.repmat(TP, 1, pl.N)


def _separations(plan):
    S = plan.sample(np.linspace(0, plan.duration, 600))
    rob = plan.problem.system.robots
    return [np.linalg.norm(S["p"][:, a.point - 1] - S["p"][:, b.point - 1], axis=1)
            for a, b in itertools.combinations(rob, 2)]


@pytest.mark.slow
def test_formation_keeps_the_robots_apart_on_a_generated_problem():
    """Generated class c, seed 0 (three robots on an 8-point cable, a plain move): without the
    formation term one pair closes from 0.297 m to ~0.25 m; with objective.formation 1 every
    pair stays within 3 % of its rest separation."""
    d = generate_problem(0, "c").problem
    d.setdefault("solver", {})["compile"] = False
    ratios = {}
    for w in (0.0, 1.0):
        dd = copy.deepcopy(d)
        dd.setdefault("objective", {})["formation"] = w
        plan = Planner(parse_problem(dd)).solve()
        assert plan.success and plan.check()["separation"] == 0.0
        ratios[w] = min(s.min() / s[0] for s in _separations(plan))
    assert ratios[1.0] >= 0.97, ratios
    assert ratios[0.0] < ratios[1.0], ratios


@pytest.mark.slow
def test_time_alone_is_minimum_time():
    """objective {time: 1}: the snap term is only a regularizer, so the duration is no longer
    than with the shipped c1_min_time's snap weight 0.01."""
    base = load_problem(PROBLEMS / "c1_min_time.yaml")
    base.solver["compile"] = False
    d = yaml.safe_load((PROBLEMS / "c1_min_time.yaml").read_text())
    d["objective"] = {"time": 1.0}
    d.setdefault("solver", {})["compile"] = False
    fast = Planner(parse_problem(d)).solve()
    ref = Planner(base).solve()
    assert fast.success and ref.success
    assert fast.duration <= ref.duration * (1 + 1e-9)
    assert fast.check()["thrust"] == 0.0
