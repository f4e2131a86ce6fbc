"""Row screening (``solver.screen_rows``): the obstacle and floor rows far from their bounds are
left out of the objective-Hessian solve and put back when the solution comes near them; the
point it returns meets every row of the whole NLP."""
from __future__ import annotations

import numpy as np
import pytest

import cableplan.planner.nlp as nlp
from cableplan.errors import ProblemError
from cableplan.generator import generate_problem
from cableplan.planner import Planner
from cableplan.planner.ladder import first_point
from cableplan.problem import parse_problem

SEED = 11  # class b, n 3, two obstacles on the straight path: the front end's detour


def _planner(**solver):
    d = generate_problem(SEED, "suite").problem
    d["solver"] = {"compile": False, **solver}
    return Planner(parse_problem(d))


def _first(pl, screen):
    start, goal, hover, T, x0, _ = first_point(pl)
    plan = pl.run(x0, start, goal, hover, T, "objective", max_iter=100, screen=screen)
    p = pl.parameters(start, goal, hover, T)
    return plan, pl._margins(plan.x, p)


def test_screened_solve_meets_every_row_at_the_full_optimum():
    pl = _planner()
    full, m_full = _first(pl, screen=False)
    scr, m_scr = _first(pl, screen=True)
    rounds = scr.info["screening"]
    assert full.info["ipopt_success"] and scr.info["ipopt_success"], scr.status
    assert rounds[0]["rows"] < 0.6 * pl.ng  # most obstacle and floor rows were left out
    # the rows left out are met too (with IPOPT's tolerance): a point of the whole NLP
    assert m_scr.min() > -1e-6, m_scr.min()
    assert m_full.min() > -1e-6
    # ... and a local optimum of the whole NLP: the solve with every row, started there, stays
    # (it need not be the full solve's: from the front end's shortcut detour the two reach
    # 0.1897 and 0.1843; from the taut detour the front end gave before, the same optimum)
    start, goal, hover, T, _, _ = first_point(pl)
    again = pl.run(scr.x, start, goal, hover, T, "objective", max_iter=100, screen=False)
    assert again.info["ipopt_success"], again.status
    assert again.info["objective"] == pytest.approx(scr.info["objective"], rel=1e-3)


def test_rows_left_out_come_back_when_the_plan_nears_them(monkeypatch):
    """Left with the rows violated at the guess only (none: the detour clears the obstacles),
    the first solve pulls the cable through an obstacle; its rows come back and the solves
    repeat until every row is met."""
    monkeypatch.setattr(nlp, "SCREEN_KEEP_M", 0.0)
    pl = _planner()
    plan, m = _first(pl, screen=True)
    rounds = plan.info["screening"]
    assert len(rounds) >= 2, rounds
    kept = [r["rows"] for r in rounds]
    assert kept == sorted(kept) and kept[-1] > kept[0], kept
    assert plan.info["ipopt_success"], plan.status
    coll = pl.screenable & np.isin(np.arange(pl.ng) % pl.m, np.flatnonzero(
        np.array(pl.row_family) == "collision"))
    assert m[coll].min() > -1e-6, m[coll].min()


def test_the_ladder_screens_when_asked():
    # solver.screen_rows is for IPOPT's attempts: the feasible SQP, first by default (and
    # always screened, guarded: tests/test_fsqp_screening.py), is turned off
    pl = _planner(screen_rows=True, feasible_sqp=False)
    plan = pl.solve()
    assert plan.info["verdict"] == "solved"
    assert plan.info["screening"][0]["rows"] < pl.ng
    from cableplan.export.writer import summary_dict
    first = summary_dict(plan)["attempts"][0]
    assert first["screening"][0]["rows"] == plan.info["screening"][0]["rows"]
    assert "screening" not in _planner(feasible_sqp=False).solve().info
    fsqp = _planner().solve()  # the feasible SQP's guarded screening, whatever screen_rows
    assert fsqp.info["method"] == "feasible SQP" and fsqp.info["screening"][0]["rows"] < pl.ng


def test_screen_rows_must_be_a_boolean():
    d = generate_problem(SEED, "suite").problem
    d["solver"] = {"screen_rows": "yes"}
    with pytest.raises(ProblemError, match="solver.screen_rows"):
        parse_problem(d)
