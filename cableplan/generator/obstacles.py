"""Obstacles placed on the straight path, and the detour a witness takes around them.

An obstacle is put where the straight robot path would take a robot or a low cable point
mid-route (path fraction 0.25-0.75): a sphere at the height of the lowest point, a thin
vertical cylinder or a low box whose top is 2-6 cm above a low point, or a sphere, a pole or
a box on a robot's path.  It must leave the start and goal rest shapes clear (with the
clearances and a margin) and it must collide with the straight path (recorded as the
penetration).  The detour is a common offset ``H`` of every robot, lifting or side-stepping
(:func:`find_detour`), with the cable's shape from the statics along the way.

The shapes here only *propose* placements and detours; the certificate rests on the dense
check of the fitted witness.
"""
from __future__ import annotations

import numpy as np

from ..errors import EquilibriumError
from ..planner.constraints import signed_distance
from ..planner.constraints.base import segment_samples
from ..problem import Obstacle
from .sampling import Reject, _lateral, _r, _vec
from .statics import continuation_statics
from .witness import robot_path

__all__ = ["KINDS", "clearance_margin", "floor_margin", "shapes_along", "place_obstacles",
           "find_detour", "straight_penetration"]

#: obstacle kinds: on a low cable point's path, or on a robot's path
KINDS = ("sphere_low", "cylinder_under", "box_under", "sphere_robot", "pole_robot",
         "box_robot")
#: fractions along each segment checked here (finer than the dense check's three)
_FRACTIONS = np.linspace(0.1, 0.9, 9)


def _obstacle(d: dict) -> Obstacle:
    if d["type"] == "sphere":
        return Obstacle("sphere", center=tuple(d["center"]), radius=d["radius"])
    if d["type"] == "cylinder":
        return Obstacle("cylinder", center=tuple(d["center"]), radius=d["radius"],
                        z=tuple(d["z"]))
    return Obstacle("box", lo=tuple(d["min"]), hi=tuple(d["max"]))


def clearance_margin(problem, obstacles, P) -> float:
    """Smallest signed distance minus clearance (m) of shapes ``P`` (N, n, 3) to ``obstacles``
    (dicts or :class:`Obstacle`): robots, cable points and points along every segment."""
    if not obstacles:
        return np.inf
    rob = set(problem.system.robot_points)
    cl = np.array([problem.clearance_robot if q in rob else problem.clearance_cable
                   for q in range(1, problem.system.n + 1)])
    seg = segment_samples(P, fractions=_FRACTIONS)
    out = np.inf
    for ob in obstacles:
        ob = _obstacle(ob) if isinstance(ob, dict) else ob
        out = min(out, float((signed_distance(ob, P) - cl).min()),
                  float(signed_distance(ob, seg).min()) - problem.clearance_cable)
    return out


def floor_margin(problem, P) -> float:
    """Height (m) of the lowest point of ``P`` above the floor (inf without a floor)."""
    return np.inf if problem.floor is None else float(P[..., 2].min()) - problem.floor


def shapes_along(problem, path: dict, rest_start) -> np.ndarray:
    """(N, n, 3) rest shapes along a robot path ({robot: (N, 3)}), by continuation from the
    rest shape ``rest_start`` (n, 3) (:func:`~cableplan.generator.statics.continuation_statics`)."""
    return continuation_statics(problem.system, path, rest_start)


def straight_penetration(problem, obstacles, start, goal, basis, order, tau, rest_start):
    """Largest penetration (m, clearances included; <= 0: none) of the straight path."""
    P = shapes_along(problem, robot_path(start, goal, None, basis, order, tau), rest_start)
    return -clearance_margin(problem, obstacles, P)


def _place_one(rng, kind, problem, P_mid, R_mid, moved, floor):
    """One obstacle dict on the straight path; P_mid the shape there, R_mid robot positions,
    ``moved`` the points (1-based) that move at least 0.25 m from start to goal."""
    rob = set(problem.system.robot_points)
    free = [q for q in range(1, problem.system.n + 1) if q not in rob and q in moved]
    movers = [r.name for r in problem.system.robots if r.point in moved]
    low_kind = kind.endswith("_low") or kind.endswith("_under")
    if not (free if low_kind else movers):
        kind = KINDS[3 + KINDS.index(kind) % 3] if low_kind else KINDS[KINDS.index(kind) - 3]
        low_kind = not low_kind
        if not (free if low_kind else movers):
            raise Reject("no point moves far enough to put an obstacle on its path")
    if low_kind:
        low = sorted(free, key=lambda q: P_mid[q - 1, 2])[:3]
        q = low[int(rng.integers(len(low)))]
        p = P_mid[q - 1]
        desc = f"{kind} at point {q}"
        if kind == "sphere_low":
            r = rng.uniform(0.05, 0.12)
            return {"type": "sphere", "center": _vec(p), "radius": _r(r, 3)}, desc
        top = p[2] + rng.uniform(0.02, 0.06)
        if kind == "cylinder_under":
            off = rng.uniform(-0.01, 0.01, 2)
            return {"type": "cylinder", "center": _vec(p[:2] + off),
                    "radius": _r(rng.uniform(0.015, 0.04), 3), "z": [floor, _r(top)]}, desc
        half = rng.uniform(0.03, 0.15, 2)
        return {"type": "box", "min": _vec([p[0] - half[0], p[1] - half[1], floor]),
                "max": _vec([p[0] + half[0], p[1] + half[1], top])}, desc
    nm = movers[int(rng.integers(len(movers)))]
    p = R_mid[nm]
    desc = f"{kind} at robot {nm}"
    if kind == "sphere_robot":
        return {"type": "sphere", "center": _vec(p), "radius": _r(rng.uniform(0.04, 0.10), 3)}, \
            desc
    if kind == "pole_robot":
        return {"type": "cylinder", "center": _vec(p[:2]),
                "radius": _r(rng.uniform(0.03, 0.07), 3),
                "z": [floor, _r(p[2] + rng.uniform(0.5, 1.2))]}, desc
    half = rng.uniform(0.04, 0.12, 3)
    return {"type": "box", "min": _vec(p - half), "max": _vec(p + half)}, desc


