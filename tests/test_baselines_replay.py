"""Replay of prescribed points on a cable, and the refined (finer) cable."""
import numpy as np
from hypothesis import given, settings, strategies as st

from cableplan.baselines import OutputReference, circle_path, refine_cable, replay
from cableplan.problem import load_problem
from cableplan.sim.reference import AnalyticReference

from conftest import get_case


def _held(ref, q):
    def f(t):
        S = ref.sample(t)
        return S["p"][:, q - 1], S["v"][:, q - 1]
    return f


def test_replay_of_the_robots_reproduces_the_exact_map_class_c():
    """The robots' planned paths replayed on the planning cable give its planned points."""
    c = get_case("c1")
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [0.5, 0.0, 0.1], 3.0)
    t = np.arange(0.0, 3.5 + 1e-9, 1e-3)
    r = replay(c.system, {1: _held(ref, 1), 6: _held(ref, 6)}, t)
    E = ref.sample(t)
    assert np.abs(r.P - E["p"]).max() < 1e-8
    assert np.abs(r.V - E["v"]).max() < 1e-7


def test_replay_class_a_with_anchor():
    prob = load_problem("problems/a1_circle.yaml")
    ref = OutputReference(prob.flatmap, {1: circle_path([0, 0, 0.5], 0.46, 0.08)}, 3.0)
    t = np.arange(0.0, 3.0 + 1e-9, 1e-3)
    S0 = ref.sample(t[:1])
    r = replay(prob.system, {3: _held(ref, 3)}, t, P0=S0["p"][0], V0=S0["v"][0])
    E = ref.sample(t)
    assert np.abs(r.P - E["p"]).max() < 1e-7


@settings(max_examples=12, deadline=None)
@given(m=st.integers(1, 6))
def test_refined_cable_keeps_length_mass_and_series_stiffness(m):
    c = get_case("c1")
    s = c.system
    fine, idx = refine_cable(s, m)
    assert fine.n == (s.n - 1) * m + 1
    assert np.isclose(fine.masses.sum(), s.masses.sum())
    for seg in range(s.n - 1):
        sub = slice(seg * m, (seg + 1) * m)
        assert np.isclose(fine.rest_lengths[sub].sum(), s.rest_lengths[seg])
        assert np.isclose(1.0 / np.sum(1.0 / fine.stiffness[sub]), s.stiffness[seg])
    assert np.allclose(fine.damping / fine.masses, np.mean(s.damping / s.masses))
    assert [(r.name, r.point) for r in fine.robots] == [(r.name, int(idx[r.point - 1]))
                                                     for r in s.robots]
    # uniform density: the mass per unit rest length is the same everywhere inside
    lump = 0.5 * (np.r_[fine.rest_lengths, 0] + np.r_[0, fine.rest_lengths])
    assert np.allclose(fine.masses / lump, s.masses.sum() / s.rest_lengths.sum())


def test_replay_conserves_energy_without_damping():
    c = get_case("c1")
    fine, _ = refine_cable(c.system, 4)
    fine = fine.with_cable(damping=np.zeros(fine.n))
    P = np.linspace([0.0, -0.2, 1.0], [0.0, 0.2, 1.0], fine.n)
    P[1:-1, 2] -= 0.3 * np.sin(np.linspace(0, np.pi, fine.n))[1:-1]
    a, b = P[0].copy(), P[-1].copy()
    drift = []
    for h in (4e-4, 2e-4):
        t = np.arange(0.0, 0.5 + 1e-9, h)
        r = replay(fine, {1: lambda tt: np.tile(a, (tt.size, 1)),
                          fine.n: lambda tt: np.tile(b, (tt.size, 1))}, t, P0=P)
        drift.append(_drift(fine, r))
    assert drift[1] < 1e-4                     # relative to the kinetic energy's swing
    assert drift[1] < drift[0] / 8             # RK4: fourth order in the step


def _drift(fine, r):

    def energy(P, V):
        V = np.nan_to_num(V)
        kin = 0.5 * np.sum(fine.masses[:, None] * V ** 2, axis=(-1, -2))
        pot = np.sum(fine.masses * fine.gravity * P[..., 2], axis=-1)
        d = np.linalg.norm(P[:, 1:] - P[:, :-1], axis=-1)
        spr = 0.5 * np.sum(fine.stiffness * (d - fine.rest_lengths) ** 2, axis=-1)
        return kin + pot + spr

    E = energy(r.P, r.V)
    swing = np.ptp(0.5 * np.sum(fine.masses[:, None] * np.nan_to_num(r.V) ** 2, axis=(-1, -2)))
    assert swing > 1e-3                       # it moves
    return np.ptp(E) / swing
