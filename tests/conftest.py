"""Shared topologies, analytic flat-output trajectories and independent physics checks.

Everything here is written from the paper (sections *Model* and *Differential Flatness*) and
the documented contract (docs/), not from cableplan's internals:

* :func:`make_case` builds the reference topologies of the test-suite (a1, a2, b, b_mirror, c1,
  c3) with robot positions for a rest configuration;
* :class:`SmoothOutputs` is a sum of sinusoids around a rest configuration with its exact time
  derivatives (any order), for the output points and the robots' yaws;
* :func:`dynamics_residual` checks eqs. (2a)/(2d) with the forward model of ``model.py``;
* :func:`hand_forces` is a second, hand-written implementation of eq. (1) + damping + gravity
  used by the forward simulation;
* :func:`propagate_orders` is an independent "solvability" oracle: it decides whether a set of
  output points determines every state algebraically (each equation of the chain used exactly
  once) and propagates derivative orders along the chain (the rule in :func:`propagate_orders`).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import pytest

from cableplan import Anchor, CableSystem, FlatMap, Robot
from cableplan.equilibrium import equilibrium_from_robots

# compile: auto never starts gcc in the background during the tests (their own processes and
# the CLI's subprocesses inherit this): with an empty cache (a CI machine) the background
# builds of every topology the tests touch compete with the tests and none of them waits for
# its library; the tests of the background compiler itself set it back to 1
os.environ.setdefault("CABLEPLAN_BACKGROUND_COMPILE", "0")

G = 9.81

#: an anchored 4-point cable, one robot on the last point, carried 0.4 m sideways in 6 s (the
#: rest shape turns round the anchor: the quasi-static guess's and the ladder's test problem)
ANCHORED_A4 = {
    "name": "a4", "cable": {"points": 4, "mass": 0.004, "rest_length": 0.15,
                            "stiffness": 10.0, "damping": 0.002,
                            "anchor": {"position": [0, 0, 0], "rest_length": 0.15,
                                       "stiffness": 10.0}},
    "robots": [{"name": "r4", "point": 4, "mass": 0.032, "thrust_max": 0.6}],
    "task": {"duration": 6.0, "start": {"robots": {"r4": [0.35, -0.2, 0.4]}},
             "goal": {"robots": {"r4": [0.35, 0.2, 0.4]}}},
    "constraints": {"tension_min": 0.001, "floor": 0.0}}
CF_INERTIA = (1.66e-5, 1.66e-5, 2.93e-5)

# Table I of the paper (n = 6, about 1 m)
TABLE1_MASS = 1.16e-3
TABLE1_REST = [0.1950, 0.1942, 0.1827, 0.1943, 0.1977]
TABLE1_STIFF = [11.312, 5.411, 15.519, 7.008, 14.477]
TABLE1_DAMP = 0.002


def crazyflie(name: str, point: int, mass: float = 0.032, inertia=CF_INERTIA) -> Robot:
    return Robot(name=name, point=point, mass=mass, inertia=tuple(inertia), thrust_max=0.6)


def chain(n, robots, anchor=None, mass=2e-3, rest=0.15, stiff=10.0, damp=0.003, seed=None,
          gravity=G) -> CableSystem:
    """A cable of n points; ``robots`` is {point: robot mass}.  ``seed`` varies parameters."""
    rng = np.random.default_rng(seed)
    jit = (lambda size: 1.0 + 0.2 * rng.uniform(-1, 1, size)) if seed is not None else \
        (lambda size: np.ones(size))
    return CableSystem(
        masses=mass * jit(n), rest_lengths=rest * jit(n - 1), stiffness=stiff * jit(n - 1),
        damping=damp * jit(n),
        robots=[crazyflie(f"r{p}", p, m) for p, m in sorted(robots.items())],
        anchor=anchor, gravity=gravity)


@dataclass
class Case:
    """A reference topology: the system, robot positions of a rest configuration, and the
    default flat outputs / derivative order that the paper's Results (and docs/problem-format.md) give."""

    name: str
    system: CableSystem
    robot_positions: dict
    cls: str
    outputs: tuple
    order: int
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def flatmap(self) -> FlatMap:
        if "fm" not in self._cache:
            self._cache["fm"] = FlatMap(self.system)
        return self._cache["fm"]

    @property
    def rest(self) -> np.ndarray:
        """Rest positions (n, 3) of every point, from the statics with the robots held."""
        if "rest" not in self._cache:
            self._cache["rest"] = equilibrium_from_robots(self.system, self.robot_positions,
                                                          tension_min=0.0)
        return self._cache["rest"]


