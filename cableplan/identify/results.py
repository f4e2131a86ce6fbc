"""The result of the identification and RESULT.yaml.

RESULT.yaml is a ``cable:`` block ready to paste into a problem file, then ``fit:`` (the fitted
model's error per inner point, the linearized standard errors, the solver's stages and options);
docs/cli.md lists its keys.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import OptimizeResult

from ..export.files import atomic_write_text
from .config import CableConfig

__all__ = ["IdentificationResult", "result_dict", "write_result"]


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
    atomic_write_text(path, head + body)
    return d
