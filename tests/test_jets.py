"""Truncated Taylor jets against analytic series (by hand and by sympy), numpy vs CasADi, and
algebraic properties on random coefficients."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableplan.jets import Jet, constant, cross, dot, norm, sin_cos, stack3, unit

L = 8  # jet length used in the analytic tests
RTOL = 1e-12


def coeffs(j: Jet) -> np.ndarray:
    return np.array([np.asarray(c, float) for c in j.c])


def assert_series(j: Jet, expected, rtol=RTOL, atol=1e-14):
    got = coeffs(j)
    expected = np.asarray(expected, float)
    assert got.shape[0] == expected.shape[0], f"length {got.shape[0]} != {expected.shape[0]}"
    assert got.size == expected.size, (got.shape, expected.shape)
    expected = expected.reshape(got.shape)
    scale = np.abs(expected).max() + atol
    np.testing.assert_allclose(got, expected, rtol=rtol, atol=rtol * scale)


def sym_series(expr, s, n):
    """Taylor coefficients c_0..c_{n-1} of a sympy expression in s (independent reference)."""
    import sympy as sp
    ser = sp.series(expr, s, 0, n).removeO()
    return [float(ser.coeff(s, k)) for k in range(n)]


def scalar_jet(cs):
    return Jet([np.atleast_1d(np.asarray(c, float)) for c in cs])


def vector_jet(cs3):
    """cs3: (L, 3) coefficients -> vector jet with (3, 1) coefficients."""
    return Jet([np.asarray(c, float).reshape(3, 1) for c in cs3])


# -- construction -------------------------------------------------------------------------
def test_from_derivatives_and_back():
    d = [2.0, -1.0, 6.0, 12.0, 48.0]
    j = Jet.from_derivatives(d)
    assert_series(j, [2.0, -1.0, 3.0, 2.0, 2.0])
    np.testing.assert_allclose(j.derivatives(), d)
    assert j.derivative(3) == pytest.approx(12.0)
    assert j.order == 4 and len(j) == 5
    assert_series(j.deriv(), [-1.0, 6.0, 6.0, 8.0])  # d/dt of sum c_k s^k
    assert len(j.truncate(2)) == 2
    with pytest.raises(ValueError):
        Jet([])
    with pytest.raises(ValueError):
        Jet([1.0]).deriv()


def test_constant_and_linear_ops():
    a = scalar_jet([1.0, 2.0, 3.0, 4.0])
    b = scalar_jet([0.5, -1.0, 0.25])
    assert_series(a + b, [1.5, 1.0, 3.25])  # shorter operand wins
    assert_series(a - b, [0.5, 3.0, 2.75])
    assert_series(2.0 + a, [3.0, 2.0, 3.0, 4.0])
    assert_series(2.0 - a, [1.0, -2.0, -3.0, -4.0])
    assert_series(a - 1.0, [0.0, 2.0, 3.0, 4.0])
    assert_series(-a, [-1.0, -2.0, -3.0, -4.0])
    assert_series(a * 3.0, [3.0, 6.0, 9.0, 12.0])
    assert_series(3.0 * a, [3.0, 6.0, 9.0, 12.0])
    assert_series(a / 2.0, [0.5, 1.0, 1.5, 2.0])
    c = constant(np.array([7.0]), 4)
    assert_series(c * a, [7.0, 14.0, 21.0, 28.0])
    assert_series(c.deriv(), [0.0, 0.0, 0.0])


# -- analytic series ------------------------------------------------------------------------
def test_product_of_exponentials():
    a, b = 0.7, -1.9
    ea = scalar_jet([a ** k / math.factorial(k) for k in range(L)])
    eb = scalar_jet([b ** k / math.factorial(k) for k in range(L)])
    assert_series(ea * eb, [(a + b) ** k / math.factorial(k) for k in range(L)])


def test_product_matches_polynomial_convolution():
    rng = np.random.default_rng(1)
    pa, pb = rng.normal(size=L), rng.normal(size=6)
    assert_series(scalar_jet(pa) * scalar_jet(pb), np.convolve(pa, pb)[:6])


@pytest.mark.parametrize("alpha", [0.5, -0.5, -1.0, 2.0, 3.0, 1.7, -2.3])
def test_power_binomial_series(alpha):
    x0, x1 = 1.6, 0.9  # x(s) = x0 + x1 s
    x = scalar_jet([x0, x1] + [0.0] * (L - 2))
    exp = []
    for k in range(L):
        binom = np.prod([alpha - i for i in range(k)]) / math.factorial(k)
        exp.append(binom * x0 ** (alpha - k) * x1 ** k)
    assert_series(x.power(alpha), exp)


def test_sqrt_reciprocal_and_division_of_a_nonlinear_jet():
    sp = pytest.importorskip("sympy")
    s = sp.Symbol("s")
    expr_x = 2 + sp.sin(s) + s ** 3 / 3
    x = scalar_jet(sym_series(expr_x, s, L))
    assert_series(x.sqrt(), sym_series(sp.sqrt(expr_x), s, L))
    assert_series(1.0 / x, sym_series(1 / expr_x, s, L))
    assert_series(x.power(-1.5), sym_series(expr_x ** sp.Rational(-3, 2), s, L))
    y = scalar_jet(sym_series(sp.exp(s) - s ** 2, s, L))
    assert_series(y / x, sym_series((sp.exp(s) - s ** 2) / expr_x, s, L))


def test_sin_cos_linear_and_nonlinear():
    w, phi = 2.3, 0.4
    u = scalar_jet([phi, w] + [0.0] * (L - 2))
    sn, cs = sin_cos(u)
    assert_series(sn, [w ** k * math.sin(phi + k * math.pi / 2) / math.factorial(k)
                       for k in range(L)])
    assert_series(cs, [w ** k * math.cos(phi + k * math.pi / 2) / math.factorial(k)
                       for k in range(L)])
    # u = s^2: sin(s^2) = s^2 - s^6/6, cos(s^2) = 1 - s^4/2 (+ s^8/24 beyond L)
    u2 = scalar_jet([0.0, 0.0, 1.0] + [0.0] * (L - 3))
    sn, cs = sin_cos(u2)
    assert_series(sn, [0, 0, 1, 0, 0, 0, -1 / 6, 0])
    assert_series(cs, [1, 0, 0, 0, -0.5, 0, 0, 0])


def test_sin_cos_against_sympy():
    sp = pytest.importorskip("sympy")
    s = sp.Symbol("s")
    ue = 0.3 + 1.2 * s - 0.7 * s ** 2 + sp.exp(s) / 5
    u = scalar_jet(sym_series(ue, s, L))
    sn, cs = sin_cos(u)
    assert_series(sn, sym_series(sp.sin(ue), s, L))
    assert_series(cs, sym_series(sp.cos(ue), s, L))


def test_unit_norm_dot_cross():
    sp = pytest.importorskip("sympy")
    s = sp.Symbol("s")
    # a = r(s) (cos s, sin s, 0) with r = 2 + s + s^2: unit(a) = (cos s, sin s, 0)
    r = 2 + s + s ** 2
    a_e = [r * sp.cos(s), r * sp.sin(s), sp.Integer(0)]
    a = vector_jet(np.array([sym_series(c, s, L) for c in a_e]).T)
    u = unit(a)
    exp_u = np.array([sym_series(sp.cos(s), s, L), sym_series(sp.sin(s), s, L), [0.0] * L]).T
    assert_series(Jet([c[:, 0] for c in u.c]), exp_u)
    assert_series(norm(a), np.array(sym_series(r, s, L))[:, None])
    b_e = [1 + s, sp.exp(-s), s ** 2 - 3]
    b = vector_jet(np.array([sym_series(c, s, L) for c in b_e]).T)
    dot_e = sum(x * y for x, y in zip(a_e, b_e))
    assert_series(dot(a, b), np.array(sym_series(dot_e, s, L))[:, None])
    cr_e = [a_e[1] * b_e[2] - a_e[2] * b_e[1], a_e[2] * b_e[0] - a_e[0] * b_e[2],
            a_e[0] * b_e[1] - a_e[1] * b_e[0]]
    cr = cross(a, b)
    assert_series(Jet([c[:, 0] for c in cr.c]),
                  np.array([sym_series(c, s, L) for c in cr_e]).T)


def test_cross_simple_polynomials():
    # a = (1, s, 0), b = (0, 1, s): a x b = (s^2, -s, 1)
    a = vector_jet([[1, 0, 0], [0, 1, 0], [0, 0, 0]])
    b = vector_jet([[0, 1, 0], [0, 0, 1], [0, 0, 0]])
    c = cross(a, b)
    assert_series(Jet([x[:, 0] for x in c.c]), [[0, 0, 1], [0, -1, 0], [1, 0, 0]])
    assert_series(dot(a, c), [[0.0]] * 3)  # orthogonal at every order


def test_vectorised_over_instants():
    """(3, N) coefficients give per-instant results identical to N separate jets."""
    rng = np.random.default_rng(3)
    N = 5
    A = rng.normal(size=(L, 3, N)) + np.array([2.0, 0, 0])[None, :, None]
    B = rng.normal(size=(L, 3, N))
    ja, jb = Jet(list(A)), Jet(list(B))
    out = unit(cross(ja, jb) + ja) * dot(ja, jb)
    for i in range(N):
        oi = unit(cross(Jet(list(A[:, :, i:i + 1])), Jet(list(B[:, :, i:i + 1])))
                  + Jet(list(A[:, :, i:i + 1]))) * dot(Jet(list(A[:, :, i:i + 1])),
                                                        Jet(list(B[:, :, i:i + 1])))
        np.testing.assert_allclose(coeffs(out)[:, :, i], coeffs(oi)[:, :, 0], rtol=1e-13,
                                   atol=1e-13)


def test_scale_time():
    """x(t) = y(t / T): the k-th coefficient divides by T^k."""
    T = 2.5
    y = scalar_jet([1.0 / math.factorial(k) for k in range(L)])  # e^tau
    assert_series(y.scale_time(T), [T ** -k / math.factorial(k) for k in range(L)])


# -- numpy and CasADi give the same numbers -------------------------------------------------
def _expression(a, b, u):
    """A chain of every operation, as the flatness map uses them."""
    sn, cs = sin_cos(u)
    d = dot(a, b)
    r2 = dot(a, a)
    v = unit(cross(a, b)) * norm(a) + b * sn / (d * d + 1.0) - a * cs.power(2.0)
    w = stack3(v[0] * v[1], (r2 + 1.0).sqrt(), 1.0 / (dot(v, v) + 0.5))
    return w + (3.0 - a) * r2.power(-0.5), dot(w, a).deriv()


def test_numpy_and_casadi_agree():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(L, 3)) + np.array([1.5, 0.5, 0])
    B = rng.normal(size=(L, 3)) + np.array([0, 1.0, 0.3])
    U = rng.normal(size=L)
    # numpy
    a, b = vector_jet(A), vector_jet(B)
    u = scalar_jet(U)
    w, dw = _expression(a, b, u)
    # casadi, symbolic then evaluated
    xa = ca.SX.sym("a", 3 * L)
    xb = ca.SX.sym("b", 3 * L)
    xu = ca.SX.sym("u", L)
    sa = Jet([xa[3 * k:3 * k + 3] for k in range(L)])
    sb = Jet([xb[3 * k:3 * k + 3] for k in range(L)])
    su = Jet([xu[k] for k in range(L)])
    sw, sdw = _expression(sa, sb, su)
    f = ca.Function("f", [xa, xb, xu], [ca.horzcat(*sw.c), ca.horzcat(*sdw.c)])
    W, DW = f(A.ravel(), B.ravel(), U)
    np.testing.assert_allclose(np.asarray(W).T, coeffs(w)[:, :, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(DW).ravel(), coeffs(dw).ravel(), rtol=1e-12,
                               atol=1e-12)
    assert len(sw) == len(w) and len(sdw) == len(dw) == L - 1


# -- properties on random coefficients -------------------------------------------------------
finite = st.floats(-2.0, 2.0, allow_nan=False)
away = st.one_of(st.floats(0.5, 2.0), st.floats(-2.0, -0.5))


@st.composite
def jets(draw, first=finite, min_len=1, max_len=8):
    n = draw(st.integers(min_len, max_len))
    return [draw(first)] + [draw(finite) for _ in range(n - 1)]


def _close(x: Jet, y: Jet, rtol=1e-9):
    cx, cy = coeffs(x), coeffs(y)
    assert cx.shape == cy.shape
    np.testing.assert_allclose(cx, cy, rtol=rtol, atol=rtol * (1 + np.abs(cy).max()))


@settings(max_examples=60, deadline=None)
@given(jets(), jets(first=away))
def test_prop_division_inverts_product(a, b):
    ja, jb = scalar_jet(a), scalar_jet(b)
    m = min(len(a), len(b))
    _close((ja * jb) / jb, ja.truncate(m))


@settings(max_examples=60, deadline=None)
@given(jets(first=st.floats(0.5, 3.0)))
def test_prop_sqrt_squared(x):
    jx = scalar_jet(x)
    r = jx.sqrt()
    _close(r * r, jx)
    _close(jx.power(1.5).power(2.0 / 3.0), jx)


@settings(max_examples=60, deadline=None)
@given(jets(min_len=2), jets(min_len=2))
def test_prop_product_rule(a, b):
    ja, jb = scalar_jet(a), scalar_jet(b)
    _close((ja * jb).deriv(), ja.deriv() * jb + ja * jb.deriv())


@settings(max_examples=60, deadline=None)
@given(jets(), jets())
def test_prop_product_is_truncated_convolution(a, b):
    m = min(len(a), len(b))
    expected = np.convolve(a, b)[:m]
    _close(scalar_jet(a) * scalar_jet(b), scalar_jet(expected))


@settings(max_examples=60, deadline=None)
@given(jets(min_len=2))
def test_prop_sin_cos_identities(u):
    ju = scalar_jet(u)
    sn, cs = sin_cos(ju)
    one = sn * sn + cs * cs
    _close(one, scalar_jet([1.0] + [0.0] * (len(u) - 1)))
    # chain rule: (sin u)' = cos u * u'
    _close(sn.deriv(), cs.truncate(len(u) - 1) * ju.deriv())


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=3 * 6, max_size=3 * 6))
def test_prop_unit_has_unit_norm_and_cross_is_orthogonal(vals):
    A = np.array(vals).reshape(6, 3)
    A[0] += np.array([2.5, 0.0, 0.0])  # away from zero
    B = np.roll(A, 1, axis=1) * 0.7 + np.array([0.0, 1.0, 0.0])
    a, b = vector_jet(A), vector_jet(B)
    u = unit(a)
    _close(dot(u, u), Jet([np.array([1.0])] + [np.array([0.0])] * 5))
    c = cross(a, b)
    zero = Jet([np.array([0.0])] * 6)
    for v in (a, b):
        d = dot(c, v)
        np.testing.assert_allclose(coeffs(d), coeffs(zero),
                                   atol=1e-10 * (1 + np.abs(A).max() * np.abs(B).max()) ** 2)
