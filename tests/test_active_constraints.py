"""Every constraint family where it is active at the optimum.

Each case solves a problem twice: without the limit under test (or with a loose one), which
gives the plan's own extreme of the quantity, then with the limit set between that extreme
and the value at rest.  The first plan breaks the new limit, so the second can only meet it by
riding it or by moving away from it: the test checks that the second plan meets the limit
on the dense grid, that it rides it (its extreme within a small fraction of the gap from the
limit; not for the floor and the robots' separation, whose constrained solves reach other
local optima, see there) and, for the cable tension, on the segment the case is
about.  Dropping that family's rows from the NLP (or the
rows of one segment) makes the case fail: the plan would stay at the first plan's extreme.
"""
from __future__ import annotations

import copy
import itertools
from pathlib import Path

import numpy as np
import pytest
import yaml

from cableplan.planner import Planner
from cableplan.planner.constraints import BodyRateConstraint, TensionConstraint
from cableplan.problem import parse_problem

from conftest import ANCHORED_A4

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
#: how close to the limit the constrained plan's extreme must be, as a fraction of the gap
#: between the free plan's extreme and the limit (the NLP's row margins are far smaller)
RIDE = 0.15


def _solve(d, initial=None):
    """Solve ``d``; ``initial``: a plan to start from (the free plan: the constrained solve
    then finds the optimum next to it, in the same homotopy class)."""
    d = copy.deepcopy(d)
    d.setdefault("solver", {})["compile"] = False
    # a time limit no solve here gets near: with the default 120 s, the ladder's exact-Hessian
    # attempt (half of what is left) stopped at its 60 s share on a loaded machine (the free
    # plan of test_separation_binds takes 118 exact iterations, 26 s when idle) and returned
    # another plan; the outcome of the test must not depend on the load
    d["solver"].setdefault("time_limit", 900.0)
    plan = Planner(parse_problem(d)).solve(initial=initial)
    assert plan.success, plan.status
    return plan


def _dense(plan, n=2000):
    return plan.sample(np.linspace(0.0, plan.duration, n))


def _c1(**task):
    d = yaml.safe_load((PROBLEMS / "c1_rest_to_rest.yaml").read_text())
    d["constraints"].pop("obstacles", None)
    d["task"].update(task)
    return d


def _ride(free, limit, got, lower=True, margin=0.0):
    """``got`` meets ``limit`` (a lower bound if ``lower``) and rides it, within the NLP's own
    row ``margin`` (the rows are tightened by it, see planner/constraints) plus RIDE of the gap;
    ``free`` breaks it."""
    gap = abs(limit - free)
    if lower:
        assert free < limit <= got + 1e-12, (free, limit, got)
        assert got - limit <= margin + RIDE * gap, (free, limit, got)
    else:
        assert free > limit >= got - 1e-12, (free, limit, got)
        assert limit - got <= margin + RIDE * gap, (free, limit, got)


def _tension_case(d, segment, frac=0.5):
    """Raise tension_min to ``frac`` of the way from the free plan's lowest tension of
    ``segment`` (an index of ``S["tension"]``) to its rest value; the constrained plan rides
    it on that segment."""
    free_plan = _solve(d)
    free = _dense(free_plan)["tension"]
    t_free, t_rest = free[:, segment].min(), min(free[0, segment], free[-1, segment])
    assert free.min(axis=0).argmin() == segment  # the case's segment is the slackest one
    limit = t_free + frac * (t_rest - t_free)
    d2 = copy.deepcopy(d)
    d2.setdefault("constraints", {})["tension_min"] = float(limit)
    plan = _solve(d2, initial=free_plan)
    T = _dense(plan)["tension"]
    assert plan.check()["tension"] == 0.0
    _ride(t_free, limit, T[:, segment].min(),
          margin=TensionConstraint.margin * limit + 1e-5)
    assert T.min(axis=0).argmin() == segment


def test_anchor_segment_tension_binds():
    """Class a (anchored n = 4): a quick sideways move of the robot slackens the anchor
    segment (the free plan rides the loose 1 mN limit there)."""
    d = copy.deepcopy(ANCHORED_A4)
    d["task"] = {"duration": 2.5, "start": {"robots": {"r4": [0.35, -0.2, 0.4]}},
                 "goal": {"robots": {"r4": [0.35, 0.2, 0.4]}}}
    _tension_case(d, 0)  # index 0: the anchor segment


def _free_end(first: bool):
    """Class b, n = 3, one robot; the free end is point 1 (``first``) or point 3."""
    robot, end = (3, 1) if first else (1, 3)
    return {"name": "b3", "cable": {"points": 3, "mass": 0.004, "rest_length": 0.2,
                                    "stiffness": 8.0, "damping": 0.002},
            "robots": [{"name": "r", "point": robot, "mass": 0.032, "thrust_max": 0.6}],
            "task": {"duration": 1.4, "start": {"robots": {"r": [0.0, 0.0, 1.2]}},
                     "goal": {"robots": {"r": [0.0, 0.0, 0.9]}}},
            "constraints": {"tension_min": 0.001}}, 0 if first else 1


