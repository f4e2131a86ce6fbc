"""The minimum-snap baseline: its polynomial, and what it violates on c1."""
import numpy as np
from hypothesis import given, settings, strategies as st
from numpy.polynomial import Polynomial

from cableplan.baselines import MinSnapReference, min_snap_coefficients
from cableplan.plan import dense_check
from cableplan.problem import load_problem, rest_positions


def _snap_cost(p: Polynomial) -> float:
    s2 = p.deriv(4) ** 2
    return float(s2.integ()(1.0) - s2.integ()(0.0))


@settings(max_examples=20, deadline=None)
@given(c=st.floats(-50, 50).filter(lambda v: abs(v) > 1e-3), j=st.integers(0, 3))
def test_min_snap_blend_has_least_snap_among_admissible(c, j):
    s = Polynomial(min_snap_coefficients())
    for k in range(4):
        assert abs(s.deriv(k)(0.0) - (0.0)) < 1e-9  # coefficients up to 8400
        assert abs(s.deriv(k)(1.0) - (1.0 if k == 0 else 0.0)) < 1e-9
    # u^4 (1-u)^4 u^j keeps every boundary condition; any such change costs snap
    bump = Polynomial([0, 1]) ** (4 + j) * Polynomial([1, -1]) ** 4
    assert _snap_cost(s + c * bump) > _snap_cost(s)


def test_min_snap_on_c1_hits_the_sphere_and_is_at_rest_at_the_ends():
    prob = load_problem("problems/c1_rest_to_rest.yaml")
    ref = MinSnapReference(prob)
    S = ref.sample(np.array([0.0, prob.duration]))
    assert np.allclose(S["p"][0], rest_positions(prob, prob.start), atol=1e-6)
    assert np.allclose(S["p"][1], rest_positions(prob, prob.goal), atol=1e-6)
    chk = dense_check(ref, samples=1500)
    assert chk["collision"] > 0.01            # m: the straight outputs cross the sphere
    assert "sphere" in chk["binding"]
    # independent: distance of points along the cable's segments to the sphere's centre
    t = np.linspace(0, prob.duration, 1500)
    P = ref.sample(t)["p"]
    u = np.linspace(0.0, 1.0, 21)[None, None, :, None]
    X = P[:, :-1, None] + u * (P[:, 1:, None] - P[:, :-1, None])
    ob = prob.obstacles[0]
    d = np.linalg.norm(X - np.asarray(ob.center), axis=-1) - ob.radius - prob.clearance_cable
    assert d.min() < -0.01
    assert abs(-d.min() - chk["collision"]) < 5e-3
