"""Flat outputs and the exact flatness map (paper, section *Differential Flatness*).

The map walks along the cable exactly as the proofs of Results 1-3 do.  Starting from points
whose positions are flat outputs, each step either

* at a point without a robot, solves its equation of motion (2d) for the force of the next
  segment and inverts the spring law (eq. 1, stretched) for the next point's position, or
* at a robot, takes the next point from the flat outputs, gets the segment force from the
  spring law, and solves (2a) for the robot's thrust vector ``R T e3``.

Attitude, collective thrust, body rates, angular acceleration and torque follow from the thrust
vector and the yaw (Mellinger & Kumar 2011), computed as jets, so every quantity comes with its
exact time derivatives.  One implementation serves numpy (vectorised over instants) and CasADi
(symbolic, for the NLP): see :mod:`cableplan.jets`.

A *scheme* fixes where the walk starts:

``anchor``      class (a): the anchor (point 0) is known, p1 is an output (Result 1)
``free_first``  point 1 hangs free (F_0 = 0) and is an output (Result 2)
``free_last``   point n hangs free and is an output (Result 2 mirrored)
``pair i``      p_i and p_{i+1} are outputs (Result 3); walks both ways
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import NotFlatError
from .jets import Jet, constant, cross, dot, sin_cos, stack3, unit
from .model import CableSystem

__all__ = ["Scheme", "FlatMap", "ParametricSystem", "candidate_schemes", "default_scheme",
           "scheme_for_outputs"]

_PROBE_LENGTH = 40


@dataclass(frozen=True)
class Scheme:
    """Where the flatness walk starts.  ``start`` is the pair's first point for ``pair``."""

    kind: str
    start: int = 0

    def describe(self) -> str:
        if self.kind == "pair":
            return f"consecutive points {self.start} and {self.start + 1} (Result 3)"
        return {"anchor": "point 1 next to the anchor (Result 1)",
                "free_first": "the free end, point 1 (Result 2)",
                "free_last": "the free end, last point (Result 2)"}[self.kind]


