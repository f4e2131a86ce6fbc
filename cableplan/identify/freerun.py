"""Free-running simulation of the inner points with the measured ends as inputs.

The RK4 step (:mod:`cableplan.identify.step`) chained over the samples of each window
(``mapaccum``), restarted from the measured (or a given) state at every window start.
"""
from __future__ import annotations

import numpy as np

from .data import IdentificationData
from .defaults import DEFAULTS
from .prepare import measured_state, prepare, window_inputs, window_starts
from .step import rk4_step, step_constants

__all__ = ["run_windows", "simulate_inner"]


def run_windows(step, prep, windows, th, q, x0=None):
    """Numeric free run restarted at each window start: (N, ni, 3) inner positions (NaN where
    no window covers).  ``x0`` maps a start index to its initial state (default: measured)."""
    starts, L = windows
    N, n = prep.P.shape[:2]
    ni = n - 2
    out = np.full((N, ni, 3), np.nan)
    sim = step.mapaccum("sim", L)
    for s in starts:
        e = min(s + L, N - 1)
        Uw = window_inputs(prep, s, L)
        xs = np.asarray(x0[s]) if x0 and s in x0 else measured_state(prep, s)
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
    prep = prepare(data, substeps, input_cutoff, sg_window, max_gap)
    n = data.n
    masses = np.broadcast_to(np.asarray(masses, float), (n,)).copy()
    damping = np.atleast_1d(np.asarray(damping, float))
    if damping.size == n:
        damping = damping[1:-1]
    step = rk4_step(n, substeps, damping.size, compile)
    th = np.concatenate([np.asarray(stiffness, float), damping])
    q = step_constants(np.asarray(rest_lengths, float), masses, gravity, prep.dt)
    return prep.t, run_windows(step, prep, window_starts(prep, window), th, q)