def place_obstacles(rng, problem, start, goal, rest_start, rest_goal, count: int,
                    need: float):
    """``count`` obstacles on the straight path, each clear of the start and goal rest shapes
    by ``need`` m beyond the clearances.  Returns (obstacle dicts, descriptions).

    Raises :class:`Reject` when no placement is found in a few draws.
    """
    floor = 0.0 if problem.floor is None else float(problem.floor)
    moved = {q for q in range(1, problem.system.n + 1)
             if np.linalg.norm(rest_goal[q - 1] - rest_start[q - 1]) >= 0.25}
    windows = {1: [(0.3, 0.7)], 2: [(0.25, 0.45), (0.55, 0.75)],
               3: [(0.2, 0.35), (0.42, 0.58), (0.65, 0.8)]}[count]
    out, desc = [], []
    ends = np.stack([rest_start, rest_goal])
    for lo, hi in windows:
        for _ in range(6):
            s = rng.uniform(lo, hi)
            R_mid = {k: start[k] + s * (goal[k] - start[k]) for k in start}
            try:
                w = np.linspace(0.0, 1.0, 8)[:, None]
                P_mid = shapes_along(problem, {k: start[k] + w * (v - start[k]) for k, v in
                                               R_mid.items()}, rest_start)[-1]
            except EquilibriumError:
                raise Reject("no rest shape on the straight path") from None
            kind = KINDS[int(rng.integers(len(KINDS)))]
            ob, what = _place_one(rng, kind, problem, P_mid, R_mid, moved, floor)
            if clearance_margin(problem, [ob], ends) >= need:
                out.append(ob)
                desc.append(f"{what}, path fraction {s:.2f}")
                break
        else:
            raise Reject("no obstacle placement clear of the start and goal")
    return out, desc


def _directions(rng, start, goal):
    move = np.mean([goal[k] - start[k] for k in start], axis=0)
    lat = _lateral(move)
    up = np.array([0.0, 0.0, 1.0])
    dirs = {"lift": up, "side+": lat, "side-": -lat,
            "lift+side+": (up + lat) / np.sqrt(2), "lift+side-": (up - lat) / np.sqrt(2)}
    names = list(dirs)
    if rng.random() < 0.5:  # lifting first, or side-stepping first: a mix of detours
        order = ["lift"] + [names[i] for i in 1 + rng.permutation(4)]
    else:
        order = [names[i] for i in 1 + rng.permutation(4)] + ["lift"]
    return [(k, dirs[k]) for k in order]


def find_detour(rng, problem, obstacles, start, goal, basis, order, tau, rest_start,
                need: float, floor_need: float, max_lift: float = 1.0):
    """The common robot offset ``H`` (3,) of the witness path that keeps every robot, cable
    point and segment ``need`` m clear of the obstacles (beyond the clearances) and
    ``floor_need`` m above the floor on the statics along the way, or None.

    Directions (lift, side-steps, lift plus side-step) are tried in a drawn order; the first
    that clears with at most 0.5 m is taken, else the smallest over all directions.  Returns
    ``(H, name, clearance)``.
    """
    mags = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.65, 0.8, 1.0)
    mags = tuple(m for m in mags if m <= max_lift)

    def clear(H):
        try:
            P = shapes_along(problem, robot_path(start, goal, H, basis, order, tau), rest_start)
        except EquilibriumError:
            return -np.inf
        if floor_margin(problem, P) < floor_need:
            return -np.inf
        return clearance_margin(problem, obstacles, P)

    best = None
    for name, d in _directions(rng, start, goal):
        prev = 0.0
        for m in mags:
            c = clear(m * d)
            if c >= need:
                # refine between the last failing and this magnitude (two bisections)
                lo, hi, ch = prev, m, c
                for _ in range(2):
                    mid = 0.5 * (lo + hi)
                    cm = clear(mid * d)
                    if cm >= need:
                        hi, ch = mid, cm
                    else:
                        lo = mid
                cand = (hi, name, hi * d, ch)
                if best is None or cand[0] < best[0]:
                    best = cand
                break
            prev = m
        if best is not None and best[0] <= 0.5:
            break
    if best is None:
        return None
    return np.round(best[2], 4), best[1], best[3]
