"""The body-rate row: the same set as |omega| <= limit, in rad/s and smooth at rest."""
import types

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cableplan.model import Robot
from cableplan.planner.constraints.body_rate import BodyRateConstraint


def _row(limit):
    robot = Robot(name="r", point=1, mass=0.032, inertia=(1.66e-5, 1.66e-5, 2.93e-5),
                  thrust_max=0.6, body_rate_max=limit)
    problem = types.SimpleNamespace(system=types.SimpleNamespace(robots=(robot,)))
    c = BodyRateConstraint(problem)
    w = ca.SX.sym("w", 3)
    J = {"robots": {"r": {"omega": types.SimpleNamespace(c=[w])}}}
    ex, lb, ub = c.rows(J)
    e = ca.vertcat(*ex)
    return ca.Function("row", [w], [e, ca.jacobian(e, w)]), lb[0], ub[0], c.margin


@settings(max_examples=200, deadline=None)
@given(st.floats(2.0, 30.0), st.floats(0.0, 2.0),
       st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda u: np.linalg.norm(u) > 1e-3))
def test_row_bound_is_the_norm_limit(limit, frac, direction):
    f, lb, ub, margin = _row(limit)
    u = np.asarray(direction) / np.linalg.norm(direction)
    w = frac * limit * u
    value, grad = (np.asarray(v).ravel() for v in f(w))
    assert lb == -np.inf
    inside = np.linalg.norm(w) <= (1 - margin) * limit
    assert (value[0] <= ub + 1e-12) == inside or np.isclose(np.linalg.norm(w),
                                                            (1 - margin) * limit)
    # rad/s: the row's gradient in omega has norm |w| / sqrt(|w|^2 + 1) <= 1
    assert np.linalg.norm(grad) <= 1.0 + 1e-12
    assert np.isfinite(value).all() and np.isfinite(grad).all()


def test_row_reads_an_excess_in_rad_per_s():
    """3 % over a 10 rad/s limit is a violation of about 0.3 (rad/s), not of 6 (rad^2/s^2)."""
    f, _, ub, margin = _row(10.0)
    w = np.array([1.03 * 10.0, 0.0, 0.0])
    excess = float(f(w)[0]) - ub
    assert 0.3 < excess < 0.45
    # smooth at rest: a zero gradient, finite
    g0 = np.asarray(f(np.zeros(3))[1]).ravel()
    assert np.allclose(g0, 0.0)
