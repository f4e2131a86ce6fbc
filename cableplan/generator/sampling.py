"""Random draws of a planning problem's physics and task (before obstacles and duration).

Every draw comes from the ``numpy.random.Generator`` passed in, in a fixed order, so a seed
gives the same problem on every run.  The numbers are Crazyflie-class (DESIGN: 0.027-0.034 kg,
0.55-0.65 N collective thrust) and cables of lumped masses of a few grams; the problem data are
rounded before they are validated, so the certificate is about exactly the numbers written.

A :class:`Draft` holds the problem dict (SPEC section 1, without obstacles; ``task.duration``
is a placeholder the witness replaces) and the robots' start and goal positions.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Draft", "Reject", "draw_draft", "CLASSES", "CF_INERTIA"]

#: base classes of the families
CLASSES = ("a", "b", "c")
#: Crazyflie 2.1 inertia at 0.032 kg (kg m^2, diagonal); scaled with the drawn mass
CF_INERTIA = (1.66e-5, 1.66e-5, 2.93e-5)


class Reject(Exception):
    """A draw that does not make a valid, plausible problem; the caller draws again."""


@dataclass
class Draft:
    """A drawn problem before obstacles and duration.

    Attributes
    ----------
    data : the problem dict (SPEC section 1), ``task.duration`` a placeholder.
    start, goal : {robot name: (3,) position in m}.
    move : short description of the move (e.g. ``"sideways 0.42 m"``).
    tags : labels of what was drawn (``"table1-like"``, ``"formation change"``, ...).
    """

    data: dict
    start: dict
    goal: dict
    move: str
    tags: list = field(default_factory=list)


def _r(x, nd=4):
    """Round to ``nd`` decimals, as plain float (YAML-writable)."""
    return float(round(float(x), nd))


def _vec(v, nd=4):
    return [_r(x, nd) for x in v]


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _crazyflie(rng, name: str, point: int) -> dict:
    """A Crazyflie-class robot: mass 0.027-0.034 kg, thrust_max 0.55-0.65 N."""
    mass = rng.uniform(0.027, 0.034)
    scale = mass / 0.032
    r = {"name": name, "point": int(point), "mass": _r(mass, 4),
         "inertia": [float(f"{c * scale:.3e}") for c in CF_INERTIA],
         "thrust_max": _r(rng.uniform(0.55, 0.65), 3),
         "thrust_min": _r(rng.choice([0.0, 0.03, 0.05]), 3),
         "tilt_max_deg": _r(rng.uniform(30.0, 45.0), 1)}
    if rng.random() < 0.5:
        r["body_rate_max"] = _r(rng.uniform(8.0, 15.0), 1)
    return r


def _cable(rng, n: int, table1: bool, mass=(1.0e-3, 3.0e-3)) -> dict:
    """A cable of ``n`` points: Table I-like (1.2 g points, 0.18-0.2 m, 5-16 N/m) or generic
    (``mass`` range of a point in kg)."""
    if table1:
        return {"points": n, "mass": 1.2e-3,
                "rest_length": _vec(rng.uniform(0.18, 0.20, n - 1)),
                "stiffness": _vec(rng.uniform(5.0, 16.0, n - 1), 3),
                "damping": 0.002}
    rest = rng.uniform(0.10, 0.25)
    return {"points": n, "mass": _r(rng.uniform(*mass), 5),
            "rest_length": _vec(rest * rng.uniform(0.9, 1.1, n - 1)),
            "stiffness": _vec(rng.uniform(5.0, 25.0) * rng.uniform(0.8, 1.2, n - 1), 3),
            "damping": _r(rng.uniform(1.0e-3, 4.0e-3), 4)}


def _horizontal(rng):
    a = rng.uniform(-np.pi, np.pi)
    return np.array([np.cos(a), np.sin(a), 0.0])


def _lateral(u):
    """Horizontal unit vector perpendicular to the horizontal part of ``u``."""
    h = np.array([u[0], u[1], 0.0])
    if np.linalg.norm(h) < 1e-9:
        return np.array([0.0, 1.0, 0.0])
    h = _unit(h)
    return np.array([-h[1], h[0], 0.0])


def _cum(rest, a, b):
    """Rest length of the cable from point a to point b (1-based, a < b)."""
    return float(np.sum(np.asarray(rest, float)[a - 1:b - 1]))


def _common(rng, robots) -> dict:
    names = [r["name"] for r in robots]
    return {"tension_min": 1.0e-3, "floor": 0.0,
            "clearance": {"robot": _r(rng.uniform(0.05, 0.10), 3),
                          "cable": _r(rng.uniform(0.01, 0.03), 3)}}, names


def _translate_move(rng, start: dict, far: bool):
    """Every robot by the same vector: horizontal 0.5-2 m (``far``: 0.8-2 m) in a random
    direction, dz +-0.3 m."""
    d = _horizontal(rng) * rng.uniform(0.8 if far else 0.5, 2.0)
    d[2] = rng.uniform(-0.3, 0.3)
    return {k: v + d for k, v in start.items()}, d


def _draw_a(rng, far):
    n = int(rng.integers(3, 9))
    # the last robot carries most of the cable: at most ~10 g of it in all
    cab = _cable(rng, n, table1=False, mass=(0.8e-3, min(2.5e-3, 1e-2 / n)))
    # a second robot (order <= 14 needs one for n >= 6) at least 0.35 m of cable from the tip
    inner = [j for j in range(max(2, n // 2), n) if _cum(cab["rest_length"], j, n) >= 0.35]
    if (n <= 5 and rng.random() < 0.4) or not inner:
        if n > 5:
            raise Reject("no place for a second robot")
        points = [n]
    else:
        points = [inner[int(rng.integers(len(inner)))], n]
    l0 = _r(np.mean(cab["rest_length"]) * rng.uniform(0.8, 1.2))
    anchor = np.array([_r(rng.uniform(-0.2, 0.2)), _r(rng.uniform(-0.2, 0.2)),
                       _r(rng.uniform(0.05, 0.5))])
    cab["anchor"] = {"position": anchor.tolist(), "rest_length": l0,
                     "stiffness": _r(rng.uniform(5.0, 20.0), 3)}
    robots = [_crazyflie(rng, f"cf{i + 1}", p) for i, p in enumerate(points)]
    total = l0 + float(np.sum(cab["rest_length"]))
    u = _horizontal(rng)
    frac = rng.uniform(0.65, 0.88)
    elev = np.radians(rng.uniform(30.0, 65.0))
    tip = anchor + frac * total * (np.cos(elev) * u + np.array([0, 0, np.sin(elev)]))
    start = {}
    for r in robots:
        along = (l0 + _cum(cab["rest_length"], 1, r["point"])) / total
        lift = 0.0 if r["point"] == n else rng.uniform(0.0, 0.15)
        start[r["name"]] = anchor + along * (tip - anchor) + np.array([0, 0, lift])
    # moves that change the chain's shape: sideways, up/down, toward the anchor (1-2 kinds)
    kinds = list(rng.choice(["sideways", "vertical", "toward"], size=int(rng.integers(1, 3)),
                            replace=False))
    if far and "sideways" not in kinds:  # room for an obstacle mid-route
        kinds.insert(0, "sideways")
    goal = {k: v.copy() for k, v in start.items()}
    parts = []
    for kind in kinds:
        if kind == "sideways":
            d = _lateral(u) * rng.choice([-1, 1]) * rng.uniform(*((0.4, 0.8) if far else
                                                                  (0.2, 0.6)))
            goal = {k: v + d for k, v in goal.items()}
            parts.append(f"sideways {np.linalg.norm(d):.2f} m")
        elif kind == "vertical":
            dz = rng.choice([-1, 1]) * rng.uniform(0.1, 0.35)
            goal = {k: v + np.array([0, 0, dz]) for k, v in goal.items()}
            parts.append(f"{'up' if dz > 0 else 'down'} {abs(dz):.2f} m")
        else:
            f = rng.uniform(0.05, 0.2)
            goal = {k: anchor + (1 - f) * (v - anchor) for k, v in goal.items()}
            parts.append(f"toward the anchor {100 * f:.0f} %")
    # keep the chain between taut and slack: each robot at most 0.9 of the cable's rest
    # length to it from the anchor (pulled in radially if the move took it further)
    pulled = 0.0
    for r in robots:
        length = l0 + _cum(cab["rest_length"], 1, r["point"])
        reach = np.linalg.norm(goal[r["name"]] - anchor) / length
        if reach > 0.9:
            goal[r["name"]] = anchor + (0.85 / reach) * (goal[r["name"]] - anchor)
            pulled = max(pulled, 1 - 0.85 / reach)
    if pulled:
        parts.append(f"pulled in up to {100 * pulled:.0f} % to keep the chain from "
                     "over-stretching")
    if np.linalg.norm(goal[robots[-1]["name"]] - anchor) / total < 0.5:
        raise Reject("a slack chain at the goal")
    return cab, robots, start, goal, ", ".join(parts), [f"{len(points)} robot(s)"]


def _draw_b(rng, far):
    n = int(rng.integers(3, 8))
    if n <= 5 and rng.random() < 0.35:
        inner = []  # one robot at the held end
    else:
        inner = [int(rng.integers(2, n))] if n >= 3 else []
    mirror = bool(rng.random() < 0.5)  # free end at point n instead of point 1
    pts = sorted(set(inner + [n]))
    if mirror:
        pts = sorted(n + 1 - p for p in pts)
    cab = _cable(rng, n, table1=False)
    robots = [_crazyflie(rng, f"cf{i + 1}", p) for i, p in enumerate(pts)]
    rest = cab["rest_length"]
    u = _horizontal(rng)
    # free end hanging below the lowest-index (or highest with mirror) robot
    hang = _cum(rest, 1, pts[0]) if not mirror else _cum(rest, pts[-1], n)
    z0 = max(rng.uniform(0.9, 1.5), hang + 0.3)
    start = {}
    if len(pts) == 1:
        start[robots[0]["name"]] = np.array([_r(rng.uniform(-0.5, 0.5)),
                                             _r(rng.uniform(-0.5, 0.5)), z0])
    else:
        span = _cum(rest, pts[0], pts[1])
        chord = rng.uniform(0.45, 0.85) * span
        c0 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), z0])
        dz = rng.uniform(-0.1, 0.1)
        start[robots[0]["name"]] = c0 - 0.5 * chord * u + np.array([0, 0, -dz])
        start[robots[1]["name"]] = c0 + 0.5 * chord * u + np.array([0, 0, dz])
    goal, d = _translate_move(rng, start, far)
    move = f"translate {np.linalg.norm(d[:2]):.2f} m, dz {d[2]:+.2f} m"
    tags = [f"{len(pts)} robot(s)", "free end " + ("n" if mirror else "1")]
    if len(pts) == 2 and rng.random() < 0.3:  # a formation change on the way
        f = rng.uniform(-0.12, 0.12)
        a, b = (robots[0]["name"], robots[1]["name"])
        mid = 0.5 * (goal[a] + goal[b])
        goal = {a: mid + (1 + f) * (goal[a] - mid), b: mid + (1 + f) * (goal[b] - mid)}
        move += f", spacing {100 * f:+.0f} %"
        tags.append("formation change")
    return cab, robots, start, goal, move, tags


def _draw_c(rng, far, wide=False):
    if wide:  # the suite's wider range: n 4..12, two to four robots
        n = int(rng.integers(4, 13))
        table1 = bool(rng.random() < 0.35)
        k = int(rng.integers(2, min(4, n - 2) + 1))
        inner = sorted(int(q) for q in rng.choice(np.arange(2, n), size=k - 2, replace=False))
        pts = [1] + inner + [n]
        three = k > 2
    else:
        n = int(rng.integers(4, 11))
        table1 = bool(rng.random() < 0.35)
        three = bool(rng.random() < 0.4)
        pts = [1, n] if not three else [1, int(rng.integers(2, n)), n]
    cab = _cable(rng, n, table1=table1)
    robots = [_crazyflie(rng, f"cf{i + 1}", p) for i, p in enumerate(pts)]
    rest = cab["rest_length"]
    total = float(np.sum(rest))
    u = _horizontal(rng)
    frac = rng.uniform(0.35, 0.8)
    chord = frac * total
    sag = 0.5 * np.sqrt(max(total ** 2 - chord ** 2, 0.0)) / (2.0 if three else 1.0)
    z0 = max(rng.uniform(0.9, 1.5), sag + 0.35)
    c0 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), z0])
    start = {}
    for r in robots:
        along = _cum(rest, 1, r["point"]) / total if r["point"] > 1 else 0.0
        lift = rng.uniform(-0.05, 0.08) if r["point"] not in (1, n) else rng.uniform(-0.05, 0.05)
        start[r["name"]] = c0 + (along - 0.5) * chord * u + np.array([0, 0, lift])
    goal, d = _translate_move(rng, start, far)
    move = f"translate {np.linalg.norm(d[:2]):.2f} m, dz {d[2]:+.2f} m"
    tags = [f"{len(pts)} robots"] + (["table1-like"] if table1 else [])
    if rng.random() < 0.3:  # a formation change: spacing or a turn about the vertical
        mid = np.mean([goal[r["name"]] for r in robots], axis=0)
        if rng.random() < 0.5:
            f = rng.uniform(-0.12, 0.12)
            goal = {k: mid + (1 + f) * (v - mid) for k, v in goal.items()}
            move += f", spacing {100 * f:+.0f} %"
        else:
            a = np.radians(rng.uniform(-40.0, 40.0))
            Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            goal = {k: mid + Rz @ (v - mid) for k, v in goal.items()}
            move += f", turn {np.degrees(a):+.0f} deg"
        tags.append("formation change")
    return cab, robots, start, goal, move, tags


_DRAW = {"a": _draw_a, "b": _draw_b, "c": _draw_c}


def draw_draft(rng, cls: str, far: bool = False, wide: bool = False) -> Draft:
    """Draw the physics and the rest-to-rest task of a class ``a``, ``b`` or ``c`` problem
    (``far``: longer moves, room for obstacles mid-route; ``wide``: class c with n up to 12
    and up to four robots, the suite's range).

    Raises :class:`Reject` for a draw outside the plausible range (checked later with the
    statics: here only the geometry of the draw itself).
    """
    cab, robots, start, goal, move, tags = (_draw_c(rng, far, wide=True) if wide and cls == "c"
                                            else _DRAW[cls](rng, far))
    start = {k: np.array(_vec(v)) for k, v in start.items()}
    goal = {k: np.array(_vec(v)) for k, v in goal.items()}
    for pos in list(start.values()) + list(goal.values()):
        if pos[2] < 0.3:
            raise Reject("a robot below 0.3 m")
    cons, names = _common(rng, robots)
    dmin = min((min(np.linalg.norm(P[a] - P[b]) for P in (start, goal))
                for i, a in enumerate(names) for b in names[i + 1:]), default=None)
    if dmin is not None:
        if dmin < 0.2:
            raise Reject("robots closer than 0.2 m")
        cons["robot_separation_min"] = _r(min(0.3, rng.uniform(0.5, 0.8) * dmin), 3)
    yaw = {nm: _r(rng.uniform(-np.pi, np.pi), 3) if rng.random() < 0.3 else 0.0
           for nm in names}
    data = {"name": "", "cable": cab, "robots": robots,
            "task": {"duration": 10.0,
                     "start": {"robots": {k: v.tolist() for k, v in start.items()}},
                     "goal": {"robots": {k: v.tolist() for k, v in goal.items()}},
                     "yaw": yaw},
            "constraints": cons}
    return Draft(data=data, start=start, goal=goal, move=move, tags=tags)
