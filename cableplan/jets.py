"""Truncated Taylor ("jet") arithmetic over numpy arrays or CasADi expressions.

A :class:`Jet` of length ``L`` holds the Taylor coefficients of a quantity around an instant,

    x(t + s) = c[0] + c[1] s + ... + c[L-1] s**(L-1) + O(s**L),

so ``c[k] = x^(k)(t) / k!``.  Each coefficient is one of

* a numpy array (``(N,)`` for a scalar, ``(3, N)`` for a 3-vector, vectorised over N instants),
* a CasADi ``SX``/``MX`` (``1x1`` scalar, ``3x1`` vector),
* a Python float.

The same code path therefore computes the flatness map numerically (fast, vectorised) and
symbolically (for the NLP).  Products and quotients are truncated to the shorter operand,
and :meth:`Jet.deriv` drops one order, so the length of a result says exactly how many time
derivatives of it are known.  No finite differences anywhere.
"""
from __future__ import annotations

import math
from typing import Sequence

import casadi as ca
import numpy as np

__all__ = ["Jet", "dot", "cross", "norm", "unit", "sin_cos", "stack3", "constant"]

_SYM = (ca.SX, ca.MX)


def _is_sym(x) -> bool:
    return isinstance(x, _SYM)


def _sqrt(x):
    return ca.sqrt(x) if _is_sym(x) else np.sqrt(x)


def _pow(x, a):
    return x ** a if _is_sym(x) else np.power(x, a)


def _sin(x):
    return ca.sin(x) if _is_sym(x) else np.sin(x)


def _cos(x):
    return ca.cos(x) if _is_sym(x) else np.cos(x)


def _sum3(v):
    """Sum over the 3 components of a vector coefficient."""
    if _is_sym(v):
        return v[0] + v[1] + v[2]
    return v[0] + v[1] + v[2]


def _stack(parts):
    if any(_is_sym(p) for p in parts):
        return ca.vertcat(*parts)
    return np.stack(np.broadcast_arrays(*parts))


