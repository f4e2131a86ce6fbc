"""BSplineBasis (cableplan/bspline.py) against independent references.

* values: a hand-written Cox-de Boor recursion on the clamped uniform knot vector, and scipy's
  ``BSpline`` built here from knots constructed in the test;
* derivatives: central finite differences of the values (away from knots);
* Taylor matrices: exact Taylor expansion of a piecewise polynomial inside one interval;
* ``gram(nu)``: adaptive numerical quadrature (``scipy.integrate.quad_vec``) of B^T B;
* ``min_snap``: rest at both ends (derivatives 1..K zero), end values, waypoint pass-through,
  and optimality (no admissible perturbation lowers the objective);
* ``rest_fit``: rest conditions, exact recovery of a representable curve, goal_free.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad_vec
from scipy.interpolate import BSpline

from cableplan.bspline import BSplineBasis


# -- independent references ---------------------------------------------------------------------
def clamped_knots(degree, segments):
    return np.r_[np.zeros(degree), np.linspace(0, 1, segments + 1), np.ones(degree)]


def cox_de_boor(knots, degree, x):
    """(N, size) basis values by the textbook recursion (right end: last function = 1)."""
    x = np.atleast_1d(np.asarray(x, float))
    t = np.asarray(knots, float)
    m = len(t) - 1
    # degree 0: half-open intervals, the last non-empty one closed on the right
    B = np.zeros((x.size, m))
    last = max(i for i in range(m) if t[i] < t[i + 1])
    for i in range(m):
        if t[i] < t[i + 1]:
            inside = (x >= t[i]) & (x < t[i + 1])
            if i == last:
                inside |= x == t[i + 1]
            B[:, i] = inside
    for p in range(1, degree + 1):
        Bn = np.zeros((x.size, m - p))
        for i in range(m - p):
            a = t[i + p] - t[i]
            b = t[i + p + 1] - t[i + 1]
            left = (x - t[i]) / a * B[:, i] if a > 0 else 0.0
            right = (t[i + p + 1] - x) / b * B[:, i + 1] if b > 0 else 0.0
            Bn[:, i] = left + right
        B = Bn
    return B


def off_knot_points(segments, per=7, margin=0.1):
    """Points strictly inside every interval (finite differences there are smooth)."""
    e = np.linspace(0, 1, segments + 1)
    f = np.linspace(margin, 1 - margin, per)
    return np.concatenate([a + f * (b - a) for a, b in zip(e[:-1], e[1:])])


CASES = [(1, 1), (3, 4), (5, 6), (9, 12), (9, 13), (13, 16)]


# -- basis values -------------------------------------------------------------------------------
@pytest.mark.parametrize("degree,segments", CASES)
def test_values_match_cox_de_boor_and_scipy(degree, segments):
    b = BSplineBasis(degree, segments)
    assert b.size == segments + degree
    np.testing.assert_allclose(b.knots, clamped_knots(degree, segments), atol=0)
    x = np.r_[0.0, np.linspace(0, 1, 97), off_knot_points(segments), 1.0]
    M = b.matrix(x)
    ref = cox_de_boor(clamped_knots(degree, segments), degree, x)
    np.testing.assert_allclose(M, ref, atol=1e-12)
    # scipy, one basis function at a time, on knots built here
    t = clamped_knots(degree, segments)
    for i in range(b.size):
        c = np.zeros(b.size)
        c[i] = 1.0
        ys = BSpline(t, c, degree, extrapolate=True)(x)
        np.testing.assert_allclose(M[:, i], ys, atol=1e-12)
    # partition of unity, non-negativity, clamped ends
    np.testing.assert_allclose(M.sum(1), 1.0, atol=1e-12)
    assert M.min() >= -1e-14
    np.testing.assert_allclose(b.matrix(0.0)[0], np.eye(b.size)[0], atol=1e-14)
    np.testing.assert_allclose(b.matrix(1.0)[0], np.eye(b.size)[-1], atol=1e-14)


@pytest.mark.parametrize("degree,segments", CASES)
def test_derivatives_match_scipy_derivative(degree, segments):
    """matrix(nu) against scipy's BSpline.derivative(nu) of each basis function."""
    b = BSplineBasis(degree, segments)
    t = clamped_knots(degree, segments)
    x = off_knot_points(segments, per=5)
    for nu in range(1, degree + 1):
        M = b.matrix(x, nu)
        for i in range(b.size):
            c = np.zeros(b.size)
            c[i] = 1.0
            ref = BSpline(t, c, degree).derivative(nu)(x)
            scale = max(1.0, np.abs(ref).max())
            np.testing.assert_allclose(M[:, i], ref, atol=1e-9 * scale)


