"""Closed-loop simulation of a plan: full dynamics, Lee control, disturbances, output feedback.

``simulate(reference, ...)`` flies the robots of ``reference`` (a Plan, or any object with the
reference protocol of :mod:`cableplan.sim.reference`) on the *true* system (the planning one, or
another cable), each robot tracking its flatness-map reference with the geometric controller of
:mod:`cableplan.sim.control`, integrated by the RKMK4 scheme of :mod:`cableplan.sim.dynamics`.

Timing: the controller runs at every integration step ``dt`` (default 1 ms, zero-order hold;
``substeps`` integration steps per control step are possible).  The nominal reference is
evaluated once on the whole control grid.  The closed loop (controller + integrator) is one
CasADi function accumulated over chunks of steps, so Python runs once per chunk.

Cable-output feedback (paper, *Cable Manipulation Control*), ``feedback='integral'``: every
1/``feedback_rate`` s (100 Hz) the measured flat outputs y_m are compared with the plan,
``e = y_d - y_m``, the output references are corrected to ``y_d + K_I int e dt`` (first
derivative corrected by ``K_I e``; higher ones unchanged, as the correction is a slowly varying
integral) and pushed through the planning model's exact flatness map to get new robot references
(position, velocity, thrust vector, body rate, angular acceleration).  Between two updates the
robots follow the nominal reference plus the correction's effect, extrapolated linearly in
position.  Beware the chain's sensitivity (DESIGN): a correction of the outputs' *spacing* by a
fraction of a millimetre moves the robots by centimetres (the mismatch case below brings them
from 0.39 m to 0.31 m apart); ``min_robot_separation_m`` in the summary shows it.

Measured (tests/test_sim_closed_loop.py, c1 Table I cable, 1.5 m in 6 s): nominal output RMS
1e-6 m; with noise, light gusts, 20 ms motor lag and a 5 mm initial offset ~3 mm (the
light cable is wind-sensitive: 0.05 mN gusts per point alone give ~4 mm); with a cable
28 % softer and 30 % heavier than planned (6 s move + 20 s hover) open loop 48 mm, integral
feedback 14.6 mm (move alone 46 -> 29 mm, final 49 -> 0.3 mm).  Speed (scripts/bench_sim.py):
~25-30x real time on one loaded core, ~35 us per 1 ms step.

Divergence (NaN, a robot below the floor, a segment collapsed to less than ``collapse_ratio`` of
its rest length or torn beyond ``stretch_ratio``, a robot upside down, a robot more than
``max_error`` m from its reference) stops the run; the result says so (``diverged``, ``reason``).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, field, fields

import casadi as ca
import numpy as np

from ..errors import ProblemError
from ..model import CableSystem
from .control import REF_SIZE, Gains, lee_control
from .dynamics import Dynamics, expm_so3

__all__ = ["simulate", "SimResult", "Wind", "Noise", "InitialError", "Limits"]

NOISE_SIZE = 12  # per robot: position (3), velocity (3), attitude (3, rotation vector), rate (3)
OUT_SIZE = 5     # per robot: thrust command (saturated), torque (3), thrust before saturation


# -- disturbances ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Wind:
    """Wind as an external force on every cable point (robot points included).

    mean : (3,) N, constant part, per point.
    gust_std : N, standard deviation per axis of the gust, an Ornstein-Uhlenbeck process
        (first-order filtered white noise, stationary from t = 0, seeded), common to all points.
    gust_tau : s, correlation time of the gust.
    robot_factor : multiplier of the force at points held by a robot (a robot catches more air).
    """

    mean: tuple = (0.0, 0.0, 0.0)
    gust_std: float = 0.0
    gust_tau: float = 1.0
    robot_factor: float = 1.0

    def __post_init__(self):
        m = np.broadcast_to(np.asarray(self.mean, float), (3,))
        object.__setattr__(self, "mean", tuple(float(v) for v in m))
        if not (self.gust_std >= 0 and self.gust_tau > 0 and self.robot_factor >= 0):
            raise ValueError("wind: gust_std >= 0, gust_tau > 0, robot_factor >= 0 expected")

    def forces(self, steps: int, dt: float, system: CableSystem, rng) -> np.ndarray:
        """(steps, n, 3) force on every point, held over each step."""
        n = system.n
        g = np.zeros((steps, 3))
        if self.gust_std > 0:
            a = math.exp(-dt / self.gust_tau)
            b = self.gust_std * math.sqrt(1.0 - a * a)
            xi = rng.standard_normal((steps, 3))
            g[0] = self.gust_std * xi[0]
            for k in range(1, steps):  # exact discretization of the OU process
                g[k] = a * g[k - 1] + b * xi[k]
        f = np.asarray(self.mean)[None, :] + g
        scale = np.ones(n)
        for r in system.robots:
            scale[r.point - 1] = self.robot_factor
        return f[:, None, :] * scale[None, :, None]


@dataclass(frozen=True)
class Noise:
    """White Gaussian measurement noise (standard deviations, per axis, seeded).

    position (m), velocity (m/s), attitude (rad, rotation vector), body_rate (rad/s): what each
    robot's controller measures.  output (m): the measured flat output points used by the
    output feedback.
    """

    position: float = 0.0
    velocity: float = 0.0
    attitude: float = 0.0
    body_rate: float = 0.0
    output: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            if not getattr(self, f.name) >= 0:
                raise ValueError(f"noise.{f.name} must be >= 0")


@dataclass(frozen=True)
class InitialError:
    """Error of the initial state with respect to the reference (or true rest) start.

    shift : (3,) m, rigid translation of the whole system (cable and robots).
    robot_offset : (3,) m or {robot name: (3,)}, the robots alone (stretches the cable).
    velocity : (3,) m/s added to every point.
    attitude : (3,) rad rotation vector or {robot name: (3,)}; R = R0 exp(hat(a)).
    body_rate : (3,) rad/s added to every robot.
    """

    shift: tuple = (0.0, 0.0, 0.0)
    robot_offset: object = (0.0, 0.0, 0.0)
    velocity: tuple = (0.0, 0.0, 0.0)
    attitude: object = (0.0, 0.0, 0.0)
    body_rate: tuple = (0.0, 0.0, 0.0)

    def per_robot(self, key, name):
        v = getattr(self, key)
        if isinstance(v, dict):
            v = v.get(name, (0.0, 0.0, 0.0))
        return np.broadcast_to(np.asarray(v, float), (3,))

    def to_dict(self):
        def conv(v):
            if isinstance(v, dict):
                return {k: np.asarray(x, float).tolist() for k, x in v.items()}
            return np.asarray(v, float).tolist()
        return {f.name: conv(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class Limits:
    """When a run counts as diverged (stopped and reported).

    floor : z of the ground in m; None: the plan's ``constraints.floor``, else 0.
    collapse_ratio : a segment shorter than this fraction of its rest length (cable collapsed).
    stretch_ratio : a segment longer than this multiple of its rest length (cable torn).
    max_error : m, a robot this far from its reference has run away.
    max_tilt_deg : a robot tilted more than this (upside down).
    """

    floor: float | None = None
    collapse_ratio: float = 0.5
    stretch_ratio: float = 3.0
    max_error: float = 5.0
    max_tilt_deg: float = 90.0


def _coerce(cls, v, name):
    if v is None:
        return cls()
    if isinstance(v, cls):
        return v
    if isinstance(v, dict):
        allowed = {f.name for f in fields(cls)}
        bad = sorted(set(v) - allowed)
        if bad:
            raise TypeError(f"{name}: unknown keys {bad}; allowed: {sorted(allowed)}")
        return cls(**v)
    if cls is Wind and np.ndim(v) == 1:
        return Wind(mean=tuple(v))
    if cls is Noise and np.ndim(v) == 0:
        return Noise(position=float(v), output=float(v))
    raise TypeError(f"{name}: expected a {cls.__name__}, a dict or None, got {v!r}")


# -- result ----------------------------------------------------------------------------------
@dataclass
class SimResult:
    """A simulated run.  Arrays over the K+1 logged instants ``t`` (every control step).

    t (K+1,) s; P, V (K+1, n, 3) point positions/velocities; R (K+1, nR, 3, 3); W (K+1, nR, 3);
    thrust (K+1, nR) applied collective thrust, N; torque (K+1, nR, 3) applied, N m;
    thrust_cmd_unsat (K+1, nR) the controller's thrust before saturation;
    tension (K+1, S) true tensions (anchor segment first when anchored), N;
    outputs: output points; y_ref (K+1, n_out, 3) planned outputs;
    robot_ref (K+1, nR, 3) planned robot positions; robot_cmd (K+1, nR, 3) the references the
    robots were given (planned + output feedback correction); correction (K+1, n_out, 3)
    K_I int e dt.  ``summary`` is the dict written to summary.json.
    """

    t: np.ndarray
    P: np.ndarray
    V: np.ndarray
    R: np.ndarray
    W: np.ndarray
    thrust: np.ndarray
    torque: np.ndarray
    thrust_cmd_unsat: np.ndarray
    tension: np.ndarray
    outputs: tuple
    y_ref: np.ndarray
    robot_ref: np.ndarray
    robot_cmd: np.ndarray
    correction: np.ndarray
    system: CableSystem
    planning_system: CableSystem
    robot_names: tuple
    duration: float
    diverged: bool
    reason: str | None
    t_diverged: float | None
    settings: dict
    wall_time_s: float
    timing: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)

    @property
    def output_error(self) -> np.ndarray:
        """(K+1, n_out, 3) measured minus planned output positions (true, noise-free)."""
        idx = [q - 1 for q in self.outputs]
        return self.P[:, idx] - self.y_ref

    @property
    def robot_error(self) -> np.ndarray:
        idx = [r.point - 1 for r in self.system.robots]
        return self.P[:, idx] - self.robot_ref


# -- the compiled closed loop -----------------------------------------------------------------
def _closed_loop_function(dyn: Dynamics, planning: CableSystem, gains: Gains, h: float,
                          substeps: int) -> ca.Function:
    """One control step: measure (with noise), Lee control, ``substeps`` RKMK4 steps."""
    s = dyn.system
    L = dyn.layout
    nR = len(s.robots)
    x = ca.SX.sym("x", L.size)
    ref = ca.SX.sym("ref", REF_SIZE * nR)
    nz = ca.SX.sym("noise", NOISE_SIZE * nR)
    w = ca.SX.sym("wind", 3 * s.n)
    u_parts, y_parts = [], []
    for j, r in enumerate(s.robots):
        i = r.point - 1
        nj = nz[NOISE_SIZE * j:NOISE_SIZE * (j + 1)]
        pm = x[3 * i:3 * i + 3] + nj[0:3]
        vm = x[3 * s.n + 3 * i:3 * s.n + 3 * i + 3] + nj[3:6]
        Rm = ca.reshape(x[L.R(j)], 3, 3) @ expm_so3(nj[6:9])
        Wm = x[L.W(j)] + nj[9:12]
        f, M, fu = lee_control(pm, vm, Rm, Wm, ref[REF_SIZE * j:REF_SIZE * (j + 1)],
                               planning.point_mass_total(r.point), r.inertia, gains,
                               r.thrust_min, r.thrust_max)
        u_parts += [f, M]
        y_parts += [f, M, fu]
    u = ca.vertcat(*u_parts)
    xn = x
    for _ in range(substeps):
        xn = dyn.step_sym(xn, u, w, h / substeps)
    return ca.Function("closed_loop", [x, ref, nz, w], [xn, ca.vertcat(*y_parts)],
                       ["x", "ref", "noise", "wind"], ["x_next", "y"])


_MAP_CACHE: dict = {}


def _map_function(flatmap) -> ca.Function:
    """The flatness map at one instant as a CasADi function (the same jets as FlatMap.evaluate).

    Input: Taylor coefficients (``FlatMap.unpack`` layout).  Output: per robot (problem order)
    position (3), velocity (3), thrust vector (3), body rate (3), angular acceleration (3).
    """
    key = id(flatmap)
    hit = _MAP_CACHE.get(key)
    if hit is not None and hit[0] is flatmap:
        return hit[1]
    y = ca.SX.sym("y", flatmap.symbolic_inputs())
    pts, yaws = flatmap.unpack(y)
    J = flatmap.jets(pts, yaws)
    outs = []
    for r in flatmap.system.robots:
        Rj = J["robots"][r.name]
        Pj = J["P"][r.point]
        outs += [Pj.c[0], Pj.c[1], Rj["thrust_vector"].c[0], Rj["omega"].c[0],
                 Rj["alpha"].c[0]]
    f = ca.Function("flatmap_instant", [y], [ca.vertcat(*outs)])
    _MAP_CACHE[key] = (flatmap, f)
    return f


def _taylor_matrix(flatmap, point_derivs: dict, yaw_derivs: dict) -> np.ndarray:
    """(nc, N) Taylor coefficients in the FlatMap.unpack layout from derivatives at N instants."""
    K = flatmap.order
    fact = np.array([math.factorial(i) for i in range(K + 1)], float)
    N = next(iter(point_derivs.values())).shape[1]
    parts = []
    for q in flatmap.outputs:
        d = point_derivs[q] / fact[:, None, None]            # (K+1, N, 3)
        parts.append(np.transpose(d, (0, 2, 1)).reshape(3 * (K + 1), N))
    for r in flatmap.system.robots:
        d = yaw_derivs.get(r.name)
        parts.append(np.zeros((K + 1, N)) if d is None else d / fact[:, None])
    return np.concatenate(parts, axis=0)


def _feedback_block_function(step: ca.Function, flatmap, C: int, dt: float,
                             ki: np.ndarray) -> ca.Function:
    """One output-feedback period: measure, integrate, correct, map, then C control steps.

    Inputs: x, integ (3 n_out, the integral of e), coef (nominal Taylor coefficients at the
    period's start), refs (16 nR x C nominal robot references), noise (12 nR x C), wind
    (3n x C), out_noise (3 n_out).  Outputs: x_next, integ_next, states (nx x C),
    controller outputs (5 nR x C), robot position commands (3 nR x C), correction (3 n_out).
    """
    s = flatmap.system
    K = flatmap.order
    nR = len(s.robots)
    n_out = len(flatmap.outputs)
    fmap = _map_function(flatmap)
    loop = step.mapaccum("steps", C)
    nx = step.size1_in(0)
    x = ca.MX.sym("x", nx)
    integ = ca.MX.sym("integ", 3 * n_out)
    coef = ca.MX.sym("coef", flatmap.symbolic_inputs())
    refs = ca.MX.sym("refs", REF_SIZE * nR, C)
    nz = ca.MX.sym("noise", NOISE_SIZE * nR, C)
    wd = ca.MX.sym("wind", 3 * s.n, C)
    onz = ca.MX.sym("out_noise", 3 * n_out)
    stride = 3 * (K + 1)
    ym = ca.vertcat(*[x[3 * (q - 1):3 * q] for q in flatmap.outputs]) + onz
    yd = ca.vertcat(*[coef[a * stride:a * stride + 3] for a in range(n_out)])
    e = yd - ym
    integ1 = integ + e * (C * dt)
    kiv = ca.DM(np.tile(ki, n_out))
    corr = kiv * integ1
    dcorr = kiv * e
    pieces = []
    for a in range(n_out):
        pieces += [corr[3 * a:3 * a + 3], dcorr[3 * a:3 * a + 3], ca.MX.zeros(3 * (K - 1), 1)]
    pieces.append(ca.MX.zeros(coef.size1() - stride * n_out, 1))
    val = fmap(coef + ca.vertcat(*pieces))             # per robot: p, v, f, W, W' (15)
    nom = refs[:, 0]
    d_parts, dv_parts = [], []
    for j in range(nR):
        vj, rj = val[15 * j:15 * (j + 1)], nom[REF_SIZE * j:REF_SIZE * (j + 1)]
        d_parts += [vj[0:3] - rj[0:3], vj[3:6] - rj[3:6], vj[6:9] - rj[6:9], ca.MX(1, 1),
                    vj[9:12] - rj[10:13], vj[12:15] - rj[13:16]]
        dv_parts += [vj[3:6] - rj[3:6], ca.MX.zeros(REF_SIZE - 3, 1)]
    delta = ca.vertcat(*d_parts)
    dvel = ca.vertcat(*dv_parts)
    tau = ca.DM(np.arange(C) * dt).T
    refs_c = refs + ca.repmat(delta, 1, C) + ca.mtimes(dvel, tau)
    Xb, Yb = loop(x, refs_c, nz, wd)
    cmd = ca.vertcat(*[refs_c[REF_SIZE * j:REF_SIZE * j + 3, :] for j in range(nR)])
    return ca.Function("feedback_block", [x, integ, coef, refs, nz, wd, onz],
                       [Xb[:, C - 1], integ1, Xb, Yb, cmd, corr],
                       ["x", "integ", "coef", "refs", "noise", "wind", "out_noise"],
                       ["x_next", "integ_next", "states", "y", "cmd", "correction"])


# -- helpers -----------------------------------------------------------------------------------
class _Buffered:
    """Call a CasADi function on numpy arrays in place (no conversion copies).

    Each array must be C-contiguous float64 with as many entries as the CasADi argument;
    a (steps, size) C-order array is the column-major (size x steps) matrix CasADi expects.
    """

    def __init__(self, fun: ca.Function):
        self.fun = fun
        self.buf, self.trigger = fun.buffer()

    def __call__(self, args, outs):
        for i, a in enumerate(args):
            a = np.ascontiguousarray(a, dtype=float)
            if a.size != self.fun.numel_in(i):
                raise ValueError(f"{self.fun.name()}: input {i} has {a.size} entries, "
                                 f"expected {self.fun.numel_in(i)}")
            args[i] = a
            self.buf.set_arg(i, memoryview(a))
        for i, o in enumerate(outs):
            if not o.flags.c_contiguous or o.size != self.fun.numel_out(i):
                raise ValueError(f"{self.fun.name()}: output {i} buffer mismatch")
            self.buf.set_res(i, memoryview(o))
        self.trigger()


class _Progress:
    """Plain-text progress bar on stderr."""

    def __init__(self, total: float, enabled: bool, width: int = 30):
        self.total, self.enabled, self.width = total, enabled, width
        self.t0 = time.perf_counter()
        self.last = -1.0

    def update(self, t: float, force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self.last < 0.2:
            return
        self.last = now
        frac = min(max(t / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        nfill = int(round(frac * self.width))
        el = now - self.t0
        rtf = t / el if el > 0 else float("inf")
        sys.stderr.write(f"\rsimulate [{'#' * nfill}{'.' * (self.width - nfill)}] "
                         f"{100 * frac:5.1f}%  t={t:6.2f}/{self.total:.2f} s  "
                         f"{rtf:6.1f}x real time")
        sys.stderr.flush()

    def close(self, t: float):
        if self.enabled:
            self.update(t, force=True)
            sys.stderr.write("\n")
            sys.stderr.flush()


def _same_cable(a: CableSystem, b: CableSystem) -> bool:
    return (a.n == b.n and np.array_equal(a.masses, b.masses)
            and np.array_equal(a.rest_lengths, b.rest_lengths)
            and np.array_equal(a.stiffness, b.stiffness)
            and np.array_equal(a.damping, b.damping) and a.anchor == b.anchor
            and a.gravity == b.gravity and a.robots == b.robots)


def _check_true_system(planning: CableSystem, true: CableSystem):
    if true.n != planning.n:
        raise ProblemError("cable.points", f"{planning.n} points, as the planned cable (the "
                           "flat outputs and robots are numbered on it)", true.n)
    if (true.anchor is None) != (planning.anchor is None):
        raise ProblemError("cable.anchor", "an anchor exactly when the planned cable has one "
                           f"(planned: {'anchored' if planning.anchor else 'not anchored'})")
    if [(r.name, r.point) for r in true.robots] != [(r.name, r.point) for r in planning.robots]:
        raise ProblemError("robots", "the planned robots on the planned points")


def _rot_from_thrust(fvec, yaw):
    b3 = fvec / np.linalg.norm(fvec)
    b1d = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    b2 = np.cross(b3, b1d)
    b2 /= np.linalg.norm(b2)
    return np.column_stack([np.cross(b2, b3), b2, b3])


def _expm(v):
    v = np.asarray(v, float)
    a = np.linalg.norm(v)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(a) / a * K + (1 - math.cos(a)) / a ** 2 * (K @ K)


def _sample_grid(reference, t: np.ndarray, duration: float) -> dict:
    """``reference.sample(t)``, evaluated once for the instants after the plan's end (where
    the protocol says the reference is at rest) and broadcast."""
    inside = t <= duration
    if inside.all():
        return reference.sample(t)
    n_in = int(inside.sum())
    ts = np.append(t[inside], t[~inside][0])
    S = reference.sample(ts)
    src = np.minimum(np.arange(t.size), n_in)

    def expand(v):
        if isinstance(v, dict):
            return {k: expand(x) for k, x in v.items()}
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == ts.size:
            return v[src]
        return v

    out = expand(S)
    out["t"] = t
    return out


def _robot_refs(S: dict, system: CableSystem) -> np.ndarray:
    """(N, nR, REF_SIZE) controller references from a sampled reference."""
    N = S["p"].shape[0]
    out = np.zeros((N, len(system.robots), REF_SIZE))
    for j, r in enumerate(system.robots):
        Rr = S["robots"][r.name]
        out[:, j, 0:3] = S["p"][:, r.point - 1]
        out[:, j, 3:6] = S["v"][:, r.point - 1]
        out[:, j, 6:9] = Rr["thrust_vector"]
        out[:, j, 9] = Rr["yaw"]
        out[:, j, 10:13] = Rr["omega"]
        out[:, j, 13:16] = Rr["alpha"]
    return out


# -- the simulation ---------------------------------------------------------------------------
def simulate(reference, true_system: CableSystem | None = None, feedback: str | None = None,
             ki=0.2, dt: float = 1e-3, t_end: float | None = None, wind=None, noise=None,
             initial_error=None, motor_tau: float | None = None, seed: int = 0,
             gains: Gains | None = None, substeps: int = 1, feedback_rate: float = 100.0,
             limits: Limits | None = None, chunk: float = 0.5, progress: bool = False,
             ) -> SimResult:
    """Simulate the closed loop on ``reference`` (see the module docstring).

    Parameters
    ----------
    reference : a Plan or any object with ``system, flatmap, duration, output_derivs(t),
        sample(t)`` (physical time, at rest outside [0, duration]).
    true_system : the system flown (default: the planning one); same points, anchor and robots.
        Its robots' thrust limits apply.
    feedback : None (open loop on the cable: robots track the plan) or ``'integral'``.
    ki : K_I of the output feedback, 1/s (a number or a (3,) diagonal); paper: 0.2.
    dt : control and integration step, s.
    t_end : simulated time, s (default the plan's duration); past it the reference is at rest.
    wind : :class:`Wind`, a dict of its fields, a (3,) constant force per point, or None.
    noise : :class:`Noise`, a dict, a number (position and output std in m) or None.
    initial_error : :class:`InitialError`, a dict of its fields or None.
    motor_tau : s, first-order lag of thrust and torque (None: none).
    seed : seed of the wind gust and noise draws.
    gains : :class:`~cableplan.sim.control.Gains` (default Crazyflie-size).
    substeps : integration steps per control step.
    feedback_rate : Hz, the output feedback's update rate.
    limits : :class:`Limits` of divergence.
    chunk : s of simulated time per compiled call (open loop on the cable).
    progress : print a progress bar on stderr.
    """
    t_wall0 = time.perf_counter()
    planning = reference.system
    fm = reference.flatmap
    true = planning if true_system is None else true_system
    _check_true_system(planning, true)
    if feedback in ("none", "open", False):
        feedback = None
    if feedback not in (None, "integral"):
        raise ValueError(f"feedback must be None or 'integral', got {feedback!r}")
    ki = np.broadcast_to(np.asarray(ki, float), (3,)).copy()
    if np.any(ki < 0) or not np.all(np.isfinite(ki)):
        raise ValueError("ki must be >= 0")
    dt = float(dt)
    if not dt > 0:
        raise ValueError("dt must be > 0")
    substeps = int(substeps)
    if substeps < 1:
        raise ValueError("substeps must be >= 1")
    duration = float(reference.duration)
    t_end = duration if t_end is None else float(t_end)
    if not t_end > 0:
        raise ValueError("t_end must be > 0")
    wind = _coerce(Wind, wind, "wind")
    noise = _coerce(Noise, noise, "noise")
    ie = _coerce(InitialError, initial_error, "initial_error")
    limits = _coerce(Limits, limits, "limits")
    gains = Gains() if gains is None else gains
    rng = np.random.default_rng(seed)

    floor = limits.floor
    if floor is None:
        prob = getattr(reference, "problem", None)
        floor = getattr(prob, "floor", None) if prob is not None else None
        floor = 0.0 if floor is None else float(floor)

    K = int(round(t_end / dt))
    if K < 1:
        raise ValueError(f"t_end ({t_end:g} s) must be at least one step dt ({dt:g} s)")
    t = np.arange(K + 1) * dt
    nR, n = len(true.robots), true.n
    names = tuple(r.name for r in true.robots)

    # -- nominal reference on the whole grid, once -----------------------------------------
    S = _sample_grid(reference, t, duration)
    ref_nom = _robot_refs(S, planning)                     # (K+1, nR, 16)
    out_idx = [q - 1 for q in fm.outputs]
    y_ref = S["p"][:, out_idx].copy()                      # (K+1, n_out, 3)
    robot_ref = S["p"][:, [r.point - 1 for r in planning.robots]].copy()

    # -- initial state -----------------------------------------------------------------------
    dyn = Dynamics(true, motor_tau)
    L = dyn.layout
    P0 = S["p"][0].copy()
    V0 = S["v"][0].copy()
    R0 = np.stack([S["robots"][nm]["R"][0] for nm in names])
    W0 = np.stack([S["robots"][nm]["omega"][0] for nm in names])
    f0 = np.array([S["robots"][nm]["thrust"][0] for nm in names])
    M0 = np.stack([S["robots"][nm]["torque"][0] for nm in names])
    start_note = "plan"
    if not _same_cable(planning, true):
        at_rest = (np.abs(S["v"][0]).max() < 1e-9 and np.abs(S["acc"][0]).max() < 1e-9)
        if at_rest:
            from ..equilibrium import equilibrium_from_robots
            from ..errors import EquilibriumError
            try:
                P0 = equilibrium_from_robots(true, {nm: S["p"][0][true.robots[j].point - 1]
                                                    for j, nm in enumerate(names)},
                                             tension_min=None)
            except EquilibriumError as exc:
                raise ProblemError("cable", f"a true cable with a rest shape under the robots' "
                                   f"start positions ({exc})") from None
            V0 = np.zeros_like(P0)
            net = true.point_forces(P0, V0)
            for j, r in enumerate(true.robots):
                fv = -net[r.point - 1]
                R0[j] = _rot_from_thrust(fv, S["robots"][r.name]["yaw"][0])
                f0[j] = np.linalg.norm(fv)
            W0[:] = 0.0
            M0[:] = 0.0
            start_note = "true cable at rest under the planned robot start positions"
        else:
            start_note = "plan state (the plan does not start at rest)"
    P0 = P0 + np.asarray(ie.shift, float)
    V0 = V0 + np.asarray(ie.velocity, float)
    for j, r in enumerate(true.robots):
        P0[r.point - 1] += ie.per_robot("robot_offset", r.name)
        R0[j] = R0[j] @ _expm(ie.per_robot("attitude", r.name))
        W0[j] = W0[j] + np.asarray(ie.body_rate, float)
    motor0 = np.column_stack([f0, M0]) if L.motor_lag else None
    x0 = L.pack(P0, V0, R0, W0, motor0)

    # -- disturbances, drawn up front (reproducible) ----------------------------------------
    wind_f = wind.forces(K, dt, true, rng).reshape(K, 3 * n)
    nstd = np.repeat([noise.position, noise.velocity, noise.attitude, noise.body_rate], 3)
    if np.any(nstd > 0):
        meas_noise = rng.standard_normal((K, nR, NOISE_SIZE)) * nstd
    else:
        meas_noise = np.zeros((K, nR, NOISE_SIZE))
    meas_noise = meas_noise.reshape(K, nR * NOISE_SIZE)

    # -- compile the loop -------------------------------------------------------------------
    t_setup = time.perf_counter()
    step = _closed_loop_function(dyn, planning, gains, dt, substeps)
    n_out = len(fm.outputs)
    if feedback == "integral":
        C = int(round(1.0 / (feedback_rate * dt)))
        if C < 1 or abs(C * dt * feedback_rate - 1.0) > 1e-6:
            raise ValueError(f"1/feedback_rate ({1 / feedback_rate:g} s) must be a multiple "
                             f"of dt ({dt:g} s)")
        B = max(1, int(round(chunk / (C * dt))))
        block = _feedback_block_function(step, fm, C, dt, ki)
        run = block.mapaccum("feedback_loop", B, 2)
        steps = B * C
        fb_idx = np.arange(0, K + steps, C)          # block starts (padded past the end)
        pd_fb, yd_fb = reference.output_derivs(t[0] + fb_idx * dt)
        coef = _taylor_matrix(fm, pd_fb, yd_fb)       # (nc, blocks)
        fb_noise = rng.standard_normal((len(fb_idx), n_out * 3)) * noise.output
        integ = np.zeros(3 * n_out)
    else:
        steps = max(1, int(round(chunk / dt)))
        run = step.mapaccum("loop", steps)

    # per-step arrays padded by one chunk (the last chunk's extra steps are discarded);
    # rows are instants, C-order, i.e. exactly CasADi's column-major (size x steps) matrices
    Kp = K + steps

    def pad(a):
        a = np.ascontiguousarray(a[:K])
        return np.ascontiguousarray(np.concatenate(
            [a, np.repeat(a[-1:], Kp - K, axis=0)]).reshape(Kp, -1))

    refs_all = pad(ref_nom.reshape(K + 1, -1))
    noise_all = pad(meas_noise)
    wind_all = pad(wind_f)
    X = np.empty((Kp + 1, L.size))
    X[0] = x0
    Y = np.zeros((Kp + 1, nR * OUT_SIZE))
    cmd_all = np.zeros((Kp + 1, 3 * nR))
    runner = _Buffered(run)
    if feedback == "integral":
        coef_all = np.ascontiguousarray(coef.T)
        nb = coef_all.shape[0]
        xacc = np.zeros((B, L.size))
        iacc = np.zeros((B, 3 * n_out))
        corr_b = np.zeros((nb, 3 * n_out))

    bar = _Progress(t_end, progress)
    t_loop = time.perf_counter()
    diverged, reason, t_div = False, None, None
    seg_rest = true.rest_lengths
    k = 0
    K_eff = K
    while k < K:
        m = min(steps, K - k)
        with np.errstate(all="ignore"):
            if feedback == "integral":
                b0 = k // C
                runner([X[k], integ, coef_all[b0:b0 + B], refs_all[k:k + steps],
                        noise_all[k:k + steps], wind_all[k:k + steps], fb_noise[b0:b0 + B]],
                       [xacc, iacc, X[k + 1:k + 1 + steps], Y[k:k + steps],
                        cmd_all[k:k + steps], corr_b[b0:b0 + B]])
                integ = iacc[-1].copy()
            else:
                runner([X[k], refs_all[k:k + steps], noise_all[k:k + steps],
                        wind_all[k:k + steps]], [X[k + 1:k + 1 + steps], Y[k:k + steps]])
        bad = _first_divergence(X[k + 1:k + 1 + m], L, true, floor, limits,
                                robot_ref[k + 1:k + 1 + m], seg_rest)
        if bad is not None:
            j, why = bad
            K_eff = k + 1 + j
            diverged, t_div = True, float(t[K_eff])
            reason = f"{why} at t = {t_div:.3f} s"
            break
        k += m
        bar.update(t[k])
    if feedback == "integral":
        robot_cmd = cmd_all[:K + 1].reshape(K + 1, nR, 3)
        robot_cmd[K] = robot_cmd[K - 1]
        correction = np.repeat(corr_b, C, axis=0)[:K + 1].reshape(K + 1, n_out, 3)
        correction[K] = correction[K - 1]
    else:
        robot_cmd = robot_ref.copy()
        correction = np.zeros_like(y_ref)
    bar.close(t[K_eff])
    t_post = time.perf_counter()
    # trim to the simulated part
    sl = slice(0, K_eff + 1)
    X, Y = X[sl], Y[sl]
    if K_eff >= 1:
        Y[K_eff] = Y[K_eff - 1]
    st = L.unpack(X)
    Yr = Y.reshape(-1, nR, OUT_SIZE)
    if L.motor_lag:
        thrust = st["motor"][..., 0]
        torque = st["motor"][..., 1:4]
    else:
        thrust = Yr[..., 0].copy()
        torque = Yr[..., 1:4].copy()
    with np.errstate(all="ignore"):
        tension = true.tensions(st["P"])
    wall = time.perf_counter() - t_wall0
    timing = {"setup_s": t_setup - t_wall0, "compile_s": t_loop - t_setup,
              "loop_s": t_post - t_loop, "post_s": time.perf_counter() - t_post}
    settings = {
        "feedback": feedback or "none", "ki_1_per_s": ki.tolist(), "dt_s": dt,
        "substeps": substeps, "feedback_rate_Hz": feedback_rate if feedback else None,
        "t_end_s": t_end, "plan_duration_s": duration, "motor_tau_s": motor_tau,
        "seed": seed, "wind": asdict(wind), "noise": asdict(noise),
        "initial_error": ie.to_dict(), "gains": gains.to_dict(),
        "integrator": "RKMK4 (Runge-Kutta-Munthe-Kaas, order 4) on SO(3) x R^m, fixed step",
        "controller": "Lee-Leok-McClamroch 2010 geometric tracking, flatness feed-forward",
        "floor_m": floor, "true_cable_differs": not _same_cable(planning, true),
        "start": start_note,
        "true_cable": {"masses": true.masses.tolist(), "rest_lengths": true.rest_lengths.tolist(),
                       "stiffness": true.stiffness.tolist(), "damping": true.damping.tolist()},
    }
    res = SimResult(
        t=t[sl], P=st["P"], V=st["V"], R=st["R"], W=st["W"], thrust=thrust, torque=torque,
        thrust_cmd_unsat=Yr[..., 4].copy(), tension=tension, outputs=tuple(fm.outputs),
        y_ref=y_ref[sl], robot_ref=robot_ref[sl], robot_cmd=robot_cmd[sl],
        correction=correction[sl], system=true, planning_system=planning, robot_names=names,
        duration=duration, diverged=diverged, reason=reason, t_diverged=t_div,
        settings=settings, wall_time_s=wall, timing=timing)
    res.summary = summarize(res)
    return res


def _first_divergence(xs, L, system, floor, limits, robot_ref, seg_rest):
    """(index in xs, reason) of the first diverged state, or None."""
    st = L.unpack(xs)
    P = st["P"]
    checks = []
    finite = np.all(np.isfinite(xs), axis=1)
    if not finite.all():
        checks.append((int(np.argmin(finite)), "non-finite state (NaN or inf)"))
    with np.errstate(invalid="ignore"):
        for j, r in enumerate(system.robots):
            z = P[:, r.point - 1, 2]
            below = z < floor
            if below.any():
                i = int(np.argmax(below))
                checks.append((i, f"robot {r.name} crashed below the floor (z = {z[i]:.4f} m "
                                  f"< {floor:g} m)"))
            err = np.linalg.norm(P[:, r.point - 1] - robot_ref[:, j], axis=1)
            far = err > limits.max_error
            if far.any():
                i = int(np.argmax(far))
                checks.append((i, f"robot {r.name} ran away ({err[i]:.2f} m from its "
                                  "reference)"))
            cz = st["R"][:, j, 2, 2]
            flip = cz < math.cos(math.radians(limits.max_tilt_deg))
            if flip.any():
                i = int(np.argmax(flip))
                checks.append((i, f"robot {r.name} tilted beyond {limits.max_tilt_deg:g} deg"))
        d = np.linalg.norm(P[:, 1:] - P[:, :-1], axis=-1)  # (m, n-1)
        lengths, rest = d, seg_rest
        if system.anchor is not None:
            d0 = np.linalg.norm(P[:, 0] - np.asarray(system.anchor.position), axis=-1)
            lengths = np.column_stack([d0, d])
            rest = np.concatenate([[system.anchor.rest_length], seg_rest])
        first = 0 if system.anchor is not None else 1
        col = lengths < limits.collapse_ratio * rest
        if col.any():
            i = int(np.argmax(col.any(axis=1)))
            s = int(np.argmax(col[i])) + first
            checks.append((i, f"tension collapse: segment {s} compressed to "
                              f"{lengths[i, s - first]:.3f} m (rest {rest[s - first]:.3f} m)"))
        tear = lengths > limits.stretch_ratio * rest
        if tear.any():
            i = int(np.argmax(tear.any(axis=1)))
            s = int(np.argmax(tear[i])) + first
            checks.append((i, f"cable torn: segment {s} stretched to "
                              f"{lengths[i, s - first]:.3f} m (rest {rest[s - first]:.3f} m)"))
    if not checks:
        return None
    return min(checks, key=lambda c: c[0])


def _rms(a, axis=None):
    a = np.asarray(a)
    if a.size == 0:
        return None
    return float(np.sqrt(np.mean(a ** 2, axis=axis)))


def _min_separation(Pr: np.ndarray):
    """Smallest distance between two robots over the run (None with one robot)."""
    nR = Pr.shape[1]
    if nR < 2:
        return None
    d = [np.linalg.norm(Pr[:, a] - Pr[:, b], axis=-1).min()
         for a in range(nR) for b in range(a + 1, nR)]
    return float(min(d))


def summarize(res: SimResult) -> dict:
    """The summary dict (summary.json) of a run."""
    e = np.linalg.norm(res.output_error, axis=-1)      # (K+1, n_out)
    er = np.linalg.norm(res.robot_error, axis=-1)      # (K+1, nR)
    idx = [r.point - 1 for r in res.system.robots]
    ec = np.linalg.norm(res.P[:, idx] - res.robot_cmd, axis=-1)
    move = res.t <= res.duration + 1e-12
    after = ~move
    tilt = np.degrees(np.arccos(np.clip(res.R[..., 2, 2], -1, 1)))
    sat = (np.abs(res.thrust_cmd_unsat - res.thrust) > 1e-12) if not res.settings[
        "motor_tau_s"] else (res.thrust_cmd_unsat > np.array(
            [r.thrust_max for r in res.system.robots])) | (res.thrust_cmd_unsat < np.array(
                [r.thrust_min for r in res.system.robots]))
    sim_t = float(res.t[-1]) if res.t.size else 0.0
    last = res.t >= res.t[-1] - 1.0
    fin = lambda v: None if v is None or not np.isfinite(v) else float(v)  # noqa: E731
    out = {
        "output_rms_m": fin(_rms(e)),
        "output_max_m": fin(float(np.max(e))) if e.size else None,
        "robot_rms_m": fin(_rms(er)),
        "robot_max_m": fin(float(np.max(er))) if er.size else None,
        "min_tension_N": fin(float(np.min(res.tension))),
        "max_tension_N": fin(float(np.max(res.tension))),
        "max_thrust_N": fin(float(np.max(res.thrust))),
        "min_thrust_N": fin(float(np.min(res.thrust))),
        "diverged": bool(res.diverged),
        "reason": res.reason,
        "t_diverged_s": res.t_diverged,
        "output_rms_per_point_m": {str(q): fin(_rms(e[:, a])) for a, q in
                                   enumerate(res.outputs)},
        "output_rms_move_m": fin(_rms(e[move])),
        "output_rms_after_m": fin(_rms(e[after])) if after.any() else None,
        "output_error_final_m": fin(float(np.mean(e[last]))) if e.size else None,
        "robot_tracking_rms_m": fin(_rms(ec)),
        "max_tilt_deg": fin(float(np.max(tilt))),
        "thrust_saturated_fraction": float(np.mean(sat)),
        "min_robot_z_m": fin(float(np.min(res.P[:, idx, 2]))),
        "min_robot_separation_m": fin(_min_separation(res.P[:, idx])),
        "min_point_z_m": fin(float(np.min(res.P[..., 2]))),
        "simulated_s": sim_t,
        "wall_time_s": res.wall_time_s,
        "real_time_factor": sim_t / res.wall_time_s if res.wall_time_s > 0 else None,
        "timing_s": dict(res.timing),
        "settings": res.settings,
    }
    return out
