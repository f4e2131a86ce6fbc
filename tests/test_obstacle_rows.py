"""The NLP's smooth obstacle rows: exact where the plain soft maximum is representable, finite
(value and Jacobian) everywhere else, and conservative against the exact signed distance."""
import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableplan.planner.constraints.obstacles import BETA, _smooth_outside, signed_distance
from cableplan.problem import Obstacle

BOX = (-0.4, -0.3, 0.2, 0.5, 0.3, 1.1)  # lo, hi
CYL = (0.2, -0.1, 0.25, 0.0, 1.5)  # centre xy, radius, z range
CLEAR = 0.05


def _row(kind, q):
    p = ca.SX.sym("p", 3)
    e = _smooth_outside(kind, ca.DM(q), p, CLEAR)
    return ca.Function("row", [p], [e, ca.jacobian(e, p)])


def _plain(kind, q, x):
    """The unshifted soft maximum (overflows far from the obstacle)."""
    if kind == "box":
        t = [q[i] - CLEAR - x[i] for i in range(3)] + [x[i] - q[3 + i] - CLEAR for i in range(3)]
    else:
        d = np.hypot(x[0] - q[0], x[1] - q[1])
        t = [d - q[2] - CLEAR, q[3] - CLEAR - x[2], x[2] - q[4] - CLEAR]
    t = np.array(t)
    with np.errstate(over="ignore"):
        return np.log(np.exp(BETA * t).sum()) / BETA - np.log(len(t)) / BETA


def _terms(kind, q, x):
    """The distances to the half-spaces and their gradients (unit normals) in x."""
    if kind == "box":
        E = np.eye(3)
        t = [v for i in range(3) for v in (q[i] - CLEAR - x[i], x[i] - q[3 + i] - CLEAR)]
        N = [v for i in range(3) for v in (-E[i], E[i])]
    else:
        r = np.array([x[0] - q[0], x[1] - q[1]])
        d = np.sqrt(r @ r + 1e-12)
        t = [d - q[2] - CLEAR, q[3] - CLEAR - x[2], x[2] - q[4] - CLEAR]
        N = [np.array([r[0] / d, r[1] / d, 0.0]), np.array([0.0, 0.0, -1.0]),
             np.array([0.0, 0.0, 1.0])]
    return np.array(t), np.array(N)


def _obstacle(kind, q):
    if kind == "box":
        return Obstacle(type="box", lo=tuple(q[:3]), hi=tuple(q[3:]))
    return Obstacle(type="cylinder", center=tuple(q[:2]), radius=q[2], z=(q[3], q[4]))


coord = st.floats(-6.0, 6.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(["box", "cylinder"]), coord, coord, coord)
def test_smooth_obstacle_row_is_finite_exact_and_conservative(kind, x, y, z):
    q = BOX if kind == "box" else CYL
    f = _row(kind, q)
    v, J = (np.asarray(a, float).ravel() for a in f([x, y, z]))
    assert np.isfinite(v).all() and np.isfinite(J).all()
    plain = _plain(kind, q, [x, y, z])
    if np.isfinite(plain):
        assert abs(v[0] - plain) < 1e-9 * max(1.0, abs(plain))
    # the soft maximum's gradient: the half-spaces' unit normals weighted by the softmax
    t, N = _terms(kind, q, np.array([x, y, z]))
    w = np.exp(BETA * (t - t.max()))
    np.testing.assert_allclose(J, (w / w.sum()) @ N, atol=1e-9)
    assert np.linalg.norm(J) <= 1.0 + 1e-9
    if v[0] >= 0:  # the row admits the point: it is out of the grown obstacle
        d = signed_distance(_obstacle(kind, q), np.array([x, y, z]))
        assert d >= CLEAR - 1e-9


def test_far_from_a_box_the_jacobian_stays_finite():
    # 2.4 m out of a box: exp(BETA * 2.4) overflows the unshifted form (IPOPT then stopped
    # with Invalid_Number_Detected on generated problem s7)
    f = _row("box", BOX)
    v, J = (np.asarray(a, float).ravel() for a in f([0.5 + CLEAR + 2.4, 0.0, 0.6]))
    assert abs(v[0] - (2.4 - np.log(6) / BETA)) < 1e-6
    assert np.allclose(J, [1.0, 0.0, 0.0])


def _reference_distance(kind, q, x):
    """Signed distance by geometry: outside, the distance to the nearest point of the solid
    (the point clipped into it); inside, minus the distance to the nearest face."""
    x = np.asarray(x, float)
    if kind == "box":
        lo, hi = np.array(q[:3]), np.array(q[3:])
        inner = np.clip(x, lo, hi)
        if np.any(inner != x):
            return float(np.linalg.norm(x - inner))
        return -float(min((x - lo).min(), (hi - x).min()))
    c, r, z0, z1 = np.array(q[:2]), q[2], q[3], q[4]
    rad = np.linalg.norm(x[:2] - c)
    near_xy = x[:2] if rad <= r else c + (x[:2] - c) * (r / rad)
    inner = np.array([*near_xy, np.clip(x[2], z0, z1)])
    if np.any(np.abs(inner - x) > 0):
        return float(np.linalg.norm(x - inner))
    return -float(min(r - rad, x[2] - z0, z1 - x[2]))


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["box", "cylinder", "sphere"]),
       st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=7))
def test_signed_distance_matches_the_geometry(kind, pts):
    """Vectorized over any leading shape, the same as the geometric construction point by
    point (the dense check and the front end read it)."""
    X = np.array(pts, float)
    if kind == "sphere":
        ob, ref = (Obstacle(type="sphere", center=(0.1, -0.2, 0.9), radius=0.3),
                   lambda x: float(np.linalg.norm(x - [0.1, -0.2, 0.9]) - 0.3))
    else:
        q = BOX if kind == "box" else CYL
        ob, ref = _obstacle(kind, q), (lambda x, q=q: _reference_distance(kind, q, x))
    d = signed_distance(ob, X[None])
    assert d.shape == (1, len(pts))
    np.testing.assert_allclose(d[0], [ref(x) for x in X], atol=1e-12)


def test_worst_penetration_reads_points_and_segments_with_their_clearances():
    """The collision family's dense check: the largest penetration over every point (the
    robots' clearance at the robots) and every segment sample (the cable's), found by
    scanning them one by one."""
    from cableplan.planner.constraints.base import SEGMENT_FRACTIONS
    from cableplan.planner.constraints.obstacles import ObstacleConstraint
    from cableplan.problem import parse_problem
    from test_frontend import C1_BLOCKED
    prob = parse_problem(C1_BLOCKED)
    c = ObstacleConstraint(prob)
    rng = np.random.default_rng(3)
    ob = prob.obstacles[0]
    for _ in range(20):
        P = np.asarray(ob.center) + rng.uniform(-0.3, 0.3, (4, prob.system.n, 3))
        v, _ = c.worst({"p": P})
        ref = 0.0
        for S in P:
            for i in range(prob.system.n):
                cl = prob.clearance_robot if i + 1 in prob.system.robot_points else \
                    prob.clearance_cable
                ref = max(ref, cl - float(signed_distance(ob, S[i])))
            for f in SEGMENT_FRACTIONS:
                for i in range(prob.system.n - 1):
                    x = (1 - f) * S[i] + f * S[i + 1]
                    ref = max(ref, prob.clearance_cable - float(signed_distance(ob, x)))
        assert v == pytest.approx(ref, abs=1e-12)