@pytest.mark.parametrize("degree,segments", [(3, 4), (5, 6), (9, 12)])
def test_derivatives_match_finite_differences(degree, segments):
    """d/dtau of matrix(nu - 1) by a 4th-order central difference equals matrix(nu)."""
    b = BSplineBasis(degree, segments)
    x = off_knot_points(segments, per=5, margin=0.2)
    h = 1e-4 / segments
    for nu in range(1, degree + 1):
        Mm2, Mm1, Mp1, Mp2 = (b.matrix(x + s * h, nu - 1) for s in (-2, -1, 1, 2))
        fd = (Mm2 - 8 * Mm1 + 8 * Mp1 - Mp2) / (12 * h)
        M = b.matrix(x, nu)
        scale = np.abs(M).max()
        np.testing.assert_allclose(fd, M, atol=1e-6 * scale)


def test_derivative_above_degree_is_zero():
    b = BSplineBasis(5, 6)
    np.testing.assert_array_equal(b.matrix(np.linspace(0, 1, 11), 6), 0.0)


@settings(max_examples=25, deadline=None)
@given(degree=st.integers(1, 12), segments=st.integers(1, 20),
       seed=st.integers(0, 2 ** 31 - 1))
def test_evaluate_is_linear_in_coefficients(degree, segments, seed):
    """evaluate(C) = sum_i C_i B_i against Cox-de Boor, for random coefficients."""
    rng = np.random.default_rng(seed)
    b = BSplineBasis(degree, segments)
    C = rng.normal(size=(b.size, 3))
    x = rng.uniform(0, 1, 40)
    ref = cox_de_boor(clamped_knots(degree, segments), degree, x) @ C
    np.testing.assert_allclose(b.evaluate(C, x), ref, atol=1e-10)


@pytest.mark.parametrize("degree,segments", [(5, 6), (9, 12)])
def test_taylor_matrices_expand_exactly_inside_an_interval(degree, segments):
    """sum_k T_k(tau0) h^k equals the value at tau0 + h (a polynomial of degree p per piece)."""
    b = BSplineBasis(degree, segments)
    rng = np.random.default_rng(3)
    C = rng.normal(size=(b.size, 2))
    for k in range(segments):
        a = k / segments
        tau0 = a + 0.3 / segments
        h = 0.5 / segments  # stays in [a, a + 1/segments)
        Tm = b.taylor_matrices(np.array([tau0]), degree)
        assert len(Tm) == degree + 1
        pred = sum(Tk @ C * h ** j for j, Tk in enumerate(Tm))
        np.testing.assert_allclose(pred, b.evaluate(C, tau0 + h), atol=1e-9)
        for j, Tk in enumerate(Tm):
            np.testing.assert_allclose(Tk * math.factorial(j), b.matrix(tau0, j), atol=1e-12)


# -- Gram matrices ------------------------------------------------------------------------------
@pytest.mark.parametrize("degree,segments,nu", [(9, 12, 4), (5, 6, 4), (13, 16, 4), (9, 12, 2),
                                                (7, 3, 0)])
def test_gram_against_quadrature(degree, segments, nu):
    b = BSplineBasis(degree, segments)
    t = clamped_knots(degree, segments)
    splines = BSpline(t, np.eye(b.size), degree)
    if nu:
        splines = splines.derivative(nu)

    def integrand(x):
        v = splines(x)
        return np.outer(v, v)

    G_ref = np.zeros((b.size, b.size))
    edges = np.linspace(0, 1, segments + 1)
    for a, c in zip(edges[:-1], edges[1:]):  # integrate piece by piece (smooth inside)
        G_ref += quad_vec(integrand, a + 1e-15, c - 1e-15, epsabs=1e-13, epsrel=1e-12)[0]
    G = b.gram(nu)
    np.testing.assert_allclose(G, G.T, atol=1e-12 * np.abs(G).max())
    np.testing.assert_allclose(G, G_ref, rtol=1e-8, atol=1e-9 * np.abs(G_ref).max())
    assert np.linalg.eigvalsh(G).min() > -1e-9 * np.abs(G).max()


