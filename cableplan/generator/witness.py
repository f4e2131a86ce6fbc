"""Witness motions: a robot path, the statics along it, the planner's B-spline fit, the check.

A witness is built without the planner's NLP or its initial guess:

1. **robot path**: every robot goes from its start to its goal position on a straight line,
   plus a detour common to all robots, ``R_j(tau) = R_j0 + sigma(tau) (R_j1 - R_j0) +
   beta(tau) H``, tau = t / T.  ``sigma`` (0 -> 1) and ``beta`` (0 -> 1 -> 0, peak 1 at
   tau = 1/2) are minimum-snap splines of the planner's own basis with rest at both ends;
2. **statics** along it: at each fit instant the rest shape of the cable with the robots held
   there (:func:`cableplan.equilibrium.equilibrium_from_robots`);
3. **fit**: the flat outputs' rest positions are fitted by the planner's B-spline basis
   (:func:`cableplan.planner.resolve_segments`) with rest at both ends
   (:meth:`cableplan.bspline.BSplineBasis.rest_fit`), the ends being the problem's own rest
   start and goal (:func:`cableplan.problem.rest_positions`);
4. **timing**: the duration T scales the motion; the :class:`cableplan.plan.Plan` of the fit is
   checked densely (:meth:`Plan.check`) on the problem and on a copy of the problem whose
   every limit is tightened by :data:`REQUIRED_MARGINS`.

The flatness map makes the plan an exact solution of the cable's dynamics (robot thrust,
attitude and every tension follow from the outputs), so a clean dense check means the motion
meets every limit on that grid; a shorter T makes it less quasi-static.
"""
from __future__ import annotations

import copy
import math

import numpy as np

from ..bspline import BSplineBasis
from ..equilibrium import equilibrium_from_robots
from ..plan import Plan, dense_check
from ..planner.constraints import signed_distance
from ..planner.constraints.base import segment_samples
from ..planner.nlp import resolve_segments
from ..problem import rest_positions

__all__ = ["REQUIRED_MARGINS", "FAMILY_KEYS", "tightened", "basis_of", "profiles",
           "robot_path", "statics_along", "fit_outputs", "make_plan", "check_plan",
           "check_instants", "clean",
           "margins", "hover_thrusts", "search_duration"]

#: the witness must meet every limit with these margins, each larger than the planner's own
#: NLP margin for that family (planner/constraints/*.py), so the witness's control points are a
#: feasible point of the planner's NLP
REQUIRED_MARGINS = {
    "thrust_fraction": 0.03,     # of each robot's [thrust_min, thrust_max] range
    "tilt_deg": 2.0,             # deg below tilt_max
    "tension_factor": 2.0,       # tensions >= 2 tension_min
    "clearance_m": 0.015,        # m beyond each obstacle clearance (the NLP keeps 5 mm, and
                                 # its smooth box/cylinder distance is up to 6 mm conservative)
    "separation_m": 0.01,        # m beyond robot_separation_min
    "floor_m": 0.01,             # m above the floor
    "body_rate_fraction": 0.10,  # of body_rate_max
}
#: constraint families of the dense check (summary.json's ``check``)
FAMILY_KEYS = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")


def tightened(data: dict, m: dict = REQUIRED_MARGINS) -> dict:
    """A copy of the problem data with every limit tightened by the margins ``m``."""
    d = copy.deepcopy(data)
    for r in d["robots"]:
        tmin = float(r.get("thrust_min", 0.0))
        span = float(r["thrust_max"]) - tmin
        r["thrust_max"] = float(r["thrust_max"]) - m["thrust_fraction"] * span
        if tmin > 0:
            r["thrust_min"] = tmin + m["thrust_fraction"] * span
        r["tilt_max_deg"] = float(r.get("tilt_max_deg", 45.0)) - m["tilt_deg"]
        if r.get("body_rate_max") is not None:
            r["body_rate_max"] = float(r["body_rate_max"]) * (1 - m["body_rate_fraction"])
    c = d.setdefault("constraints", {})
    c["tension_min"] = m["tension_factor"] * float(c.get("tension_min", 1e-3))
    if c.get("floor") is not None:
        c["floor"] = float(c["floor"]) + m["floor_m"]
    if c.get("robot_separation_min") is not None:
        c["robot_separation_min"] = float(c["robot_separation_min"]) + m["separation_m"]
    cl = c.setdefault("clearance", {})
    cl["robot"] = float(cl.get("robot", 0.0)) + m["clearance_m"]
    cl["cable"] = float(cl.get("cable", 0.0)) + m["clearance_m"]
    return d