def make_case(name: str) -> Case:
    anchor = Anchor(position=(0.0, 0.0, 0.0), rest_length=0.15, stiffness=12.0)
    if name == "a1":  # anchored, n = 3, one robot on 3 (paper's a1)
        s = chain(3, {3: 0.032}, anchor=anchor, seed=1)
        return Case(name, s, {"r3": (0.30, 0.10, 0.40)}, "a", (1,), 8)
    if name == "a2":  # anchored, n = 7, robots on 4 and 7 (outputs p1, p5, order 12)
        s = chain(7, {4: 0.032, 7: 0.030}, anchor=anchor, seed=2)
        return Case(name, s, {"r4": (0.40, 0.0, 0.50), "r7": (0.85, 0.10, 0.75)}, "a",
                    (1, 5), 12)
    if name == "b":  # n = 5, robots on 2 and 5, free end 1 (the paper's simulation case)
        s = chain(5, {2: 0.032, 5: 0.032}, seed=3)
        return Case(name, s, {"r2": (0.0, 0.0, 1.0), "r5": (0.50, 0.0, 1.10)}, "b", (1, 3), 8)
    if name == "b_mirror":  # the mirror image of b: robots on 1 and 4, free end 5
        s = chain(5, {1: 0.032, 4: 0.032}, seed=4)
        return Case(name, s, {"r1": (0.0, 0.0, 1.10), "r4": (0.50, 0.0, 1.0)}, "b", (3, 5), 8)
    if name == "c1":  # the paper's Table I cable, Crazyflies on 1 and 6
        s = CableSystem(masses=[TABLE1_MASS] * 6, rest_lengths=TABLE1_REST,
                        stiffness=TABLE1_STIFF, damping=[TABLE1_DAMP] * 6,
                        robots=[crazyflie("cf1", 1), crazyflie("cf2", 6)], gravity=G)
        return Case(name, s, {"cf1": (0.0, -0.2, 1.0), "cf2": (0.0, 0.2, 1.0)}, "c", (3, 4), 8)
    if name == "c3":  # class c with three robots on n = 9
        s = chain(9, {1: 0.032, 5: 0.028, 9: 0.032}, seed=5)
        pos = {"r1": (0.0, 0.0, 1.0), "r5": (0.65, 0.0, 1.05), "r9": (1.30, 0.05, 1.0)}
        fm_outputs, order = None, None  # checked against the oracle (two pairs are "middle")
        return Case(name, s, pos, "c", fm_outputs, order)
    raise KeyError(name)


CASE_NAMES = ("a1", "a2", "b", "b_mirror", "c1", "c3")
_CASES: dict = {}


def get_case(name: str) -> Case:
    if name not in _CASES:
        _CASES[name] = make_case(name)
    return _CASES[name]


@pytest.fixture(params=CASE_NAMES)
def case(request) -> Case:
    return get_case(request.param)


# -- analytic flat outputs -------------------------------------------------------------------
def _sin_derivs(A, w, phi, t, K):
    """d^k/dt^k of A sin(w t + phi) for k = 0..K; A, phi broadcast with t[:, None]."""
    t = np.asarray(t, float)
    return np.stack([A * w ** k * np.sin(w * t[:, None] + phi + k * math.pi / 2)
                     for k in range(K + 1)])


