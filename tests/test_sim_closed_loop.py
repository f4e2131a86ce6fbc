"""Closed-loop simulation of the paper's c1 system (Table I cable, Crazyflies on points 1 and 6).

Reference: the flat outputs p3, p4 move rest to rest 1.5 m along x in 6 s (C^8 smoothstep) from
the stable rest shape with the robots at (0, -+0.2, 1).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cableplan.errors import ProblemError
from cableplan.sim import AnalyticReference, Limits, simulate

from conftest import get_case


@pytest.fixture(scope="module")
def c1():
    c = get_case("c1")
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [1.5, 0.0, 0.0], 6.0)
    return c, ref


@pytest.fixture(scope="module")
def mismatch(c1):
    """The true cable: 28 % softer, 30 % heavier than the planning one; open loop vs the
    (well-posed) integral output feedback (K_I = 0.2), 6 s move + 20 s hover at the goal."""
    c, ref = c1
    s = c.system
    true = s.with_cable(stiffness=s.stiffness * 0.72, masses=s.masses * 1.3)
    open_ = simulate(ref, true_system=true, t_end=26.0)
    closed = simulate(ref, true_system=true, feedback="integral", ki=0.2, t_end=26.0)
    return open_, closed


def test_nominal_tracking_is_exact(c1):
    """Same cable as planned, no disturbance: only integration/ZOH errors remain (um)."""
    _, ref = c1
    r = simulate(ref, t_end=8.0)
    s = r.summary
    assert not s["diverged"]
    assert s["output_rms_m"] < 1e-5 and s["output_max_m"] < 3e-5
    assert s["robot_rms_m"] < 1e-5
    # the move happened: outputs and robots travelled 1.5 m
    assert np.allclose(r.P[-1, 2] - r.P[0, 2], [1.5, 0, 0], atol=1e-4)
    # tensions and thrust as the plan says
    S = ref.sample(r.t[::500])
    np.testing.assert_allclose(r.tension[::500], S["tension"], atol=1e-5)
    assert s["min_tension_N"] > 0.004 and s["max_thrust_N"] < 0.36


def test_tracking_with_disturbances_within_5mm(c1):
    """Measurement noise, light gusty wind (0.02 mN per point, ~0.2 m/s of air on this 1.2 g
    cable: it is very wind-sensitive), 20 ms motor lag and a 5 mm initial offset of the whole
    system: output RMS <= 5 mm (measured 2.8-3.3 mm over seeds 0-5)."""
    _, ref = c1
    r = simulate(ref, t_end=8.0, seed=3,
                 noise=dict(position=5e-4, velocity=5e-3, attitude=2e-3, body_rate=0.02),
                 wind=dict(mean=(2e-5, 0, 0), gust_std=2e-5, gust_tau=0.5),
                 motor_tau=0.02, initial_error=dict(shift=(0.005, -0.005, 0.005)))
    s = r.summary
    assert not s["diverged"]
    assert s["output_rms_m"] <= 5e-3, s["output_rms_m"]
    assert s["output_rms_m"] > 1e-4  # the disturbances did act
    assert s["output_error_final_m"] < 3e-3


def test_attitude_error_recovers(c1):
    """A 23 deg initial roll error and a 2 cm shift: the controller recovers, no divergence."""
    _, ref = c1
    r = simulate(ref, t_end=8.0, initial_error=dict(attitude=(0.4, 0.0, 0.0), shift=(0.02, 0, 0)))
    assert not r.diverged
    assert r.summary["output_error_final_m"] < 1e-3
    assert np.degrees(np.arccos(r.R[0, 0, 2, 2])) > 20


def test_integral_output_feedback_halves_the_error(mismatch):
    """The paper's closed-loop result: with a mismatched cable the integral output feedback
    cuts the output RMS error at least in half (6 s move + 20 s hover)."""
    open_, closed = mismatch
    so, sc = open_.summary, closed.summary
    assert not so["diverged"] and not sc["diverged"]
    assert so["output_rms_m"] > 0.02  # the mismatch matters (robots sag, cable sags more)
    assert sc["output_rms_m"] <= 0.5 * so["output_rms_m"], (sc["output_rms_m"],
                                                             so["output_rms_m"])
    # open loop keeps a steady error; the integral drives it (nearly) to zero
    assert so["output_error_final_m"] > 0.03
    assert sc["output_error_final_m"] < 0.1 * so["output_error_final_m"]
    # the correction moved the output references (up: the true cable sags more)
    assert closed.correction[-1, :, 2].min() > 0.02
    # 26 000 closed-loop steps: the attitudes are still rotations
    for r in (open_, closed):
        RtR = np.einsum("kjba,kjbc->kjac", r.R, r.R)
        assert np.abs(RtR - np.eye(3)).max() < 1e-10


def test_open_loop_start_is_the_true_rest(mismatch, c1):
    """With another cable the run starts from that cable's rest shape under the robots."""
    c, _ = c1
    open_, _ = mismatch
    P0 = open_.P[0]
    net = open_.system.point_forces(P0, np.zeros_like(P0))
    free = [i for i in range(6) if i not in (0, 5)]
    assert np.abs(net[free]).max() < 1e-9
    assert open_.settings["true_cable_differs"]


