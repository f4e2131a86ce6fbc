"""Synthetic identification records: a known cable moved by hand-like end motions.

:func:`synthesize` integrates the full cable (inner points 2..n-1; the ends 1 and n follow two
:class:`EndMotion`, sums of random sinusoids, seeded) with DOP853 at tight tolerances, samples it
and adds Gaussian noise, jitter of the stamps and dropouts like a motion-capture record.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ProblemError
from ..model import CableSystem, Robot
from .data import IdentificationData

__all__ = ["EndMotion", "hand_motion", "SyntheticRecord", "synthesize"]


@dataclass(frozen=True)
class EndMotion:
    """A hand-like smooth motion of one end: ``base + ramp(t) * sum_j a_j (sin(w_j t + ph_j) -
    sin(ph_j))`` per axis, ``ramp`` a quintic rise from 0 to 1 over ``ramp_time`` s (so the cable
    starts at rest).  Arrays ``freqs`` (Hz), ``amps`` (m), ``phases`` (rad) have shape (3, K)."""

    base: np.ndarray
    freqs: np.ndarray
    amps: np.ndarray
    phases: np.ndarray
    ramp_time: float = 2.0

    def __call__(self, t):
        t = np.asarray(t, float)
        s = np.clip(t / self.ramp_time, 0.0, 1.0) if self.ramp_time > 0 else np.ones_like(t)
        r = s ** 3 * (10 - 15 * s + 6 * s ** 2)
        w = 2 * np.pi * self.freqs
        arg = w * t[..., None, None] + self.phases
        osc = (self.amps * (np.sin(arg) - np.sin(self.phases))).sum(-1)
        return self.base + r[..., None] * osc

    def velocity(self, t):
        """The exact time derivative of :meth:`__call__` in m/s, shape (..., 3)."""
        t = np.asarray(t, float)
        if self.ramp_time > 0:
            s = np.clip(t / self.ramp_time, 0.0, 1.0)
            ds = np.where((t > 0) & (t < self.ramp_time), 1.0 / self.ramp_time, 0.0)
        else:
            s, ds = np.ones_like(t), np.zeros_like(t)
        r = s ** 3 * (10 - 15 * s + 6 * s ** 2)
        dr = 30 * s ** 2 * (1 - s) ** 2 * ds
        w = 2 * np.pi * self.freqs
        arg = w * t[..., None, None] + self.phases
        osc = (self.amps * (np.sin(arg) - np.sin(self.phases))).sum(-1)
        dosc = (self.amps * w * np.cos(arg)).sum(-1)
        return dr[..., None] * osc + r[..., None] * dosc


def hand_motion(rng: np.random.Generator, base, amplitude: float = 0.08,
                freq_range=(0.1, 1.5), components: int = 6, ramp_time: float = 2.0) -> EndMotion:
    """Random sum of ``components`` sinusoids per axis, log-uniform frequencies in
    ``freq_range`` Hz, RMS ``amplitude`` m per axis, random phases."""
    lo, hi = freq_range
    f = np.exp(rng.uniform(np.log(lo), np.log(hi), (3, components)))
    a = rng.normal(size=(3, components))
    a *= amplitude / np.sqrt((a ** 2).sum(1, keepdims=True) / 2)
    ph = rng.uniform(0, 2 * np.pi, (3, components))
    return EndMotion(np.asarray(base, float), f, a, ph, ramp_time)


@dataclass
class SyntheticRecord:
    """A synthetic record: ``t`` (N,), ``positions`` (N, n, 3) with noise, ``true_positions`` and
    ``true_velocities`` (N, n, 3) without, the two :class:`EndMotion` and the system."""

    t: np.ndarray
    positions: np.ndarray
    true_positions: np.ndarray
    true_velocities: np.ndarray
    ends: tuple
    system: CableSystem
    noise: float

    def to_data(self) -> IdentificationData:
        return IdentificationData(self.t.copy(), self.positions.copy(), "synthetic")


def _synth_rhs(system: CableSystem, e1: EndMotion, e2: EndMotion):
    """Right-hand side ``rhs(t, y)`` of the inner points (y = positions then velocities) with the
    ends moved by ``e1``/``e2``: a copy of CableSystem.accelerations for points 2..n-1 (eq. (1),
    damping, gravity) written for speed, both ends evaluated together (tests check they agree)."""
    n = system.n
    ni = n - 2
    k = system.stiffness[:, None]
    ll = system.rest_lengths[:, None]
    inv_m = 1.0 / system.masses[1:-1, None]
    ci = system.damping[1:-1, None]
    g = system.gravity
    base = np.stack([e1.base, e2.base])
    w = 2 * np.pi * np.stack([e1.freqs, e2.freqs])
    ph = np.stack([e1.phases, e2.phases])
    amp = np.stack([e1.amps, e2.amps])
    sph = np.sin(ph)
    tr = e1.ramp_time
    P = np.empty((n, 3))

    def rhs(t, y):
        sr = min(t / tr, 1.0) if tr > 0 else 1.0
        r = sr ** 3 * (10 - 15 * sr + 6 * sr * sr)
        ends = base + r * (amp * (np.sin(w * t + ph) - sph)).sum(-1)
        P[0] = ends[0]
        P[-1] = ends[1]
        P[1:-1] = y[:3 * ni].reshape(ni, 3)
        d = P[1:] - P[:-1]
        F = k * (1.0 - ll / np.sqrt((d * d).sum(1))[:, None]) * d
        A = (F[1:] - F[:-1] - ci * y[3 * ni:].reshape(ni, 3)) * inv_m
        A[:, 2] -= g
        out = np.empty_like(y)
        out[:3 * ni] = y[3 * ni:]
        out[3 * ni:] = A.ravel()
        return out

    return rhs


def synthesize(system: CableSystem, duration: float = 60.0, rate: float = 100.0,
               noise: float = 1e-3, seed: int = 0, amplitude: float | None = None,
               separation: float | None = None, height: float = 1.0,
               freq_range=(0.1, 1.5), jitter: float = 0.0, dropout: float = 0.0,
               rtol: float = 1e-10, atol: float = 1e-12) -> SyntheticRecord:
    """Record-like data of ``system`` with both ends moved by hand.

    The ends start ``separation`` m apart (default 0.6 x the total rest length) along y at
    ``height`` m and each moves by :func:`hand_motion` (RMS ``amplitude`` m per axis, default
    0.08 x the total rest length; seeded by ``seed``).  The cable starts at its stable rest
    shape; the inner points are integrated with DOP853 (``rtol``, ``atol``), sampled at ``rate``
    Hz over ``duration`` s, and Gaussian noise of ``noise`` m (per coordinate) is added to every
    point.  Like a motion-capture record, the time stamps may carry a uniform ``jitter`` (s, at
    most 0.45 / rate; the points are sampled at the jittered times) and a fraction ``dropout`` of
    the samples may be lost (NaN), in bursts of 1-10 samples of one point or of the whole row.
    """
    from scipy.integrate import solve_ivp

    from ..equilibrium import equilibrium_from_robots

    _check_options(system, duration, rate, noise, jitter, dropout)
    total = float(np.sum(system.rest_lengths))
    sep = 0.6 * total if separation is None else float(separation)
    amp = 0.08 * total if amplitude is None else float(amplitude)
    rng = np.random.default_rng(seed)
    e1 = hand_motion(rng, [0.0, -sep / 2, height], amp, freq_range)
    e2 = hand_motion(rng, [0.0, sep / 2, height], amp, freq_range)
    holder = CableSystem(system.masses, system.rest_lengths, system.stiffness, system.damping,
                         robots=(Robot("end_1", 1, 0.0), Robot("end_n", system.n, 0.0)),
                         gravity=system.gravity)
    P0 = equilibrium_from_robots(holder, {"end_1": e1(0.0), "end_n": e2(0.0)}, None)
    n = system.n
    ni = n - 2
    rhs = _synth_rhs(system, e1, e2)
    N = int(math.floor(duration * rate + 1e-9)) + 1
    t = np.arange(N) / rate
    rec_rng = np.random.default_rng([seed, 1])          # jitter and dropouts (own stream)
    if jitter > 0:
        t = np.clip(t + rec_rng.uniform(-jitter, jitter, N), 0.0, None)
        t[0] = 0.0
    y0 = np.concatenate([P0[1:-1].ravel(), np.zeros(3 * ni)])
    sol = solve_ivp(rhs, (0.0, t[-1]), y0, method="DOP853", t_eval=t, rtol=rtol, atol=atol)
    if not sol.success:  # pragma: no cover - DOP853 on this smooth ODE
        raise RuntimeError(f"synthetic data integration failed: {sol.message}")
    Ptrue = np.empty((N, n, 3))
    Vtrue = np.empty((N, n, 3))
    Ptrue[:, 0], Ptrue[:, -1] = e1(t), e2(t)
    Ptrue[:, 1:-1] = sol.y[:3 * ni].T.reshape(N, ni, 3)
    Vtrue[:, 1:-1] = sol.y[3 * ni:].T.reshape(N, ni, 3)
    Vtrue[:, 0], Vtrue[:, -1] = e1.velocity(t), e2.velocity(t)
    meas = Ptrue + (rng.normal(scale=noise, size=Ptrue.shape) if noise > 0 else 0.0)
    if dropout > 0:
        _drop_samples(meas, rec_rng, dropout)
    return SyntheticRecord(t, meas, Ptrue, Vtrue, (e1, e2), system, noise)


def _check_options(system: CableSystem, duration, rate, noise, jitter, dropout) -> None:
    """Raise :class:`ProblemError` naming the first unusable argument of :func:`synthesize`."""
    if system.n < 3:
        raise ProblemError("cable.points", "at least 3 points (2 ends and an inner point)",
                           system.n)
    if system.anchor is not None:
        raise ProblemError("cable.anchor", "no anchor: synthetic data moves points 1 and n")
    for key, v, lo in (("duration", duration, 0.0), ("rate", rate, 0.0), ("noise", noise, None),
                       ("jitter", jitter, None), ("dropout", dropout, None)):
        if not math.isfinite(v) or (lo is not None and v <= lo) or v < 0:
            raise ProblemError(key, "a positive number" if lo is not None else
                               "a number >= 0", v)
    if jitter > 0.45 / rate:
        raise ProblemError("jitter", f"at most 0.45 / rate = {0.45 / rate:g} s", jitter)
    if dropout >= 0.5:
        raise ProblemError("dropout", "a fraction below 0.5", dropout)


def _drop_samples(meas: np.ndarray, rng: np.random.Generator, dropout: float) -> None:
    """Set a fraction ``dropout`` of the samples of ``meas`` (N, n, 3) to NaN, in place: bursts
    of 1-10 samples of the whole row or of one point (half each), never the first row."""
    N, n = meas.shape[:2]
    lost = 0
    target = dropout * N * n
    while lost < target:
        i0 = int(rng.integers(1, N - 11))
        ln = int(rng.integers(1, 11))
        if rng.random() < 0.5:
            before = np.isnan(meas[i0:i0 + ln, :, 0]).sum()
            meas[i0:i0 + ln] = np.nan
            lost += ln * n - before
        else:
            pt = int(rng.integers(0, n))
            before = np.isnan(meas[i0:i0 + ln, pt, 0]).sum()
            meas[i0:i0 + ln, pt] = np.nan
            lost += ln - before