def test_gram4_quadratic_form_is_the_snap_integral():
    """c^T G4 c = int_0^1 (x''''(tau))^2 dtau for random coefficients; 0 for a cubic."""
    b = BSplineBasis(9, 12)
    G = b.gram(4)
    rng = np.random.default_rng(7)
    c = rng.normal(size=b.size)
    snap = BSpline(b.knots, c, 9).derivative(4)
    ref = sum(quad_vec(lambda x: snap(x) ** 2, a, e, epsrel=1e-12)[0]
              for a, e in zip(np.linspace(0, 1, 13)[:-1], np.linspace(0, 1, 13)[1:]))
    assert c @ G @ c == pytest.approx(ref, rel=1e-9)
    # a cubic polynomial is represented exactly and has no snap
    x = np.linspace(0, 1, 200)
    cubic = 1 - 2 * x + 3 * x ** 2 - 0.5 * x ** 3
    cc = np.linalg.lstsq(b.matrix(x), cubic, rcond=None)[0]
    np.testing.assert_allclose(b.matrix(x) @ cc, cubic, atol=1e-10)
    assert abs(cc @ G @ cc) < 1e-12 * (c @ G @ c)


# -- minimum snap -------------------------------------------------------------------------------
def _rest_tol(b, C, tau, nu):
    """Round-off scale of the nu-th derivative at tau: sum_i |B_i^(nu)(tau)| |C_i|."""
    return 1e-11 * float((np.abs(b.matrix(tau, nu)) @ np.abs(C)).max()) + 1e-12


def _snap_cost(b, C):
    G = b.gram(4)
    return float(sum(C[:, d] @ G @ C[:, d] for d in range(C.shape[1])))


@pytest.mark.parametrize("K,degree,segments", [(8, 9, 12), (4, 5, 8), (12, 13, 16)])
def test_min_snap_rests_at_both_ends(K, degree, segments):
    b = BSplineBasis(degree, segments)
    start, goal = np.array([0.0, -0.2, 1.0]), np.array([1.5, 0.3, 0.8])
    C = b.min_snap(start, goal, rest_order=K)
    assert C.shape == (b.size, 3)
    np.testing.assert_allclose(b.evaluate(C, 0.0)[0], start, atol=1e-12)
    np.testing.assert_allclose(b.evaluate(C, 1.0)[0], goal, atol=1e-12)
    for nu in range(1, K + 1):
        for tau in (0.0, 1.0):
            d = b.evaluate(C, tau, nu)[0]
            assert np.abs(d).max() <= _rest_tol(b, C, tau, nu), (nu, tau, d)
    # independent: finite differences near the ends are flat too (first derivative)
    eps = 1e-6
    v0 = (b.evaluate(C, eps) - b.evaluate(C, 0.0)) / eps
    assert np.abs(v0).max() < 1e-6
    # it moves: the midpoint is between start and goal
    mid = b.evaluate(C, 0.5)[0]
    assert 0.0 < mid[0] < 1.5


def test_min_snap_is_optimal():
    """No perturbation of the free control points (rest kept) lowers the snap integral."""
    K, b = 8, BSplineBasis(9, 14)
    start, goal = np.zeros(3), np.array([1.0, 0.5, -0.2])
    C = b.min_snap(start, goal, rest_order=K)
    J = _snap_cost(b, C)
    rng = np.random.default_rng(11)
    r = K + 1
    for _ in range(20):
        D = np.zeros_like(C)
        D[r:b.size - r] = rng.normal(size=(b.size - 2 * r, 3)) * 1e-3
        assert _snap_cost(b, C + D) >= J * (1 - 1e-12)
    # the gradient in the free directions vanishes: G[free] C = 0
    G = b.gram(4)
    g = G[r:b.size - r] @ C
    assert np.abs(g).max() < 1e-8 * np.abs(G).max() * np.abs(C).max()