class SmoothOutputs:
    """Flat outputs p_q(t) = rest_q + common(t) + own_q(t) and yaws psi_j(t), all sums of
    sinusoids, with exact derivatives of any order.

    ``amp`` scales the motion common to all output points (m), ``diff`` the motion of each
    output point on its own (m; the chain is very sensitive to the spacing of outputs, so this
    must stay far below the stretch of the segments), ``yaw_amp`` the yaw oscillation (rad).
    """

    def __init__(self, fm: FlatMap, rest: np.ndarray, amp=0.03, diff=1e-5, yaw_amp=0.3,
                 seed=0, wmin=1.0, wmax=3.0):
        rng = np.random.default_rng(seed)
        self.fm, self.K = fm, fm.order
        self.rest = {q: np.asarray(rest[q - 1], float) for q in fm.outputs}
        self.common = [(amp * rng.uniform(0.3, 1.0, 3) * rng.choice([-1, 1], 3),
                        rng.uniform(wmin, wmax), rng.uniform(0, 2 * np.pi, 3))
                       for _ in range(2)]
        self.own = {q: (diff * rng.uniform(0.3, 1.0, 3) * rng.choice([-1, 1], 3),
                        rng.uniform(wmin, wmax), rng.uniform(0, 2 * np.pi, 3))
                    for q in fm.outputs}
        self.yaw = {r.name: (rng.uniform(-1.0, 1.0), yaw_amp * rng.uniform(0.5, 1.0),
                             rng.uniform(wmin, wmax), rng.uniform(0, 2 * np.pi))
                    for r in fm.system.robots}

    def derivs(self, t, K=None):
        """({q: (K+1, N, 3)}, {robot name: (K+1, N)}) at times t (N,)."""
        K = self.K if K is None else K
        t = np.atleast_1d(np.asarray(t, float))
        com = sum(_sin_derivs(A, w, ph, t, K) for A, w, ph in self.common)
        pts = {}
        for q in self.fm.outputs:
            d = com + _sin_derivs(*self.own[q], t, K)
            d[0] = d[0] + self.rest[q]
            pts[q] = d
        yaws = {}
        for nm, (y0, b, w, ph) in self.yaw.items():
            d = _sin_derivs(np.array([b]), w, np.array([ph]), t, K)[..., 0]
            d[0] = d[0] + y0
            yaws[nm] = d
        return pts, yaws

    def evaluate(self, t):
        pts, yaws = self.derivs(t)
        return self.fm.evaluate(pts, yaws)


def smooth_outputs(fm, rest, t, amp=0.03, diff=None, yaw_amp=0.3, seed=0, margin=0.3,
                   tries=12):
    """A :class:`SmoothOutputs` whose tensions stay above ``margin`` x the rest minimum on the
    instants ``t`` (amplitudes are halved until they do).  Returns (traj, evaluation at t)."""
    T_rest = fm.system.tensions(rest)
    if T_rest.min() <= 0:
        raise AssertionError(f"rest configuration has a slack segment: {T_rest}")
    if diff is None:  # a small fraction of the least stretch of a segment
        k = np.r_[[fm.system.anchor.stiffness] if fm.system.anchor else [],
                  fm.system.stiffness]
        diff = 0.05 * float(np.min(T_rest / k))
    for _ in range(tries):
        traj = SmoothOutputs(fm, rest, amp=amp, diff=diff, yaw_amp=yaw_amp, seed=seed)
        with np.errstate(all="ignore"):
            ev = traj.evaluate(t)
        ok = all(np.all(np.isfinite(v)) for k, v in ev.items() if k != "robots")
        if ok and ev["tension"].min() > margin * T_rest.min():
            return traj, ev
        amp, diff = amp / 2, diff / 2
    raise AssertionError("could not find a trajectory with positive tensions")


# -- independent physics ------------------------------------------------------------------
def mbar_of(system) -> np.ndarray:
    """Mass accelerated at each point: point + robot (the paper's m-bar)."""
    out = np.array(system.masses, float).copy()
    for r in system.robots:
        out[r.point - 1] += r.mass
    return out


def hand_forces(system, P, V):
    """Springs (eq. 1, hand-written), damping on every point and gravity, shape (n, 3)."""
    n = system.n
    f = np.zeros((n, 3))
    for s in range(1, n):  # segment s joins points s and s+1
        d = P[s] - P[s - 1]  # p_{s+1} - p_s
        L = math.sqrt(d @ d)
        Fs = -system.stiffness[s - 1] * (-d + system.rest_lengths[s - 1] * d / L)  # on p_s
        f[s - 1] += Fs
        f[s] -= Fs
    if system.anchor is not None:
        d0 = P[0] - np.asarray(system.anchor.position, float)
        L0 = math.sqrt(d0 @ d0)
        f[0] -= system.anchor.stiffness * (d0 - system.anchor.rest_length * d0 / L0)
    f -= np.asarray(system.damping)[:, None] * V
    f[:, 2] -= mbar_of(system) * system.gravity
    return f


