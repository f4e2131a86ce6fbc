"""A solved plan: spline coefficients + the model; every quantity sampled exactly.

``Plan.sample(t)`` pushes the splines' exact derivatives through the flatness map, so robot
states, inputs and cable tensions at any instant come without differences.  A plan saves to a
directory (``problem.yaml`` + ``plan.npz``) and :func:`load_plan` rebuilds it.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .bspline import BSplineBasis
from .errors import PlanFileError, ProblemError

__all__ = ["Plan", "load_plan", "dense_check", "constant_yaw_derivs"]


class Plan:
    """Result of a solve.

    Attributes
    ----------
    problem : the Problem.
    basis : BSplineBasis (normalized time).
    coeffs : {output point: (basis.size, 3)} control points in m.
    duration : s.
    yaw : {robot name: rad} (constant).
    info : solver information (status, success, iterations, solve_time_s, objective, ...).
    """

    def __init__(self, problem, basis: BSplineBasis, coeffs: dict, duration: float,
                 yaw: dict | None = None, info: dict | None = None):
        self.problem = problem
        self.basis = basis
        self.coeffs = {int(q): np.asarray(c, float) for q, c in coeffs.items()}
        self.duration = float(duration)
        self.yaw = dict(problem.yaw if yaw is None else yaw)
        self.info = dict(info or {})

    # -- the reference protocol (used by the simulator and exports) ---------------------------
    @property
    def system(self):
        return self.problem.system

    @property
    def flatmap(self):
        return self.problem.flatmap

    @property
    def success(self) -> bool:
        return bool(self.info.get("success", False))

    @property
    def status(self) -> str:
        return self.info.get("status", "unknown")

    def output_derivs(self, t):
        """({point: (order+1, N, 3)}, {robot: (order+1, N)}) time derivatives at times t.

        Outside [0, duration] the system is at rest at its start/goal.
        """
        t = np.atleast_1d(np.asarray(t, float))
        K = self.flatmap.order
        T = self.duration
        tau = np.clip(t / T, 0.0, 1.0)
        inside = (t >= 0) & (t <= T)
        M = self.basis.derivative_matrices(tau, K)
        pts = {}
        for q, C in self.coeffs.items():
            d = np.zeros((K + 1, t.size, 3))
            for k in range(K + 1):
                v = (M[k] @ C) * T ** (-k)
                d[k] = v if k == 0 else v * inside[:, None]
            pts[q] = d
        return pts, constant_yaw_derivs(self.yaw, K, t.size)

    def sample(self, t) -> dict:
        """Every quantity at times t (see FlatMap.evaluate for the layout), plus ``t``."""
        t = np.atleast_1d(np.asarray(t, float))
        S = self.flatmap.evaluate(*self.output_derivs(t))
        S["t"] = t
        return S

    def times(self, rate: float) -> np.ndarray:
        """Sample times at ``rate`` Hz from 0 to the duration (inclusive)."""
        n = int(math.floor(self.duration * rate + 1e-9)) + 1
        t = np.arange(n) / rate
        if t[-1] < self.duration - 1e-12:
            t = np.append(t, self.duration)
        return t

    def check(self, factor: int | None = None) -> dict:
        """Largest violation of each constraint family on a dense grid (0 when met)."""
        return dense_check(self, factor)

    # -- persistence ----------------------------------------------------------------------------
    def save(self, out_dir):
        """Write problem.yaml and plan.npz (enough for ``load_plan``)."""
        from .export.files import atomic_write_bytes, atomic_write_text, plain, problem_yaml_text
        out = Path(out_dir)
        atomic_write_text(out / "problem.yaml", problem_yaml_text(self.problem))
        import io
        buf = io.BytesIO()
        np.savez(buf, degree=self.basis.degree, segments=self.basis.segments,
                 duration=self.duration, points=np.array(sorted(self.coeffs)),
                 coeffs=np.stack([self.coeffs[q] for q in sorted(self.coeffs)]),
                 yaw_names=np.array(list(self.yaw)), yaw=np.array(list(self.yaw.values())),
                 info=json.dumps(plain(self.info)))
        atomic_write_bytes(out / "plan.npz", buf.getvalue())


def constant_yaw_derivs(yaw: dict, order: int, n: int) -> dict:
    """{robot: (order+1, n)} derivatives of constant yaws (value, then zeros)."""
    out = {}
    for nm, y in yaw.items():
        d = np.zeros((order + 1, n))
        d[0] = y
        out[nm] = d
    return out


def load_plan(plan_dir) -> Plan:
    """Rebuild a Plan from a directory written by ``cableplan solve``."""
    from .problem import load_problem
    d = Path(plan_dir)
    if not (d / "plan.npz").is_file() or not (d / "problem.yaml").is_file():
        raise PlanFileError(f"{d}: not a plan directory (expected problem.yaml and plan.npz "
                            "written by 'cableplan solve')")
    try:
        problem = load_problem(d / "problem.yaml")
    except ProblemError as exc:
        raise PlanFileError(f"{d / 'problem.yaml'}: {exc}") from None
    try:
        z = np.load(d / "plan.npz", allow_pickle=False)
        basis = BSplineBasis(int(z["degree"]), int(z["segments"]))
        coeffs = {int(q): c for q, c in zip(z["points"], z["coeffs"])}
        yaw = {str(n): float(y) for n, y in zip(z["yaw_names"], z["yaw"])}
        info = json.loads(str(z["info"]))
        duration = float(z["duration"])
    except (KeyError, ValueError, OSError) as exc:
        raise PlanFileError(f"{d / 'plan.npz'}: unreadable plan ({exc})") from None
    if set(coeffs) != set(problem.flatmap.outputs):
        raise PlanFileError(f"{d}: plan.npz does not match problem.yaml's flat outputs")
    return Plan(problem, basis, coeffs, duration, yaw, info)


def dense_check(plan: Plan, factor: int | None = None, samples: int | None = None):
    """{family: largest violation} on a grid ``factor`` x denser than the collocation grid,
    plus ``binding``: the description of the worst limit (or None)."""
    from .planner.constraints import FAMILIES  # here: the planner package imports this module
    prob = plan.problem
    factor = factor or prob.solver["dense_factor"]
    n = samples or max(factor * int(plan.info.get("samples", prob.solver["samples"])), 200)
    t = np.linspace(0.0, plan.duration, n)
    S = plan.sample(t)
    out, worst = {}, (0.0, None)
    names = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
    for cls in FAMILIES:
        c = cls(prob)
        v, where = c.worst(S) if c.active else (0.0, None)
        out[c.family] = float(v)
        # compare across units through a relative measure
        scale = {"thrust": 0.01, "tilt": 0.01, "tension": max(prob.tension_min, 1e-3),
                 "body_rate": 0.1}.get(c.family, 0.005)
        if v / scale > worst[0]:
            worst = (v / scale, where)
    out = {k: out[k] for k in names}
    out["binding"] = worst[1]
    out["grid_points"] = int(n)
    out["finite"] = bool(all(np.all(np.isfinite(S[k])) for k in ("p", "tension")) and all(
        np.all(np.isfinite(v)) for r in S["robots"].values() for v in r.values()))
    return out
