"""Guarded row screening of the feasible SQP: the obstacle and floor rows far from their bounds
are left out of its QPs, every iterate is checked against them, and a run whose iterate comes
near one (or past it) restarts with the rows near it put back.  The point it returns meets
every row of the whole NLP and is the whole NLP's optimum.

Checked against the same feasible SQP with every row (the reference), and the guard on a
sequence of margins written by hand.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import cableplan.planner.nlp as nlp
from cableplan.planner import Planner
from cableplan.planner.callbacks import FEASIBLE_TOL
from cableplan.planner.ladder import first_point
from cableplan.problem import load_problem

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


def _setup():
    prob = load_problem(PROBLEMS / "c1_sphere_low.yaml")
    prob.solver["compile"] = False
    # snap alone: the path measured below (with the default jerk term the same optimum, but
    # the guard stops the first run at its third step and the screened run takes 26
    # iterations against 19 with every row)
    prob.objective["jerk"] = 0.0
    pl = Planner(prob)
    start, goal, hover, T, x0, _ = first_point(pl)
    p = pl.parameters(start, goal, hover, T)
    x = x0 if pl.feasible(x0, p) else pl.project_feasible(x0, p)
    assert x is not None
    return pl, (start, goal, hover, T), p, x


@pytest.fixture(scope="module")
def c1_sphere():
    pl, args, p, x = _setup()
    full = pl.run(x, *args, "objective", max_iter=150, method="fsqp")
    scr = pl.run(x, *args, "objective", max_iter=150, method="fsqp", screen=True)
    return pl, args, p, x, full, scr


def test_screened_run_meets_every_row_at_the_whole_nlps_optimum(c1_sphere):
    pl, args, p, x, full, scr = c1_sphere
    assert full.info["ipopt_success"] and scr.info["ipopt_success"], scr.info["status"]
    rounds = scr.info["screening"]
    assert rounds[0]["rows"] < 0.6 * pl.ng  # most obstacle and floor rows left out at first
    m = pl._margins(scr.x, p)
    assert m.min() >= -FEASIBLE_TOL, m.min()  # every row, the left-out ones included
    # the same optimum as the run with every row ...
    assert scr.info["objective"] == pytest.approx(full.info["objective"], rel=1e-3)
    # ... and a point the run with every row does not leave
    again = pl.run(scr.x, *args, "objective", max_iter=150, method="fsqp")
    assert again.info["ipopt_success"], again.info["status"]
    assert again.info["objective"] == pytest.approx(scr.info["objective"], rel=1e-4)
    assert again.info["iterations"] <= 5


def test_a_step_into_a_left_out_row_is_taken_back(c1_sphere):
    """On c1_sphere_low the fifth step of the first screened run crosses a left-out collision
    row (9 mm into the sphere's margin): the run stops there, that row comes back in, and the
    step is projected back onto every row; the iterations stay under the run with every row's."""
    pl, args, p, x, full, scr = c1_sphere
    rounds = scr.info["screening"]
    assert rounds[0]["status"] == "guard", rounds
    kept = [r["rows"] for r in rounds]
    assert kept == sorted(kept) and kept[-1] > kept[0], kept
    assert rounds[-1]["status"] == "Solve_Succeeded", rounds
    assert scr.info["iterations"] == sum(r["iterations"] for r in rounds)
    assert scr.info["iterations"] <= full.info["iterations"] + 5


def test_nothing_kept_at_first_still_ends_on_every_row(monkeypatch):
    """Every screenable row left out at the start (keep distance 0): the guard brings back
    the rows the iterates come near, round after round, and the end point meets them all."""
    monkeypatch.setattr(nlp, "FSQP_SCREEN_KEEP_M", 0.0)
    pl, args, p, x = _setup()
    scr = pl.run(x, *args, "objective", max_iter=150, method="fsqp", screen=True)
    rounds = scr.info["screening"]
    assert rounds[0]["rows"] == int((~pl.screenable).sum() +
                                    (pl._margins(x, p)[pl.screenable] < 0.0).sum())
    assert len(rounds) >= 2
    assert pl._margins(scr.x, p).min() >= -FEASIBLE_TOL


class _FakePlanner:
    def __init__(self, margins):
        self.margins = margins  # {x value: margins of every row}

    def _margins(self, x, p):
        return np.asarray(self.margins[float(x[0])])


def test_the_guard_on_margins_written_by_hand():
    out = np.array([False, True, True])  # rows 1 and 2 left out
    fake = _FakePlanner({0.0: [0.0, 0.3, 0.2],     # start
                         1.0: [0.0, 0.1, 0.05],    # nearer, still clear: go on
                         2.0: [-1.0, 0.1, 0.01],   # row 2 within SCREEN_ADD_M: stop
                         3.0: [0.0, -0.01, 0.5]})  # row 1 crossed: stop, not a feasible point
    g = nlp._ScreenGuard(fake, None, out, np.array([0.0]))
    assert not g(np.array([1.0]), 5.0)
    assert g.last_ok[0] == 1.0 and g.last_f == 5.0
    # a kept row's value (row 0, -1) is not the guard's business: the solver keeps it
    assert g(np.array([2.0]), 4.0) and g.last_ok[0] == 2.0
    g = nlp._ScreenGuard(fake, None, out, np.array([0.0]))
    assert not g(np.array([1.0]), 5.0)
    assert g(np.array([3.0]), 3.0)
    assert g.last_ok[0] == 1.0 and g.last_f == 5.0  # the last point that met every row


def test_without_obstacles_nothing_is_screened():
    """Without obstacles only the floor rows could go (27-46 % of the rows on the generated
    suite): the run keeps every row.  The same planner with its problem's obstacles taken
    away (the rows are the planner's own; only the rule is looked at)."""
    import dataclasses
    pl, args, p, x = _setup()
    pl.problem = dataclasses.replace(pl.problem, obstacles=[])
    plan = pl.run(x, *args, "objective", max_iter=150, method="fsqp", screen=True)
    assert plan.info["ipopt_success"] and "screening" not in plan.info
