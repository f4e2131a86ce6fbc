"""Everything ``cableplan solve`` / ``export`` writes into a plan directory (docs/cli.md).

All contents are rendered in memory first and only then written, each file atomically, so a
failure never leaves a half-written or damaged directory.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .crazyswarm import MAX_PIECES, fit_pieces, poly_text
from .csv import ROBOT_COLUMNS, cable_table, npz_bytes, robot_table, table_text
from .files import atomic_write_bytes, atomic_write_text

__all__ = ["render_exports", "write_files", "summary_dict", "FORMATS"]

FORMATS = ("csv", "crazyswarm", "npz")


def _pos_cols(columns):
    return {c for c in columns if c in ("x", "y", "z") or
            (c.startswith("p") and c[-2:] in ("_x", "_y", "_z"))}


def render_exports(plan, rate: float = 100.0, formats=("csv", "crazyswarm")) -> tuple[dict, dict]:
    """({relative path: bytes}, report) for the requested formats."""
    files, report = {}, {}
    system = plan.system
    if rate <= 0:
        raise ValueError("rate must be positive")
    t = plan.times(rate)
    S = plan.sample(t)
    if "csv" in formats:
        for r in system.robots:
            data = robot_table(S, r, r.point)
            files[f"robots/{r.name}.csv"] = table_text(
                ROBOT_COLUMNS, data, position_cols=_pos_cols(ROBOT_COLUMNS)).encode()
        cols, data = cable_table(S, system)
        files["cable.csv"] = table_text(cols, data, position_cols=_pos_cols(cols)).encode()
        report["rate_hz"] = rate
        report["samples"] = int(t.size)
    if "npz" in formats:
        files["plan_samples.npz"] = npz_bytes(S, system)
    if "crazyswarm" in formats:
        report["crazyswarm"] = {}
        for r in system.robots:
            i = r.point - 1

            def sample(tt, i=i):
                Z = plan.sample(tt)
                return np.stack([Z["p"][:, i], Z["v"][:, i], Z["acc"][:, i], Z["jerk"][:, i]],
                                axis=1)

            pieces, errs = fit_pieces(sample, 0.0, plan.duration, yaw=plan.yaw[r.name])
            parts = [pieces[k:k + MAX_PIECES] for k in range(0, len(pieces), MAX_PIECES)]
            if len(parts) == 1:
                files[f"robots/{r.name}.poly.csv"] = poly_text(pieces).encode()
                names = [f"robots/{r.name}.poly.csv"]
            else:
                names = []
                for k, part in enumerate(parts, 1):
                    nm = f"robots/{r.name}.part{k}.poly.csv"
                    files[nm] = poly_text(part).encode()
                    names.append(nm)
            report["crazyswarm"][r.name] = {
                "pieces": len(pieces), "files": names,
                "max_position_error_m": float(errs[0]), "max_velocity_error_m_s": float(errs[1]),
                "max_acceleration_error_m_s2": float(errs[2]),
                "note": None if len(parts) == 1 else
                f"{len(pieces)} pieces exceed the firmware's {MAX_PIECES}: "
                f"written as {len(parts)} chained trajectories"}
    return files, report


def summary_dict(plan, exports: dict | None = None) -> dict:
    info = plan.info
    check = info.get("check", {})
    fam = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
    out = {
        "status": info.get("status", "unknown"),
        "success": bool(info.get("success", False)),
        "solve_time_s": float(info.get("solve_time_s", float("nan"))),
        "build_time_s": float(info.get("build_time_s", 0.0)),
        "iterations": int(info.get("iterations", -1)),
        "duration_s": float(plan.duration),
        "objective": float(info.get("objective", float("nan"))),
        "flat_outputs": {"points": list(plan.flatmap.outputs),
                         "yaw": [r.name for r in plan.system.robots]},
        "class": plan.system.system_class,
        "derivative_order": plan.flatmap.order,
        "binding_limit": info.get("binding"),
        "check": {k: float(check.get(k, 0.0)) for k in fam},
        "check_grid_points": int(check.get("grid_points", 0)),
        "samples": info.get("samples"),
        "spline": {"degree": info.get("degree"), "segments": info.get("segments")},
        "ipopt_status": info.get("ipopt_status", info.get("status")),
        "method": info.get("method"),
        "compiled_derivatives": info.get("compiled_derivatives"),
        "verdict": info.get("verdict", "solved" if info.get("success") else "not_found"),
        "optimal": bool(info.get("optimal", bool(info.get("success")))),
        "attempts": [_attempt(a) for a in info.get("attempts", [])],
        "criticality": _finite(info.get("criticality")),
    }
    if info.get("shorter_check") is not None or info.get("duration_search") is not None:
        out["duration_search"] = {"trials": info.get("duration_search"),
                                  "shorter_check": info.get("shorter_check")}
    for k in ("solve_time_s", "objective"):
        if not np.isfinite(out[k]):
            out[k] = None
    if exports:
        out["exports"] = exports
    return out


def _attempt(a: dict) -> dict:
    """One entry of summary.json's ``attempts``: strategy, status, iterations, time_s (and
    the dense check's violation score and binding limit when known, the screened solves with
    ``solver.screen_rows``); no NaN."""
    out = {"strategy": str(a.get("strategy")), "status": str(a.get("status")),
           "iterations": int(a.get("iterations", 0)), "time_s": float(a.get("time_s", 0.0))}
    if a.get("screening"):
        out["screening"] = [{"rows": int(r["rows"]), "iterations": int(r["iterations"]),
                             "status": str(r["status"])} for r in a["screening"]]
    for k in ("violation", "binding", "duration_s"):
        v = a.get(k)
        if v is not None and not (isinstance(v, float) and not np.isfinite(v)):
            out[k] = v
    c = _finite(a.get("criticality"))
    if c is not None:
        out["criticality"] = c
    r = a.get("resumed")
    if r:
        out["resumed"] = {"status": str(r["status"]), "iterations": int(r["iterations"]),
                          "objective": _finite(r.get("f")),
                          "criticality": _finite(r.get("criticality"))}
    return out


def _finite(v):
    """``v`` as a float, None when missing or not finite (JSON has no NaN)."""
    return None if v is None or not np.isfinite(float(v)) else float(v)


def write_files(out_dir, files: dict, summary: dict | None = None):
    out = Path(out_dir)
    for rel, data in files.items():
        atomic_write_bytes(out / rel, data)
    if summary is not None:
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
