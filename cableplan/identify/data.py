"""Identification data files and their uniform grid.

``DATA.csv`` (docs/cli.md, *identify*): header ``t,p1_x,p1_y,p1_z,...,pn_x,pn_y,pn_z``, one row
per sample, positions in m of every cable point as recorded (e.g. motion capture at 100 Hz).
Empty fields and ``nan`` are dropouts; uneven time stamps are resampled onto a uniform grid by
:func:`resample`.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from ..errors import ProblemError
from ..export.files import atomic_write_text
from .defaults import DEFAULTS

__all__ = ["IdentificationData", "read_data", "write_data", "resample", "Grid"]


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
    atomic_write_text(path, "\n".join(lines) + "\n")


@dataclass
class Grid:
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
             max_gap: float = DEFAULTS["max_gap"]) -> Grid:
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
        return Grid(t.copy(), P.copy(), np.ones((N, n), bool), np.zeros(N, bool), False, dt)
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
    return Grid(tg, Pg, seen, input_gap, True, dt)