class Jet:
    """Truncated Taylor series; see the module docstring."""

    __slots__ = ("c",)
    __array_priority__ = 1000  # numpy scalars defer to Jet arithmetic

    def __init__(self, coeffs: Sequence):
        self.c = list(coeffs)
        if not self.c:
            raise ValueError("a Jet needs at least one coefficient")

    # -- construction / conversion ------------------------------------------------------
    @classmethod
    def from_derivatives(cls, derivs: Sequence) -> "Jet":
        """Build from time derivatives ``[x, x', x'', ...]``."""
        return cls([d / math.factorial(k) for k, d in enumerate(derivs)])

    def derivatives(self) -> list:
        """The time derivatives ``[x, x', ..., x^(L-1)]``."""
        return [c * math.factorial(k) for k, c in enumerate(self.c)]

    def derivative(self, k: int):
        """The k-th time derivative at the instant."""
        return self.c[k] * math.factorial(k)

    @property
    def order(self) -> int:
        """Highest known derivative (``len - 1``)."""
        return len(self.c) - 1

    def __len__(self) -> int:
        return len(self.c)

    def truncate(self, length: int) -> "Jet":
        return Jet(self.c[:length])

    def deriv(self) -> "Jet":
        """Time derivative as a jet (one order shorter)."""
        if len(self.c) < 2:
            raise ValueError("derivative of a jet with no derivative information")
        return Jet([(k + 1) * self.c[k + 1] for k in range(len(self.c) - 1)])

    def __getitem__(self, i: int) -> "Jet":
        """Component ``i`` of a vector jet."""
        return Jet([c[i] for c in self.c])

    # -- linear operations ---------------------------------------------------------------
    def __add__(self, other):
        if isinstance(other, Jet):
            n = min(len(self.c), len(other.c))
            return Jet([self.c[k] + other.c[k] for k in range(n)])
        return Jet([self.c[0] + other] + self.c[1:])

    __radd__ = __add__

    def __neg__(self):
        return Jet([-c for c in self.c])

    def __sub__(self, other):
        if isinstance(other, Jet):
            n = min(len(self.c), len(other.c))
            return Jet([self.c[k] - other.c[k] for k in range(n)])
        return Jet([self.c[0] - other] + self.c[1:])

    def __rsub__(self, other):
        return (-self) + other

    # -- products --------------------------------------------------------------------------
    def __mul__(self, other):
        if isinstance(other, Jet):
            a, b = self.c, other.c
            n = min(len(a), len(b))
            out = []
            for k in range(n):
                acc = a[0] * b[k]
                for i in range(1, k + 1):
                    acc = acc + a[i] * b[k - i]
                out.append(acc)
            return Jet(out)
        return Jet([c * other for c in self.c])

    __rmul__ = __mul__

    def __truediv__(self, other):
        if isinstance(other, Jet):
            return self * other.power(-1.0)
        return Jet([c / other for c in self.c])

    def __rtruediv__(self, other):
        return self.power(-1.0) * other

    def power(self, alpha: float) -> "Jet":
        """``x**alpha`` (x[0] must be positive for non-integer alpha)."""
        a = self.c
        y0 = _pow(a[0], alpha)
        inv0 = 1.0 / a[0]
        y = [y0]
        for k in range(1, len(a)):
            acc = None
            for j in range(1, k + 1):
                w = alpha * j - (k - j)
                if w == 0:
                    continue
                term = (w * a[j]) * y[k - j]
                acc = term if acc is None else acc + term
            y.append(acc * inv0 / k if acc is not None else 0.0 * y0)
        return Jet(y)

    def sqrt(self) -> "Jet":
        return self.power(0.5)

    def scale_time(self, T) -> "Jet":
        """Coefficients of x(t) when this jet is in normalized time tau = t / T."""
        out, f = [], 1.0
        for c in self.c:
            out.append(c * f)
            f = f / T
        return Jet(out)


def constant(value, length: int) -> Jet:
    """A jet that does not change with time."""
    zero = 0.0 * value
    return Jet([value] + [zero] * (length - 1))


def dot(a: Jet, b: Jet) -> Jet:
    """Dot product of two vector jets (scalar jet)."""
    n = min(len(a.c), len(b.c))
    out = []
    for k in range(n):
        acc = a.c[0] * b.c[k]
        for i in range(1, k + 1):
            acc = acc + a.c[i] * b.c[k - i]
        out.append(_sum3(acc))
    return Jet(out)


def norm(a: Jet) -> Jet:
    return dot(a, a).power(0.5)


def unit(a: Jet) -> Jet:
    """``a / |a|`` as a jet."""
    return a * dot(a, a).power(-0.5)


def cross(a: Jet, b: Jet) -> Jet:
    ax, ay, az = a[0], a[1], a[2]
    bx, by, bz = b[0], b[1], b[2]
    return stack3(ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


def stack3(x: Jet, y: Jet, z: Jet) -> Jet:
    n = min(len(x.c), len(y.c), len(z.c))
    return Jet([_stack([x.c[k], y.c[k], z.c[k]]) for k in range(n)])


def sin_cos(u: Jet) -> tuple[Jet, Jet]:
    """``(sin u, cos u)`` by the coupled recurrences k s_k = sum j u_j c_{k-j}."""
    s = [_sin(u.c[0])]
    c = [_cos(u.c[0])]
    for k in range(1, len(u.c)):
        sk = None
        ck = None
        for j in range(1, k + 1):
            ts = (j * u.c[j]) * c[k - j]
            tc = (j * u.c[j]) * s[k - j]
            sk = ts if sk is None else sk + ts
            ck = tc if ck is None else ck + tc
        s.append(sk / k)
        c.append(-ck / k)
    return Jet(s), Jet(c)