class _Walk:
    """One pass of the flatness construction over jets (numpy or CasADi coefficients)."""

    def __init__(self, system: CableSystem, get_point, gvec, anchor_value, offsets=None):
        self.s = system
        self.offsets = offsets or {}  # {q: Jet} added to the point computed from q's equation
        self.get_point = get_point
        self.gvec = gvec  # (3,1)-shaped gravity vector [0, 0, g] matching the coefficients
        self.anchor_value = anchor_value
        self.P: dict[int, Jet] = {}
        self.F: dict[int, Jet] = {}  # F[s]: force of segment s on point s (s=0: on the anchor)
        self.thrust_vec: dict[int, Jet] = {}

    # segment s joins point s and s+1 (s = 0: the anchor)
    def _k(self, s):
        return self.s.anchor.stiffness if s == 0 else self.s.stiffness[s - 1]

    def _l(self, s):
        return self.s.anchor.rest_length if s == 0 else self.s.rest_lengths[s - 1]

    def spring(self, s: int) -> Jet:
        d = self.P[s + 1] - self.P[s]
        return (d - d * dot(d, d).power(-0.5) * self._l(s)) * self._k(s)

    def _anchor_jet(self, length):
        return constant(self.anchor_value, length)

    def _inertial(self, q: int, mass: float) -> Jet:
        """m (a + g e3) + c v at point q."""
        v = self.P[q].deriv()
        return (v.deriv() + self.gvec) * mass + v * self.s.damping[q - 1]

    def _force(self, s):
        return self.F.get(s)

    def _robot(self, q):
        lhs = self._inertial(q, self.s.point_mass_total(q))
        Fq, Fp = self._force(q), self._force(q - 1)
        if Fq is not None:
            lhs = lhs - Fq
        if Fp is not None:
            lhs = lhs + Fp
        self.thrust_vec[q] = lhs

    def forward(self, q: int):
        n = self.s.n
        while q <= n:
            if self.s.robot_at(q) is not None:
                if q < n:
                    self.P[q + 1] = self.get_point(q + 1)
                    self.F[q] = self.spring(q)
                self._robot(q)
            else:
                if q == n:
                    raise NotFlatError(
                        f"point {n} is a free end reached from point {n - 1}: its equation of "
                        "motion cannot hold for arbitrary outputs (no robot on the last point)")
                f = self._inertial(q, self.s.masses[q - 1])
                if self._force(q - 1) is not None:
                    f = f + self.F[q - 1]
                self.F[q] = f
                self.P[q + 1] = self.P[q] + f / self._k(q) + unit(f) * self._l(q)
                if q in self.offsets:
                    self.P[q + 1] = self.P[q + 1] + self.offsets[q]
            q += 1

    def backward(self, q: int):
        while q >= 1:
            if self.s.robot_at(q) is not None:
                if q > 1:
                    self.P[q - 1] = self.get_point(q - 1)
                    self.F[q - 1] = self.spring(q - 1)
                elif self.s.anchor is not None:
                    self.P[0] = self._anchor_jet(len(self.P[1]))
                    self.F[0] = self.spring(0)
                self._robot(q)
            else:
                if q == 1:
                    what = "the anchor" if self.s.anchor is not None else "a free end"
                    raise NotFlatError(
                        f"point 1 is next to {what} and is reached from point 2: its equation "
                        "of motion cannot hold for arbitrary outputs (no robot on point 1)")
                f = self._inertial(q, self.s.masses[q - 1])
                if self._force(q) is not None:
                    f = (-f) + self.F[q]
                else:
                    f = -f
                self.F[q - 1] = f
                self.P[q - 1] = self.P[q] - f / self._k(q - 1) - unit(f) * self._l(q - 1)
                if q in self.offsets:
                    self.P[q - 1] = self.P[q - 1] + self.offsets[q]
            q -= 1

    def run(self, scheme: Scheme):
        s = self.s
        if scheme.kind == "anchor":
            if s.anchor is None:
                raise NotFlatError("the 'anchor' scheme needs an anchored cable")
            self.P[1] = self.get_point(1)
            self.P[0] = self._anchor_jet(len(self.P[1]))
            self.F[0] = self.spring(0)
            self.forward(1)
        elif scheme.kind == "free_first":
            if s.anchor is not None or s.robot_at(1) is not None:
                raise NotFlatError("point 1 is not a free end")
            self.P[1] = self.get_point(1)
            self.forward(1)
        elif scheme.kind == "free_last":
            if s.robot_at(s.n) is not None:
                raise NotFlatError(f"point {s.n} is not a free end")
            self.P[s.n] = self.get_point(s.n)
            self.backward(s.n)
        elif scheme.kind == "pair":
            i = scheme.start
            if not 1 <= i < s.n:
                raise NotFlatError(f"no points {i}, {i + 1} on a cable of {s.n} points")
            self.P[i] = self.get_point(i)
            self.P[i + 1] = self.get_point(i + 1)
            self.F[i] = self.spring(i)
            self.forward(i + 1)
            self.backward(i)
        else:  # pragma: no cover - programming error
            raise ValueError(scheme.kind)
        return self


def _probe(system: CableSystem, scheme: Scheme):
    """Run the walk on dummy jets: which points it needs and how long the results are."""
    rng = np.random.default_rng(0)
    needed = []

    def get_point(q):
        needed.append(q)
        return Jet([rng.normal(size=(3, 1)) + (1.0 if k == 0 else 0.0) * q
                    for k in range(_PROBE_LENGTH)])

    anchor = (np.asarray(system.anchor.position, float).reshape(3, 1)
              if system.anchor is not None else None)
    with np.errstate(all="ignore"):
        w = _Walk(system, get_point, np.array([[0.0], [0.0], [system.gravity]]), anchor)
        w.run(scheme)
    if sorted(needed) != sorted(set(needed)):
        raise NotFlatError("a point is needed twice")  # cannot happen for a chain
    return w, tuple(sorted(needed))


def _order_of(system: CableSystem, scheme: Scheme) -> int:
    """Derivative order the robots' torques need with this scheme (a probe run)."""
    w, _ = _probe(system, scheme)
    lens = [len(FlatMap._attitude(w.thrust_vec[q], _dummy_yaw(), system.robot_at(q))["torque"])
            for q in system.robot_points]
    return _PROBE_LENGTH - min(lens)


def candidate_schemes(system: CableSystem) -> list[Scheme]:
    out = []
    if system.anchor is not None:
        out.append(Scheme("anchor"))
    if system.anchor is None and system.robot_at(1) is None:
        out.append(Scheme("free_first"))
    if system.robot_at(system.n) is None:
        out.append(Scheme("free_last"))
    out += [Scheme("pair", i) for i in range(1, system.n)]
    return out