def test_thrust_limit_too_low_crashes_and_is_reported(c1):
    c, ref = c1
    weak = dataclasses.replace(c.system.robots[0], thrust_max=0.2)
    true = dataclasses.replace(c.system, robots=(weak, c.system.robots[1]))
    r = simulate(ref, true_system=true, t_end=8.0)
    assert r.diverged and r.summary["diverged"]
    assert "cf1" in r.reason and "floor" in r.reason
    assert r.t[-1] < 3.0 and r.summary["simulated_s"] == pytest.approx(r.t[-1])
    assert r.summary["min_thrust_N"] == pytest.approx(0.2, abs=1e-12)  # cf1 at its limit
    assert np.all(r.thrust[:, 0] <= 0.2 + 1e-12)
    assert r.summary["thrust_saturated_fraction"] > 0.3
    assert r.P[-1, 0, 2] < 0.0 <= r.P[-2, 0, 2]


def test_runaway_limit_is_reported(c1):
    _, ref = c1
    r = simulate(ref, t_end=4.0, initial_error=dict(shift=(0.05, 0, 0)),
                 limits=Limits(max_error=0.01))
    assert r.diverged and "ran away" in r.reason
    assert r.t[-1] == 0.001


def test_divergence_checks_on_synthetic_states(c1):
    """Each divergence reason, at the first offending instant."""
    from cableplan.sim.dynamics import Dynamics
    from cableplan.sim.simulate import _first_divergence
    c, _ = c1
    s = c.system
    L = Dynamics(s).layout
    R = np.stack([np.eye(3)] * 2)
    good = L.pack(c.rest, np.zeros((6, 3)), R, np.zeros((2, 3)))
    ref = np.tile(c.rest[[0, 5]], (5, 1, 1))

    def check(mutate, k=3):
        xs = np.tile(good, (5, 1))
        xs[k] = mutate(xs[k].copy())
        return _first_divergence(xs, L, s, 0.0, Limits(), ref, s.rest_lengths)

    assert check(lambda x: x) is None
    assert check(lambda x: np.where(np.arange(x.size) == 7, np.nan, x))[1].startswith("non-finite")

    def squash(x):  # point 4 onto point 3: segment 3 collapses
        P = x[L.P].reshape(6, 3)
        P[3] = P[2] + [0.0, 0.05, 0.0]
        x[L.P] = P.ravel()
        return x

    i, why = check(squash)
    assert i == 3 and "collapse" in why and "segment 3" in why

    def tear(x):
        P = x[L.P].reshape(6, 3)
        P[3] = P[2] + [0.0, 0.7, 0.0]
        x[L.P] = P.ravel()
        return x

    assert "torn" in check(tear)[1]

    def flip(x):
        x[L.R(1)] = np.diag([1.0, -1.0, -1.0]).ravel()
        return x

    assert "cf2 tilted" in check(flip)[1]

    def sink(x):
        x[2] = -0.01  # cf1's z
        return x

    i, why = check(sink, k=1)
    assert i == 1 and "cf1 crashed below the floor" in why


def test_seeded_and_reproducible(c1):
    _, ref = c1
    kw = dict(t_end=1.0, noise=dict(position=1e-3), wind=dict(gust_std=1e-4))
    a = simulate(ref, seed=5, **kw)
    b = simulate(ref, seed=5, **kw)
    d = simulate(ref, seed=6, **kw)
    assert np.array_equal(a.P, b.P)
    assert not np.array_equal(a.P, d.P)


def test_bad_arguments(c1):
    c, ref = c1
    with pytest.raises(ValueError):
        simulate(ref, feedback="pid")
    with pytest.raises(TypeError):
        simulate(ref, wind=dict(speed=3.0))
    with pytest.raises(TypeError):
        simulate(ref, bogus=1)
    with pytest.raises(ValueError):
        simulate(ref, feedback="integral", dt=0.003)  # 10 ms is not a multiple of 3 ms
    other = c.system.with_cable(masses=[1e-3] * 5, rest_lengths=[0.2] * 4, stiffness=[10.0] * 4,
                                damping=[0.0] * 5)
    with pytest.raises(ProblemError, match="cable.points"):
        simulate(ref, true_system=other)


@pytest.mark.slow
def test_feedback_with_stiffer_lighter_cable_and_noise(c1):
    """The other direction of mismatch (stiffer, lighter) with output noise and gusts."""
    c, ref = c1
    s = c.system
    true = s.with_cable(stiffness=s.stiffness * 1.3, masses=s.masses * 0.75)
    kw = dict(true_system=true, t_end=26.0, noise=dict(position=3e-4, output=1e-3),
              wind=dict(gust_std=2e-5), seed=1)
    so = simulate(ref, **kw).summary
    sc = simulate(ref, feedback="integral", **kw).summary
    assert not so["diverged"] and not sc["diverged"]
    assert sc["output_rms_m"] <= 0.5 * so["output_rms_m"]
