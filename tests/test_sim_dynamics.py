"""The simulator's equations of motion and its RKMK4 integrator.

* the right-hand side against an independent hand-written model (conftest.hand_forces, eqs. 1,
  2a, 2d) and Euler's equations (2b, 2c);
* the integrator against scipy's DOP853 at tight tolerance, and its order;
* the rotation stays on SO(3) and a torque-free body conserves its angular momentum and energy.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from cableplan import CableSystem
from cableplan.sim.dynamics import Dynamics, state_to_rot

from conftest import crazyflie, get_case, hand_forces, hat


def _excited_state(system, rest, seed=1):
    rng = np.random.default_rng(seed)
    nR = len(system.robots)
    V = rng.normal(scale=0.05, size=(system.n, 3))
    R = Rotation.from_rotvec(rng.normal(scale=0.15, size=(nR, 3))).as_matrix()
    W = rng.normal(scale=1.0, size=(nR, 3))
    return V, R, W


def _hover_inputs(system, rest, rng, scale=1.0):
    """Per robot [f, M]: the rest thrust plus a perturbation (piecewise constant)."""
    net = hand_forces(system, rest, np.zeros_like(rest))
    u = []
    for r in system.robots:
        f = np.linalg.norm(net[r.point - 1])
        u += [f * (1 + 0.03 * scale * rng.normal())] + list(2e-6 * scale * rng.normal(size=3))
    return np.array(u)


@pytest.mark.parametrize("motor_tau", [None, 0.03])
def test_rhs_matches_hand_model(motor_tau):
    c = get_case("c1")
    s, rest = c.system, c.rest
    V, R, W = _excited_state(s, rest)
    D = Dynamics(s, motor_tau)
    L = D.layout
    rng = np.random.default_rng(4)
    motor = rng.normal(scale=1e-3, size=(2, 4)) + np.array([0.35, 0, 0, 0])
    x = L.pack(rest, V, R, W, motor if motor_tau else None)
    u = _hover_inputs(s, rest, rng)
    wind = rng.normal(scale=1e-3, size=(s.n, 3))
    xd = D.rhs(x, u, wind.ravel())
    applied = motor if motor_tau else u.reshape(2, 4)
    f = hand_forces(s, rest, V) + wind
    for j, r in enumerate(s.robots):
        f[r.point - 1] += applied[j, 0] * R[j][:, 2]
    mbar = np.array(s.masses, float)
    for r in s.robots:
        mbar[r.point - 1] += r.mass
    np.testing.assert_allclose(xd[L.P], V.ravel(), rtol=0, atol=1e-15)
    np.testing.assert_allclose(xd[L.V].reshape(-1, 3), f / mbar[:, None], rtol=1e-12,
                               atol=1e-12)
    for j, r in enumerate(s.robots):
        J = np.asarray(r.inertia)
        Rd = state_to_rot(xd[L.R(j)])
        np.testing.assert_allclose(Rd, R[j] @ hat(W[j]), atol=1e-14)
        Wd = (applied[j, 1:] - np.cross(W[j], J * W[j])) / J
        np.testing.assert_allclose(xd[L.W(j)], Wd, rtol=1e-12)
        if motor_tau:
            np.testing.assert_allclose(xd[L.motor(j)], (u[4 * j:4 * j + 4] - motor[j]) / motor_tau,
                                       rtol=1e-12)


def _piecewise_run(D, x0, inputs, wind, hold, method):
    """Integrate with inputs[i] held over [i hold, (i+1) hold)."""
    x = x0.copy()
    for u in inputs:
        if method == "ivp":
            sol = solve_ivp(lambda t, y: D.rhs(y, u, wind), (0.0, hold), x, method="DOP853",
                            rtol=1e-12, atol=1e-14)
            x = sol.y[:, -1]
        else:
            h = method
            steps = int(round(hold / h))
            x = D.integrate(x, np.repeat(u[None], steps, axis=0),
                            np.repeat(wind[None], steps, axis=0), h)[-1]
    return x


def test_integrator_against_solve_ivp_and_order():
    """0.5 s of strongly excited motion (every cable mode and both attitudes): RKMK4 at 1 ms
    vs DOP853 at rtol 1e-12; position error below 0.1 um (measured 1.8e-8 m), attitude below
    1e-10 (measured 2e-12), falling ~16x per halving of the step (order 4)."""
    c = get_case("c1")
    s, rest = c.system, c.rest
    V, R, W = _excited_state(s, rest, seed=2)
    D = Dynamics(s, motor_tau=0.02, slack=False)  # smooth law: the excitation slackens seg. 3
    L = D.layout
    x0 = L.pack(rest, V, R, W, np.tile([0.35, 0, 0, 0], (2, 1)))
    rng = np.random.default_rng(7)
    inputs = [_hover_inputs(s, rest, rng, scale=3.0) for _ in range(10)]
    wind = rng.normal(scale=5e-4, size=3 * s.n)
    ref = _piecewise_run(D, x0, inputs, wind, 0.05, "ivp")
    errs = {}
    for h in (2e-3, 1e-3, 5e-4):
        x = _piecewise_run(D, x0, inputs, wind, 0.05, h)
        ep = np.abs(x[L.P] - ref[L.P]).max()
        eR = max(np.abs(state_to_rot(x[L.R(j)]) - state_to_rot(ref[L.R(j)])).max()
                 for j in range(2))
        errs[h] = (ep, eR)
    ep1, eR1 = errs[1e-3]
    assert ep1 < 1e-7, errs
    assert eR1 < 1e-10, errs
    # fourth order: halving h divides the error by ~16 (accept > 10)
    assert errs[2e-3][0] / errs[1e-3][0] > 10, errs
    assert errs[1e-3][0] / errs[5e-4][0] > 10, errs


def test_rotation_stays_on_so3_and_conserves_momentum():
    """60 000 steps (60 s at 1 ms) of fast torque-free tumbling: R^T R = I to 1e-10, angular
    momentum (world) and kinetic energy conserved (relative 1e-9)."""
    s = CableSystem(masses=[1e-3] * 3, rest_lengths=[0.2, 0.2], stiffness=[10.0, 10.0],
                    damping=[0.0] * 3, robots=[crazyflie("a", 1), crazyflie("b", 3)],
                    gravity=0.0)
    D = Dynamics(s)
    P = np.array([[0.0, 0, 0], [0.2, 0, 0], [0.4, 0, 0]])
    W0 = np.array([[3.0, -2.0, 5.0], [0.5, 4.0, -1.0]])
    x0 = D.layout.pack(P, np.zeros((3, 3)), np.stack([np.eye(3)] * 2), W0)
    X = D.integrate(x0, np.zeros((60000, 8)), h=1e-3)
    st = D.layout.unpack(X)
    for j, r in enumerate(s.robots):
        J = np.asarray(r.inertia)
        R = st["R"][:, j]
        orth = np.abs(np.einsum("kba,kbc->kac", R, R) - np.eye(3)).max()
        assert orth < 1e-10
        assert np.all(np.abs(np.linalg.det(R) - 1.0) < 1e-10)
        Lw = np.einsum("kab,kb->ka", R, J * st["W"][:, j])
        E = 0.5 * np.sum(J * st["W"][:, j] ** 2, axis=1)
        assert np.abs(Lw - Lw[0]).max() / np.linalg.norm(Lw[0]) < 1e-9
        assert np.abs(E - E[0]).max() / E[0] < 1e-9
    # the cable at rest with no forces stays put
    assert np.abs(st["P"] - P).max() < 1e-12


def _slack_hand_forces(system, P, V):
    """hand_forces with segments shorter than their rest length carrying no force."""
    f = hand_forces(system, P, V)
    for s in range(1, system.n):
        d = P[s] - P[s - 1]
        L = np.linalg.norm(d)
        if L < system.rest_lengths[s - 1]:  # remove the push hand_forces added
            Fs = system.stiffness[s - 1] * (d - system.rest_lengths[s - 1] * d / L)
            f[s - 1] -= Fs
            f[s] += Fs
    return f


def test_true_cable_cannot_push():
    """Compressed segments carry no force on the simulator's (true) side; stretched ones the
    spring law; slack=False keeps the model's push (eq. 1 both ways)."""
    c = get_case("c1")
    s = c.system
    P = c.rest.copy()
    P[3] = P[2] + 0.8 * (P[3] - P[2])   # segment 3 at 80 % of its rest length: slack
    P[4] = P[3] + 1.02 * s.rest_lengths[3] * np.array([0.0, 1.0, 0.0])  # segment 4 stretched
    assert np.linalg.norm(P[3] - P[2]) < s.rest_lengths[2]
    V = np.zeros_like(P)
    R = np.stack([np.eye(3)] * 2)
    u = np.array([0.3, 0, 0, 0, 0.3, 0, 0, 0])
    mbar = np.array(s.masses, float)
    for r in s.robots:
        mbar[r.point - 1] += r.mass
    for slack, hand in ((True, _slack_hand_forces), (False, hand_forces)):
        D = Dynamics(s, slack=slack)
        x = D.layout.pack(P, V, R, np.zeros((2, 3)))
        acc = D.rhs(x, u)[D.layout.V].reshape(-1, 3)
        f = hand(s, P, V)
        for j, r in enumerate(s.robots):
            f[r.point - 1] += u[4 * j] * R[j][:, 2]
        np.testing.assert_allclose(acc, f / mbar[:, None], rtol=1e-12, atol=1e-12)
    # the slack segment really changed the answer (the push is ~0.55 N on points 3 and 4)
    a_slack = Dynamics(s).rhs(x, u)[Dynamics(s).layout.V].reshape(-1, 3)
    assert np.abs(a_slack[2] - acc[2]).max() > 100.0
