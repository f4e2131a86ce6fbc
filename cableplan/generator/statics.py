"""Rest shapes along a robot path by continuation: Newton steps warm-started from the
previous instant.

The generator screens many candidate paths (detours, bases) before it certifies one; solving
each instant from scratch (:func:`cableplan.equilibrium.equilibrium_from_robots`, a trust-region
minimisation from a sagging-line guess, ~10-20 ms) made that the bottleneck.  Here the shape at
one instant is the start of Newton's method at the next: with the robots moving a few
centimetres between instants, 2-4 steps reach machine precision.  The certified witness is
refitted on the product's own statics and the two are compared (the certificate's
``statics_agreement_m``).

The physics is the paper's (section *Model*): the rest shape minimises the potential energy
``sum_s k_s (|p_{s+1} - p_s| - l_s)^2 / 2 + g sum_i m_i z_i`` over the free points (robots
held); gradient and Hessian are analytic.
"""
from __future__ import annotations

import numpy as np

from ..equilibrium import equilibrium_from_robots

__all__ = ["continuation_statics"]


def _segments(system):
    """(a, b, k, l) arrays over every segment, point indices 0-based, -1 = the anchor."""
    a = list(range(system.n - 1))
    b = list(range(1, system.n))
    k = list(system.stiffness)
    l = list(system.rest_lengths)
    if system.anchor is not None:
        a, b = [-1] + a, [0] + b
        k, l = [system.anchor.stiffness] + k, [system.anchor.rest_length] + l
    return np.array(a), np.array(b), np.array(k, float), np.array(l, float)


class _Energy:
    """Gradient and Hessian of the potential energy over the free points."""

    def __init__(self, system):
        self.s = system
        self.a, self.b, self.k, self.l = _segments(system)
        held = {r.point - 1 for r in system.robots}
        self.free = np.array([i for i in range(system.n) if i not in held], int)
        self.slot = -np.ones(system.n + 1, int)  # index n = the anchor (never free)
        self.slot[self.free] = np.arange(self.free.size)
        self.anchor = (None if system.anchor is None else
                       np.asarray(system.anchor.position, float))
        self.weight = system.gravity * np.asarray(system.masses, float)[self.free]

    def _ends(self, P):
        Pa = np.where(self.a[:, None] < 0, 0.0, P[np.maximum(self.a, 0)])
        if self.anchor is not None:
            Pa[self.a < 0] = self.anchor
        return Pa, P[self.b]

    def grad_hess(self, P):
        Pa, Pb = self._ends(P)
        d = Pb - Pa
        L = np.linalg.norm(d, axis=1)
        f = (self.k * (1.0 - self.l / L))[:, None] * d  # dE/dp_b of each segment
        Hd = (self.k * (1.0 - self.l / L))[:, None, None] * np.eye(3)[None] + \
            (self.k * self.l / L ** 3)[:, None, None] * d[:, :, None] * d[:, None, :]
        m = self.free.size
        g = np.zeros((m, 3))
        g[:, 2] = self.weight
        H = np.zeros((m, 3, m, 3))
        ia = self.slot[np.where(self.a < 0, self.s.n, self.a)]
        ib = self.slot[self.b]
        for s in range(self.k.size):
            i, j = ia[s], ib[s]
            if j >= 0:
                g[j] += f[s]
                H[j, :, j, :] += Hd[s]
            if i >= 0:
                g[i] -= f[s]
                H[i, :, i, :] += Hd[s]
            if i >= 0 and j >= 0:
                H[i, :, j, :] -= Hd[s]
                H[j, :, i, :] -= Hd[s]
        return g.reshape(-1), H.reshape(3 * m, 3 * m)


def continuation_statics(system, path: dict, P0: np.ndarray, tol: float = 1e-11,
                         max_steps: int = 30) -> np.ndarray:
    """(N, n, 3) rest shapes with the robots held at ``path`` ({robot: (N, 3)}), each
    instant's Newton iteration started from the previous shape (``P0`` (n, 3) before the
    first instant).  An instant where Newton does not converge is solved from scratch by
    :func:`~cableplan.equilibrium.equilibrium_from_robots`.

    Raises EquilibriumError where neither finds a stable rest shape.
    """
    E = _Energy(system)
    N = len(next(iter(path.values())))
    out = np.empty((N, system.n, 3))
    P = np.array(P0, float)
    scale = max(float(E.weight.max()) if E.weight.size else 0.0, 1e-6)
    for t in range(N):
        held = {r.name: np.asarray(path[r.name][t], float) for r in system.robots}
        for r in system.robots:
            P[r.point - 1] = held[r.name]
        ok = E.free.size == 0
        for _ in range(max_steps if not ok else 0):
            g, H = E.grad_hess(P)
            if np.abs(g).max() < tol * max(scale, 1.0):
                ok = bool(np.linalg.eigvalsh(H).min() > 0)
                break
            try:
                step = np.linalg.solve(H, g).reshape(-1, 3)
            except np.linalg.LinAlgError:
                break
            size = np.abs(step).max()
            if not np.isfinite(size):
                break
            P[E.free] -= step * min(1.0, 0.05 / max(size, 1e-300))  # at most 5 cm a step
        if not ok:
            P = equilibrium_from_robots(system, held, tension_min=None)
        out[t] = P
    return out
