"""Multiple shooting baseline: its dynamics, and its solution checked by another integrator."""
import casadi as ca
import numpy as np
from hypothesis import given, settings, strategies as st
from scipy.integrate import solve_ivp

from cableplan.baselines import MultipleShooting, ShootingReference
from cableplan.baselines.multiple_shooting import translational_rhs
from cableplan.problem import parse_problem
from cableplan.sim import simulate

from conftest import get_case, hand_forces, mbar_of

SMALL = {
    "name": "a_small",
    "cable": {"points": 3, "mass": 0.004, "rest_length": 0.35, "stiffness": 8.0,
              "damping": 0.002, "anchor": {"position": [0, 0, 0], "rest_length": 0.62,
                                           "stiffness": 1.5}},
    "robots": [{"name": "cf1", "point": 3, "mass": 0.032, "thrust_max": 0.62,
                "thrust_min": 0.05, "tilt_max_deg": 40}],
    "task": {"duration": 3.0, "start": {"robots": {"cf1": [1.0, 0.0, 0.8]}},
             "goal": {"robots": {"cf1": [1.0, 0.3, 0.8]}}},
    "constraints": {"tension_min": 0.001, "floor": 0.0},
}


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10 ** 6))
def test_translational_rhs_is_the_model(seed):
    c = get_case("b")
    s = c.system
    rng = np.random.default_rng(seed)
    P = c.rest + 0.02 * rng.normal(size=(s.n, 3))
    V = 0.1 * rng.normal(size=(s.n, 3))
    u = 0.3 * rng.normal(size=(len(s.robots), 3))
    x = ca.DM(np.concatenate([P.ravel(), V.ravel()]))
    xd = np.asarray(translational_rhs(s, x, ca.DM(u.ravel()))).ravel()
    ext = np.zeros((s.n, 3))
    for j, r in enumerate(s.robots):
        ext[r.point - 1] = u[j]
    acc = (hand_forces(s, P, V) + ext) / mbar_of(s)[:, None]
    assert np.allclose(xd[:3 * s.n], V.ravel())
    assert np.allclose(xd[3 * s.n:], acc.ravel(), rtol=1e-10, atol=1e-12)


def test_shooting_solution_satisfies_dynamics_and_limits():
    prob = parse_problem(SMALL)
    ms = MultipleShooting(prob, intervals=20, substeps=6)
    res = ms.solve()
    assert res.success, res.status
    s = prob.system
    # an independent integrator (adaptive DOP853 on the hand-written forces) from each node
    # under the interval's constant thrust reaches the next node
    worst = 0.0
    for k in range(ms.N):
        ext = np.zeros((s.n, 3))
        ext[s.robots[0].point - 1] = res.U[k, 0]

        def rhs(_, y):
            P, V = y[:3 * s.n].reshape(-1, 3), y[3 * s.n:].reshape(-1, 3)
            return np.concatenate([V.ravel(), ((hand_forces(s, P, V) + ext)
                                               / mbar_of(s)[:, None]).ravel()])
        y0 = np.concatenate([res.P[k].ravel(), res.V[k].ravel()])
        sol = solve_ivp(rhs, (0.0, ms.h), y0, method="DOP853", rtol=1e-11, atol=1e-12)
        worst = max(worst, np.abs(sol.y[:3 * s.n, -1] - res.P[k + 1].ravel()).max())
    assert worst < 1e-6                       # m: RK4's own error at h/6 = 25 ms
    thrust = np.linalg.norm(res.U, axis=-1)
    assert thrust.max() <= 0.62 + 1e-6 and thrust.min() >= 0.05 - 1e-6
    assert s.tensions(res.P).min() >= 0.001 - 1e-6
    assert np.allclose(res.P[0], ms.P_start) and np.allclose(res.P[-1], ms.P_goal)
    # flown closed loop: the robots track it and the output stays near the planned one
    sim = simulate(ShootingReference(ms, res))
    assert not sim.diverged
    assert sim.summary["output_rms_m"] < 5e-3
