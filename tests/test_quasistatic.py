"""The statics solver, the quasi-static motion and the robot-tracking fit, against physics.

Rest shapes are checked by the force balance of every free point computed with the test
suite's own hand-written spring law (conftest.hand_forces), not by the solver's energy.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableplan import Anchor
from cableplan.bspline import BSplineBasis
from cableplan.equilibrium import Statics, equilibrium_from_robots, rest_state
from cableplan.plan import Plan, dense_check
from cableplan.planner.quasistatic import Motion, timing_law
from cableplan.planner.tracking import track_robots
from cableplan.problem import parse_problem, rest_positions

from conftest import ANCHORED_A4 as ANCHORED
from conftest import G, chain, hand_forces, mbar_of


def _free_force(system, P, loads=None):
    """Net force (n, 3) on every point at rest: springs (hand-written) minus the loads."""
    F = hand_forces(system, P, np.zeros_like(P))
    W = np.zeros_like(P)
    W[:, 2] = -mbar_of(system) * G
    # hand_forces includes gravity on m-bar; replace it by the given loads on the cable mass
    F = F - W
    if loads is None:
        loads = np.zeros_like(P)
        loads[:, 2] = system.masses * G
    return F - loads


def _anchored():
    return chain(5, {3: 0.03, 5: 0.03}, anchor=Anchor((0.0, 0.0, 0.0), 0.15, 10.0))


def test_statics_balances_forces_with_loads():
    s = _anchored()
    st_ = Statics(s)
    R = {"r3": [0.3, 0.0, 0.35], "r5": [0.55, 0.05, 0.4]}
    P = st_.solve(R)
    free = [i for i in range(s.n) if i not in (2, 4)]
    assert np.abs(_free_force(s, P)[free]).max() < 1e-9
    # a shape carried with an acceleration: each point's springs balance m (g e3 + a)
    a = np.array([0.4, -0.2, 0.3])
    W = s.masses[:, None] * (np.array([0, 0, G]) + a)[None]
    Pa = st_.solve(R, guess=P, loads=W)
    assert np.abs(_free_force(s, Pa, W)[free]).max() < 1e-9
    assert np.abs(Pa - P).max() > 1e-4  # the load moved the shape
    # the default loads again afterwards (the override is temporary)
    np.testing.assert_allclose(st_.solve(R), P, atol=1e-10)


@settings(max_examples=15, deadline=None)
@given(st.floats(-0.08, 0.08), st.floats(-0.08, 0.08), st.floats(-0.05, 0.05))
def test_continuation_equals_a_cold_solve(dx, dy, dz):
    s = _anchored()
    st_ = Statics(s)
    R0 = np.array([[0.3, 0.0, 0.35], [0.55, 0.05, 0.4]])
    R1 = R0 + np.array([dx, dy, dz])[None]
    path = R0[None] + np.linspace(0, 1, 7)[:, None, None] * (R1 - R0)[None]
    shapes = st_.along(path)
    cold = equilibrium_from_robots(s, {"r3": R1[0], "r5": R1[1]}, None)
    np.testing.assert_allclose(shapes[-1], cold, atol=1e-8)


def test_rest_state_thrust_balances_weight_and_springs():
    s = _anchored()
    P = Statics(s).solve({"r3": [0.3, 0.0, 0.35], "r5": [0.55, 0.05, 0.4]})
    S = rest_state(s, P)
    F = hand_forces(s, P, np.zeros_like(P))  # springs + gravity on m-bar
    for r in s.robots:
        f = S["robots"][r.name]["thrust_vector"][0]
        np.testing.assert_allclose(f, -F[r.point - 1], atol=1e-12)  # thrust cancels the rest
        assert S["robots"][r.name]["thrust"][0] == pytest.approx(np.linalg.norm(f))


def test_timing_law_is_rest_to_rest():
    basis = BSplineBasis(9, 12)
    tau = np.linspace(0, 1, 201)
    s = timing_law(basis, 8, tau)
    assert s[0] == pytest.approx(0.0, abs=1e-12) and s[-1] == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.diff(s) >= -1e-12)
    C = basis.min_snap(np.zeros(1), np.ones(1), 8)
    for k in range(1, 9):
        d = basis.evaluate(C, [0.0, 1.0], k)[:, 0]
        scale = np.abs(basis.evaluate(C, tau, k)).max()
        assert np.abs(d).max() < 1e-9 * scale


def test_motion_shapes_are_rest_shapes_and_the_guess_is_close():
    prob = parse_problem(ANCHORED)
    P0, P1 = rest_positions(prob, prob.start), rest_positions(prob, prob.goal)
    m = Motion(prob, P0, P1)
    assert not m.translation and not m.rigid  # the anchor stays: the shape turns
    S = m.at(np.linspace(0, 1, 9))
    for P in S:
        assert np.abs(_free_force(prob.system, P)[:3]).max() < 1e-8
    np.testing.assert_allclose(S[0], P0, atol=1e-12)
    np.testing.assert_allclose(S[-1], P1, atol=1e-12)
    K = prob.flatmap.order
    basis = BSplineBasis(K + 1, K + 12)
    C = m.coeffs(basis, K, prob.flatmap.outputs)
    plan = Plan(prob, basis, C, 6.0, info={"samples": 80})
    # the outputs' fit is the rest path; the map's robot follows the straight motion
    tau = np.linspace(0, 1, 50)
    Sp = plan.sample(tau * 6.0)
    R = m.robots(basis, K, tau)
    assert np.abs(Sp["p"][:, 3] - R[:, 0]).max() < 0.02
    assert dense_check(plan)["tension"] == 0.0  # no slack segment on the way


def test_straight_translation_is_the_minimum_snap_line():
    d = {**ANCHORED, "cable": {k: v for k, v in ANCHORED["cable"].items() if k != "anchor"},
         "robots": [{"name": "a", "point": 1, "mass": 0.032, "thrust_max": 0.6},
                    {"name": "b", "point": 4, "mass": 0.032, "thrust_max": 0.6}],
         "task": {"duration": 4.0,
                  "start": {"robots": {"a": [0, -0.2, 1], "b": [0, 0.2, 1]}},
                  "goal": {"robots": {"a": [1, -0.2, 1], "b": [1, 0.2, 1]}}}}
    prob = parse_problem(d)
    P0, P1 = rest_positions(prob, prob.start), rest_positions(prob, prob.goal)
    m = Motion(prob, P0, P1)
    assert m.translation and m.rigid
    basis = BSplineBasis(prob.flatmap.order + 1, 12)
    C = m.coeffs(basis, prob.flatmap.order, prob.flatmap.outputs)
    for q in prob.flatmap.outputs:
        np.testing.assert_allclose(C[q], basis.min_snap(P0[q - 1], P1[q - 1],
                                                        prob.flatmap.order))


def _tracking_case():
    """The anchored chain's straight motion: (problem, basis, order, rest-shape fit, instants,
    the robots' path there) for the robot-tracking fit."""
    prob = parse_problem(ANCHORED)
    P0, P1 = rest_positions(prob, prob.start), rest_positions(prob, prob.goal)
    m = Motion(prob, P0, P1)
    K = prob.flatmap.order
    basis = BSplineBasis(K + 1, K + 8)
    C0 = m.coeffs(basis, K, prob.flatmap.outputs)
    tau = np.linspace(0, 1, basis.size + 24)
    R = m.robots(basis, K, tau)
    return prob, basis, K, C0, tau, R


