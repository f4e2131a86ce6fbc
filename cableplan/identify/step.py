"""The model of the identification: one RK4 sample step of the inner points as a CasADi Function.

The state is the positions and velocities of the inner points 2..n-1; the end points' positions
are inputs.  The dynamics are those of :mod:`cableplan.model` (spring law eq. (1), viscous damping
of each point's own velocity, gravity).  The step is compiled to C with its adjoint once per
topology (cached on disk, :mod:`cableplan.compiled`).
"""
from __future__ import annotations

import logging

import numpy as np

__all__ = ["step_function", "rk4_step", "step_constants"]

log = logging.getLogger("cableplan.identify")
log.addHandler(logging.NullHandler())


def step_function(n: int, substeps: int, n_damp: int):
    """RK4 over one sample interval in ``substeps`` steps, as a CasADi SX Function.

    Inputs: ``x`` (6 ni) inner positions then velocities (ni = n - 2); ``u`` (6 (2 substeps + 1))
    the end positions (p1 then pn) at the times t + j dt / (2 substeps), j = 0..2 substeps;
    ``theta`` stiffness (n-1) then damping (1 or ni); ``q`` = rest lengths (n-1), inverse masses
    of the inner points (ni), gravity, dt.  Output: x at t + dt.  The known constants are inputs
    so that one compiled library serves every cable of the same topology.
    """
    import casadi as ca

    ni = n - 2
    M = substeps
    x = ca.SX.sym("x", 6 * ni)
    U = ca.SX.sym("u", 6 * (2 * M + 1))
    th = ca.SX.sym("theta", n - 1 + n_damp)
    q = ca.SX.sym("q", (n - 1) + ni + 2)
    k, c = th[:n - 1], th[n - 1:]
    rest, inv_m, g, dt = q[:n - 1], q[n - 1:n - 1 + ni], q[n - 1 + ni], q[n + ni]

    def f(xx, u):
        pts = [u[0:3]] + [xx[3 * i:3 * i + 3] for i in range(ni)] + [u[3:6]]
        F = []
        for s in range(n - 1):                      # eq. (1): force of segment s on point s
            d = pts[s + 1] - pts[s]
            L = ca.sqrt(ca.sumsqr(d))
            F.append(k[s] * (1 - rest[s] / L) * d)
        acc = []
        for i in range(ni):
            ci = c[0] if n_damp == 1 else c[i]
            a = (F[i + 1] - F[i] - ci * xx[3 * ni + 3 * i:3 * ni + 3 * i + 3]) * inv_m[i]
            acc.append(a - ca.vertcat(0, 0, g))
        return ca.vertcat(xx[3 * ni:], *acc)

    h = dt / M
    xx = x
    for j in range(M):
        u0, um, u1 = (U[6 * (2 * j + r):6 * (2 * j + r) + 6] for r in range(3))
        k1 = f(xx, u0)
        k2 = f(xx + h / 2 * k1, um)
        k3 = f(xx + h / 2 * k2, um)
        k4 = f(xx + h * k3, u1)
        xx = xx + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(f"rk4_n{n}_m{M}_c{n_damp}", [x, U, th, q], [xx],
                       ["x", "u", "theta", "q"], ["x_next"])


#: (n, substeps, n_damp, compile) -> the step Function of :func:`rk4_step` (this process)
_STEPS: dict = {}


def rk4_step(n: int, substeps: int, n_damp: int, compile: bool = True):
    """The RK4 step Function, compiled to C with its reverse derivative when ``compile`` (cached
    on disk by the hash of the generated code, so only the first run of a topology pays the ~5 s
    of gcc), else CasADi's virtual machine (about 5-10x slower).  Falls back to the virtual
    machine when no C compiler works."""
    key = (n, substeps, n_damp, bool(compile))
    if key in _STEPS:
        return _STEPS[key]
    f = step_function(n, substeps, n_damp)
    out = f
    if compile:
        try:
            out = _compile(f)
        except Exception as exc:  # no compiler, read-only cache, ...
            log.warning("identify: compiling the RK4 step failed (%s); using CasADi's virtual "
                        "machine (slower)", exc)
            out = f
    _STEPS[key] = out
    return out


def _compile(f):
    """``f`` and its reverse derivative generated to C and compiled (cached on disk)."""
    from ..compiled import compile_functions

    rev = f.reverse(1)
    return compile_functions(f.name(), [f, rev])[f.name()]


def step_constants(rest, masses, gravity, dt):
    """The constant input ``q`` of the step: rest lengths (n-1,) m, inverse masses of the inner
    points (n-2,) 1/kg, gravity m/s^2, the sample interval dt s."""
    return np.concatenate([rest, 1.0 / masses[1:-1], [gravity, dt]])
