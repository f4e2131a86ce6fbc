"""Cable parameter identification from recorded point positions (paper, *Cable Parameter
Identification*; SPEC sections 2 and 5).

Model.  The state is the positions and velocities of the inner points 2..n-1; the recorded
positions of the end points 1 and n are the inputs.  The dynamics are those of
:mod:`cableplan.model` (spring law eq. (1), viscous damping of each point's own velocity, gravity),
integrated with the 4th-order Runge-Kutta method, ``substeps`` steps per sample interval.  Inside
a step the end positions come from a cubic spline through the low-pass filtered end samples (the
inner points feel the ends only through the springs, i.e. through their *positions*: no end
velocity is needed).  The RK4 step is one CasADi Function, compiled to C with its adjoint (cached
on disk), chained with ``mapaccum`` over the samples of a window and ``map``-ped (threads) over
windows and over the one-step predictions.

Unknowns.  Each segment's stiffness and a common damping (``damping='per_point'``: one per inner
point), optimized as ``theta = theta0 * exp(z)``: IPOPT sees unit-scaled, sign-free variables.
``theta0`` is an equation-error least-squares estimate (the equations of motion are linear in
theta; both sides are smoothed by one Gaussian kernel, which keeps them exact).  Rest lengths are
given, or the mean measured segment lengths (as in the paper).

Cost.  The homotopy of Bonilla et al. (2010), the paper's eq. (obj)::

    f(z; lam) = 1/lam * E_free / E_free(z0)  +  1/(1 - lam) * E_aux / E_aux(z0)

``E_free``: squared error between the measurements and the free-running estimate (simulated from
a measured state); ``E_aux``: the same for the auxiliary estimate restarted at every step from the
previous measured state (one-step prediction, nearly affine in theta).  Each term is normalized by
its value at the initial guess so that ``lam`` alone sets their balance.  ``lam`` decreases over
warm-started IPOPT solves (0.9, 0.5, 0.1, 0.01): the first are dominated by the well-posed
one-step error, the last by the simulation error.  The weight W: positions, plus segment lengths
(``length_weight``; a measured length is the direct observation of a spring's stretch, which
carries the stiffness), plus optionally velocities (measured velocities are Savitzky-Golay
derivatives; measured best without them in the free-running term).

Windows.  A lightly damped cable moved by hand can be chaotic (measured with the exact model and
parameters on a vigorous record: a free run drifts from 0.03 mm to 25 cm after ~25 s from the
integrator's truncation error alone), and its fast spring modes make the simulation error
oscillate in the stiffness (local minima a few % apart).  The free-running estimate is therefore
restarted every ``window`` s (default 0.5 s; None = one run over the record, as in the paper), and in
the last solve each window's initial state is estimated with the parameters
(``fit_initial_states``; measured states from a Savitzky-Golay fit are the starting values).

Hessian.  ``exact``: forward differences of the exact adjoint gradient, one per coordinate of
(theta, one window's initial state), all windows perturbed at once; ``mixed``: exact in theta,
Gauss-Newton in the initial states; ``limited-memory``; ``ad`` (CasADi's own, uncompiled).

Data files may have NaN rows (dropouts), uneven time stamps (resampled onto a uniform grid) and
noise; unusable files raise :class:`ProblemError`.  :func:`synthesize` makes recorded-like data:
the full cable integrated with both ends moved by hand-like smooth random motions (sums of random
sinusoids, seeded), DOP853 with tight tolerances, sampled, with Gaussian noise.
"""
from __future__ import annotations

import csv
import logging
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import OptimizeResult, nnls
from scipy.signal import butter, savgol_filter, sosfiltfilt

from .errors import ProblemError
from .model import CableSystem, Robot