def _check_robots(system: CableSystem):
    if not system.robots:
        raise NotFlatError("no robots: the cable has no inputs")
    if system.system_class is None:
        raise NotFlatError("no anchor and no robot on either end (point 1 or point "
                           f"{system.n}): Results 1-3 do not apply")


def default_scheme(system: CableSystem) -> Scheme:
    """The flat outputs of the paper's Results 1-3 for this topology."""
    _check_robots(system)
    cls = system.system_class
    if cls == "a":
        scheme = Scheme("anchor")
        if system.robot_at(system.n) is None:
            # Result 1 needs a robot on point n.  A free last end may still be flat walking
            # back from it to a robot and on to the anchor: not a default (outside Results
            # 1-3), but named so the user can ask for it in outputs.points
            hint = ""
            try:
                _, pts = _probe(system, Scheme("free_last"))
                hint = (f"; outputs.points {list(pts)} would be flat, walking back from the "
                        "free end")
            except NotFlatError:
                pass
            raise NotFlatError(f"class (a) needs a robot on the last point {system.n} "
                               f"(Result 1); it is a free end{hint}")
    elif cls == "b":
        scheme = Scheme("free_first") if system.robot_at(1) is None else Scheme("free_last")
    else:
        # two consecutive robot-free points near the middle of the longest robot-free stretch
        runs, cur = [], []
        for q in range(1, system.n + 1):
            if system.robot_at(q) is None:
                cur.append(q)
            else:
                if cur:
                    runs.append(cur)
                cur = []
        if cur:
            runs.append(cur)
        runs = [r for r in runs if len(r) >= 2]
        if runs:
            # every pair of consecutive robot-free points is a Result 3 candidate: the pair
            # needing the lowest derivative order wins (n = 11 on 1, 6, 11: (4, 5) needs 12,
            # the middle of the first stretch (3, 4) 14); ties go to the pairs nearest the
            # middle of the longest stretch(es), then the lowest index
            longest = max(len(r) for r in runs)
            mids = [(r[0] + r[-1]) / 2.0 for r in runs if len(r) == longest]

            def rank(i):
                return (_order_of(system, Scheme("pair", i)),
                        min(abs(i + 0.5 - m) for m in mids), i)

            i = min((i for r in runs for i in r[:-1]), key=rank)
        else:  # no two consecutive free points: relax Result 3 (a pair with a robot)
            free = [q for q in range(1, system.n) if system.robot_at(q) is None]
            i = free[len(free) // 2] if free else system.n // 2
            i = min(i, system.n - 1)
        scheme = Scheme("pair", i)
    _probe(system, scheme)
    return scheme


def scheme_for_outputs(system: CableSystem, points) -> Scheme:
    """The scheme whose flat outputs are exactly ``points``; NotFlatError with the reason."""
    _check_robots(system)
    want = tuple(sorted(int(p) for p in points))
    valid = {}
    for sc in candidate_schemes(system):
        try:
            _, needed = _probe(system, sc)
        except NotFlatError:
            continue
        valid.setdefault(needed, sc)
    if want in valid:
        return valid[want]
    if not valid:
        default_scheme(system)  # raises with the topological reason
        raise NotFlatError("no flat set of output points exists for this cable")
    sets = ", ".join(str(list(v)) for v in sorted(valid))
    raise NotFlatError(f"points {list(want)} are not a flat set for this cable; flat sets "
                       f"(Results 1-3) are: {sets}")


class FlatMap:
    """Exact map from flat outputs (points + yaws) and their derivatives to the full state.

    Parameters
    ----------
    system : the cable and robots.
    outputs : output points (1-based) or None for the default of Results 1-3.

    Attributes
    ----------
    outputs : tuple of output points.
    order : highest derivative of the outputs needed for the robots' torques.
    """

    def __init__(self, system: CableSystem, outputs=None):
        self.system = system
        self.scheme = (default_scheme(system) if outputs is None
                       else scheme_for_outputs(system, outputs))
        w, self.outputs = _probe(system, self.scheme)
        torque_len = min(len(self._attitude(w.thrust_vec[q], _dummy_yaw(), r)["torque"])
                         for q, r in self._robots())
        self.order = _PROBE_LENGTH - torque_len
        # derivative order needed by each family of quantities (for lean NLP constraints)
        self.orders = {
            "position": _PROBE_LENGTH - min(len(j) for j in w.P.values()),
            "tension": _PROBE_LENGTH - min(len(j) for j in w.F.values()),
            "thrust": _PROBE_LENGTH - min(len(j) for j in w.thrust_vec.values()),
            "body_rate": _PROBE_LENGTH - min(len(j) for j in w.thrust_vec.values()) + 1,
            "torque": self.order,
        }

    def _robots(self):
        return [(q, self.system.robot_at(q)) for q in self.system.robot_points]

    @property
    def class_(self) -> str:
        return self.system.system_class

    # -- the map on jets --------------------------------------------------------------------
    def jets(self, points: dict, yaws: dict, system=None, offsets=None) -> dict:
        """Apply the map to jets.

        Parameters
        ----------
        points : {output point: vector Jet} positions in physical time (coefficients (3, N)
            numpy or (3, 1) CasADi).
        yaws : {robot name: scalar Jet}.

        Returns a dict with ``P`` {point: Jet}, ``F`` {segment: Jet} (force of segment s on
        point s), ``tension`` {segment: scalar Jet}, ``robots`` {name: dict of jets}.

        ``system``: a :class:`ParametricSystem` of this map's system, to keep the cable's and
        robots' numbers symbolic (CasADi coefficients only).

        ``offsets``: {point q: vector Jet} added to the point the walk computes from q's
        equation of motion (the next point of the propagation; used by the simulator's
        literal output feedback of the paper).  Default none: the exact map.
        """
        sym = any(isinstance(j.c[0], (ca.SX, ca.MX)) for j in points.values())
        system = system or self.system
        g = system.gravity
        if isinstance(system, ParametricSystem):
            gvec = ca.vertcat(0.0, 0.0, g)
            anchor = system.anchor.position if system.anchor is not None else None
        elif sym:
            gvec = ca.DM([0.0, 0.0, g])
            anchor = (ca.DM(list(system.anchor.position))
                      if system.anchor is not None else None)
        else:
            gvec = np.array([[0.0], [0.0], [g]])
            anchor = (np.asarray(system.anchor.position, float).reshape(3, 1)
                      if system.anchor is not None else None)

        def get_point(q):
            return points[q]

        w = _Walk(system, get_point, gvec, anchor, offsets).run(self.scheme)
        tension = {}
        for s, f in w.F.items():
            # tension magnitude |F| (the walk stays on the stretched branch) - signed via
            # the spring law from positions for the report: k (|d| - l)
            d = w.P[s + 1] - w.P[s]
            tension[s] = (dot(d, d).power(0.5) - w._l(s)) * w._k(s)
        robots = {}
        for q in system.robot_points:
            r = system.robot_at(q)
            robots[r.name] = self._attitude(w.thrust_vec[q], yaws[r.name], r)
            robots[r.name]["point"] = q
        return {"P": w.P, "F": w.F, "tension": tension, "robots": robots}

    @staticmethod
    def _attitude(thrust_vec: Jet, yaw: Jet, robot) -> dict:
        zb = unit(thrust_vec)
        thrust = dot(thrust_vec, zb)
        s, c = sin_cos(yaw)
        xc = stack3(c, s, c * 0.0)
        yb = unit(cross(zb, xc))
        xb = cross(yb, zb)
        wx = dot(zb, yb.deriv())
        wy = dot(xb, zb.deriv())
        wz = dot(yb, xb.deriv())
        omega = stack3(wx, wy, wz)
        alpha = omega.deriv()
        J = robot.inertia
        if not isinstance(J, (ca.SX, ca.MX)):
            J = np.asarray(J, float).reshape(3, 1)
        if isinstance(omega.c[0], (ca.SX, ca.MX)) and not isinstance(J, (ca.SX, ca.MX)):
            J = ca.DM(J)
        Jw = omega * J
        torque = alpha * J + cross(omega, Jw)
        return {"thrust_vector": thrust_vec, "thrust": thrust, "xb": xb, "yb": yb, "zb": zb,
                "omega": omega, "alpha": alpha, "torque": torque, "yaw": yaw}

    # -- numeric evaluation -----------------------------------------------------------------
    def evaluate(self, point_derivs: dict, yaw_derivs: dict | None = None,
                 chunk: int = 16384) -> dict:
        """Evaluate the map numerically at N instants.

        Parameters
        ----------
        point_derivs : {output point: array (order+1, N, 3)} time derivatives 0..order.
        yaw_derivs : {robot name: array (order+1, N)}; missing robots have yaw 0.

        Returns
        -------
        dict with ``p, v, acc, jerk, snap`` (N, n, 3) for every point, ``tension`` (N, S)
        (anchor segment first when anchored), and ``robots``: {name: {thrust (N,),
        thrust_vector (N,3), R (N,3,3), omega (N,3), alpha (N,3), torque (N,3), yaw (N,),
        yaw_rate (N,), tilt (N,)}}.
        """
        first = next(iter(point_derivs.values()))
        N = first.shape[1]
        yaw_derivs = dict(yaw_derivs or {})
        for _, r in self._robots():
            yaw_derivs.setdefault(r.name, np.zeros((first.shape[0], N)))
        parts = []
        for a in range(0, N, chunk):
            b = min(N, a + chunk)
            pts = {q: Jet.from_derivatives([d[k, a:b].T for k in range(d.shape[0])])
                   for q, d in point_derivs.items()}
            yws = {nm: Jet.from_derivatives([d[k, a:b] for k in range(d.shape[0])])
                   for nm, d in yaw_derivs.items()}
            parts.append(self._numeric(self.jets(pts, yws), b - a))
        if len(parts) == 1:
            return parts[0]
        return _concat(parts)

    def _numeric(self, J: dict, N: int) -> dict:
        s = self.system
        out = {}
        names = ["p", "v", "acc", "jerk", "snap"]
        for k, nm in enumerate(names):
            out[nm] = np.stack([np.broadcast_to(J["P"][q].derivative(k), (3, N)).T
                                for q in range(1, s.n + 1)], axis=1)
        segs = ([0] if s.anchor is not None else []) + list(range(1, s.n))
        out["tension"] = np.stack([np.broadcast_to(J["tension"][g].c[0], (N,))
                                   for g in segs], axis=1)
        robots = {}
        for name, R in J["robots"].items():
            rot = np.stack([R["xb"].c[0], R["yb"].c[0], R["zb"].c[0]], axis=-1)  # (3,N,3)
            robots[name] = {
                "thrust": np.broadcast_to(R["thrust"].c[0], (N,)).copy(),
                "thrust_vector": R["thrust_vector"].c[0].T.copy(),
                "R": np.transpose(rot, (1, 0, 2)).copy(),
                "omega": R["omega"].c[0].T.copy(),
                "alpha": R["alpha"].c[0].T.copy(),
                "torque": R["torque"].c[0].T.copy(),
                "yaw": np.broadcast_to(R["yaw"].c[0], (N,)).copy(),
                "yaw_rate": np.broadcast_to(R["yaw"].derivative(1), (N,)).copy(),
                "yaw_acc": np.broadcast_to(R["yaw"].derivative(2), (N,)).copy(),
                "tilt": np.arccos(np.clip(R["zb"].c[0][2], -1.0, 1.0)),
            }
        out["robots"] = robots
        return out

    # -- symbolic ---------------------------------------------------------------------------
    def symbolic_inputs(self):
        """Sizes of the per-instant input vector: outputs' then yaws' Taylor coefficients."""
        K = self.order
        return 3 * (K + 1) * len(self.outputs) + (K + 1) * len(self.system.robots)

    def unpack(self, y, sym=True):
        """Split the per-instant input column into output and yaw jets (physical time)."""
        K = self.order
        pts, off = {}, 0
        for q in self.outputs:
            pts[q] = Jet([y[off + 3 * k: off + 3 * k + 3] for k in range(K + 1)])
            off += 3 * (K + 1)
        yaws = {}
        for r in self.system.robots:
            yaws[r.name] = Jet([y[off + k] for k in range(K + 1)])
            off += K + 1
        return pts, yaws

    def casadi_function(self, select=None, name="flatmap") -> ca.Function:
        """One CasADi Function for one instant: Taylor coefficients -> quantities.

        Input ``y``: for each output point (in ``self.outputs`` order) the coefficients
        c_0..c_K (3 each), then for each robot (problem order) the yaw's c_0..c_K.
        Outputs (in this order, each a column): ``thrust`` (nR), ``cos_tilt`` (nR),
        ``omega2`` (nR, squared body rate), ``tension`` (segments, anchor first),
        ``points`` (3n positions, point-major).
        """
        y = ca.SX.sym("y", self.symbolic_inputs())
        pts, yaws = self.unpack(y)
        J = self.jets(pts, yaws)
        s = self.system
        rob = [J["robots"][r.name] for r in s.robots]
        segs = ([0] if s.anchor is not None else []) + list(range(1, s.n))
        outs = {
            "thrust": ca.vertcat(*[R["thrust"].c[0] for R in rob]),
            "cos_tilt": ca.vertcat(*[R["zb"].c[0][2] for R in rob]),
            "omega2": ca.vertcat(*[ca.sumsqr(R["omega"].c[0]) for R in rob]),
            "tension": ca.vertcat(*[J["tension"][g].c[0] for g in segs]),
            "points": ca.vertcat(*[J["P"][q].c[0] for q in range(1, s.n + 1)]),
        }
        keys = list(outs) if select is None else list(select)
        return ca.Function(name, [y], [outs[k] for k in keys], ["y"], keys)

    def static_state(self, output_positions: dict) -> dict:
        """The rest configuration (all derivatives zero) for given output positions."""
        L = self.order + 1
        derivs = {q: np.zeros((L, 1, 3)) for q in self.outputs}
        for q in self.outputs:
            derivs[q][0, 0] = np.asarray(output_positions[q], float)
        return self.evaluate(derivs)


class ParametricSystem:
    """A cable system's structure (points, robots, anchor, names) with its numbers (masses,
    damping, stiffness, rest lengths, gravity, robot masses and inertias, anchor) as one CasADi
    SX vector ``theta``: code generated from it serves every cable of the same topology, so
    a compiled library is reused when only numbers change.  :meth:`values` gives the numbers
    of a concrete :class:`CableSystem` in ``theta``'s order."""

    def __init__(self, system: CableSystem):
        self.structure = system
        n, robots = system.n, system.robots
        sizes = [("masses", n), ("damping", n), ("stiffness", n - 1), ("rest_lengths", n - 1),
                 ("gravity", 1), ("robot_mass", len(robots)), ("inertia", 3 * len(robots))]
        if system.anchor is not None:
            sizes += [("anchor_position", 3), ("anchor_stiffness", 1), ("anchor_rest", 1)]
        self._sizes = sizes
        self.theta = ca.SX.sym("theta", sum(k for _, k in sizes))
        parts, off = {}, 0
        for name, k in sizes:
            parts[name] = self.theta[off:off + k]
            off += k
        self.n = n
        self.masses = [parts["masses"][i] for i in range(n)]
        self.damping = [parts["damping"][i] for i in range(n)]
        self.stiffness = [parts["stiffness"][i] for i in range(n - 1)]
        self.rest_lengths = [parts["rest_lengths"][i] for i in range(n - 1)]
        self.gravity = parts["gravity"][0]
        self.robots = [_SymRobot(r.name, r.point, parts["robot_mass"][j],
                                 parts["inertia"][3 * j:3 * j + 3])
                       for j, r in enumerate(robots)]
        self.anchor = None
        if system.anchor is not None:
            self.anchor = _SymAnchor(parts["anchor_position"], parts["anchor_stiffness"][0],
                                     parts["anchor_rest"][0])

    @property
    def robot_points(self):
        return self.structure.robot_points

    @property
    def system_class(self):
        return self.structure.system_class

    def robot_at(self, point: int):
        for r in self.robots:
            if r.point == point:
                return r
        return None

    def point_mass_total(self, point: int):
        r = self.robot_at(point)
        return self.masses[point - 1] + (r.mass if r is not None else 0.0)

    def values(self, system: CableSystem) -> np.ndarray:
        """``theta``'s numbers for ``system`` (same topology as the structure)."""
        v = [system.masses, system.damping, system.stiffness, system.rest_lengths,
             [system.gravity], [r.mass for r in system.robots],
             np.concatenate([np.asarray(r.inertia, float) for r in system.robots])]
        if system.anchor is not None:
            a = system.anchor
            v += [np.asarray(a.position, float), [a.stiffness], [a.rest_length]]
        out = np.concatenate([np.asarray(x, float).ravel() for x in v])
        assert out.size == self.theta.numel()
        return out


@dataclass(frozen=True)
class _SymRobot:
    name: str
    point: int
    mass: object
    inertia: object


@dataclass(frozen=True)
class _SymAnchor:
    position: object
    stiffness: object
    rest_length: object


def _dummy_yaw():
    return Jet([0.3] + [0.1] * (_PROBE_LENGTH - 1))


def _concat(parts):
    out = {}
    for k in parts[0]:
        if k == "robots":
            out[k] = {nm: {q: np.concatenate([p[k][nm][q] for p in parts])
                           for q in parts[0][k][nm]} for nm in parts[0][k]}
        else:
            out[k] = np.concatenate([p[k] for p in parts])
    return out

