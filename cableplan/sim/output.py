"""What ``cableplan simulate`` writes: DIR/sim/summary.json, trajectory.csv, figures and, on
request, an animation (every column and key is documented in docs/cli.md)."""
from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np

from ..export.files import atomic_write_text

__all__ = ["write_sim", "trajectory_table"]


def _json_safe(x):
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def trajectory_table(res, rate: float | None = 100.0):
    """(header list, rows array) of trajectory.csv, sampled at ``rate`` Hz (None: every step).

    Columns: ``t``, ``p1_x .. pn_z``, ``tension_0`` (anchored only), ``tension_1 ..
    tension_{n-1}``, each robot's ``NAME_x, NAME_y, NAME_z``; then (extra) each robot's
    ``NAME_thrust`` and the planned outputs ``ref_pQ_x, ref_pQ_y, ref_pQ_z``.
    """
    t = res.t
    if rate is None or t.size < 2:
        sel = np.arange(t.size)
    else:
        dt = float(t[1] - t[0])
        every = max(1, int(round(1.0 / (rate * dt))))
        sel = np.arange(0, t.size, every)
        if sel[-1] != t.size - 1:
            sel = np.append(sel, t.size - 1)
    s = res.system
    head = ["t"]
    cols = [t[sel, None]]
    for i in range(s.n):
        head += [f"p{i + 1}_{c}" for c in "xyz"]
    cols.append(res.P[sel].reshape(sel.size, -1))
    first = 0 if s.anchor is not None else 1
    head += [f"tension_{k}" for k in range(first, s.n)]
    cols.append(res.tension[sel])
    for r in s.robots:
        head += [f"{r.name}_{c}" for c in "xyz"]
        cols.append(res.P[sel, r.point - 1])
    for j, r in enumerate(s.robots):
        head.append(f"{r.name}_thrust")
        cols.append(res.thrust[sel, j:j + 1])
    for a, q in enumerate(res.outputs):
        head += [f"ref_p{q}_{c}" for c in "xyz"]
        cols.append(res.y_ref[sel, a])
    return head, np.concatenate(cols, axis=1)


def write_sim(res, out_dir, rate: float | None = 100.0, plots: bool = True,
              animate: bool = False) -> dict:
    """Write ``out_dir/sim/``: summary.json, trajectory.csv, PNG figures, animation.gif.

    ``out_dir`` is the plan directory; everything goes into its ``sim`` folder.  Returns
    {name: path} of the files written.
    """
    d = Path(out_dir) / "sim"
    d.mkdir(parents=True, exist_ok=True)
    files = {}
    head, rows = trajectory_table(res, rate)
    with np.errstate(invalid="ignore"):
        rows = np.round(rows, 9) + 0.0  # no "-0.000000000"
    buf = io.StringIO()
    np.savetxt(buf, rows, fmt="%.9f", delimiter=",", header=",".join(head), comments="")
    atomic_write_text(d / "trajectory.csv", buf.getvalue())
    files["trajectory"] = str(d / "trajectory.csv")
    if plots:
        from . import plots as pl
        for name, fn in (("outputs", pl.plot_outputs), ("errors", pl.plot_errors),
                         ("forces", pl.plot_forces)):
            p = d / f"{name}.png"
            fn(res, p)
            files[name] = str(p)
    if animate:
        from .plots import animate as anim
        p = d / "animation.gif"
        anim(res, p)
        files["animation"] = str(p)
    summary = dict(res.summary)
    summary["files"] = {k: Path(v).name for k, v in files.items()}
    atomic_write_text(d / "summary.json", json.dumps(_json_safe(summary), indent=2) + "\n")
    files["summary"] = str(d / "summary.json")
    return files
