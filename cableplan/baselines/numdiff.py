"""The paper's reference computation: the chain with low-pass filtered numerical derivatives.

The paper (section *Simulation Results*) computed the robots' references in Matlab-Simulink
from the desired outputs by the steps of its proofs (eqs. 1, 2a, 2d) and obtained "part of the
needed quantities" by *low-pass filtered numerical differentiation*; it notes that the tracking
error "was influenced by the parameters of the differentiation block".  This module is that
method, written so that it can be measured against cableplan's exact jets in one simulator:

* the flat outputs' own derivatives are exact (they are formulas);
* every quantity the chain *produces* (the position of each next point, each robot's thrust
  vector, its body frame) is a sampled signal, and each of its time derivatives that a later
  step needs comes from the filter :class:`FilteredDifferentiator` applied to the samples
  (cascaded for higher derivatives);
* the filter is the first-order filtered derivative ``D(s) = N s / (s + N)`` (Simulink's
  *Derivative* with its first-order filter, the PID block's derivative term, whose default
  filter coefficient is N = 100 rad/s), discretized by the bilinear (Tustin) transform at the
  sample rate (default 1 kHz), causal, started in steady state ``warmup`` s before t = 0.

As N grows (and the sample time shrinks) the result converges to the exact map; at finite N
every derivative lags by about 1/N s per filter, which is the error this baseline shows.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter, lfilter_zi

__all__ = ["FilteredDifferentiator", "NumDiffReference"]


class FilteredDifferentiator:
    """Causal discrete filtered derivative ``N s / (s + N)`` (Tustin), applied along axis 0.

    Parameters
    ----------
    cutoff : N, rad/s (the filter's bandwidth; the derivative lags by about 1/N s).
    dt : sample time, s.

    ``d(x)`` of samples x (M, ...) at spacing dt returns (M, ...) filtered derivatives,
    starting from the steady state of a constant signal x[0] (zero derivative).
    """

    def __init__(self, cutoff: float, dt: float):
        if not (cutoff > 0 and dt > 0 and math.isfinite(cutoff)):
            raise ValueError("cutoff and dt must be positive and finite")
        self.cutoff, self.dt = float(cutoff), float(dt)
        a = self.cutoff * self.dt
        g = 2.0 * self.cutoff / (2.0 + a)
        self.b = np.array([g, -g])
        self.a = np.array([1.0, -(2.0 - a) / (2.0 + a)])
        self._zi = lfilter_zi(self.b, self.a)

    def describe(self) -> str:
        return (f"first-order filtered derivative N s/(s+N), N = {self.cutoff:g} rad/s "
                f"({self.cutoff / (2 * math.pi):.3g} Hz), Tustin at {1 / self.dt:g} Hz")

    def d(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        zi = self._zi.reshape((-1,) + (1,) * (x.ndim - 1)) * x[0][None]
        y, _ = lfilter(self.b, self.a, x, axis=0, zi=zi)
        return y


class _Signal:
    """A sampled quantity; derivatives exact where given, else by the filter (cascaded)."""

    def __init__(self, derivs, D):
        self.derivs = list(derivs)
        self.D = D

    def d(self, k: int) -> np.ndarray:
        while len(self.derivs) <= k:
            self.derivs.append(self.D(self.derivs[-1]))
        return self.derivs[k]


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


class _Chain:
    """The proofs' walk (Results 1-3) on sampled signals instead of jets."""

    def __init__(self, system, outputs: dict, D, M: int):
        self.s, self.D = system, D
        self.P = dict(outputs)          # point -> _Signal
        self.F = {}                     # segment -> (M, 3) force of segment s on point s
        self.thrust = {}                # robot point -> (M, 3) thrust vector
        if system.anchor is not None:
            a = np.broadcast_to(np.asarray(system.anchor.position, float), (M, 3)).copy()
            self.P[0] = _Signal([a, np.zeros((M, 3)), np.zeros((M, 3))], D)

    def _k(self, s):
        return self.s.anchor.stiffness if s == 0 else self.s.stiffness[s - 1]

    def _l(self, s):
        return self.s.anchor.rest_length if s == 0 else self.s.rest_lengths[s - 1]

    def spring(self, s):
        d = self.P[s + 1].d(0) - self.P[s].d(0)
        return self._k(s) * (d - self._l(s) * _unit(d))

    def inertial(self, q, mass):
        P = self.P[q]
        return mass * (P.d(2) + np.array([0.0, 0.0, self.s.gravity])) \
            + self.s.damping[q - 1] * P.d(1)

    def robot(self, q):
        f = self.inertial(q, self.s.point_mass_total(q))
        if q in self.F:
            f = f - self.F[q]
        if q - 1 in self.F:
            f = f + self.F[q - 1]
        self.thrust[q] = f

    def forward(self, q):
        n = self.s.n
        while q <= n:
            if self.s.robot_at(q) is not None:
                if q < n:
                    self.F[q] = self.spring(q)
                self.robot(q)
            else:
                f = self.inertial(q, self.s.masses[q - 1])
                if q - 1 in self.F:
                    f = f + self.F[q - 1]
                self.F[q] = f
                p = self.P[q].d(0) + f / self._k(q) + self._l(q) * _unit(f)
                self.P[q + 1] = _Signal([p], self.D)
            q += 1

    def backward(self, q):
        while q >= 1:
            if self.s.robot_at(q) is not None:
                if q > 1 or self.s.anchor is not None:
                    self.F[q - 1] = self.spring(q - 1)
                self.robot(q)
            else:
                f = -self.inertial(q, self.s.masses[q - 1])
                if q in self.F:
                    f = f + self.F[q]
                self.F[q - 1] = f
                p = self.P[q].d(0) - f / self._k(q - 1) - self._l(q - 1) * _unit(f)
                self.P[q - 1] = _Signal([p], self.D)
            q -= 1

    def run(self, scheme):
        if scheme.kind in ("anchor", "free_first"):
            if scheme.kind == "anchor":
                self.F[0] = self.spring(0)
            self.forward(1)
        elif scheme.kind == "free_last":
            self.backward(self.s.n)
        else:
            i = scheme.start
            self.F[i] = self.spring(i)
            self.forward(i + 1)
            self.backward(i)
        return self


class NumDiffReference:
    """Robot references computed as the paper did (see the module docstring).

    Parameters
    ----------
    reference : an exact reference with ``flatmap``, ``duration`` and ``output_derivs(t)``
        (e.g. :class:`~cableplan.baselines.outputs.OutputReference` or a Plan): only its flat
        outputs (positions and their exact derivatives up to 2) and yaws are used.
    cutoff : N of the filtered derivative, rad/s (default 100, Simulink's PID default).
    rate : sample rate of the differentiation, Hz (default 1000).
    warmup : s the filters run before t = 0 on the outputs' path (default 50/N).

    Follows the simulator's reference protocol; ``sample(t)`` is computed on the filter's own
    grid from ``-warmup`` to ``max(t)`` and interpolated linearly onto t.
    """

    def __init__(self, reference, cutoff: float = 100.0, rate: float = 1000.0,
                 warmup: float | None = None):
        self.reference = reference
        self.flatmap = reference.flatmap
        self.system = reference.system
        self.duration = reference.duration
        self.problem = getattr(reference, "problem", None)
        self.info = {}
        self.filter = FilteredDifferentiator(cutoff, 1.0 / rate)
        self.warmup = 50.0 / cutoff if warmup is None else float(warmup)

    def describe(self) -> str:
        return self.filter.describe() + f", warm-up {self.warmup:g} s"

    def output_derivs(self, t):
        return self.reference.output_derivs(t)

    def sample(self, t) -> dict:
        t = np.atleast_1d(np.asarray(t, float))
        dt = self.filter.dt
        k0 = -int(math.ceil(self.warmup / dt))
        k1 = int(math.ceil(t.max() / dt)) + 1
        grid = np.arange(k0, k1 + 1) * dt
        S = self._on_grid(grid)
        return _interp(S, grid, t)

    def _on_grid(self, tg: np.ndarray) -> dict:
        s = self.system
        fm = self.flatmap
        M = tg.size
        pts, yaws = self.reference.output_derivs(tg)
        D = self.filter.d
        outs = {q: _Signal([d[0], d[1], d[2]], D) for q, d in pts.items()}
        with np.errstate(all="ignore"):
            ch = _Chain(s, outs, D, M).run(fm.scheme)
            out = {"p": np.stack([ch.P[q].d(0) for q in range(1, s.n + 1)], axis=1),
                   "v": np.stack([ch.P[q].d(1) for q in range(1, s.n + 1)], axis=1),
                   "acc": np.stack([ch.P[q].d(2) for q in range(1, s.n + 1)], axis=1)}
            out["tension"] = s.tensions(out["p"])
            robots = {}
            for r in s.robots:
                q = r.point
                T = ch.thrust[q]
                yaw = yaws[r.name][0] if r.name in yaws else np.zeros(M)
                zb = _unit(T)
                xc = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(M)], axis=-1)
                yb = _unit(np.cross(zb, xc))
                xb = np.cross(yb, zb)
                omega = np.stack([np.sum(zb * D(yb), -1), np.sum(xb * D(zb), -1),
                                  np.sum(yb * D(xb), -1)], axis=-1)
                alpha = D(omega)
                J = np.asarray(r.inertia, float)
                robots[r.name] = {
                    "thrust": np.linalg.norm(T, axis=-1), "thrust_vector": T,
                    "R": np.stack([xb, yb, zb], axis=-1), "omega": omega, "alpha": alpha,
                    "torque": alpha * J + np.cross(omega, omega * J), "yaw": yaw,
                    "yaw_rate": yaws[r.name][1] if r.name in yaws else np.zeros(M),
                    "tilt": np.arccos(np.clip(zb[:, 2], -1.0, 1.0))}
            out["robots"] = robots
        return out


def _interp(S: dict, grid: np.ndarray, t: np.ndarray) -> dict:
    """Linear interpolation of every (M, ...) array of S from ``grid`` onto ``t``."""
    dt = grid[1] - grid[0]
    x = (t - grid[0]) / dt
    i = np.clip(np.floor(x).astype(int), 0, grid.size - 2)
    w = np.clip(x - i, 0.0, 1.0)

    def f(v):
        if isinstance(v, dict):
            return {k: f(a) for k, a in v.items()}
        ww = w.reshape((-1,) + (1,) * (v.ndim - 1))
        return v[i] * (1 - ww) + v[i + 1] * ww

    out = f(S)
    out["t"] = t
    return out
