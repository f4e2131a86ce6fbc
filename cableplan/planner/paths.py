"""Prescribed output curves for ``task.path`` (the paper's simulation and test trajectories).

Each curve is a displacement ``delta(t)`` (N, 3) with ``delta(0) = 0``, added to the start
position of every output point listed in ``task.path.points``:

``circle``      radius r, frequency f (Hz), normal ``axis`` (default z): starts at the start
                point, centre at start - r e1 (paper: a1, r = 0.46 m, 0.08 Hz)
``polynomial``  quintic rest-to-rest displacement over the duration (paper: b, 0.5 m along y)
``gaussian``    -a (exp(-(t - t0)^2 / w) - exp(-t0^2 / w)) (paper: Test A)
``figure8``     (Ax sin 2wt, Ay sin wt, Az sin wt) (paper: Test B)
"""
from __future__ import annotations

import numpy as np

__all__ = ["path_displacement"]

_PLANES = {"z": (0, 1), "x": (1, 2), "y": (2, 0)}


def path_displacement(path: dict, t, duration: float) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t, float))
    out = np.zeros((t.size, 3))
    typ = path["type"]
    if typ == "circle":
        w = 2 * np.pi * path["frequency"]
        i, j = _PLANES[path.get("axis", "z")]
        out[:, i] = path["radius"] * (np.cos(w * t) - 1.0)
        out[:, j] = path["radius"] * np.sin(w * t)
    elif typ == "polynomial":
        u = np.clip(t / duration, 0, 1)
        s = 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5
        out[:] = s[:, None] * np.asarray(path["displacement"])[None]
    elif typ == "gaussian":
        w, t0 = path["width"], path["t0"]
        g = np.exp(-(t - t0) ** 2 / w) - np.exp(-t0 ** 2 / w)
        out[:] = -g[:, None] * np.asarray(path["amplitude"])[None]
    elif typ == "figure8":
        w = path["omega"]
        A = np.asarray(path["amplitude"])
        out[:, 0] = A[0] * np.sin(2 * w * t)
        out[:, 1] = A[1] * np.sin(w * t)
        out[:, 2] = A[2] * np.sin(w * t)
    else:  # validated in problem.py
        raise ValueError(typ)
    return out
