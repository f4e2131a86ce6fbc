"""The planning NLP's per-instant Function, built once per topology and cached.

Every constraint row at a collocation instant is an expression of that instant's Taylor
coefficients, the inverse duration, the yaws and ``theta`` (the cable's, robots' and
obstacles' numbers, symbolic: see :class:`cableplan.flatness.ParametricSystem`).  Building it
walks the flatness map on CasADi jets in Python, thousands of small CasADi operations: 0.07 s
for a free-end chain of 5 points, 0.4 s for 7 points and two robots at derivative order 12,
most of a cold solve that IPOPT finishes in a few iterations.  The Function depends only on
the *structure* (points, where the robots and the anchor are, the flat outputs, the
constraint families and, for each, the layout its rows take from the problem) and on the
code that builds it, never on a number, so it is kept

* in memory, for the planners one solve builds (refinement, recovery ladder), and
* on disk, serialized (``instant_<key>.casadi`` beside the compiled libraries, see
  :mod:`cableplan.compiled`; loading takes milliseconds), for the next run of any problem of
  the same structure.

The key is a hash of :func:`structure` and of the source of every module the Function comes
from; a damaged or foreign file is rebuilt.  ``CABLEPLAN_INSTANT_CACHE=0`` turns the disk
cache off.
"""
from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

import casadi as ca
import numpy as np

from ..flatness import ParametricSystem
from ..jets import Jet

__all__ = ["InstantFunction", "instant_function", "structure", "instant_key"]

log = logging.getLogger("cableplan")

_HERE = Path(__file__).resolve().parent
#: the modules whose code the Function comes from (the walk, the jets, the system's
#: parametrization, the constraint families and this builder)
_SOURCES = sorted([_HERE.parent / "flatness.py", _HERE.parent / "jets.py",
                   _HERE.parent / "model.py", Path(__file__).resolve(),
                   *(_HERE / "constraints").glob("*.py")])
_SOURCE_DIGEST = hashlib.sha1(b"".join(p.read_bytes() for p in _SOURCES)).hexdigest()
_MEMORY: dict = {}


class InstantFunction:
    """``function``: (ytau, s, yaw, theta) -> (rows, thrust, robots' positions relative to
    the first); ``jerk``: (ytau, s, yaw, theta) -> the robots' jerks (m/s^3, stacked), for
    the objective's jerk term (a Function of its own, so that ``function``, whose
    serialization keys the compiled libraries, is the same with or without it);
    ``counts``: rows per family (families in the planner's order); ``key``: the cache key;
    ``source``: "built", "memory" or "disk"."""

    def __init__(self, function, counts, key, source, jerk=None):
        self.function = function
        self.jerk = jerk
        self.counts = list(counts)
        self.key = key
        self.source = source


def structure(problem, families) -> tuple:
    """Everything the per-instant Function depends on besides numbers."""
    s = problem.system
    fm = problem.flatmap
    return (
        ("n", s.n), ("anchor", s.anchor is not None),
        ("robots", tuple(r.point for r in s.robots)),
        ("scheme", fm.scheme.kind, fm.scheme.start), ("outputs", tuple(fm.outputs)),
        ("order", fm.order),
        ("families", tuple((type(c).__name__, c.family, tuple(c.structure()),
                            int(np.asarray(c.params()).size)) for c in families)),
    )


def instant_key(problem, families) -> str:
    ident = repr((structure(problem, families), _SOURCE_DIGEST, ca.__version__))
    return hashlib.sha1(ident.encode()).hexdigest()[:20]


def _disk_enabled() -> bool:
    from ..compiled import env_switch
    return env_switch("CABLEPLAN_INSTANT_CACHE")


def _path(key: str) -> Path:
    from ..compiled import cache_dir
    return cache_dir() / f"instant_{key}.casadi"


def build(problem, families):
    """The Function, the rows per family and the robots' jerk Function, from the flatness
    map on CasADi jets."""
    fm = problem.flatmap
    K = fm.order
    outputs = list(fm.outputs)
    robots = problem.system.robots
    nout, nR = len(outputs), len(robots)
    ny = 3 * (K + 1) * nout
    ytau = ca.SX.sym("ytau", ny)
    s_sym = ca.SX.sym("s")
    yaw0 = ca.SX.sym("yaw", nR)
    pts = {}
    for i, q in enumerate(outputs):
        off = 3 * (K + 1) * i
        pts[q] = Jet([ytau[off + 3 * k: off + 3 * k + 3] * s_sym ** k for k in range(K + 1)])
    yaws = {r.name: Jet([yaw0[j]] + [0 * yaw0[j]] * K) for j, r in enumerate(robots)}
    psys = ParametricSystem(problem.system)
    J = fm.jets(pts, yaws, system=psys)
    theta_parts = [psys.theta]
    rows, counts = [], []
    for c in families:
        pv = np.asarray(c.params())
        pc = ca.SX.sym(f"p_{c.family}", pv.size)
        theta_parts.append(pc)
        e, _, _ = c.rows(J, pc if pv.size else None)
        rows += e
        counts.append(len(e))
    theta = ca.vertcat(*theta_parts)
    thrust = ca.vertcat(*[J["robots"][r.name]["thrust"].c[0] for r in robots])
    r0 = robots[0].point
    rel = ca.vertcat(*[J["P"][r.point].c[0] - J["P"][r0].c[0]
                       for r in robots[1:]]) if nR > 1 else ca.SX(0, 1)
    f = ca.Function("instant", [ytau, s_sym, yaw0, theta], [ca.vertcat(*rows), thrust, rel])
    # the robots' jerks: the jets' third Taylor coefficients (c_k = x^(k) / k!) times 3!
    jerk = ca.vertcat(*[6 * J["P"][r.point].c[3] for r in robots])
    fj = ca.Function("instant_jerk", [ytau, s_sym, yaw0, theta], [jerk])
    return f, counts, fj


def instant_function(problem, families) -> InstantFunction:
    """The per-instant Function of ``problem`` (memory, then disk, then built)."""
    key = instant_key(problem, families)
    if key in _MEMORY:
        f, counts, fj = _MEMORY[key]
        return InstantFunction(f, counts, key, "memory", fj)
    path = _path(key)
    jpath = path.with_name(path.stem + "_jerk.casadi")
    if _disk_enabled() and path.is_file() and jpath.is_file():
        try:
            text = path.read_text()
            head, _, body = text.partition("\n")
            counts = [int(x) for x in head.split()[1:]]
            f = ca.Function.deserialize(body)
            fj = ca.Function.deserialize(jpath.read_text())
            if (head.split()[0] != "counts" or f.n_in() != 4 or f.size1_out(0) != sum(counts)
                    or fj.n_in() != 4 or fj.size1_out(0) != 3 * len(problem.system.robots)):
                raise ValueError("not an instant function of this layout")
            _MEMORY[key] = (f, counts, fj)
            return InstantFunction(f, counts, key, "disk", fj)
        except Exception as exc:  # damaged, truncated, another CasADi: rebuild it
            log.warning("planner: the cached instant function %s is unusable (%s); rebuilding",
                        path, exc)
    f, counts, fj = build(problem, families)
    _MEMORY[key] = (f, counts, fj)
    if _disk_enabled():
        _store(path, "counts " + " ".join(str(c) for c in counts) + "\n" + f.serialize())
        _store(jpath, fj.serialize())
    return InstantFunction(f, counts, key, "built", fj)


def _store(path: Path, text: str):
    """Atomic write (temporary file + rename); an unwritable cache only costs the next run
    the build."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        log.debug("planner: instant function not cached (%s)", exc)
