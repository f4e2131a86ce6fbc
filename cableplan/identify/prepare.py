"""Preprocessing of a record for the identification: the uniform grid, smoothed states, the
inputs at the RK4 sub-times, the weights, the noise level and the windows of the free run.

Inside a step the end positions come from a cubic spline through the low-pass filtered end
samples (the inner points feel the ends only through the springs, i.e. through their positions:
no end velocity is needed).  Measured states (positions and velocities) come from a cubic
Savitzky-Golay filter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, savgol_filter, sosfiltfilt

from ..errors import ProblemError
from .data import Grid, IdentificationData, resample

__all__ = ["Prepared", "prepare", "noise_level", "auto_cutoff", "mean_lengths", "window_starts",
           "measured_state", "window_inputs"]


@dataclass
class Prepared:
    """A record ready for the identification (arrays on the uniform grid of N samples)."""

    t: np.ndarray            # (N,)
    dt: float
    P: np.ndarray            # (N, n, 3) grid positions (raw noise, interpolated in dropouts)
    Ps: np.ndarray           # (N, n, 3) smoothed positions (Savitzky-Golay)
    Vs: np.ndarray           # (N, n, 3) velocities (Savitzky-Golay derivative)
    U: np.ndarray            # (N + 1, 6 (2M+1)) end positions at the RK4 sub-times of each step
    w: np.ndarray            # (N, ni) weight of each inner point's sample (0 = not measured)
    ok_state: np.ndarray     # (N,) a usable measured state (restart point)
    input_gap: np.ndarray    # (N,)
    grid: Grid
    cutoff: float | None     # Hz of the end positions' low-pass filter (None: none)
    noise: float             # m, estimated standard deviation of the position noise


def _odd(n):
    """The odd integer nearest above ``n`` (a Savitzky-Golay window length)."""
    n = int(round(n))
    return n if n % 2 else n + 1


def prepare(data: IdentificationData, substeps: int, input_cutoff: float | None,
            sg_window: float, max_gap: float, rate: float | None = None) -> Prepared:
    """Put ``data`` on a uniform grid (:func:`~cableplan.identify.data.resample`) and derive
    everything the fit reads: smoothed states (Savitzky-Golay window ``sg_window`` s, cubic),
    the end positions low-pass filtered at ``input_cutoff`` Hz ('auto', a number or None) and
    sampled at the ``2 substeps + 1`` sub-times of each RK4 step, the weights and usable states
    (``max_gap`` s: longer end-point dropouts cut the record), and the noise level.
    Raises :class:`ProblemError` for a record too short or a bad ``input_cutoff``."""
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
        input_cutoff = auto_cutoff(E, dt)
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
    return Prepared(t, dt, P, Ps, Vs, U, w, ok_state, grid.input_gap, grid, input_cutoff,
                     noise_level(P, grid.seen))


def noise_level(P, seen):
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


def auto_cutoff(E, dt, margin_db=20.0, factor=2.0):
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


def mean_lengths(P):
    """(n-1,) m mean segment lengths of positions ``P`` (N, n, 3)."""
    return np.linalg.norm(np.diff(P, axis=1), axis=-1).mean(axis=0)


def window_starts(prep: Prepared, window: float | None):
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


def measured_state(prep: Prepared, i):
    """(6 (n-2),) the smoothed inner positions then velocities at sample ``i``."""
    return np.concatenate([prep.Ps[i, 1:-1].ravel(), prep.Vs[i, 1:-1].ravel()])


def window_inputs(prep, s, L):
    """(L, 6(2M+1)) inputs of the steps s..s+L-1 (held after the end of the record)."""
    idx = np.minimum(np.arange(s, s + L), len(prep.U) - 1)
    return prep.U[idx]