__all__ = ["IdentificationData", "read_data", "write_data", "resample", "EndMotion",
           "hand_motion", "SyntheticRecord", "synthesize", "CableConfig", "load_cable_config",
           "identify", "IdentificationResult", "simulate_inner", "result_dict", "write_result",
           "plot_result", "DEFAULTS"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

#: default options of :func:`identify` (chosen by measurements on the paper's Table I cable, see
#: results/identify_benchmark.md)
DEFAULTS = dict(
    lambdas=(0.9, 0.5, 0.1, 0.01),
    window=0.5,
    substeps=2,
    damping="common",
    hessian="exact",
    input_cutoff="auto",
    sg_window=0.11,
    velocity_weight=0.0,
    aux_velocity_weight=0.01,
    length_weight=3.0,
    fit_initial_states=True,
    max_gap=0.1,
    max_iter=100,
    tol=1e-8,
    stage_tol=1e-5,
    threads=2,
    compile=True,
)


# ============================================================================================
# data files (SPEC section 5)
# ============================================================================================
@dataclass
class IdentificationData:
    """Recorded positions of every cable point.

    Attributes
    ----------
    t : (N,) s, strictly increasing.
    positions : (N, n, 3) m; NaN where a point was not seen (dropouts).
    source : file name (for messages) or None.
    dropped_rows : rows without a usable time stamp, dropped while reading.
    """

    t: np.ndarray
    positions: np.ndarray
    source: str | None = None
    dropped_rows: int = 0

    @property
    def n(self) -> int:
        return self.positions.shape[1]

    @property
    def rate(self) -> float:
        """Median sampling rate in Hz."""
        return 1.0 / float(np.median(np.diff(self.t)))


def _columns(n: int) -> list[str]:
    return [f"p{i}_{a}" for i in range(1, n + 1) for a in "xyz"]


def read_data(path, n: int, min_rows: int = 50) -> IdentificationData:
    """Read a data file ``t,p1_x,p1_y,p1_z,...,pn_x,pn_y,pn_z`` (extra columns are ignored).

    Empty fields and ``nan`` are dropouts (kept as NaN); a row without a time stamp is dropped.
    Raises :class:`ProblemError` naming the file and what is wrong: no such file, no header,
    missing columns, positions of more points than the cable has, a non-number, a row of the
    wrong length, time stamps that do not increase, fewer than ``min_rows`` usable rows.
    """
    path = Path(path)
    name = str(path)
    if not path.is_file():
        raise ProblemError("", f"a readable data file; no file {name!r}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ProblemError("", f"a readable text data file {name!r} ({exc})") from None
    rows = [r for r in csv.reader(text.splitlines())]
    first = next((i for i, r in enumerate(rows) if any(c.strip() for c in r)), None)
    if first is None:
        raise ProblemError(name, "a header row t,p1_x,p1_y,p1_z,... (the file is empty)")
    header = [c.strip() for c in rows[first]]
    need = ["t"] + _columns(n)
    missing = [c for c in need if c not in header]
    if missing:
        shown = ", ".join(missing[:6]) + (", ..." if len(missing) > 6 else "")
        raise ProblemError(name, f"columns t,p1_x,p1_y,p1_z,...,p{n}_z for the {n} cable "
                           f"points; missing {shown}")
    extra = sorted({int(c[1:].split("_")[0]) for c in header
                    if c.startswith("p") and c[1:].split("_")[0].isdigit()
                    and int(c[1:].split("_")[0]) > n})
    if extra:
        raise ProblemError(name, f"positions of the cable's {n} points; the file also has "
                           f"point(s) {extra} (does the config's cable.points match?)")
    dup = sorted({c for c in header if header.count(c) > 1 and c in need})
    if dup:
        raise ProblemError(name, f"each column once; repeated {dup}")
    idx = [header.index(c) for c in need]
    data, dropped = [], 0
    for ln, r in enumerate(rows[first + 1:], start=first + 2):
        if not any(c.strip() for c in r):
            continue
        if len(r) != len(header):
            raise ProblemError(f"{name} line {ln}", f"{len(header)} fields as in the header",
                               f"{len(r)} fields")
        vals = []
        for j in idx:
            s = r[j].strip()
            if s == "" or s.lower() in ("nan", "na", "null", "none"):
                vals.append(np.nan)
                continue
            try:
                vals.append(float(s))
            except ValueError:
                raise ProblemError(f"{name} line {ln}, column {header[j]}", "a number",
                                   s) from None
        if not math.isfinite(vals[0]):
            dropped += 1
            continue
        data.append(vals)
    if not data:
        raise ProblemError(name, f"at least {min_rows} data rows; the file has none")
    A = np.array(data, float)
    A[~np.isfinite(A)] = np.nan
    t = A[:, 0]
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        j = int(bad[0])
        raise ProblemError(name, f"strictly increasing time stamps t; data row {j + 2} "
                           f"(t={t[j + 1]:g}) does not come after data row {j + 1} "
                           f"(t={t[j]:g})")
    P = A[:, 1:].reshape(len(t), n, 3)
    complete = np.isfinite(P).all(axis=(1, 2))
    if complete.sum() < min_rows:
        raise ProblemError(name, f"at least {min_rows} rows with every point's position; "
                           f"got {int(complete.sum())} (of {len(t)} rows)")
    return IdentificationData(t=t, positions=P, source=name, dropped_rows=dropped)


def write_data(path, t, positions, extra: dict | None = None) -> None:
    """Write ``t,p1_x,...`` (positions in m, 6 decimals) atomically.  ``extra``: name -> (N,)."""
    t = np.asarray(t, float)
    P = np.asarray(positions, float).reshape(len(t), -1)
    n = P.shape[1] // 3
    cols = ["t"] + _columns(n)
    M = [t[:, None], P]
    if extra:
        cols += list(extra)
        M += [np.asarray(v, float)[:, None] for v in extra.values()]
    M = np.hstack(M)
    lines = [",".join(cols)]
    fmt = ",".join(["%.6f"] * M.shape[1])
    lines += [(fmt % tuple(row)).replace("nan", "") for row in M]
    _atomic_write(path, "\n".join(lines) + "\n")


def _atomic_write(path, text: str | bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(text.encode() if isinstance(text, str) else text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@dataclass
class _Grid:
    """Data on a uniform grid: ``P`` (N, n, 3) interpolated through dropouts, ``seen`` (N, n)
    True where a real sample of that point is within half a step, ``input_gap`` (N,) True inside
    an end point's dropout longer than ``max_gap`` (the inputs are unknown there)."""

    t: np.ndarray
    P: np.ndarray
    seen: np.ndarray
    input_gap: np.ndarray
    resampled: bool
    dt: float


def resample(data: IdentificationData, rate: float | None = None,
             max_gap: float = DEFAULTS["max_gap"]) -> _Grid:
    """Put the data on a uniform grid (``rate`` Hz; default: estimated from the stamps, robust
    to jitter and to missing rows, snapped to a whole number of Hz when within 0.2 %).

    Each point is interpolated (cubic spline) through its own finite samples; ``seen`` marks the
    grid samples with a real sample of that point within half a step (only those enter the
    fit's cost); ``input_gap`` the samples inside an end point's dropout longer than ``max_gap``
    s.  Uniformly stamped data without dropouts is returned as it is.
    """
    t, P = data.t, data.positions
    N, n = P.shape[:2]
    med = float(np.median(np.diff(t)))
    if rate is None:
        # steps between rows: one, or several where rows are missing (a step > 1.8 median);
        # the span over the number of steps is robust to jitter; snapped to
        # a whole number of Hz when within 0.2 % (a nominal 100 Hz record stays 100 Hz)
        dts = np.diff(t)
        steps = np.where(dts > 1.8 * med, np.round(dts / med), 1.0)
        rate = float(steps.sum() / (t[-1] - t[0]))
        nice = float(round(rate)) if rate >= 10 else float(f"{rate:.2g}")
        rate = nice if abs(rate / nice - 1.0) < 2e-3 else rate
    elif not (math.isfinite(rate) and rate > 0):
        raise ProblemError("rate", "a positive number of Hz", rate)
    dt = 1.0 / rate
    uniform = abs(med - dt) <= 1e-9 * dt and np.allclose(np.diff(t), dt, rtol=1e-6, atol=0)
    finite = np.isfinite(P).all(axis=2)                     # (N, n)
    if uniform and finite.all():
        return _Grid(t.copy(), P.copy(), np.ones((N, n), bool), np.zeros(N, bool), False, dt)
    Ng = int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
    tg = t[0] + dt * np.arange(Ng)
    Pg = np.empty((Ng, n, 3))
    seen = np.zeros((Ng, n), bool)
    input_gap = np.zeros(Ng, bool)
    for i in range(n):
        ok = finite[:, i]
        ti = t[ok]
        if ti.size < 4:
            raise ProblemError(data.source or "data", f"positions of point {i + 1} in at least "
                               f"4 rows; got {ti.size}")
        Pg[:, i] = CubicSpline(ti, P[ok, i], axis=0)(tg)
        j = np.clip(np.searchsorted(ti, tg), 1, ti.size - 1)
        near = np.minimum(np.abs(ti[j] - tg), np.abs(ti[j - 1] - tg))
        seen[:, i] = near <= 0.5 * dt * (1 + 1e-6)
        if i in (0, n - 1):
            # inside a long dropout of an end point (or outside its recorded span)
            gap = (ti[j] - ti[j - 1]) > max_gap
            inside = (tg > ti[j - 1]) & (tg < ti[j])
            input_gap |= (gap & inside) | (tg < ti[0]) | (tg > ti[-1])
    return _Grid(tg, Pg, seen, input_gap, True, dt)


# ============================================================================================
# synthetic data
# ============================================================================================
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

    from .equilibrium import equilibrium_from_robots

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
    h = 1e-6
    Vtrue[:, 0] = (e1(t + h) - e1(t - h)) / (2 * h)
    Vtrue[:, -1] = (e2(t + h) - e2(t - h)) / (2 * h)
    meas = Ptrue + (rng.normal(scale=noise, size=Ptrue.shape) if noise > 0 else 0.0)
    if dropout > 0:
        lost = 0
        target = dropout * N * n
        while lost < target:
            i0 = int(rec_rng.integers(1, N - 11))
            ln = int(rec_rng.integers(1, 11))
            if rec_rng.random() < 0.5:
                before = np.isnan(meas[i0:i0 + ln, :, 0]).sum()
                meas[i0:i0 + ln] = np.nan
                lost += ln * n - before
            else:
                pt = int(rec_rng.integers(0, n))
                before = np.isnan(meas[i0:i0 + ln, pt, 0]).sum()
                meas[i0:i0 + ln, pt] = np.nan
                lost += ln - before
    return SyntheticRecord(t, meas, Ptrue, Vtrue, (e1, e2), system, noise)


# ============================================================================================
# cable config
# ============================================================================================
@dataclass
class CableConfig:
    """The known part of a cable (from a ``cable:`` block): ``masses`` (n,), ``rest_lengths``
    (n-1,) or None (then estimated from the data), and, when given, ``stiffness``/``damping``
    (used by ``synth-data`` as the truth, by ``identify`` only with ``init='config'``)."""

    n: int
    masses: np.ndarray
    rest_lengths: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    damping: np.ndarray | None = None
    gravity: float = 9.81
    anchor: object = None
    raw: dict = field(default_factory=dict, repr=False)
    source: str | None = None

    def system(self) -> CableSystem:
        """The CableSystem (requires rest lengths and stiffness)."""
        if self.rest_lengths is None or self.stiffness is None:
            missing = "rest_length" if self.rest_lengths is None else "stiffness"
            raise ProblemError(f"cable.{missing}", "a value (needed for this command)")
        return CableSystem(self.masses, self.rest_lengths, self.stiffness,
                           self.damping if self.damping is not None else np.zeros(self.n),
                           gravity=self.gravity)


def load_cable_config(path, require_all: bool = False) -> CableConfig:
    """Read a problem file, or any YAML file with a ``cable:`` block (and optional ``gravity``)."""
    from .problem import _num, _read_yaml, parse_cable

    data = _read_yaml(path)
    if "cable" not in data:
        raise ProblemError("cable", f"a cable: block in {path}")
    g = _num(data.get("gravity", 9.81), "gravity", lo=0.0)
    c = parse_cable(data["cable"], gravity=g, require_all=require_all)
    damping_given = isinstance(data["cable"], dict) and "damping" in data["cable"]
    return CableConfig(n=c["n"], masses=c["masses"], rest_lengths=c["rest_lengths"],
                       stiffness=c["stiffness"], damping=c["damping"] if damping_given else None,
                       gravity=g, anchor=c["anchor"], raw=data["cable"], source=str(path))


# ============================================================================================
# the model in CasADi
# ============================================================================================
def _step_function(n: int, substeps: int, n_damp: int):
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


_STEPS: dict = {}


def _step(n: int, substeps: int, n_damp: int, compile: bool = True):
    """The RK4 step Function, compiled to C with its reverse derivative when ``compile`` (cached
    on disk by the hash of the generated code, so only the first run of a topology pays the ~5 s
    of gcc), else CasADi's virtual machine (about 5-10x slower).  Falls back to the virtual
    machine when no C compiler works."""
    key = (n, substeps, n_damp, bool(compile))
    if key in _STEPS:
        return _STEPS[key]
    f = _step_function(n, substeps, n_damp)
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
    from .compiled import compile_functions

    rev = f.reverse(1)
    return compile_functions(f.name(), [f, rev])[f.name()]


# ============================================================================================
# preprocessing
# ============================================================================================
@dataclass
class _Prepared:
    t: np.ndarray            # (N,)
    dt: float
    P: np.ndarray            # (N, n, 3) grid positions (raw noise, interpolated in dropouts)
    Ps: np.ndarray           # (N, n, 3) smoothed positions (Savitzky-Golay)
    Vs: np.ndarray           # (N, n, 3) velocities (Savitzky-Golay derivative)
    U: np.ndarray            # (N + 1, 6 (2M+1)) end positions at the RK4 sub-times of each step
    w: np.ndarray            # (N, ni) weight of each inner point's sample (0 = not measured)
    ok_state: np.ndarray     # (N,) a usable measured state (restart point)
    input_gap: np.ndarray    # (N,)
    grid: _Grid
    cutoff: float | None     # Hz of the end positions' low-pass filter (None: none)
    noise: float             # m, estimated standard deviation of the position noise


def _odd(n):
    n = int(round(n))
    return n if n % 2 else n + 1


def _prepare(data: IdentificationData, substeps: int, input_cutoff: float | None,
             sg_window: float, max_gap: float, rate: float | None = None) -> _Prepared:
    grid = resample(data, rate, max_gap)
    t, P, dt = grid.t, grid.P, grid.dt
    N, n = P.shape[:2]
    win = _odd(max(sg_window / dt, 5))
    if N < win + 2:
        raise ProblemError(data.source or "data", f"at least {win + 2} samples after "
                           f"resampling; got {N}")
    Ps = savgol_filter(P, win, 3, axis=0, mode="interp")
    Vs = savgol_filter(P, win, 3, deriv=1, delta=dt, axis=0, mode="interp")
    # inputs: the end positions, low-pass filtered (zero phase), then a cubic spline in time
    E = np.concatenate([P[:, 0], P[:, -1]], axis=1)       # (N, 6)
    fn = 0.5 / dt
    if isinstance(input_cutoff, str):
        if input_cutoff != "auto":
            raise ProblemError("input_cutoff", "a frequency in Hz, 'auto' or None", input_cutoff)
        input_cutoff = _auto_cutoff(E, dt)
    if input_cutoff is not None and not input_cutoff > 0:
        raise ProblemError("input_cutoff", "a positive frequency in Hz", input_cutoff)
    if input_cutoff is not None and input_cutoff < 0.95 * fn and N > 30:
        sos = butter(4, input_cutoff / fn, output="sos")
        E = sosfiltfilt(sos, E, axis=0)
    else:
        input_cutoff = None
    spl = CubicSpline(t, E, axis=0)
    M = substeps
    tau = t[:, None] + dt * np.arange(2 * M + 1)[None, :] / (2 * M)   # (N, 2M+1)
    tau = np.minimum(tau, t[-1])                                      # hold at the very end
    U = spl(tau.ravel()).reshape(N, (2 * M + 1) * 6)
    U = np.vstack([U, U[-1:]])
    seen_inner = grid.seen[:, 1:-1]
    w = seen_inner.astype(float)
    w[grid.input_gap] = 0.0
    ok_state = seen_inner.all(axis=1) & ~grid.input_gap
    return _Prepared(t, dt, P, Ps, Vs, U, w, ok_state, grid.input_gap, grid, input_cutoff,
                     _noise_level(P, grid.seen))


def _noise_level(P, seen):
    """Standard deviation of white position noise from the residual of a local cubic:
    r_k = p_k - (4 (p_{k-1} + p_{k+1}) - (p_{k-2} + p_{k+2})) / 6 has variance 35/18 sigma^2 for
    white noise and cancels smooth motion up to cubic terms (robust: median absolute deviation;
    a few micrometres on noise-free synthetic records)."""
    r = P[2:-2] - (4 * (P[1:-3] + P[3:-1]) - (P[:-4] + P[4:])) / 6
    ok = seen[2:-2] & seen[1:-3] & seen[3:-1] & seen[:-4] & seen[4:]
    v = r[ok].ravel()
    if v.size < 10:
        return 0.0
    mad = float(np.median(np.abs(v - np.median(v))))
    return 1.4826 * mad / math.sqrt(35.0 / 18.0)


def _auto_cutoff(E, dt, margin_db=20.0, factor=2.0):
    """Cut-off for the end positions: ``factor`` x the highest frequency at which the power
    spectrum of some coordinate stands ``margin_db`` above its white noise floor (the median
    over the top 40% of the band).  Between 1 Hz and 0.8 x Nyquist."""
    from scipy.signal import welch

    fs = 1.0 / dt
    nper = int(min(len(E), max(64, round(4.0 * fs))))
    f, S = welch(E - E.mean(0), fs=fs, nperseg=nper, axis=0, detrend="linear")
    fn = 0.5 * fs
    top = f >= 0.6 * fn
    edge = 0.0
    for j in range(E.shape[1]):
        floor = float(np.median(S[top, j]))
        above = np.flatnonzero(S[:, j] > floor * 10 ** (margin_db / 10))
        if above.size:
            edge = max(edge, float(f[above[-1]]))
    return float(np.clip(factor * edge, 1.0, 0.8 * fn))


def _mean_lengths(P):
    return np.linalg.norm(np.diff(P, axis=1), axis=-1).mean(axis=0)


def _windows(prep: _Prepared, window: float | None):
    """Start indices and a common length L: windows tile each stretch of the record between long
    input dropouts; a window starts at a sample with a measured state."""
    N = len(prep.t)
    L = N - 1 if window is None else max(int(round(window / prep.dt)), 2)
    L = min(L, N - 1)
    starts = []
    i = 0
    while i < N - 1:
        if not prep.ok_state[i]:
            i += 1
            continue
        starts.append(i)
        j = i + 1
        stop = min(i + L, N - 1)
        while j <= stop and not prep.input_gap[j]:
            j += 1
        i = j if j <= stop else stop
    # drop windows too short to say anything (fewer than 3 samples)
    starts = [s for s in starts if min(s + L, N - 1) - s >= 2 or len(starts) == 1]
    return starts, L


def _equation_error_guess(prep: _Prepared, masses, rest, gravity, n_damp, sigma=0.2):
    """Initial guess: least squares (non-negative) of the equations of motion, which are linear
    in (k, c): m a + m g e_z = sum_s k_s G_s(p) - c v.  Both sides are convolved with the same
    Gaussian kernel K (``sigma`` s), which keeps the equation exact (K * a = K'' * p, K * v =
    K' * p) while averaging out the noise; the regressors G_s are computed from the raw positions.
    Returns (k, c) or raises ProblemError."""
    from scipy.ndimage import gaussian_filter1d

    P, dt = prep.P, prep.dt
    N, n = P.shape[:2]
    sg = max(sigma / dt, 1.0)
    A = gaussian_filter1d(P, sg, axis=0, order=2, mode="nearest") / dt ** 2
    V = gaussian_filter1d(P, sg, axis=0, order=1, mode="nearest") / dt
    d = P[:, 1:] - P[:, :-1]                           # (N, n-1, 3)
    L = np.linalg.norm(d, axis=-1, keepdims=True)
    G = gaussian_filter1d((1 - rest[None, :, None] / L) * d, sg, axis=0, mode="nearest")
    ni = n - 2
    edge = int(math.ceil(4 * sg))
    use = prep.ok_state.copy()
    use[:edge] = use[N - edge:] = False
    if use.sum() < 10:
        use = prep.ok_state
    nth = n - 1 + n_damp
    rows, rhs = [], []
    for i in range(ni):                                # inner point i+2 (0-based index p)
        p = i + 1
        Phi = np.zeros((N, 3, nth))
        Phi[:, :, p - 1] = -G[:, p - 1]                # segment p-1 (joining p-1, p) on point p
        Phi[:, :, p] = G[:, p]                         # segment p (joining p, p+1)
        Phi[:, :, n - 1 + (0 if n_damp == 1 else i)] = -V[:, p]
        b = A[:, p] + np.array([0, 0, gravity])
        rows.append(Phi[use].reshape(-1, nth) / masses[p])
        rhs.append(b[use].ravel())
    Phi = np.vstack(rows)
    b = np.concatenate(rhs)
    scale = np.maximum(np.linalg.norm(Phi, axis=0), 1e-300)
    sol, _ = nnls(Phi / scale, b)
    sol = sol / scale
    k, c = sol[:n - 1], sol[n - 1:]
    k = np.where(k > 0, k, np.nan)
    if not np.isfinite(k).any():
        raise ProblemError("data", "recorded motion from which the stiffness "
                           "can be estimated (the equation-error fit found none)")
    k = np.where(np.isfinite(k), k, np.nanmedian(k))
    c = np.maximum(c, 1e-6)
    return k, c


# ============================================================================================
# identification
# ============================================================================================
class IdentificationResult(OptimizeResult):
    """Result of :func:`identify` (a scipy ``OptimizeResult``).

    Keys: ``success`` (bool), ``status`` (text), ``cost``, ``stiffness`` (n-1,) N/m, ``damping``
    (a float for a common damping, else (n-2,) per inner point) N s/m, ``damping_per_point``
    (n,) (the end points, not identifiable, get the inner mean), ``rest_lengths`` (n-1,) m,
    ``rest_length_source`` ('config' or 'data mean'), ``masses`` (n,), ``gravity``,
    ``stderr`` (standard errors of stiffness then damping: Gauss-Newton covariance with a
    Newey-West (Bartlett) correction for the time-correlated residuals), ``fit_error`` (ni,) m
    mean position error per inner point of the fitted free-running model (windows as in the
    fit), ``fit_error_max`` (ni,), ``free_run_error`` (ni,) m of one free run over the whole
    record (chaotic records diverge: informative only), ``stages`` (per lambda: iterations,
    cost, status, time, estimate), ``initial`` (the initial guess), ``options``,
    ``solve_time_s``, and for plots ``t``, ``measured`` (N, n, 3), ``fitted`` (N, ni, 3),
    ``free_run`` (N, ni, 3), ``weights`` (N, ni).
    """


def _state(prep: _Prepared, i):
    return np.concatenate([prep.Ps[i, 1:-1].ravel(), prep.Vs[i, 1:-1].ravel()])


def _window_inputs(prep, s, L):
    """(L, 6(2M+1)) inputs of the steps s..s+L-1 (held after the end of the record)."""
    idx = np.minimum(np.arange(s, s + L), len(prep.U) - 1)
    return prep.U[idx]


def _q(rest, masses, gravity, dt):
    return np.concatenate([rest, 1.0 / masses[1:-1], [gravity, dt]])


def _run_windows(step, prep, windows, th, q, x0=None):
    """Numeric free run restarted at each window start: (N, ni, 3) inner positions (NaN where
    no window covers).  ``x0`` maps a start index to its initial state (default: measured)."""
    starts, L = windows
    N, n = prep.P.shape[:2]
    ni = n - 2
    out = np.full((N, ni, 3), np.nan)
    sim = step.mapaccum("sim", L)
    for s in starts:
        e = min(s + L, N - 1)
        Uw = _window_inputs(prep, s, L)
        xs = np.asarray(x0[s]) if x0 and s in x0 else _state(prep, s)
        X = np.array(sim(xs, Uw.T, th, q)).T     # (L, 6 ni)
        out[s] = xs[:3 * ni].reshape(ni, 3)
        out[s + 1:e + 1] = X[:e - s, :3 * ni].reshape(-1, ni, 3)
    return out


def simulate_inner(stiffness, damping, data: IdentificationData, masses, rest_lengths,
                   gravity: float = 9.81, window: float | None = None,
                   substeps: int = DEFAULTS["substeps"], input_cutoff=DEFAULTS["input_cutoff"],
                   sg_window: float = DEFAULTS["sg_window"], max_gap=DEFAULTS["max_gap"],
                   compile: bool = True):
    """Free-running simulation of the inner points with the measured ends as inputs (prepared
    as in :func:`identify`), restarted from the measured state every ``window`` s (None: once).

    Returns ``(t, P_inner)`` with ``P_inner`` of shape (N, n-2, 3).
    """
    prep = _prepare(data, substeps, input_cutoff, sg_window, max_gap)
    n = data.n
    masses = np.broadcast_to(np.asarray(masses, float), (n,)).copy()
    damping = np.atleast_1d(np.asarray(damping, float))
    if damping.size == n:
        damping = damping[1:-1]
    step = _step(n, substeps, damping.size, compile)
    th = np.concatenate([np.asarray(stiffness, float), damping])
    q = _q(np.asarray(rest_lengths, float), masses, gravity, prep.dt)
    return prep.t, _run_windows(step, prep, _windows(prep, window), th, q)


def _hac_cov(J, r, ncols, nth, bandwidth):
    """Sandwich covariance of a least-squares estimate with residuals correlated in time.

    ``J`` (m, nth) and ``r`` (m,) hold the residuals column-major over ``ncols`` samples (each
    sample has m / ncols rows).  Newey-West with a Bartlett kernel of ``bandwidth`` samples.
    """
    rows = J.shape[0] // ncols
    Jt = J.reshape(ncols, rows, nth)
    rt = r.reshape(ncols, rows)
    S = np.einsum("trk,tr->tk", Jt, rt)                     # score per sample (ncols, nth)
    A = J.T @ J
    Om = S.T @ S
    for lag in range(1, int(bandwidth) + 1):
        w = 1.0 - lag / (bandwidth + 1.0)
        G = S[lag:].T @ S[:-lag]
        Om += w * (G + G.T)
    Ai = np.linalg.inv(A)
    return Ai @ Om @ Ai


def _fd_hessian(win_res, win_data, mapped, X0m, xscale, theta0, nth, nd, nw, r_aux, z, Ef0,
                Ea0, mixed=False, h=1e-5, hj=1e-6):
    """IPOPT's ``hess_lag`` from forward differences.

    The free-running term is a sum over windows, each depending on theta and its own initial
    state ``d_j``, so every window's (nth + nd)^2 block comes from perturbing (theta, d_j) inside
    a per-window Function mapped over the windows (in threads).  ``mixed=False``: forward
    differences of the exact (adjoint) gradient in all nth + nd coordinates.  ``mixed=True``:
    exact in theta (nth gradient differences) and Gauss-Newton (J^T J, J from forward differences
    of the window's simulation) in the blocks of the initial states, which costs about a third.
    The auxiliary term depends on theta only (nth gradient differences).  Blocks are symmetrized
    and assembled sparse.
    """
    import casadi as ca

    nx = X0m.shape[0]
    zt = ca.MX.sym("zt", nth)
    dj = ca.MX.sym("dj", nd)
    x0m = ca.MX.sym("x0m", nx)
    data_s = [ca.MX.sym(f"data{i}", v.shape[0], win_res.size2_in(2 + i)) for i, v in
              enumerate(win_data)]

    def resid(zv, dv):
        return ca.vec(win_res(theta0 * ca.exp(zv), x0m + (xscale * dv if nd else 0), *data_s))

    eye_t = ca.DM.eye(nth)
    eye_d = ca.DM.eye(nd)
    if mixed:
        gt = ca.Function("gt", [zt, dj, x0m, *data_s],
                         [ca.gradient(ca.sumsqr(resid(zt, dj)), zt)])
        g0 = gt(zt, dj, x0m, *data_s)
        Htt = ca.horzcat(*[(gt(zt + h * eye_t[:, i], dj, x0m, *data_s) - g0) / h
                           for i in range(nth)])
        Htt = (Htt + Htt.T) / 2
        if nd:
            r0 = resid(zt, dj)
            J = ca.horzcat(*([(resid(zt + hj * eye_t[:, i], dj) - r0) / hj for i in range(nth)]
                             + [(resid(zt, dj + hj * eye_d[:, i]) - r0) / hj
                                for i in range(nd)]))
            GN = 2 * (J.T @ J)
            Hj = ca.blockcat([[Htt, GN[:nth, nth:]], [GN[nth:, :nth], GN[nth:, nth:]]])
        else:
            Hj = Htt
    else:
        xv = ca.vertcat(zt, dj)
        g = ca.Function("g", [zt, dj, x0m, *data_s],
                        [ca.gradient(ca.sumsqr(resid(zt, dj)), xv)])
        g0 = g(zt, dj, x0m, *data_s)
        cols = [(g(zt + h * eye_t[:, i], dj, x0m, *data_s) - g0) / h for i in range(nth)]
        cols += [(g(zt, dj + h * eye_d[:, i], x0m, *data_s) - g0) / h for i in range(nd)]
        Hj = ca.horzcat(*cols)
        Hj = (Hj + Hj.T) / 2
    wh = ca.Function("window_hessian", [zt, dj, x0m, *data_s], [Hj])
    whm = mapped(wh, nw)
    ga = ca.Function("aux_gradient", [z], [ca.gradient(ca.sumsqr(r_aux), z)])

    xx = ca.MX.sym("x", nth + nd * nw)
    lamp = ca.MX.sym("lam")
    lf = ca.MX.sym("lam_f")
    lg = ca.MX.sym("lam_g", 0)
    zc = xx[:nth]
    D = ca.reshape(xx[nth:], nd, nw) if nd else ca.MX(0, nw)
    Hall = whm(zc, D, X0m, *win_data)                      # (nth + nd, (nth + nd) nw)
    m = nth + nd
    blocks = [Hall[:, j * m:(j + 1) * m] for j in range(nw)]
    Htt = sum(b[:nth, :nth] for b in blocks[1:]) + blocks[0][:nth, :nth]
    a0 = ga(zc)
    Ha = ca.horzcat(*[(ga(zc + h * eye_t[:, i]) - a0) / h for i in range(nth)])
    Ha = (Ha + Ha.T) / 2
    sf = 1.0 / (lamp * Ef0)
    sa = 1.0 / ((1 - lamp) * Ea0)
    top = sf * Htt + sa * Ha
    if nd:
        Htd = ca.horzcat(*[b[:nth, nth:] for b in blocks])
        H = ca.blockcat([[top, sf * Htd],
                         [sf * Htd.T, sf * ca.diagcat(*[b[nth:, nth:] for b in blocks])]])
    else:
        H = top
    return ca.Function("hess_lag", [xx, lamp, lf, lg], [ca.triu(lf * H)],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])


def identify(data: IdentificationData, masses, rest_lengths=None, *, gravity: float = 9.81,
             init=None, lambdas=DEFAULTS["lambdas"], window=DEFAULTS["window"],
             substeps: int = DEFAULTS["substeps"], damping: str = DEFAULTS["damping"],
             hessian: str = DEFAULTS["hessian"], input_cutoff=DEFAULTS["input_cutoff"],
             sg_window: float = DEFAULTS["sg_window"],
             velocity_weight: float = DEFAULTS["velocity_weight"],
             aux_velocity_weight: float = DEFAULTS["aux_velocity_weight"],
             length_weight: float = DEFAULTS["length_weight"],
             fit_initial_states: bool = DEFAULTS["fit_initial_states"],
             max_gap: float = DEFAULTS["max_gap"], max_iter: int = DEFAULTS["max_iter"],
             tol: float = DEFAULTS["tol"], stage_tol: float = DEFAULTS["stage_tol"],
             threads: int = DEFAULTS["threads"],
             compile: bool = DEFAULTS["compile"], rate: float | None = None,
             verbose: bool = False) -> IdentificationResult:
    """Estimate each segment's stiffness and the damping from recorded positions.

    Parameters
    ----------
    data : the recorded positions (:func:`read_data`, or ``SyntheticRecord.to_data()``).
    masses : (n,) kg, or one number for every point.
    rest_lengths : (n-1,) m, or None: the mean measured segment lengths (as in the paper).
    gravity : m/s^2.
    init : None (equation-error least squares on the smoothed data: the model is linear in the
        parameters) or ``(stiffness, damping)``.
    lambdas : the homotopy schedule, values in (0, 1); one warm-started IPOPT solve each.
    window : s between restarts of the free-running estimate from the measured state (None:
        never, as in the paper).
    substeps : RK4 steps per sample interval.
    damping : 'common' (one c for every point, as in the paper) or 'per_point' (one per inner
        point; the end points' damping does not act on the inner points).
    hessian : 'exact' (forward differences of the exact adjoint gradient, evaluated in
        parallel), 'gauss-newton' (J^T J, J by forward differences of the residuals),
        'limited-memory' (IPOPT's L-BFGS) or 'ad' (CasADi's forward-over-reverse Hessian; uses
        the uncompiled model).
    input_cutoff : Hz of the zero-phase low-pass filter (Butterworth, order 4, forward-backward)
        of the end positions; 'auto' picks twice the highest frequency whose power stands 20 dB
        above the noise floor; None: no filter.
    sg_window : s, Savitzky-Golay window (cubic) for the measured states' velocities.
    velocity_weight, aux_velocity_weight : s; the weight W of eq. (obj): a velocity error of
        1 m/s counts as a position error of this many m, in the free-running and the auxiliary
        term.  Measured velocities are Savitzky-Golay derivatives of noisy positions; the
        default 0 in the free-running term was measured best.
    max_gap : s; an end point's dropout longer than this cuts the record (windows restart after).
    max_iter, tol : IPOPT, per solve.
    threads : parallel evaluation (CasADi map 'thread') of windows, steps and Hessian columns.
    compile : compile the RK4 step to C (cached); False: CasADi's virtual machine.
    rate : Hz of the uniform grid (default: the data's median rate).

    Returns
    -------
    IdentificationResult
    """
    import casadi as ca

    t_start = time.perf_counter()
    n = data.n
    if n < 3:
        raise ProblemError("cable.points", "at least 3 points (two ends and an inner point)", n)
    ni = n - 2
    masses = np.broadcast_to(np.asarray(masses, float), (n,)).copy()
    if damping not in ("common", "per_point"):
        raise ProblemError("damping", "'common' or 'per_point'", damping)
    if hessian not in ("mixed", "exact", "limited-memory", "ad"):
        raise ProblemError("hessian", "'mixed', 'exact', 'limited-memory' or 'ad'", hessian)
    lambdas = tuple(float(v) for v in lambdas)
    if not lambdas or any(not 0 < v < 1 for v in lambdas):
        raise ProblemError("lambdas", "values in (0, 1)", list(lambdas))
    if int(substeps) < 1:
        raise ProblemError("substeps", "an integer >= 1", substeps)
    if window is not None and not window > 0:
        raise ProblemError("window", "a positive number of seconds or None", window)
    substeps = int(substeps)
    threads = max(int(threads), 1)
    n_damp = 1 if damping == "common" else ni

    prep = _prepare(data, substeps, input_cutoff, sg_window, max_gap, rate)
    N = len(prep.t)
    if rest_lengths is None:
        ok = prep.grid.seen.all(axis=1)
        rest = _mean_lengths(prep.P[ok])
        rest_source = "data mean"
    else:
        rest = np.broadcast_to(np.asarray(rest_lengths, float), (n - 1,)).copy()
        rest_source = "config"
    q = _q(rest, masses, gravity, prep.dt)

    # --- initial guess and scaling: theta = theta0 * exp(z) ------------------------------------
    if init is None:
        k0, c0 = _equation_error_guess(prep, masses, rest, gravity, n_damp)
        init_source = "equation error"
    else:
        k0 = np.broadcast_to(np.asarray(init[0], float), (n - 1,)).copy()
        c_in = np.atleast_1d(np.asarray(init[1], float))
        c_in = c_in[1:-1] if c_in.size == n and n_damp != n else c_in
        c0 = np.full(n_damp, float(np.mean(c_in))) if c_in.size != n_damp else c_in.copy()
        init_source = "given"
        if np.any(~(k0 > 0)) or np.any(~(c0 >= 0)):
            raise ProblemError("init", "positive stiffness and non-negative damping")
    # a floor for the damping guess (an equation-error fit may return 0): c/m = 0.1/s
    c0 = np.maximum(c0, 0.1 * float(np.mean(masses[1:-1])))
    theta0 = np.concatenate([k0, c0])
    nth = theta0.size
    step = _step(n, substeps, n_damp, compile and hessian != "ad")

    # --- data of the free-running estimate, one block of L samples per window ----------------
    starts, L = _windows(prep, window)
    nw = len(starts)
    nx = 6 * ni
    nu = 6 * (2 * substeps + 1)
    X0m = np.stack([_state(prep, s) for s in starts], axis=1)                     # (nx, nw)
    Uw = np.concatenate([_window_inputs(prep, s, L) for s in starts], axis=0).T   # (nu, L nw)
    nrow = 6 * ni if velocity_weight > 0 else 3 * ni
    T = np.zeros((nrow, L * nw))
    W = np.zeros((nrow, L * nw))                 # square roots of the weights
    Lm = np.zeros((n - 1, L * nw))
    Wl = np.zeros((n - 1, L * nw))
    seen_all = prep.grid.seen & ~prep.input_gap[:, None]
    for j, s in enumerate(starts):
        idx = np.arange(s + 1, s + L + 1)
        inside = idx <= N - 1
        ii = np.minimum(idx, N - 1)
        cols = slice(j * L, (j + 1) * L)
        wp = np.repeat(prep.w[ii], 3, axis=1) * inside[:, None]
        tg = [prep.P[ii, 1:-1].reshape(L, -1)]
        wt = [wp]
        if velocity_weight > 0:
            tg.append(prep.Vs[ii, 1:-1].reshape(L, -1))
            wt.append(wp * velocity_weight)
        T[:, cols] = np.hstack(tg).T
        W[:, cols] = np.hstack(wt).T
        if length_weight > 0:
            Lraw = np.linalg.norm(np.diff(prep.P[ii], axis=1), axis=-1)
            # E|d + n| = |d| + 2 sigma^2 / |d| for independent noise of sigma on each point
            Lm[:, cols] = (Lraw - 2 * prep.noise ** 2 / np.maximum(Lraw, 1e-9)).T
            ok = (seen_all[ii, 1:] & seen_all[ii, :-1]) & inside[:, None]
            Wl[:, cols] = ok.T * length_weight

    # --- one window: residuals of positions (and velocities) and of segment lengths ----------
    th_s = ca.MX.sym("theta", nth)
    x0_s = ca.MX.sym("x0", nx)
    U_s = ca.MX.sym("U", nu, L)
    T_s = ca.MX.sym("T", nrow, L)
    W_s = ca.MX.sym("W", nrow, L)
    Lm_s = ca.MX.sym("Lm", n - 1, L)
    Wl_s = ca.MX.sym("Wl", n - 1, L)
    X = step.mapaccum("window", L)(x0_s, U_s, th_s, q)
    R = (X[:nrow, :] - T_s) * W_s
    if length_weight > 0:
        # segment lengths of the estimate; the ends are the (filtered) inputs at the sample times
        e0 = 6 * 2 * substeps
        pts = ca.vertcat(U_s[e0:e0 + 3, :], X[:3 * ni, :], U_s[e0 + 3:e0 + 6, :])
        Lh = ca.vertcat(*[ca.sqrt(ca.sum1((pts[3 * k + 3:3 * k + 6, :]
                                           - pts[3 * k:3 * k + 3, :]) ** 2))
                          for k in range(n - 1)])
        R = ca.vertcat(R, (Lh - Lm_s) * Wl_s)
    win_in = [th_s, x0_s, U_s, T_s, W_s, Lm_s, Wl_s]
    win_res = ca.Function("window_residuals", win_in, [R])
    win_data = [Uw, T, W, Lm, Wl]

    def mapped(fun, count):
        if count == 1:
            return fun
        return fun.map(count, "thread", threads) if threads > 1 else fun.map(count)

    # --- decision variables: z = log(theta / theta0), d = scaled initial-state corrections --------
    xscale = np.concatenate([np.full(3 * ni, 1e-3), np.full(3 * ni, 1e-2)])   # m, m/s
    z = ca.MX.sym("z", nth)
    lam = ca.MX.sym("lam")
    theta = theta0 * ca.exp(z)
    win_map = mapped(win_res, nw)

    # --- auxiliary estimate: one step from the previous measured state --------------------------
    k_aux = np.flatnonzero(prep.ok_state[:-1] & prep.ok_state[1:])
    if k_aux.size == 0:
        raise ProblemError(data.source or "data", "two consecutive samples with every point")
    Xa0 = np.stack([_state(prep, i) for i in k_aux], axis=1)
    Xa1 = np.stack([_state(prep, i + 1) for i in k_aux], axis=1)
    wa = np.repeat(prep.w[k_aux + 1], 3, axis=1)
    wa = np.hstack([wa, wa * aux_velocity_weight]).T
    Xc = mapped(step, len(k_aux))(Xa0, prep.U[k_aux].T, theta, q)
    r_aux = ca.vec((Xc - Xa1) * wa)

    res0 = ca.Function("residuals", [z], [ca.vec(win_map(theta, X0m, *win_data)), r_aux])
    rf0, ra0 = (np.array(v).ravel() for v in res0(np.zeros(nth)))
    if not (np.all(np.isfinite(rf0)) and np.all(np.isfinite(ra0))):
        raise ProblemError(data.source or "data", "a record the model can follow from the "
                           "initial guess (the simulation is not finite)")
    Ef0 = max(float(rf0 @ rf0), 1e-300)
    Ea0 = max(float(ra0 @ ra0), 1e-300)

    solvers = {}

    def get_solver(nd, stage_tol):
        """IPOPT for theta alone (nd = 0) or theta and every window's initial state (nd = nx)."""
        key = (nd, stage_tol)
        if key in solvers:
            return solvers[key]
        dvar = ca.MX.sym("d", nd * nw)
        X0 = X0m + (xscale[:, None] * ca.reshape(dvar, nx, nw) if nd else 0)
        r_free = ca.vec(win_map(theta, X0, *win_data))
        f = ca.sumsqr(r_free) / (lam * Ef0) + ca.sumsqr(r_aux) / ((1 - lam) * Ea0)
        opts = {"ipopt.print_level": 5 if verbose else 0, "print_time": False,
                "show_eval_warnings": bool(verbose),
                "ipopt.max_iter": int(max_iter), "ipopt.tol": stage_tol, "ipopt.sb": "yes"}
        if hessian in ("exact", "mixed"):
            opts["hess_lag"] = _fd_hessian(win_res, win_data, mapped, X0m, xscale, theta0, nth,
                                           nd, nw, r_aux, z, Ef0, Ea0,
                                           mixed=hessian == "mixed")
        elif hessian == "limited-memory":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        solvers[key] = ca.nlpsol("identify", "ipopt",
                                 {"x": ca.vertcat(z, dvar), "p": lam, "f": f}, opts)
        return solvers[key]

    bz, bd = 8.0, 1e3      # theta within e^{+-8} (x 3000) of the initial guess; d: 1 m, 10 m/s
    zk = np.zeros(nth)
    dk = np.zeros(nx * nw)
    stages = []
    for si, lv in enumerate(lambdas):
        last = si == len(lambdas) - 1
        nd = nx if fit_initial_states and last else 0
        solver = get_solver(nd, tol if last else max(tol, stage_tol))
        x0v = np.concatenate([zk, dk[:nd * nw]])
        lbx = np.concatenate([np.full(nth, -bz), np.full(nd * nw, -bd)])
        t0 = time.perf_counter()
        sol = solver(x0=x0v, p=lv, lbx=lbx, ubx=-lbx)
        st = solver.stats()
        log.debug("identify timing: %s", {k: round(v, 3) for k, v in st.items()
                                          if k.startswith("t_wall")})
        xk = np.array(sol["x"]).ravel()
        zk = xk[:nth]
        if nd:
            dk = xk[nth:]
        th_k = theta0 * np.exp(zk)
        stages.append({"lambda": lv, "iterations": int(st.get("iter_count", -1)),
                       "initial_states": bool(nd),
                       "cost": float(sol["f"]), "status": st.get("return_status", "?"),
                       "time_s": round(time.perf_counter() - t0, 3),
                       "stiffness": th_k[:n - 1].tolist(), "damping": th_k[n - 1:].tolist()})
        log.info("lambda %.3g: %s, %d iterations", lv, stages[-1]["status"],
                 stages[-1]["iterations"])
    nd = nx if fit_initial_states else 0
    good = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    success = stages[-1]["status"] in good
    theta_hat = theta0 * np.exp(zk)
    k_hat, c_hat = theta_hat[:n - 1], theta_hat[n - 1:]
    if np.any(np.abs(zk) > bz - 1e-3):
        success = False
        stages[-1]["status"] += " (a parameter at its bound: x3000 from the initial guess)"
    X0_hat = X0m + (xscale[:, None] * dk.reshape(nw, nx).T if nd else 0)
    solve_time = time.perf_counter() - t_start

    # --- fit quality and uncertainty --------------------------------------------------------------
    sim_all = mapped(step.mapaccum("window", L), nw)
    Xfit = np.array(sim_all(X0_hat, Uw, theta_hat, q))
    fitted = np.full((N, ni, 3), np.nan)
    for j, s in enumerate(starts):
        e = min(s + L, N - 1)
        fitted[s] = X0_hat[:3 * ni, j].reshape(ni, 3)
        fitted[s + 1:e + 1] = Xfit[:3 * ni, j * L:j * L + e - s].T.reshape(-1, ni, 3)
    wmask = prep.w > 0
    err = np.linalg.norm(fitted - prep.P[:, 1:-1], axis=-1)
    err_ok = np.where(wmask & np.isfinite(err), err, np.nan)
    with np.errstate(all="ignore"):
        fit_error = np.nanmean(err_ok, axis=0)
        fit_error_max = np.nanmax(err_ok, axis=0)
    if nw == 1 and window is None:
        free = fitted
    else:
        free = _run_windows(step, prep, _windows(prep, None), theta_hat, q,
                            x0={starts[0]: X0_hat[:, 0]})
    ferr = np.where(wmask, np.linalg.norm(free - prep.P[:, 1:-1], axis=-1), np.nan)
    with np.errstate(all="ignore"):
        free_run_error = np.nanmean(ferr, axis=0)
    xz = ca.MX.sym("x0", nx, nw)
    stderr = None
    try:
        # Gauss-Newton covariance of theta with the fitted initial states as nuisance parameters
        # (projected out per window), corrected for the time correlation of the residuals
        # (Newey-West, Bartlett window of 1 s)
        hj = 1e-6
        Rf = ca.Function("rf", [z, xz], [mapped(win_res, nw)(theta, xz, *win_data)])
        rf = np.array(ca.vec(Rf(zk, X0_hat))).ravel()
        J = np.column_stack([np.array(ca.vec(Rf(zk + hj * np.eye(nth)[i], X0_hat))).ravel()
                             for i in range(nth)])
        J = (J - rf[:, None]) / hj
        rows = rf.size // (L * nw)
        if nd:
            Jd = np.column_stack([np.array(ca.vec(Rf(zk, X0_hat + hj * xscale[i] * np.eye(nx)[
                :, [i]]))).ravel() for i in range(nx)])
            Jd = (Jd - rf[:, None]) / hj
            for j in range(nw):
                blk = slice(j * L * rows, (j + 1) * L * rows)
                A, B = Jd[blk], J[blk]
                J[blk] = B - A @ np.linalg.lstsq(A, B, rcond=None)[0]
        band = max(int(round(1.0 / prep.dt)), 1)
        cov_z = _hac_cov(J, rf, L * nw, nth, band)
        stderr = (theta_hat * np.sqrt(np.maximum(np.diag(cov_z), 0))).tolist()
    except np.linalg.LinAlgError:  # pragma: no cover - singular (an unexcited record)
        pass

    damping_pp = np.empty(n)
    damping_pp[1:-1] = c_hat if n_damp > 1 else c_hat[0]
    damping_pp[0] = damping_pp[-1] = float(np.mean(damping_pp[1:-1]))
    return IdentificationResult(
        success=bool(success), status=stages[-1]["status"], cost=stages[-1]["cost"],
        stiffness=k_hat, damping=float(c_hat[0]) if n_damp == 1 else c_hat,
        damping_per_point=damping_pp, rest_lengths=rest, rest_length_source=rest_source,
        masses=masses, gravity=gravity, stderr=stderr, fit_error=fit_error,
        fit_error_max=fit_error_max, free_run_error=free_run_error, stages=stages,
        initial={"source": init_source, "stiffness": k0.tolist(), "damping": c0.tolist()},
        options=dict(lambdas=list(lambdas), window=window, windows=nw,
                     window_samples=L, substeps=substeps, damping=damping, hessian=hessian,
                     input_cutoff=prep.cutoff, sg_window=sg_window,
                     fit_initial_states=bool(fit_initial_states),
                     length_weight=length_weight,
                     velocity_weight=velocity_weight, aux_velocity_weight=aux_velocity_weight,
                     max_gap=max_gap, rate=1.0 / prep.dt, resampled=bool(prep.grid.resampled),
                     compiled=step.class_name() == "External" if hasattr(step, "class_name")
                     else None, samples=int(N), duration_s=float(prep.t[-1] - prep.t[0]),
                     unmeasured_samples=int((prep.w == 0).sum())),
        solve_time_s=solve_time, t=prep.t, measured=prep.P, fitted=fitted, free_run=free,
        weights=prep.w, n=n, source=data.source)


# ============================================================================================
# output
# ============================================================================================
def _r(v, d=6):
    return float(f"{float(v):.{d}g}")


def result_dict(result: IdentificationResult, config: CableConfig | None = None) -> dict:
    """The RESULT.yaml content: a ``cable:`` block ready to paste, then ``fit:``."""
    n = result.n
    masses = result.masses
    cable = {"points": int(n),
             "mass": _r(masses[0]) if np.allclose(masses, masses[0]) else
             [_r(m) for m in masses],
             "rest_length": [_r(v) for v in result.rest_lengths],
             "stiffness": [_r(v, 5) for v in result.stiffness]}
    if np.ndim(result.damping) == 0:
        cable["damping"] = _r(result.damping, 4)
    else:
        cable["damping"] = [_r(v, 4) for v in result.damping_per_point]
    if config is not None and config.anchor is not None:
        a = config.anchor
        cable["anchor"] = {"position": [float(x) for x in a.position],
                           "rest_length": float(a.rest_length),
                           "stiffness": float(a.stiffness)}
    inner = [f"p{i}" for i in range(2, n)]
    fit = {
        "success": bool(result.success),
        "status": str(result.status),
        "data": result.source,
        "rest_length_source": result.rest_length_source,
        "mean_position_error_m": {p: _r(v, 4) for p, v in zip(inner, result.fit_error)},
        "max_position_error_m": {p: _r(v, 4) for p, v in zip(inner, result.fit_error_max)},
        "free_run_mean_position_error_m": {p: _r(v, 4)
                                           for p, v in zip(inner, result.free_run_error)},
        "stiffness_stderr": (None if result.stderr is None else
                             [_r(v, 3) for v in result.stderr[:n - 1]]),
        "damping_stderr": (None if result.stderr is None else
                           [_r(v, 3) for v in result.stderr[n - 1:]]),
        "initial_guess": {"source": result.initial["source"],
                          "stiffness": [_r(v, 5) for v in result.initial["stiffness"]],
                          "damping": [_r(v, 4) for v in result.initial["damping"]]},
        "stages": [{"lambda": s["lambda"], "iterations": s["iterations"],
                    "status": s["status"], "time_s": s["time_s"]} for s in result.stages],
        "solve_time_s": round(float(result.solve_time_s), 3),
        "options": {k: (list(v) if isinstance(v, tuple) else v)
                    for k, v in result.options.items()},
    }
    return {"cable": cable, "fit": fit}


def write_result(path, result: IdentificationResult, config: CableConfig | None = None) -> dict:
    """Write RESULT.yaml atomically (temp file + os.replace); returns the dict written."""
    import yaml

    d = result_dict(result, config)
    head = ("# cableplan identify: estimated cable parameters.  The cable: block can be pasted "
            "into a problem file.\n# fit: mean/max position error (m) of the fitted model per "
            "inner point, solver details.  The stderr are\n# linearized (Gauss-Newton with a "
            "Newey-West correction): optimistic, the scatter over noise realizations\n# was "
            "measured up to ~4x larger for the least observable (stiffest) segment.\n")
    body = yaml.safe_dump({"cable": d["cable"]}, sort_keys=False, default_flow_style=None,
                          width=100)
    body += yaml.safe_dump({"fit": d["fit"]}, sort_keys=False, default_flow_style=None,
                           width=100)
    _atomic_write(path, head + body)
    return d


def plot_result(path, result: IdentificationResult) -> None:
    """PNG: measured vs fitted x, y, z of every inner point and the position error over time."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.t
    n = result.n
    ni = n - 2
    meas = result.measured[:, 1:-1]
    fit = result.fitted
    fig, axes = plt.subplots(ni, 4, figsize=(15, 2.2 * ni + 0.8), sharex=True, squeeze=False)
    for i in range(ni):
        for a in range(3):
            ax = axes[i, a]
            ax.plot(t, meas[:, i, a], color="0.55", lw=1.6, label="measured")
            ax.plot(t, fit[:, i, a], color="tab:blue", lw=0.6, label="fitted")
            ax.set_ylabel(f"p{i + 2} {'xyz'[a]} [m]")
        e = np.linalg.norm(fit[:, i] - meas[:, i], axis=-1)
        ax = axes[i, 3]
        ax.plot(t, e, color="tab:red", lw=0.6)
        ax.axhline(result.fit_error[i], color="tab:red", ls="--", lw=0.8)
        ax.set_ylabel(f"|error| p{i + 2} [m]")
    axes[0, 0].legend(loc="upper right", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    k = ", ".join(f"{v:.3g}" for v in result.stiffness)
    c = (f"{result.damping:.3g}" if np.ndim(result.damping) == 0 else
         ", ".join(f"{v:.3g}" for v in result.damping))
    fig.suptitle(f"identified k = [{k}] N/m, c = {c} N s/m; mean error "
                 f"{np.mean(result.fit_error) * 1e3:.2f} mm (window "
                 f"{result.options['window']} s)", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    _atomic_write(path, buf.getvalue())