@pytest.mark.parametrize("first", [True, False], ids=["first segment", "last segment"])
def test_end_segment_tension_binds(first):
    """Class b: the segment at the free end holds one point's weight only; a quick descent
    of the robot slackens it."""
    d, segment = _free_end(first)
    _tension_case(d, segment, frac=0.25)


def test_body_rate_binds():
    """c1 in 2.2 s: body_rate_max set below the free plan's peak body rate."""
    d = _c1(duration=2.2)
    names = [r["name"] for r in d["robots"]]
    for r in d["robots"]:
        r.pop("body_rate_max", None)

    def peak(plan):
        S = _dense(plan)
        return max(np.linalg.norm(S["robots"][nm]["omega"], axis=1).max() for nm in names)

    free = _solve(d)
    w_free = peak(free)
    limit = 0.85 * w_free
    for r in d["robots"]:
        r["body_rate_max"] = float(limit)
    plan = _solve(d, initial=free)
    assert plan.check()["body_rate"] == 0.0
    _ride(w_free, limit, peak(plan), lower=False, margin=BodyRateConstraint.margin * limit)


@pytest.mark.slow
def test_separation_binds():
    """c1 turning its formation by 90 deg: straight output moves bring the robots closer
    mid-way; robot_separation_min set between that and the rest separation."""
    d = _c1(duration=3.0)
    # the 0.4 m pair turned by 90 deg about z: straight moves would bring it to 0.28 m
    d["task"]["goal"]["robots"] = {"cf1": [0.5, 0.0, 1.0], "cf2": [0.9, 0.0, 1.0]}
    d["constraints"]["robot_separation_min"] = 0.05

    def closest(plan):
        S = _dense(plan)
        P = S["p"]
        rob = plan.problem.system.robots
        return min(np.linalg.norm(P[:, a.point - 1] - P[:, b.point - 1], axis=1).min()
                   for a, b in itertools.combinations(rob, 2))

    free = _solve(d)
    s_free, s_rest = closest(free), 0.4
    assert s_free < s_rest - 0.02, s_free
    limit = 0.5 * (s_free + s_rest)
    d["constraints"]["robot_separation_min"] = float(limit)
    plan = _solve(d, initial=free)
    assert plan.check()["separation"] == 0.0  # the free plan breaks the limit: the rows act
    got = closest(plan)
    # the chain's feasible set is not convex and this solve has several local optima: it rode
    # the limit in earlier CI runs; on this machine it kept the robots at their rest
    # separation (0.400 m, objective 0.409) with the planner of 5dda9e6 and after it, and at
    # 0.362 m (objective 0.628, limit 0.335) with MUMPS's QAMD ordering, which changes
    # IPOPT's iterates.  Each meets the limit, and the free plan, which the solve starts
    # from and which is a converged solve of the same NLP without these rows, would stay at
    # s_free without them: the rows act.  A plan between the limit and the rest separation
    # must be a converged one (IPOPT's own optimum, not a feasible point at the time limit).
    assert limit - 1e-12 <= got, (s_free, limit, got)
    assert plan.info["optimal"], plan.status


@pytest.mark.slow
def test_floor_binds():
    """The paper's class b cable (robots on 2 and 5, the free end 1) moved 0.4 m sideways in
    4 s with its output point 3 pinned 0.2 m below its rest height mid-way: without a floor,
    the plan takes robot 5 below the ground; the floor, set half-way between that and the rest
    shapes' lowest point, is met and ridden."""
    from cableplan.planner.constraints.floor import FloorConstraint
    d = yaml.safe_load((PROBLEMS / "b_paper.yaml").read_text())
    d["task"] = {"duration": 4.0,
                 "start": {"robots": {"cf1": [0.6, 0.0, 1.2], "cf2": [1.4, 0.0, 1.2]}},
                 "goal": {"robots": {"cf1": [0.6, 0.4, 1.2], "cf2": [1.4, 0.4, 1.2]}},
                 "waypoints": [{"t": 2.0, "point": 3, "position": [0.9, 0.2, 0.5]}]}
    d["constraints"]["robot_separation_min"] = 0.05
    d["constraints"]["floor"] = None
    # snap alone (with the default jerk term the robots' swing below the ground costs more
    # than the pinned point's detour)
    d.setdefault("objective", {})["jerk"] = 0.0

    def lowest(plan):
        return _dense(plan)["p"][..., 2].min()

    free = _solve(d)
    S = _dense(free)
    z_free, z_rest = lowest(free), min(S["p"][0, :, 2].min(), S["p"][-1, :, 2].min())
    assert z_free < z_rest - 0.3, (z_free, z_rest)
    limit = 0.5 * (z_free + z_rest)
    d["constraints"]["floor"] = float(limit)
    plan = _solve(d, initial=free)
    assert plan.check()["floor"] == 0.0  # the free plan breaks the floor: the rows act
    got = lowest(plan)
    # ridden, or another local optimum between the floor and the rest shapes' lowest point
    # (measured on this machine: 0.425 m, floor 0.307 m, rest 0.698 m): the rows pushed the
    # plan up from z_free, which the solve starts from
    assert limit - FloorConstraint.margin <= got < z_rest, (z_free, limit, got, z_rest)
    if got > limit + 0.5 * (z_rest - limit):
        raise AssertionError(("neither ridden nor shaped by the floor", z_free, limit, got))