def thrust_forces(system, ev):
    """External force (N, n, 3) of the robots' thrust, R e3 * thrust."""
    N = ev["p"].shape[0]
    ext = np.zeros((N, system.n, 3))
    for r in system.robots:
        R = ev["robots"][r.name]
        ext[:, r.point - 1] += R["R"][:, :, 2] * R["thrust"][:, None]
    return ext


def dynamics_residual(system, ev) -> float:
    """Largest relative violation of eqs. (2a), (2d): mbar p'' - (forces + thrust)."""
    P, V, A = ev["p"], ev["v"], ev["acc"]
    ext = thrust_forces(system, ev)
    net = system.point_forces(P, V, ext)
    mb = mbar_of(system)[None, :, None]
    lhs = mb * A
    F, F0 = system.segment_forces(P)
    scale = (mb[..., 0] * system.gravity + np.linalg.norm(ext, axis=-1)
             + np.linalg.norm(lhs, axis=-1))
    fmag = np.linalg.norm(F, axis=-1)
    scale[:, :-1] += fmag
    scale[:, 1:] += fmag
    if F0 is not None:
        scale[:, 0] += np.linalg.norm(F0, axis=-1)
    return float(np.max(np.linalg.norm(lhs - net, axis=-1) / scale))


def hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def fd(samples, h, axis=0):
    """4th-order central difference at the middle of 5 samples stacked on ``axis``."""
    s = np.moveaxis(samples, axis, 0)
    return (s[0] - 8 * s[1] + 8 * s[3] - s[4]) / (12 * h)


# -- independent flatness oracle -----------------------------------------------------------
def propagate_orders(system, outputs):
    """Decide algebraically whether ``outputs`` (points) determine the whole state, and the
    derivative order of each quantity.

    Unknowns: positions P_q (q = 1..n) and segment forces F_s; equations: the spring law of
    every segment, each free point's eq. (2d), each robot's eq. (2a) (which yields its thrust).
    Known from the start: the output points (order 0), the anchor (a constant), F_0 = 0 without
    an anchor and F_n = 0.  The set is flat exactly when repeated *explicit* solving (an
    equation with one unknown left) determines everything and uses every equation once; orders
    follow the chain: a point equation adds 2 to its position's order, a spring carries the larger
    order of its ends, thrust = 2 more than position (and than the forces), torque = thrust + 2.

    Returns None when not flat, else dict(position, tension, thrust, torque, points={q: o}).
    """
    n = system.n
    robots = set(system.robot_points)
    NONE = -(10 ** 6)  # a known zero (or constant) quantity
    oP = {q: 0 for q in outputs}
    if len(oP) != len(list(outputs)) or any(not 1 <= q <= n for q in oP):
        return None
    oF = {n: NONE}
    segs = list(range(1, n))
    if system.anchor is not None:
        oP[0] = NONE
        segs = [0] + segs
    else:
        oF[0] = NONE
    spring_used = {s: False for s in segs}
    eq_used = {q: False for q in range(1, n + 1) if q not in robots}
    changed = True
    while changed:
        changed = False
        for s in segs:  # spring law: force from both ends, or the far end from the force
            if spring_used[s]:
                continue
            a, b = s in oP, (s + 1) in oP
            if a and b and s not in oF:
                oF[s] = max(oP[s], oP[s + 1])
            elif s in oF and a and not b:
                oP[s + 1] = oF[s]
            elif s in oF and b and not a:
                oP[s] = oF[s]
            else:
                continue
            spring_used[s] = changed = True
        for q in eq_used:  # a free point's equation of motion: one force from the other
            if eq_used[q] or q not in oP:
                continue
            if (q - 1) in oF and q not in oF:
                oF[q] = max(oP[q] + 2, oF[q - 1])
            elif q in oF and (q - 1) not in oF:
                oF[q - 1] = max(oP[q] + 2, oF[q])
            else:
                continue
            eq_used[q] = changed = True
    if not all(q in oP for q in range(1, n + 1)):
        return None
    if not all(spring_used.values()) or not all(eq_used.values()):
        return None
    if not all(s in oF for s in segs):
        return None
    thrust = {q: max(oP[q] + 2, oF[q - 1], oF[q]) for q in robots}
    return {
        "position": max(oP[q] for q in range(1, n + 1)),
        "tension": max(oF[s] for s in segs),
        "thrust": max(thrust.values()),
        "torque": max(thrust.values()) + 2,
        "points": {q: oP[q] for q in range(1, n + 1)},
    }
