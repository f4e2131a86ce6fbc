"""Rest configurations: statics, stability, analytic cases, round trips, tension limits."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from cableplan import Anchor, CableSystem, EquilibriumError, FlatMap
from cableplan.equilibrium import (check_tensions, equilibrium_from_outputs,
                                   equilibrium_from_robots)

from conftest import CASE_NAMES, G, chain, crazyflie, get_case, hand_forces


def _free(system):
    return [q - 1 for q in range(1, system.n + 1) if system.robot_at(q) is None]


@pytest.mark.parametrize("name", CASE_NAMES)
def test_statics_hold_on_free_points(name):
    case = get_case(name)
    s = case.system
    P = equilibrium_from_robots(s, case.robot_positions, tension_min=0.0)
    assert P.shape == (s.n, 3) and np.all(np.isfinite(P))
    for r in s.robots:  # robots stay where they are held
        np.testing.assert_array_equal(P[r.point - 1], case.robot_positions[r.name])
    net = hand_forces(s, P, np.zeros_like(P))
    free = _free(s)
    assert np.abs(net[free]).max() < 1e-10  # N (weights are ~1e-2 N)
    assert s.tensions(P).min() > 0
    # stable: the force Jacobian on the free points is negative definite (energy minimum)
    eps = 1e-7
    m = len(free)
    Jac = np.zeros((3 * m, 3 * m))
    for a, i in enumerate(free):
        for c in range(3):
            dP = np.zeros_like(P)
            dP[i, c] = eps
            df = (hand_forces(s, P + dP, 0 * P) - hand_forces(s, P - dP, 0 * P)) / (2 * eps)
            Jac[:, 3 * a + c] = df[free].ravel()
    assert np.linalg.eigvalsh(0.5 * (Jac + Jac.T)).max() < 0


@pytest.mark.parametrize("name", CASE_NAMES)
def test_round_trip_through_outputs(name):
    case = get_case(name)
    fm = FlatMap(case.system)
    P = equilibrium_from_robots(case.system, case.robot_positions, tension_min=0.0)
    P2 = equilibrium_from_outputs(fm, {q: P[q - 1] for q in fm.outputs}, tension_min=0.0)
    assert np.abs(P2 - P).max() < 1e-9


@pytest.mark.parametrize("name", ["b", "b_mirror"])
def test_free_end_hangs_straight_down(name):
    case = get_case(name)
    s = case.system
    P = equilibrium_from_robots(s, case.robot_positions)
    if s.robot_at(1) is None:
        top = min(s.robot_points)
        hanging = list(range(top - 1, 0, -1))  # points below the robot, top to bottom
        segs = list(range(top - 1, 0, -1))  # segment joining point q and q+1
        below = [list(range(1, q + 1)) for q in hanging]
    else:
        top = max(s.robot_points)
        hanging = list(range(top + 1, s.n + 1))
        segs = list(range(top, s.n))
        below = [list(range(q, s.n + 1)) for q in hanging]
    anchor_xy = P[top - 1, :2]
    prev_z = P[top - 1, 2]
    T = s.tensions(P)
    for q, sg, bl in zip(hanging, segs, below):
        np.testing.assert_allclose(P[q - 1, :2], anchor_xy, atol=1e-12)
        assert P[q - 1, 2] < prev_z
        prev_z = P[q - 1, 2]
        # tension = weight of the cable below the segment
        weight = G * sum(s.masses[p - 1] for p in bl)
        np.testing.assert_allclose(T[sg - 1], weight, rtol=1e-10)


def test_anchored_vertical_line_analytic():
    """Anchor, point 1, robot on point 2 straight above: a linear spring balance."""
    k0, l0, k1, l1, m, h = 9.0, 0.2, 14.0, 0.25, 3e-3, 0.6
    s = CableSystem(masses=[m, 1e-3], rest_lengths=[l1], stiffness=[k1], damping=[0.0, 0.0],
                    robots=[crazyflie("r", 2)], anchor=Anchor((0.0, 0.0, 0.0), l0, k0))
    P = equilibrium_from_robots(s, {"r": (0.0, 0.0, h)})
    # k0 (z - l0) + m g = k1 (h - z - l1)
    z = (k0 * l0 + k1 * (h - l1) - m * G) / (k0 + k1)
    np.testing.assert_allclose(P[0], [0.0, 0.0, z], atol=1e-12)
    T = s.tensions(P)
    np.testing.assert_allclose(T, [k0 * (z - l0), k1 * (h - z - l1)], rtol=1e-10)


def test_three_point_v_shape_analytic():
    """Robots at (+-d, 0, 0), one free mass in the middle: 2 k (L - l) h / L = m g."""
    d, k, l, m = 0.25, 8.0, 0.24, 5e-3
    s = CableSystem(masses=[1e-3, m, 1e-3], rest_lengths=[l, l], stiffness=[k, k],
                    damping=[0.0] * 3, robots=[crazyflie("a", 1), crazyflie("b", 3)])
    P = equilibrium_from_robots(s, {"a": (-d, 0.0, 0.0), "b": (d, 0.0, 0.0)})

    def balance(hh):
        L = np.hypot(d, hh)
        return 2 * k * (L - l) * hh / L - m * G

    hh = brentq(balance, 1e-9, 1.0, xtol=1e-15)
    np.testing.assert_allclose(P[1], [0.0, 0.0, -hh], atol=1e-12)


def test_class_c_sags_below_the_robots():
    case = get_case("c1")
    P = equilibrium_from_robots(case.system, case.robot_positions)
    z_rob = min(p[2] for p in case.robot_positions.values())
    assert np.all(P[1:-1, 2] < z_rob)
    # symmetric robots and a nearly symmetric cable: the lowest points are in the middle
    assert np.argmin(P[:, 2]) in (2, 3)


def test_robots_too_close_for_tension_min():
    s = get_case("c1").system
    close = {"cf1": (0.0, -0.05, 1.0), "cf2": (0.0, 0.05, 1.0)}
    with pytest.raises(EquilibriumError, match="tension_min"):
        equilibrium_from_robots(s, close, tension_min=1e-3)
    # the paper's spacing 0.4 m gives ~4.4 mN in the middle segment: 10 mN is too much
    far = get_case("c1").robot_positions
    with pytest.raises(EquilibriumError, match=r"segment 3"):
        equilibrium_from_robots(s, far, tension_min=0.01)
    P = equilibrium_from_robots(s, far, tension_min=1e-3)
    assert s.tensions(P).min() >= 1e-3
    # no limit: a sagging rest shape with robots close is still a rest shape
    P = equilibrium_from_robots(s, close, tension_min=None)
    assert np.abs(hand_forces(s, P, 0 * P)[1:-1]).max() < 1e-10


@pytest.mark.parametrize("name", ["c1", "a2", "b"])
def test_tension_min_is_a_sharp_limit(name):
    case = get_case(name)
    s = case.system
    P = equilibrium_from_robots(s, case.robot_positions, tension_min=None)
    tmin = s.tensions(P).min()
    equilibrium_from_robots(s, case.robot_positions, tension_min=0.999 * tmin)
    with pytest.raises(EquilibriumError, match="tension_min"):
        equilibrium_from_robots(s, case.robot_positions, tension_min=1.001 * tmin)
    fm = FlatMap(s)
    outs = {q: P[q - 1] for q in fm.outputs}
    equilibrium_from_outputs(fm, outs, tension_min=0.999 * tmin)
    with pytest.raises(EquilibriumError, match="tension_min"):
        equilibrium_from_outputs(fm, outs, tension_min=1.001 * tmin)


def test_missing_positions():
    case = get_case("c1")
    with pytest.raises(EquilibriumError, match="cf2"):
        equilibrium_from_robots(case.system, {"cf1": (0.0, 0.0, 1.0)})
    fm = FlatMap(case.system)
    with pytest.raises(EquilibriumError, match=r"\[4\]"):
        equilibrium_from_outputs(fm, {3: (0.0, 0.0, 1.0)})


def test_outputs_without_a_rest_shape():
    fm = FlatMap(get_case("c1").system)
    with pytest.raises(EquilibriumError):
        equilibrium_from_outputs(fm, {3: (0.0, 0.0, 1.0), 4: (0.0, 0.0, 1.0)})
    # output spacing below the rest length: the middle segment would push
    with pytest.raises(EquilibriumError, match="tension_min"):
        equilibrium_from_outputs(fm, {3: (0.0, -0.09, 1.0), 4: (0.0, 0.09, 1.0)},
                                 tension_min=0.0)


def test_check_tensions_names_the_anchor_segment():
    s = chain(3, {3: 0.03}, anchor=Anchor((0.0, 0.0, 0.0), 0.3, 10.0))
    P = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.5], [0.0, 0.0, 0.8]])  # segment 0 compressed
    with pytest.raises(EquilibriumError, match="segment 0"):
        check_tensions(s, P, 0.0)
    P = np.array([[0.0, 0.0, 0.4], [0.0, 0.0, 0.5], [0.0, 0.0, 0.8]])  # segment 1 compressed
    with pytest.raises(EquilibriumError, match="segment 1 "):
        check_tensions(s, P, 0.0)


def test_anchored_rest_shape_reaches_the_anchor():
    case = get_case("a2")
    s = case.system
    P = equilibrium_from_robots(s, case.robot_positions)
    # the anchor segment is stretched and points 1..3 lie between the anchor and robot 4
    T = s.tensions(P)
    assert T[0] > 0
    assert np.linalg.norm(P[0]) < np.linalg.norm(P[3])
    net = hand_forces(s, P, 0 * P)
    assert np.abs(net[_free(s)]).max() < 1e-10


def test_an_upright_chain_is_an_unstable_rest_shape():
    """A free end balanced straight above its robot (each spring compressed by the weight it
    carries) is an equilibrium with a zero gradient but an indefinite Hessian: the solve
    started on it reports it unstable, never returns it; from a hanging guess it returns the
    stable shape below the robot."""
    from cableplan.equilibrium import Statics
    s = chain(4, {1: 0.032})
    st = Statics(s)
    P = np.zeros((4, 3))
    P[0] = [0.0, 0.0, 1.0]
    for q in range(1, 4):  # segment q carries the points q+1..n above it
        carried = G * s.masses[q:].sum()
        P[q] = P[q - 1] + [0.0, 0.0, s.rest_lengths[q - 1] - carried / s.stiffness[q - 1]]
    g = st.energy(P)[1]
    assert np.abs(g).max() < 1e-12  # an equilibrium
    with pytest.raises(EquilibriumError, match="unstable"):
        st.solve({"r1": P[0]}, guess=P, tol=1e-9)
    hang = st.solve({"r1": P[0]}, guess=P * [1, 1, -1] + [0, 0, 2.0])
    assert np.all(np.diff(hang[:, 2]) < 0)
    assert np.linalg.eigvalsh(st.energy(hang)[2]).min() > 0
