"""The paper's numerical-differentiation reference (baseline) against exact jets and physics."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cableplan.baselines import (FilteredDifferentiator, NumDiffReference, OutputReference,
                                 StartAtRest, circle_path)
from cableplan.problem import load_problem
from cableplan.sim import simulate
from cableplan.sim.reference import AnalyticReference

from conftest import get_case


@settings(max_examples=15, deadline=None)
@given(w=st.floats(0.3, 3.0), phase=st.floats(0, 6.28))
def test_filtered_derivative_converges_as_bandwidth_grows(w, phase):
    dt = 1e-3
    t = np.arange(0, 10.0, dt)
    x = np.sin(w * t + phase)
    exact = w * np.cos(w * t + phase)
    errs = []
    for N in (10.0, 100.0, 1000.0):
        y = FilteredDifferentiator(N, dt).d(x)
        m = t > 50.0 / N  # after the start transient (the filter starts at rest)
        errs.append(np.abs(y[m] - exact[m]).max())
    assert errs[0] > errs[1] > errs[2]
    # first-order lag: error ~ w^2 / N (amplitude w of the derivative, phase lag w / N)
    assert errs[1] < 2.0 * w * w / 100.0 + 1e-6
    assert errs[2] < 2.0 * w * w / 1000.0 + 1e-5


def test_filter_is_causal_and_exact_on_constants():
    D = FilteredDifferentiator(100.0, 1e-3)
    x = np.ones((500, 3)) * 2.5
    assert np.abs(D.d(x)).max() < 1e-12
    step = np.r_[np.zeros(100), np.ones(100)]
    y = D.d(step)
    assert np.all(y[:100] == 0.0)  # nothing before the step
    assert "Tustin" in D.describe()
    with pytest.raises(ValueError):
        FilteredDifferentiator(0.0, 1e-3)


def _a1_reference(duration=12.5):
    prob = load_problem("problems/a1_circle.yaml")
    return OutputReference(prob.flatmap, {1: circle_path([0, 0, 0.5], 0.46, 0.08)}, duration,
                           problem=prob)


def test_numdiff_reference_converges_to_exact_map_class_a():
    ref = _a1_reference()
    t = np.arange(0.0, 6.0, 1e-3)
    E = ref.sample(t)
    errs = {}
    for N in (10.0, 100.0, 1000.0):
        S = NumDiffReference(ref, cutoff=N).sample(t)
        errs[N] = (np.abs(S["p"] - E["p"]).max(),
                   np.abs(S["robots"]["cf1"]["thrust_vector"]
                          - E["robots"]["cf1"]["thrust_vector"]).max())
    for k in range(2):
        assert errs[10.0][k] > errs[100.0][k] > errs[1000.0][k]
    assert errs[1000.0][0] < 5e-6      # robot/cable positions, m
    assert errs[1000.0][1] < 5e-5      # thrust vector, N


def test_numdiff_reference_converges_class_c_pair_walk():
    c = get_case("c1")
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [0.3, 0.0, 0.05], 4.0)
    t = np.arange(0.0, 5.0, 1e-3)
    E = ref.sample(t)
    e = []
    for N in (30.0, 300.0):
        S = NumDiffReference(ref, cutoff=N).sample(t)
        e.append(max(np.abs(S["robots"][nm]["thrust_vector"]
                            - E["robots"][nm]["thrust_vector"]).max() for nm in ("cf1", "cf2")))
    assert e[1] < e[0] / 3
    assert e[1] < 1e-3


def test_exact_map_tracks_far_better_than_numdiff_in_closed_loop():
    ref = _a1_reference()
    exact = simulate(ref)
    nd = simulate(NumDiffReference(ref, cutoff=100.0))
    e_ex = exact.summary["output_rms_m"]
    e_nd = nd.summary["output_rms_m"]
    assert not exact.diverged and not nd.diverged
    assert e_ex < 1e-6
    assert e_nd > 30 * e_ex


def test_start_at_rest_gives_initial_velocity_error():
    ref = StartAtRest(_a1_reference())
    S = ref.sample(np.array([0.0, 0.5]))
    assert np.abs(S["v"][0]).max() == 0.0          # at rest at t = 0
    assert np.linalg.norm(S["v"][1, 0]) > 0.2       # the circle's speed, 0.23 m/s, after
    r = simulate(ref, t_end=2.0)
    assert r.summary["output_max_m"] > 1e-3         # the initial velocity error shows
