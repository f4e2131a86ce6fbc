"""Problem files (docs/problem-format.md): loading, validation with key paths, and the Problem
object.

Every error names the key path (``robots[1].point``) and what was expected, before any solve.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .errors import EquilibriumError, NotFlatError, ProblemError
from .model import Anchor, CableSystem, Robot

__all__ = ["Problem", "load_problem", "parse_problem", "parse_cable", "Obstacle",
           "PATH_TYPES"]

#: snap weight when the objective names only a positive time weight (minimum time)
SNAP_REGULARIZER = 1.0e-3
#: default weight of the robots' mean squared jerk per (1 m/s^3)^2 (objective.jerk; 0 with
#: a time weight or a path, whose terms say how the robots move): small beside a unit snap
#: term at a smooth plan, it keeps the optimizer off plans whose robots swing between the
#: collocation instants (see docs/problem-format.md)
JERK_WEIGHT = 1.0e-3
PATH_TYPES = ("circle", "polynomial", "gaussian", "figure8")


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads YAML 1.2 floats such as ``2e-3`` and ``1e3`` as numbers."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                  |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                  |\.[0-9_]+(?:[eE][-+][0-9]+)?
                  |[-+]?\.(?:inf|Inf|INF)
                  |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def _read_yaml(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ProblemError("", f"a readable problem file; no file {str(path)!r}")
    try:
        data = yaml.load(path.read_text(), Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ProblemError("", f"valid YAML in {path}{where} ({getattr(exc, 'problem', exc)})")
    if not isinstance(data, dict):
        raise ProblemError("", f"a YAML mapping at the top of {path}")
    return data


# -- small typed readers -------------------------------------------------------------------
def _keys(d, key, allowed, required=()):
    if not isinstance(d, dict):
        raise ProblemError(key, "a mapping", d)
    for k in d:
        if k not in allowed:
            raise ProblemError(f"{key}.{k}" if key else str(k),
                               f"no such key; allowed: {', '.join(allowed)}")
    for k in required:
        if k not in d:
            raise ProblemError(f"{key}.{k}" if key else k, "a value (required key missing)")


def _num(v, key, lo=None, hi=None, lo_open=False, allow_int=True):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        if isinstance(v, str):
            try:
                v = float(v)
            except ValueError:
                raise ProblemError(key, "a number", v) from None
        else:
            raise ProblemError(key, "a number", v)
    v = float(v)
    if not math.isfinite(v):
        raise ProblemError(key, "a finite number", v)
    if lo is not None and (v < lo or (lo_open and v <= lo)):
        raise ProblemError(key, f"a number {'>' if lo_open else '>='} {lo:g}", v)
    if hi is not None and v > hi:
        raise ProblemError(key, f"a number <= {hi:g}", v)
    return v


def _int(v, key, lo=None, hi=None):
    if isinstance(v, bool) or not isinstance(v, int):
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        else:
            raise ProblemError(key, "an integer", v)
    if lo is not None and v < lo:
        raise ProblemError(key, f"an integer >= {lo}", v)
    if hi is not None and v > hi:
        raise ProblemError(key, f"an integer <= {hi}", v)
    return v


def _vec(v, key, size=3):
    if not isinstance(v, (list, tuple)) or len(v) != size:
        raise ProblemError(key, f"a list of {size} numbers", v)
    return np.array([_num(x, f"{key}[{i}]") for i, x in enumerate(v)])


def _per(v, key, size, positive=True, what="segment"):
    """A number or a list of ``size`` numbers (> 0 when ``positive``, else >= 0)."""
    if isinstance(v, (list, tuple)):
        if len(v) != size:
            raise ProblemError(key, f"a number or a list of {size} numbers (one per {what})",
                               f"a list of {len(v)}")
        return np.array([_num(x, f"{key}[{i}]", lo=0.0, lo_open=positive)
                         for i, x in enumerate(v)])
    return np.full(size, _num(v, key, lo=0.0, lo_open=positive))


# -- data classes ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Obstacle:
    """sphere (center (3,), radius), cylinder (center (2,), radius, z (2,)), box (min, max)."""

    type: str
    center: tuple = ()
    radius: float = 0.0
    z: tuple = (-np.inf, np.inf)
    lo: tuple = ()
    hi: tuple = ()

    def to_dict(self):
        if self.type == "sphere":
            return {"type": "sphere", "center": list(self.center), "radius": self.radius}
        if self.type == "cylinder":
            return {"type": "cylinder", "center": list(self.center), "radius": self.radius,
                    "z": list(self.z)}
        return {"type": "box", "min": list(self.lo), "max": list(self.hi)}


@dataclass
class Problem:
    """A validated planning problem.  ``raw`` is the data as read (for problem.yaml)."""

    name: str
    system: CableSystem
    outputs: tuple | None
    duration: float | None
    duration_bounds: tuple | None
    start: dict | None
    goal: dict | None
    yaw: dict
    waypoints: list
    path: dict | None
    tension_min: float
    floor: float | None
    robot_separation_min: float | None
    clearance_robot: float
    clearance_cable: float
    obstacles: list
    objective: dict
    solver: dict
    raw: dict = field(repr=False, default_factory=dict)
    source: str | None = None
    flatmap: object = field(repr=False, default=None)

    @property
    def free_duration(self) -> bool:
        return self.duration is None


def load_problem(path) -> Problem:
    """Read and validate a problem file; raises ProblemError (with the key path)."""
    data = _read_yaml(path)
    return parse_problem(data, source=str(path))


def parse_cable(c, key="cable", gravity=9.81, robots=(), require_all=True):
    """Read a ``cable:`` block into the pieces of a CableSystem."""
    _keys(c, key, ("points", "mass", "rest_length", "stiffness", "damping", "anchor"),
          ("points", "mass", "rest_length", "stiffness") if require_all else ("points", "mass"))
    n = _int(c["points"], f"{key}.points", lo=2)
    masses = _per(c["mass"], f"{key}.mass", n, what="point")
    rest = (_per(c["rest_length"], f"{key}.rest_length", n - 1)
            if "rest_length" in c else None)
    stiff = _per(c["stiffness"], f"{key}.stiffness", n - 1) if "stiffness" in c else None
    damp = _per(c.get("damping", 0.0), f"{key}.damping", n, positive=False, what="point")
    anchor = None
    if c.get("anchor") is not None:
        a = c["anchor"]
        _keys(a, f"{key}.anchor", ("position", "rest_length", "stiffness"),
              ("rest_length", "stiffness"))
        anchor = Anchor(tuple(_vec(a.get("position", [0, 0, 0]), f"{key}.anchor.position")),
                        _num(a["rest_length"], f"{key}.anchor.rest_length", lo=0, lo_open=True),
                        _num(a["stiffness"], f"{key}.anchor.stiffness", lo=0, lo_open=True))
    return dict(n=n, masses=masses, rest_lengths=rest, stiffness=stiff, damping=damp,
                anchor=anchor)


_TOP = ("name", "gravity", "cable", "robots", "outputs", "task", "constraints", "objective",
        "solver")


def parse_problem(data: dict, source: str | None = None) -> Problem:
    """Validate the problem data (a dict as read from YAML)."""
    _keys(data, "", _TOP, ("cable", "robots", "task"))
    name = str(data.get("name", Path(source).stem if source else "problem"))
    g = _num(data.get("gravity", 9.81), "gravity", lo=0.0)
    cab = parse_cable(data["cable"], gravity=g)
    n = cab["n"]

    robots_raw = data["robots"]
    if not isinstance(robots_raw, list) or not robots_raw:
        raise ProblemError("robots", "a non-empty list of robots", robots_raw)
    robots, names, points = [], set(), {}
    for j, r in enumerate(robots_raw):
        key = f"robots[{j}]"
        _keys(r, key, ("name", "point", "mass", "inertia", "thrust_max", "thrust_min",
                       "tilt_max_deg", "body_rate_max"), ("name", "point", "mass", "thrust_max"))
        nm = r["name"]
        if not isinstance(nm, str) or not re.fullmatch(r"[A-Za-z0-9_\-]+", nm):
            raise ProblemError(f"{key}.name", "a name of letters, digits, '_' or '-'", nm)
        if nm in names:
            raise ProblemError(f"{key}.name", "a unique robot name", nm)
        names.add(nm)
        pt = _int(r["point"], f"{key}.point", lo=1, hi=n)
        if pt in points:
            raise ProblemError(f"{key}.point", f"a point without a robot (robot "
                               f"{points[pt]} already holds point {pt})", pt)
        points[pt] = nm
        tmax = _num(r["thrust_max"], f"{key}.thrust_max", lo=0, lo_open=True)
        tmin = _num(r.get("thrust_min", 0.0), f"{key}.thrust_min", lo=0.0, hi=tmax)
        br = r.get("body_rate_max")
        robots.append(Robot(
            name=nm, point=pt, mass=_num(r["mass"], f"{key}.mass", lo=0, lo_open=True),
            inertia=tuple(np.abs(_vec(r.get("inertia", [1.66e-5, 1.66e-5, 2.93e-5]),
                                      f"{key}.inertia"))),
            thrust_max=tmax, thrust_min=tmin,
            tilt_max=math.radians(_num(r.get("tilt_max_deg", 45.0), f"{key}.tilt_max_deg",
                                       lo=0, lo_open=True, hi=89.0)),
            body_rate_max=None if br is None else _num(br, f"{key}.body_rate_max", lo=0,
                                                       lo_open=True)))
    for j, r in enumerate(robots):
        if min(r.inertia) <= 0:
            raise ProblemError(f"robots[{j}].inertia", "three positive numbers", list(r.inertia))
    system = CableSystem(masses=cab["masses"], rest_lengths=cab["rest_lengths"],
                         stiffness=cab["stiffness"], damping=cab["damping"], robots=robots,
                         anchor=cab["anchor"], gravity=g)

    outputs = None
    if data.get("outputs") is not None:
        o = data["outputs"]
        _keys(o, "outputs", ("points",), ("points",))
        if not isinstance(o["points"], list) or not o["points"]:
            raise ProblemError("outputs.points", "a list of cable points", o["points"])
        outputs = tuple(_int(p, f"outputs.points[{i}]", lo=1, hi=n)
                        for i, p in enumerate(o["points"]))
    # flatness of the topology / the given outputs (imported here: flatness imports model)
    from .flatness import FlatMap
    try:
        flatmap = FlatMap(system, outputs)
    except NotFlatError as exc:
        raise ProblemError("outputs.points" if outputs else "robots",
                           f"a flat set of outputs ({exc})") from None

    t = data["task"]
    _keys(t, "task", ("duration", "start", "goal", "yaw", "waypoints", "path"))
    if "duration" not in t:
        raise ProblemError("task.duration", "a duration in s, or {min: .., max: ..}")
    duration = bounds = None
    if isinstance(t["duration"], dict):
        _keys(t["duration"], "task.duration", ("min", "max"), ("min", "max"))
        lo = _num(t["duration"]["min"], "task.duration.min", lo=0, lo_open=True)
        hi = _num(t["duration"]["max"], "task.duration.max", lo=lo)
        bounds = (lo, hi)
    else:
        duration = _num(t["duration"], "task.duration", lo=0, lo_open=True)

    def rest_spec(key):
        spec = t.get(key.split(".")[1])
        if spec is None:
            return None
        _keys(spec, key, ("points", "robots"))
        if ("points" in spec) == ("robots" in spec):
            raise ProblemError(key, "exactly one of 'points' (output positions) or 'robots' "
                               "(robot positions)")
        if "points" in spec:
            pts = spec["points"]
            if not isinstance(pts, dict):
                raise ProblemError(f"{key}.points", "a mapping point -> [x, y, z]", pts)
            out = {}
            for q, p in pts.items():
                qi = _int(q, f"{key}.points", lo=1, hi=n)
                if qi not in flatmap.outputs:
                    raise ProblemError(f"{key}.points.{q}", f"a flat output point "
                                       f"{list(flatmap.outputs)}")
                out[qi] = _vec(p, f"{key}.points.{q}")
            missing = [q for q in flatmap.outputs if q not in out]
            if missing:
                raise ProblemError(f"{key}.points", f"positions of every output point "
                                   f"{list(flatmap.outputs)}; missing {missing}")
            return {"points": out}
        rb = spec["robots"]
        if not isinstance(rb, dict):
            raise ProblemError(f"{key}.robots", "a mapping robot name -> [x, y, z]", rb)
        out = {}
        for nm, p in rb.items():
            if nm not in names:
                raise ProblemError(f"{key}.robots.{nm}", f"a robot name ({', '.join(sorted(names))})")
            out[nm] = _vec(p, f"{key}.robots.{nm}")
        missing = sorted(names - set(out))
        if missing:
            raise ProblemError(f"{key}.robots", f"a position for every robot; missing {missing}")
        return {"robots": out}

    start = rest_spec("task.start")
    goal = rest_spec("task.goal")
    path = None
    if t.get("path") is not None:
        path = _parse_path(t["path"], flatmap.outputs, n)
    if start is None:
        raise ProblemError("task.start", "the rest state at the start (points or robots)")
    if goal is None and path is None:
        raise ProblemError("task.goal", "the rest state at the goal (or a task.path)")

    yaw = {r.name: 0.0 for r in robots}
    if t.get("yaw") is not None:
        if not isinstance(t["yaw"], dict):
            raise ProblemError("task.yaw", "a mapping robot name -> yaw in rad", t["yaw"])
        for nm, v in t["yaw"].items():
            if nm not in names:
                raise ProblemError(f"task.yaw.{nm}", f"a robot name ({', '.join(sorted(names))})")
            yaw[nm] = _num(v, f"task.yaw.{nm}")
    waypoints = []
    for i, w in enumerate(t.get("waypoints") or []):
        key = f"task.waypoints[{i}]"
        _keys(w, key, ("t", "point", "position"), ("t", "point", "position"))
        q = _int(w["point"], f"{key}.point", lo=1, hi=n)
        if q not in flatmap.outputs:
            raise ProblemError(f"{key}.point", f"a flat output point {list(flatmap.outputs)}", q)
        tw = _num(w["t"], f"{key}.t", lo=0, lo_open=True)
        if duration is not None and tw >= duration:
            raise ProblemError(f"{key}.t", f"a time inside (0, {duration:g})", tw)
        waypoints.append({"t": tw, "point": q, "position": _vec(w["position"], f"{key}.position")})

    c = data.get("constraints") or {}
    _keys(c, "constraints", ("tension_min", "floor", "robot_separation_min", "clearance",
                             "obstacles"))
    clearance = c.get("clearance") or {}
    _keys(clearance, "constraints.clearance", ("robot", "cable"))
    obstacles = [_parse_obstacle(o, f"constraints.obstacles[{i}]")
                 for i, o in enumerate(c.get("obstacles") or [])]
    o = data.get("objective") or {}
    _keys(o, "objective", ("snap", "time", "thrust", "formation", "jerk"))
    # a time weight without a snap weight means minimum time: the snap term stays only as a
    # small regularizer (see docs/problem-format.md, objective)
    timed = _num(o.get("time", 0.0), "objective.time", lo=0.0) > 0
    defaults = (("snap", SNAP_REGULARIZER if timed and "snap" not in o else 1.0),
                ("time", 0.0), ("thrust", 0.0), ("formation", 0.0),
                ("jerk", 0.0 if timed or path is not None else JERK_WEIGHT))
    objective = {k: _num(o.get(k, d), f"objective.{k}", lo=0.0) for k, d in defaults}
    s = data.get("solver") or {}
    _keys(s, "solver", ("segments", "degree", "samples", "max_iter", "init", "dense_factor",
                        "tol", "hessian", "expand", "compile", "time_limit", "stationary",
                        "screen_rows", "feasible_sqp"))
    deg = s.get("degree", "auto")
    if deg != "auto":
        deg = _int(deg, "solver.degree", lo=flatmap.order + 1)
    init = s.get("init", "ruckig")
    if init not in ("ruckig", "toppra", "straight"):
        raise ProblemError("solver.init", "one of ruckig, toppra, straight", init)
    seg = s.get("segments", "auto")
    solver = {"segments": seg if seg == "auto" else _int(seg, "solver.segments", lo=1, hi=200),
              "degree": deg,
              "samples": _int(s.get("samples", 80), "solver.samples", lo=4, hi=5000),
              "max_iter": _int(s.get("max_iter", 1000), "solver.max_iter", lo=1),
              "init": init,
              "dense_factor": _int(s.get("dense_factor", 10), "solver.dense_factor", lo=10),
              "tol": _num(s.get("tol", 1e-8), "solver.tol", lo=0, lo_open=True),
              "hessian": s.get("hessian", "objective"),
              "expand": s.get("expand", False),
              "compile": s.get("compile", "auto"),
              "time_limit": _num(s.get("time_limit", 120.0), "solver.time_limit", lo=0,
                                 lo_open=True),
              "stationary": _num(s.get("stationary", 1e-3), "solver.stationary", lo=0),
              "screen_rows": s.get("screen_rows", False),
              "feasible_sqp": s.get("feasible_sqp", True)}
    if solver["hessian"] not in ("objective", "exact"):
        raise ProblemError("solver.hessian", "objective or exact", solver["hessian"])
    if not isinstance(solver["expand"], bool):
        raise ProblemError("solver.expand", "true or false", solver["expand"])
    if not isinstance(solver["screen_rows"], bool):
        raise ProblemError("solver.screen_rows", "true or false", solver["screen_rows"])
    if not isinstance(solver["feasible_sqp"], bool):
        raise ProblemError("solver.feasible_sqp", "true or false", solver["feasible_sqp"])
    if not (isinstance(solver["compile"], bool) or solver["compile"] == "auto"):
        raise ProblemError("solver.compile", "auto, true or false", solver["compile"])
    prob = Problem(
        name=name, system=system, outputs=flatmap.outputs, duration=duration,
        duration_bounds=bounds, start=start, goal=goal, yaw=yaw, waypoints=waypoints, path=path,
        tension_min=_num(c.get("tension_min", 1e-3), "constraints.tension_min", lo=0.0),
        floor=None if c.get("floor") is None else _num(c["floor"], "constraints.floor"),
        robot_separation_min=(None if c.get("robot_separation_min") is None else
                              _num(c["robot_separation_min"], "constraints.robot_separation_min",
                                   lo=0.0)),
        clearance_robot=_num(clearance.get("robot", 0.0), "constraints.clearance.robot", lo=0.0),
        clearance_cable=_num(clearance.get("cable", 0.0), "constraints.clearance.cable", lo=0.0),
        obstacles=obstacles, objective=objective, solver=solver, raw=data, source=source,
        flatmap=flatmap)
    return prob


def _parse_obstacle(o, key) -> Obstacle:
    if not isinstance(o, dict) or "type" not in o:
        raise ProblemError(f"{key}.type", "one of sphere, cylinder, box")
    typ = o["type"]
    if typ == "sphere":
        _keys(o, key, ("type", "center", "radius"), ("center", "radius"))
        return Obstacle("sphere", center=tuple(_vec(o["center"], f"{key}.center")),
                        radius=_num(o["radius"], f"{key}.radius", lo=0, lo_open=True))
    if typ == "cylinder":
        _keys(o, key, ("type", "center", "radius", "z"), ("center", "radius"))
        z = tuple(_vec(o.get("z", [-1e3, 1e3]), f"{key}.z", 2))
        if z[1] <= z[0]:
            raise ProblemError(f"{key}.z", "[z_low, z_high] with z_low < z_high", list(z))
        return Obstacle("cylinder", center=tuple(_vec(o["center"], f"{key}.center", 2)),
                        radius=_num(o["radius"], f"{key}.radius", lo=0, lo_open=True), z=z)
    if typ == "box":
        _keys(o, key, ("type", "min", "max"), ("min", "max"))
        lo, hi = _vec(o["min"], f"{key}.min"), _vec(o["max"], f"{key}.max")
        if np.any(hi <= lo):
            raise ProblemError(f"{key}.max", "every coordinate above min", list(hi))
        return Obstacle("box", lo=tuple(lo), hi=tuple(hi))
    raise ProblemError(f"{key}.type", "one of sphere, cylinder, box", typ)


_PATH_KEYS = {
    "circle": ("radius", "frequency", "cycles", "axis"),
    "polynomial": ("displacement",),
    "gaussian": ("amplitude", "t0", "width"),
    "figure8": ("amplitude", "omega"),
}


def _parse_path(p, outputs, n):
    if not isinstance(p, dict) or p.get("type") not in PATH_TYPES:
        raise ProblemError("task.path.type", f"one of {', '.join(PATH_TYPES)}",
                           p.get("type") if isinstance(p, dict) else p)
    typ = p["type"]
    _keys(p, "task.path", ("type", "points") + _PATH_KEYS[typ])
    pts = p.get("points", list(outputs))
    if not isinstance(pts, list) or any(q not in outputs for q in pts):
        raise ProblemError("task.path.points", f"a list of output points {list(outputs)}", pts)
    out = {"type": typ, "points": [int(q) for q in pts]}
    if typ == "circle":
        out["radius"] = _num(p.get("radius"), "task.path.radius", lo=0, lo_open=True)
        out["frequency"] = _num(p.get("frequency"), "task.path.frequency", lo=0, lo_open=True)
        out["axis"] = p.get("axis", "z")
        if out["axis"] not in ("x", "y", "z"):
            raise ProblemError("task.path.axis", "x, y or z (the circle's normal)", out["axis"])
    elif typ == "polynomial":
        out["displacement"] = _vec(p.get("displacement"), "task.path.displacement")
    elif typ == "gaussian":
        out["amplitude"] = _vec(p.get("amplitude"), "task.path.amplitude")
        out["t0"] = _num(p.get("t0"), "task.path.t0")
        out["width"] = _num(p.get("width"), "task.path.width", lo=0, lo_open=True)
    elif typ == "figure8":
        out["amplitude"] = _vec(p.get("amplitude"), "task.path.amplitude")
        out["omega"] = _num(p.get("omega"), "task.path.omega", lo=0, lo_open=True)
    return out


def rest_positions(problem: Problem, spec: dict) -> np.ndarray:
    """(n, 3) rest positions of every point for a start/goal spec; EquilibriumError if none."""
    from .equilibrium import equilibrium_from_outputs, equilibrium_from_robots
    if "points" in spec:
        return equilibrium_from_outputs(problem.flatmap, spec["points"], problem.tension_min)
    return equilibrium_from_robots(problem.system, spec["robots"], problem.tension_min)


__all__ += ["rest_positions", "EquilibriumError"]