def basis_of(problem) -> BSplineBasis:
    """The planner's B-spline basis for this problem (degree and segments as it resolves them)."""
    return BSplineBasis(*resolve_segments(problem))


def profiles(basis: BSplineBasis, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Control points (size, 1) of the progress ``sigma`` (0 -> 1) and of the detour bump
    ``beta`` (0 -> 1 at tau = 1/2 -> 0): minimum-snap splines with rest at both ends."""
    sigma = basis.min_snap(np.zeros(1), np.ones(1), order)
    beta = basis.min_snap(np.zeros(1), np.zeros(1), order, through=[(0.5, np.ones(1))])
    return sigma, beta


def robot_path(start: dict, goal: dict, detour, basis, order, tau, nu: int = 0) -> dict:
    """{robot: (N, 3)} the witness robot path (or its ``nu``-th tau-derivative) at ``tau``."""
    sigma, beta = profiles(basis, order)
    s = basis.evaluate(sigma, tau, nu)[:, 0]
    b = basis.evaluate(beta, tau, nu)[:, 0]
    H = np.zeros(3) if detour is None else np.asarray(detour, float)
    base = 1.0 if nu == 0 else 0.0
    return {k: base * np.asarray(start[k])[None] + s[:, None] * (np.asarray(goal[k]) -
            np.asarray(start[k]))[None] + b[:, None] * H[None] for k in start}


def statics_along(problem, path: dict) -> np.ndarray:
    """(N, n, 3) rest shapes with the robots held at ``path`` ({robot: (N, 3)}).

    Raises EquilibriumError where the statics have no (stable) solution.
    """
    N = len(next(iter(path.values())))
    return np.array([equilibrium_from_robots(problem.system, {k: v[i] for k, v in path.items()},
                                             tension_min=None) for i in range(N)])


def fit_outputs(problem, basis, tau, P) -> dict:
    """{output point: (size, 3)} control points: the outputs of the shapes ``P`` (N, n, 3)
    at ``tau`` fitted with rest at both ends at the problem's own rest start and goal."""
    K = problem.flatmap.order
    Ps, Pg = rest_positions(problem, problem.start), rest_positions(problem, problem.goal)
    return {q: basis.rest_fit(tau, P[:, q - 1], Ps[q - 1], Pg[q - 1], K)
            for q in problem.outputs}


def make_plan(problem, basis, coeffs, duration) -> Plan:
    """The :class:`Plan` of the witness splines (constant yaws as in the problem)."""
    return Plan(problem, basis, coeffs, duration,
                info={"samples": problem.solver["samples"], "witness": True})


def check_plan(plan, samples: int | None = None) -> dict:
    """The dense check (``Plan.check()``, or ``dense_check`` on ``samples`` instants)."""
    return plan.check() if samples is None else dense_check(plan, samples=samples)


def check_instants(plan, tau) -> dict:
    """{family: largest violation} of the plan sampled at normalized instants ``tau`` (N,)
    (e.g. the planner's collocation instants ``(i + 1/2) / samples``), plus ``finite``."""
    from ..planner.constraints import FAMILIES
    S = plan.sample(np.asarray(tau, float) * plan.duration)
    out = {k: 0.0 for k in FAMILY_KEYS}
    for cls in FAMILIES:
        c = cls(plan.problem)
        if c.active:
            out[c.family] = float(c.worst(S)[0])
    out["finite"] = bool(np.all(np.isfinite(S["p"])) and np.all(np.isfinite(S["tension"])))
    return out


def clean(check: dict) -> bool:
    """True when a dense check reports no violation and finite values."""
    return check["finite"] and all(check[k] == 0.0 for k in FAMILY_KEYS)


def hover_thrusts(system, P) -> np.ndarray:
    """(..., robots) collective thrust holding the shapes ``P`` (..., n, 3) at rest, N:
    each robot's thrust balances gravity and the springs at its point."""
    F = system.point_forces(P, np.zeros_like(P))
    return np.stack([np.linalg.norm(F[..., r.point - 1, :], axis=-1) for r in system.robots],
                    axis=-1)


def margins(plan, samples: int = 4000) -> dict:
    """The witness's smallest margin to each limit on ``samples`` instants (units of the
    limit: N, rad, m, rad/s; positive = inside the limit; None where the limit is absent)."""
    prob = plan.problem
    S = plan.sample(np.linspace(0.0, plan.duration, samples))
    robots = prob.system.robots
    out = {"thrust_max_N": min(r.thrust_max - float(S["robots"][r.name]["thrust"].max())
                               for r in robots),
           "thrust_min_N": min(float(S["robots"][r.name]["thrust"].min()) - r.thrust_min
                               for r in robots),
           "tilt_rad": min(r.tilt_max - float(S["robots"][r.name]["tilt"].max())
                           for r in robots),
           "tension_N": float(S["tension"].min()) - prob.tension_min,
           "max_thrust_N": max(float(S["robots"][r.name]["thrust"].max()) for r in robots),
           "max_tilt_deg": max(math.degrees(float(S["robots"][r.name]["tilt"].max()))
                               for r in robots),
           "min_tension_N": float(S["tension"].min())}
    br = [r for r in robots if r.body_rate_max is not None]
    out["body_rate_rad_s"] = (min(r.body_rate_max - float(np.linalg.norm(
        S["robots"][r.name]["omega"], axis=1).max()) for r in br) if br else None)
    out["floor_m"] = (None if prob.floor is None else
                      float(S["p"][:, :, 2].min()) - prob.floor)
    if len(robots) > 1 and prob.robot_separation_min is not None:
        out["separation_m"] = min(float(np.linalg.norm(S["p"][:, a.point - 1] -
                                                       S["p"][:, b.point - 1], axis=1).min())
                                  for i, a in enumerate(robots) for b in robots[i + 1:]) \
            - prob.robot_separation_min
    else:
        out["separation_m"] = None
    if prob.obstacles:
        rob = set(prob.system.robot_points)
        cl = np.array([prob.clearance_robot if q in rob else prob.clearance_cable
                       for q in range(1, prob.system.n + 1)])
        seg = segment_samples(S["p"], fractions=np.linspace(0.1, 0.9, 9))
        out["collision_m"] = min(min(float((signed_distance(ob, S["p"]) - cl).min()),
                                     float(signed_distance(ob, seg).min())
                                     - prob.clearance_cable) for ob in prob.obstacles)
    else:
        out["collision_m"] = None
    return out


def search_duration(passes, T_start: float, T_max: float, T_min: float = 0.5,
                    rel: float = 0.04):
    """Shortest duration (to ``rel``) at which ``passes(T)`` holds, searching from
    ``T_start``: halving/growing by 1.5x to bracket the edge, then bisection.

    Returns ``(T_pass, trials)`` with ``T_pass`` None when even ``T_max`` fails; ``trials`` is
    the list of (T, passed).
    """
    trials = []

    def ok(T):
        res = bool(passes(T))
        trials.append((float(T), res))
        return res

    T = min(max(T_start, T_min), T_max)
    if ok(T):
        hi = T
        while T > T_min:
            T = max(T / 1.5, T_min)
            if not ok(T):
                break
            hi = T
        else:
            return hi, trials
        lo = T
    else:
        lo = T
        while True:
            if lo >= T_max:
                return None, trials
            T = min(lo * 1.5, T_max)
            if ok(T):
                hi = T
                break
            lo = T
    while hi - lo > rel * hi:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi, trials