def test_tracking_fit_puts_the_robot_on_its_path():
    prob, basis, K, C0, tau, R = _tracking_case()
    C, info = track_robots(prob, basis, K, C0, R, tau, 6.0)
    before, after = info["rms_m"]
    assert after < before
    # independently: the exact map's robot at those instants
    S = Plan(prob, basis, C, 6.0).sample(tau * 6.0)
    rms = np.sqrt(np.mean((S["p"][:, 3] - R[:, 0]) ** 2))  # per coordinate, as info's
    assert rms == pytest.approx(after, rel=1e-6)
    for q in prob.flatmap.outputs:  # the rest states are kept
        np.testing.assert_allclose(C[q][:K + 1], C0[q][:K + 1])
        np.testing.assert_allclose(C[q][-K - 1:], C0[q][-K - 1:])


def _gram_snap(basis, C):
    """The outputs' snap from the control points alone: sum of c^T G4 c per coordinate."""
    G = basis.gram(4)
    return sum(float(C[q][:, d] @ G @ C[q][:, d]) for q in C for d in range(3))


def test_smoothed_tracking_trades_the_robots_path_for_snap():
    """track_robots with ``smooth``: its snap is the Gram snap of the control points (up to
    a constant), and a larger weight gives smoother outputs farther from the robots' path;
    the robots' error it reports is the exact map's, and the rest states are kept."""
    prob, basis, K, C0, tau, R = _tracking_case()
    C, info = track_robots(prob, basis, K, C0, R, tau, 6.0)
    assert info["snap"] == (None, None)  # no smoothing asked
    rows, ref = [], None
    for w in (1e2, 1e4, 1e6):
        Cw, iw = track_robots(prob, basis, K, C, R, tau, 6.0, max_iter=40, smooth=w,
                              snap_ref=ref)
        ref = iw["snap_ref"]
        # the residual's snap minus the Gram snap is the same constant at both ends
        off0 = iw["snap"][0] - _gram_snap(basis, C)
        off1 = iw["snap"][1] - _gram_snap(basis, Cw)
        # (rounding: the terms are ~1e5 here, the snap changes by 1e3-1e5 between the ends)
        assert off1 == pytest.approx(off0, abs=1e-6 * (abs(off0) + _gram_snap(basis, C)))
        S = Plan(prob, basis, Cw, 6.0).sample(tau * 6.0)
        rms = np.sqrt(np.mean((S["p"][:, 3] - R[:, 0]) ** 2))
        assert rms == pytest.approx(iw["rms_m"][1], rel=1e-6)
        for q in prob.flatmap.outputs:
            np.testing.assert_allclose(Cw[q][:K + 1], C0[q][:K + 1])
            np.testing.assert_allclose(Cw[q][-K - 1:], C0[q][-K - 1:])
        rows.append((_gram_snap(basis, Cw), iw["rms_m"][1]))
    snaps, errs = zip(*rows)
    assert _gram_snap(basis, C) > snaps[0] > snaps[1] > snaps[2]
    assert info["rms_m"][1] < errs[0] < errs[1] < errs[2]
