"""The Lee controller's feed-forward and saturation, and the flatness map used online."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from cableplan.sim import AnalyticReference, Gains
from cableplan.sim.control import REF_SIZE, lee_control
from cableplan.sim.simulate import _map_function, _robot_refs, _taylor_matrix

from conftest import get_case


@pytest.fixture(scope="module")
def c1_ref():
    c = get_case("c1")
    return AnalyticReference.from_robots(c.flatmap, c.robot_positions, [1.5, 0.0, 0.3], 6.0,
                                         yaw={"cf1": 0.4, "cf2": -0.2})


def _controller_function(robot, mbar, gains=Gains(), tmin=0.0, tmax=0.6):
    x, v, W = ca.SX.sym("x", 3), ca.SX.sym("v", 3), ca.SX.sym("W", 3)
    R = ca.SX.sym("R", 3, 3)
    ref = ca.SX.sym("ref", REF_SIZE)
    f, M, fu = lee_control(x, v, R, W, ref, mbar, robot.inertia, gains, tmin, tmax)
    return ca.Function("lee", [x, v, R, W, ref], [f, M, fu])


def test_zero_error_gives_the_plans_thrust_and_torque(c1_ref):
    """On the plan's state the controller outputs exactly the flatness map's thrust and torque
    (eqs. 2a-2c inverted): the feed-forward of thrust vector, body rate and angular
    acceleration is complete."""
    sysm = c1_ref.system
    t = np.linspace(0.3, 5.7, 25)
    S = c1_ref.sample(t)
    refs = _robot_refs(S, sysm)
    for j, r in enumerate(sysm.robots):
        fun = _controller_function(r, sysm.point_mass_total(r.point))
        Rr = S["robots"][r.name]
        assert np.abs(Rr["omega"]).max() > 1e-3  # the instants are really moving
        for k in range(t.size):
            f, M, _ = fun(S["p"][k, r.point - 1], S["v"][k, r.point - 1], Rr["R"][k],
                          Rr["omega"][k], refs[k, j])
            assert abs(float(f) - Rr["thrust"][k]) < 1e-12
            np.testing.assert_allclose(np.asarray(M).ravel(), Rr["torque"][k], rtol=0,
                                       atol=1e-12 + 1e-9 * np.abs(Rr["torque"]).max())


def test_errors_are_corrected_in_the_right_direction(c1_ref):
    """Below the reference: more thrust; tilted about x: a restoring torque about -x."""
    sysm = c1_ref.system
    r = sysm.robots[0]
    S = c1_ref.sample(np.array([0.0]))
    ref = _robot_refs(S, sysm)[0, 0]
    fun = _controller_function(r, sysm.point_mass_total(r.point))
    p, v = S["p"][0, 0], S["v"][0, 0]
    R, W = S["robots"]["cf1"]["R"][0], np.zeros(3)
    f0 = float(fun(p, v, R, W, ref)[0])
    f_low = float(fun(p - [0, 0, 0.05], v, R, W, ref)[0])
    assert f_low == pytest.approx(f0 + sysm.point_mass_total(1) * 7.0 * 0.05 * R[2, 2], rel=1e-12)
    a = 0.1
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    M = np.asarray(fun(p, v, R @ Rx, W, ref)[1]).ravel()
    assert M[0] < -0.5 * 0.007 * np.sin(a) and abs(M[1]) < abs(M[0]) * 0.2


def test_thrust_saturation():
    c = get_case("c1")
    r = c.system.robots[0]
    fun = _controller_function(r, 0.033, tmin=0.05, tmax=0.6)
    ref = np.zeros(REF_SIZE)
    ref[6:9] = [0.0, 0.0, 0.33]
    eye = np.eye(3)
    f, _, fu = fun([0, 0, -2.0], np.zeros(3), eye, np.zeros(3), ref)  # 2 m too low
    assert float(fu) > 0.6 and float(f) == 0.6
    f, _, fu = fun([0, 0, 1.5], np.zeros(3), eye, np.zeros(3), ref)   # far too high
    assert float(fu) < 0.05 and float(f) == 0.05


def test_gains_validation():
    with pytest.raises(ValueError):
        Gains(kx=(-1.0, 1.0, 1.0))
    g = Gains(kx=5.0)
    assert g.kx == (5.0, 5.0, 5.0)


def test_online_map_equals_flatmap_evaluate(c1_ref):
    """The CasADi form of the map used at 100 Hz by the output feedback gives the same robot
    references as FlatMap.evaluate (same jets, two backends)."""
    fm = c1_ref.flatmap
    t = np.array([0.0, 1.1, 2.9, 4.4, 6.5])
    pd, yd = c1_ref.output_derivs(t)
    rng = np.random.default_rng(0)
    for q in pd:  # a correction as the feedback makes it (offset + rate)
        pd[q][0] += rng.normal(scale=1e-3, size=(t.size, 3))
        pd[q][1] += rng.normal(scale=1e-4, size=(t.size, 3))
    S = fm.evaluate(pd, yd)
    coef = _taylor_matrix(fm, pd, yd)
    f = _map_function(fm)
    assert _map_function(fm) is f  # cached per FlatMap
    for k in range(t.size):
        val = np.asarray(f(coef[:, k])).reshape(len(fm.system.robots), 5, 3)
        for j, r in enumerate(fm.system.robots):
            Rr = S["robots"][r.name]
            pairs = ((val[j, 0], S["p"][k, r.point - 1]), (val[j, 1], S["v"][k, r.point - 1]),
                     (val[j, 2], Rr["thrust_vector"][k]), (val[j, 3], Rr["omega"][k]),
                     (val[j, 4], Rr["alpha"][k]))
            for got, want in pairs:
                np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-11)