def test_min_snap_passes_waypoints():
    K, b = 8, BSplineBasis(9, 16)
    start, goal = np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 1.0])
    through = [(0.3, np.array([0.5, 0.4, 1.2])), (0.7, np.array([1.6, -0.3, 0.9]))]
    C = b.min_snap(start, goal, rest_order=K, through=through)
    for tw, p in through:
        np.testing.assert_allclose(b.evaluate(C, tw)[0], p, atol=1e-9)
    for nu in range(1, K + 1):
        for tau in (0.0, 1.0):
            assert np.abs(b.evaluate(C, tau, nu)[0]).max() <= _rest_tol(b, C, tau, nu)
    # optimal among splines through the waypoints: perturb inside the constraints' null space
    r = K + 1
    A = np.array([b.matrix(tw)[0][r:b.size - r] for tw, _ in through])
    _, s, Vt = np.linalg.svd(A)
    null = Vt[len(through):].T
    J = _snap_cost(b, C)
    rng = np.random.default_rng(5)
    for _ in range(10):
        D = np.zeros_like(C)
        D[r:b.size - r] = null @ rng.normal(size=(null.shape[1], 3)) * 1e-3
        for tw, p in through:
            np.testing.assert_allclose(b.evaluate(C + D, tw)[0], p, atol=1e-9)
        assert _snap_cost(b, C + D) >= J * (1 - 1e-10)


# -- rest fit -----------------------------------------------------------------------------------
def _smooth_rest_curve(u, start, goal):
    """A rest-to-rest curve whose first 8 derivatives vanish at both ends (polynomial in u)."""
    # the degree-17 smoothstep: s^(k)(0) = s^(k)(1) = 0 for k = 1..8
    from scipy.special import comb
    N = 8
    s = sum(comb(N + k, k) * comb(2 * N + 1, N - k) * (-u) ** k for k in range(N + 1)) \
        * u ** (N + 1)
    return start[None] + s[:, None] * (goal - start)[None]


def test_rest_fit_rest_conditions_and_accuracy():
    K, b = 8, BSplineBasis(9, 30)
    start, goal = np.array([0.0, -0.1, 1.0]), np.array([1.0, 0.4, 1.3])
    u = np.linspace(0, 1, 400)
    vals = _smooth_rest_curve(u, start, goal)
    C = b.rest_fit(u, vals, start, goal, rest_order=K)
    r = K + 1
    np.testing.assert_array_equal(C[:r], np.repeat(start[None], r, 0))
    np.testing.assert_array_equal(C[-r:], np.repeat(goal[None], r, 0))
    for nu in range(1, K + 1):
        for tau in (0.0, 1.0):
            assert np.abs(b.evaluate(C, tau, nu)[0]).max() <= _rest_tol(b, C, tau, nu)
    err = np.abs(b.evaluate(C, u) - vals).max()
    assert err < 2e-3, err


def test_rest_fit_recovers_a_representable_curve():
    K, b = 4, BSplineBasis(5, 16)
    rng = np.random.default_rng(2)
    r = K + 1
    start, goal = rng.normal(size=3), rng.normal(size=3)
    C_true = np.vstack([np.repeat(start[None], r, 0), rng.normal(size=(b.size - 2 * r, 3)),
                        np.repeat(goal[None], r, 0)])
    u = np.linspace(0, 1, 300)
    C = b.rest_fit(u, b.evaluate(C_true, u), start, goal, rest_order=K)
    np.testing.assert_allclose(C, C_true, atol=1e-9)
    # goal_free: the goal is fit (as one repeated control point)
    Cg = b.rest_fit(u, b.evaluate(C_true, u), start, None, rest_order=K, goal_free=True)
    np.testing.assert_allclose(Cg, C_true, atol=1e-9)
    np.testing.assert_allclose(b.evaluate(Cg, 1.0)[0], goal, atol=1e-9)


def test_rest_fit_too_few_control_points():
    b = BSplineBasis(3, 2)  # 5 control points; rest order 4 fixes 10
    with pytest.raises(ValueError):
        b.rest_fit(np.linspace(0, 1, 10), np.zeros((10, 3)), np.zeros(3), np.zeros(3), 4)


def test_invalid_basis():
    with pytest.raises(ValueError):
        BSplineBasis(0, 3)
    with pytest.raises(ValueError):
        BSplineBasis(3, 0)
