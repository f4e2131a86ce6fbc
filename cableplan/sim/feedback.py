"""Cable-output feedback (paper, *Cable Manipulation Control*): the compiled feedback period.

Every 1/``rate`` s (100 Hz) the measured flat outputs y_m are compared with the plan,
``e = y_d - y_m``, a correction ``c`` of the output references is integrated, and the corrected
references go through the planning model's exact flatness map (jets: the correction is a
piecewise-linear function of time, so its jet is ``(c, dc/dt, 0, ...)``; no finite
differences) to give new robot references (position, velocity, thrust vector, body rate,
angular acceleration).  Between two updates the robots follow the nominal reference plus the
correction's effect, extrapolated linearly in position.  Modes (:class:`~.options.Feedback`):

``integral`` (default, well-posed)
    * *realizable directions*: ``dc/dt = K_I W e`` with ``W = (I + (A / a^2)^2)^-1``,
      ``A = (n_out / n_R) J^T J`` and ``J`` the Jacobian (CasADi AD) of the robots' positions
      with respect to the output positions at the nominal reference.  A direction of the
      outputs that needs robot motion ``s`` per unit (``s^2`` an eigenvalue of A; a common
      translation has s = 1) is integrated with weight ``1 / (1 + (s / a)^4)``: the common
      translation fully, the spacing's direction (s ~ 1-3) mostly, the spacing's *length* (c1:
      s ~ 100, a tension the chain can only change by moving the robots a metre per
      centimetre, or not at all when the true cable is longer) not at all; ``a`` is
      ``amplification`` (4).
    * *rate limit* ``|dc_q/dt| <= rate_limit`` and *bound* ``|c_q| <= max_correction`` for
      every output q (the whole vector is scaled, its direction kept).
    * *guard*: the candidate's corrected reference is evaluated by the exact map and its
      margins (:mod:`.guard`: planning-model tensions >= tension_min, thrust and tilt within
      the robots' limits, robot separation >= the minimum) must be >= min(0, the plan's own
      margins), and no robot reference may move more than ``robot_rate_limit`` T relative
      to the nominal within the period T.  Otherwise the previous correction is held (rate
      0; same checks), else it is shrunk (by ``shrink``, or less so that the robots' offsets
      shrink at most at ``robot_rate_limit``; margins checked), else the nominal reference
      is used (no correction).  The accepted correction is the integrator's state
      (anti-windup: it never integrates past what the guard accepts).
``integral-literal`` (the paper's equation)
    ``p_{i+2}^d = p_{i+1}^d + F_{i+1}^d / k_{i+1} - l_{i+1} F_{i+1}^d / |F_{i+1}^d| +
    K_I int e_{i+1}``: the integral of each output's error is added to the point the map
    computes next from that output's equation (``FlatMap.jets(offsets=...)``), unguarded.
``integral-outputs``
    each output's reference corrected by ``K_I int e`` on its own, unguarded.

:func:`feedback_block_function` is one period followed by its C control steps,
:class:`FeedbackChunks` drives compiled chunks of B periods for
:func:`cableplan.sim.loop.run_loop`.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..jets import Jet
from .control import REF_SIZE
from .firmware import SETPOINT_SIZE
from .guard import GuardLimits, margins_jets, margins_sampled
from .loop import NOISE_SIZE

__all__ = ["map_function", "taylor_matrix", "corrected_map_function", "realizable_function",
           "feedback_block_function", "feedback_chunk_function", "FeedbackChunks", "STATUS"]

#: guard status per feedback period: the integrated candidate accepted, the previous correction
#: held, the previous correction shrunk, the nominal reference (no correction)
STATUS = ("accepted", "held", "shrunk", "nominal")
_MAP_CACHE: dict = {}


def map_function(flatmap) -> ca.Function:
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
    f = ca.Function("flatmap_instant", [y], [_robot_values(flatmap, flatmap.jets(pts, yaws))])
    _MAP_CACHE[key] = (flatmap, f)
    return f


def _robot_values(flatmap, J):
    outs = []
    for r in flatmap.system.robots:
        Rj = J["robots"][r.name]
        Pj = J["P"][r.point]
        outs += [Pj.c[0], Pj.c[1], Rj["thrust_vector"].c[0], Rj["omega"].c[0],
                 Rj["alpha"].c[0]]
    return ca.vertcat(*outs)


def taylor_matrix(flatmap, point_derivs: dict, yaw_derivs: dict) -> np.ndarray:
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


def corrected_map_function(flatmap, limits: GuardLimits, literal: bool) -> ca.Function:
    """(y, c, r) -> (robot values, margins): the map at nominal coefficients ``y`` with the
    correction ``c`` (3 n_out, m) changing at rate ``r`` (m/s), added to the outputs or, with
    ``literal``, to the point computed next from each output (the paper's equation)."""
    K = flatmap.order
    n_out = len(flatmap.outputs)
    y = ca.SX.sym("y", flatmap.symbolic_inputs())
    c = ca.SX.sym("c", 3 * n_out)
    r = ca.SX.sym("r", 3 * n_out)
    zero = ca.SX.zeros(3, 1)
    if literal:
        pts, yaws = flatmap.unpack(y)
        offsets = {q: Jet([c[3 * a:3 * a + 3], r[3 * a:3 * a + 3]] + [zero] * (K - 1))
                   for a, q in enumerate(flatmap.outputs)}
        J = flatmap.jets(pts, yaws, offsets=offsets)
    else:
        stride = 3 * (K + 1)
        pieces = []
        for a in range(n_out):
            pieces += [c[3 * a:3 * a + 3], r[3 * a:3 * a + 3], ca.SX.zeros(3 * (K - 1), 1)]
        pieces.append(ca.SX.zeros(y.numel() - stride * n_out, 1))
        pts, yaws = flatmap.unpack(y + ca.vertcat(*pieces))
        J = flatmap.jets(pts, yaws)
    return ca.Function("corrected_map", [y, c, r],
                       [_robot_values(flatmap, J), margins_jets(J, flatmap.system, limits)],
                       ["y", "c", "r"], ["values", "margins"])


def realizable_function(flatmap, amplification: float) -> ca.Function:
    """(y, e) -> W e: the output error weighted by what the chain realizes (module docstring).

    ``J`` = d(robot positions)/d(output positions) at the coefficients ``y``, by CasADi's AD of
    the map's position jets (only the orders the positions need)."""
    K = flatmap.order
    n_out, nR = len(flatmap.outputs), len(flatmap.system.robots)
    y = ca.SX.sym("y", flatmap.symbolic_inputs())
    e = ca.SX.sym("e", 3 * n_out)
    pts, yaws = flatmap.unpack(y)
    J = flatmap.jets(pts, yaws)
    pos = ca.vertcat(*[J["P"][r.point].c[0] for r in flatmap.system.robots])
    idx = [a * 3 * (K + 1) + i for a in range(n_out) for i in range(3)]
    Jac = ca.jacobian(pos, ca.vertcat(*[y[i] for i in idx]))
    A = (n_out / nR) * (Jac.T @ Jac) / amplification ** 2
    M = ca.SX.eye(3 * n_out) + A @ A
    return ca.Function("realizable", [y, e], [ca.solve(M, e)], ["y", "e"], ["We"])


def _scale_to(v, n_out, bound):
    """v (3 n_out) scaled so that no output's 3-vector exceeds ``bound`` in norm."""
    norms = ca.vertcat(*[ca.norm_2(v[3 * a:3 * a + 3]) for a in range(n_out)])
    big = ca.mmax(norms)
    return v * ca.fmin(1.0, bound / (big + 1e-300)), big > bound


def feedback_block_function(step: ca.Function, flatmap, C: int, dt: float, fb,
                            limits: GuardLimits, stream_masses=None) -> ca.Function:
    """One output-feedback period: measure, integrate, guard, map, then C control steps.

    Inputs: x, z (the feedback's state: correction c (3 n_out, m) then the robot reference
    offsets from the nominal d (3 nR, m)), coef (nominal Taylor coefficients at the period's
    start), floor (the guard's margin floors, min(0, nominal margins)), nom (16 nR, the
    plan's robot references at the period's start), refs (what each step's controllers get,
    nominal: 16 nR x C references, or with ``stream_masses`` SETPOINT_SIZE nR x C onboard
    setpoints),
    noise (12 nR x C), wind (3n x C), out_noise (3 n_out), theta (the true cable's numbers).
    Outputs: x_next, z_next, states (nx x C), controller outputs (5 nR x C), robot position
    commands (3 nR x C), correction (3 n_out), status (index in :data:`STATUS`).

    ``stream_masses`` (nR,) kg: the step is the onboard one
    (:func:`~cableplan.sim.onboard.onboard_step_function`) flying the ``cmdFullState`` stream
    of ``robots/NAME.csv``; the correction is added to each packet's position, velocity and
    acceleration setpoint (``a_cmd`` changed by the corrected thrust vector's change over the
    export's mass, as ``ax_cmd`` is defined), unquantized and without the radio latency.
    """
    s = flatmap.system
    K = flatmap.order
    nR = len(s.robots)
    n_out = len(flatmap.outputs)
    mode = fb.mode
    cmap = corrected_map_function(flatmap, limits, mode == "integral-literal")
    loop = step.mapaccum("steps", C)
    nx = step.size1_in(0)
    x = ca.MX.sym("x", nx)
    z = ca.MX.sym("z", 3 * n_out + 3 * nR)
    coef = ca.MX.sym("coef", flatmap.symbolic_inputs())
    nm = cmap.size1_out(1)
    floor = ca.MX.sym("floor", nm)
    nom = ca.MX.sym("nom", REF_SIZE * nR)
    size = REF_SIZE if stream_masses is None else SETPOINT_SIZE
    refs = ca.MX.sym("refs", size * nR, C)
    nz = ca.MX.sym("noise", NOISE_SIZE * nR, C)
    wd = ca.MX.sym("wind", 3 * s.n, C)
    onz = ca.MX.sym("out_noise", 3 * n_out)
    th = ca.MX.sym("theta", step.size1_in(4))
    T = C * dt
    stride = 3 * (K + 1)
    ym = ca.vertcat(*[x[3 * (q - 1):3 * q] for q in flatmap.outputs]) + onz
    yd = ca.vertcat(*[coef[a * stride:a * stride + 3] for a in range(n_out)])
    e = yd - ym
    kiv = ca.DM(np.tile(np.asarray(fb.ki, float), n_out))
    c = z[:3 * n_out]
    zeros = ca.MX.zeros(3 * n_out, 1)
    if mode == "integral":
        d_prev = z[3 * n_out:]
        rate = kiv * realizable_function(flatmap, fb.amplification)(coef, e)
        rate, _ = _scale_to(rate, n_out, fb.rate_limit)
        c1, clipped = _scale_to(c + T * rate, n_out, fb.max_correction)
        rate = ca.if_else(clipped, zeros, rate)
        d_big = ca.mmax(ca.vertcat(*[ca.norm_2(d_prev[3 * j:3 * j + 3]) for j in range(nR)]))
        beta = ca.fmax(fb.shrink, 1.0 - fb.robot_rate_limit * T / (d_big + 1e-300))
        cands = [(c1, rate, True), (c, zeros, True), (beta * c, zeros, False)]
        val, c_acc, d_acc, status = _nominal_values(nom, nR), zeros, ca.MX.zeros(3 * nR, 1), 3
        for i in reversed(range(len(cands))):         # the first acceptable one wins
            ci, ri, step_checked = cands[i]
            vi, mi = cmap(coef, ci, ri)
            di = _offsets(vi, nom, nR)
            ok = ca.mmin(mi - floor) >= 0
            if step_checked:   # robot references move at most robot_rate_limit
                jump = ca.mmax(ca.vertcat(*[ca.norm_2(di[3 * j:3 * j + 3] - d_prev[3 * j:3 * j + 3])
                                            for j in range(nR)]))
                ok = ca.logic_and(ok, jump <= fb.robot_rate_limit * T * (1 + 1e-9) + 1e-12)
            val = ca.if_else(ok, vi, val)
            c_acc = ca.if_else(ok, ci, c_acc)
            d_acc = ca.if_else(ok, di, d_acc)
            status = ca.if_else(ok, i, status)
    else:
        rate = kiv * e
        c_acc = c + T * rate
        val, _ = cmap(coef, c_acc, rate)
        d_acc = _offsets(val, nom, nR)
        status = ca.MX(0)
    z_next = ca.vertcat(c_acc, d_acc)
    d_parts, dv_parts = [], []
    for j in range(nR):
        vj, rj = val[15 * j:15 * (j + 1)], nom[REF_SIZE * j:REF_SIZE * (j + 1)]
        dp, dv, df = vj[0:3] - rj[0:3], vj[3:6] - rj[3:6], vj[6:9] - rj[6:9]
        if stream_masses is None:
            d_parts += [dp, dv, df, ca.MX(1, 1), vj[9:12] - rj[10:13], vj[12:15] - rj[13:16]]
        else:       # position, velocity, acceleration setpoint; jerk, yaw, body rates as sent
            d_parts += [dp, dv, df / float(stream_masses[j]),
                        ca.MX.zeros(SETPOINT_SIZE - 9, 1)]
        dv_parts += [dv, ca.MX.zeros(size - 3, 1)]
    delta = ca.vertcat(*d_parts)
    dvel = ca.vertcat(*dv_parts)
    tau = ca.DM(np.arange(C) * dt).T
    refs_c = refs + ca.repmat(delta, 1, C) + ca.mtimes(dvel, tau)
    Xb, Yb = loop(x, refs_c, nz, wd, ca.repmat(th, 1, C))
    cmd = ca.vertcat(*[refs_c[size * j:size * j + 3, :] for j in range(nR)])
    return ca.Function("feedback_block", [x, z, coef, floor, nom, refs, nz, wd, onz, th],
                       [Xb[:, C - 1], z_next, Xb, Yb, cmd, c_acc, status],
                       ["x", "z", "coef", "floor", "nom", "refs", "noise", "wind",
                        "out_noise", "theta"],
                       ["x_next", "z_next", "states", "y", "cmd", "correction", "status"])


def _offsets(val, nom, nR):
    """(3 nR) robot reference positions of the corrected map's values minus the nominal."""
    return ca.vertcat(*[val[15 * j:15 * j + 3] - nom[REF_SIZE * j:REF_SIZE * j + 3]
                        for j in range(nR)])


def _nominal_values(nom, nR):
    """The nominal references in the corrected map's value layout (p, v, f, W, W')."""
    parts = []
    for j in range(nR):
        rj = nom[REF_SIZE * j:REF_SIZE * (j + 1)]
        parts += [rj[0:3], rj[3:6], rj[6:9], rj[10:13], rj[13:16]]
    return ca.vertcat(*parts)


def feedback_chunk_function(step, flatmap, C: int, B: int, dt: float, fb,
                            limits: GuardLimits, stream_masses=None) -> ca.Function:
    """B feedback periods in one Function: (x, z, coef (nc x B), floor (m x B), nom (16 nR x
    B), refs, noise, wind (one column per step, B C), out_noise (3 n_out x B), theta) -> (x
    after each period, z after each period, states, y, cmd (per step), correction, status
    (per period))."""
    block = feedback_block_function(step, flatmap, C, dt, fb, limits, stream_masses)
    acc = block.mapaccum("feedback_loop", B, 2)
    ins = [ca.MX.sym(block.name_in(i), block.size1_in(i), block.size2_in(i) * B)
           for i in range(2, 9)]
    x = ca.MX.sym("x", block.size1_in(0))
    z = ca.MX.sym("z", block.size1_in(1))
    th = ca.MX.sym("theta", block.size1_in(9))
    outs = acc(x, z, *ins, ca.repmat(th, 1, B))
    return ca.Function("feedback_chunk", [x, z, *ins, th], list(outs),
                       ["x", "z", "coef", "floor", "nom", "refs", "noise", "wind",
                        "out_noise", "theta"],
                       ["x_next", "z_next", "states", "y", "cmd", "correction", "status"])


class FeedbackChunks:
    """Chunks of B feedback periods of C control steps each, for :func:`run_loop`.

    Parameters
    ----------
    make_step : callable returning the control step (:func:`~.loop.closed_loop_function`).
    spec : :func:`~.codegen.describe` of what the step bakes in (the compile cache's key).
    reference : the reference protocol object (its ``output_derivs``).
    t0 : s, the first instant; K : number of control steps; dt : s.
    chunk : s of simulated time per compiled call; fb : :class:`~.options.Feedback`.
    limits : :class:`~.guard.GuardLimits`.
    out_noise_std : m, noise of the measured outputs; rng : numpy Generator (drawn here).
    ref_nom : (K+1, nR, REF_SIZE) the plan's robot references on the grid.
    stream_masses : (nR,) kg with the onboard step on the fullstate stream (see
        :func:`feedback_block_function`), else None.
    """

    def __init__(self, make_step, spec: str, reference, t0: float, K: int, dt: float,
                 chunk: float, fb, limits: GuardLimits, out_noise_std: float, rng,
                 ref_nom: np.ndarray, compile=None, stream_masses=None):
        from .codegen import compiled_function, describe
        fm = reference.flatmap
        C = int(round(1.0 / (fb.rate * dt)))
        if C < 1 or abs(C * dt * fb.rate - 1.0) > 1e-6:
            raise ValueError(f"1/feedback_rate ({1 / fb.rate:g} s) must be a multiple "
                             f"of dt ({dt:g} s)")
        B = max(1, int(round(chunk / (C * dt))))
        self.C, self.B, self.steps = C, B, B * C
        self.n_out = len(fm.outputs)
        code = {k: v for k, v in fb.to_dict().items() if k not in ("start", "settle")}
        fspec = describe(spec, fm.system, fm.outputs, C, B, dt, code, limits, stream_masses)
        self.run = compiled_function(
            "feedback_chunk",
            lambda: feedback_chunk_function(make_step(), fm, C, B, dt, fb, limits,
                                            stream_masses), fspec, compile)
        self.nx = self.run.size1_in(0)
        self.nR = self.run.size1_in(4) // REF_SIZE
        self.ny = self.run.size1_out(3)
        fb_idx = np.arange(0, K + self.steps, C)      # block starts (padded past the end)
        self.nom = np.ascontiguousarray(
            ref_nom[np.minimum(fb_idx, K)].reshape(len(fb_idx), -1))
        pd_fb, yd_fb = reference.output_derivs(t0 + fb_idx * dt)
        self.coef = np.ascontiguousarray(taylor_matrix(fm, pd_fb, yd_fb).T)  # (blocks, nc)
        with np.errstate(all="ignore"):
            nominal = margins_sampled(fm.evaluate(pd_fb, yd_fb), fm.system, limits)
        self.floor = np.ascontiguousarray(np.minimum(np.nan_to_num(nominal, nan=0.0), 0.0))
        self.out_noise = rng.standard_normal((len(fb_idx), self.n_out * 3)) * out_noise_std
        self.z = np.zeros(3 * self.n_out + 3 * self.nR)
        self._xacc = np.zeros((B, self.nx))
        self._zacc = np.zeros((B, self.z.size))

    def allocate(self, Kp: int) -> list:
        """[robot position commands (Kp+1, 3 nR), corrections (blocks, 3 n_out),
        guard status (blocks,)]."""
        nb = self.coef.shape[0]
        return [np.zeros((Kp + 1, 3 * self.nR)), np.zeros((nb, 3 * self.n_out)),
                np.zeros(nb)]

    def advance(self, runner, k: int, X, Y, ins: list, extra: list, const=()):
        """Run the chunk of B periods starting at step k (a multiple of C) in place."""
        b0, B, steps = k // self.C, self.B, self.steps
        refs, noise, wind = ins
        cmd, corr, status = extra
        runner([X[k], self.z, self.coef[b0:b0 + B], self.floor[b0:b0 + B],
                self.nom[b0:b0 + B], refs[k:k + steps], noise[k:k + steps], wind[k:k + steps],
                self.out_noise[b0:b0 + B], *const],
               [self._xacc, self._zacc, X[k + 1:k + 1 + steps], Y[k:k + steps],
                cmd[k:k + steps], corr[b0:b0 + B], status[b0:b0 + B]])
        self.z = self._zacc[-1].copy()

    def commands(self, extra: list, K: int):
        """(robot position commands (K+1, nR, 3), corrections (K+1, n_out, 3)) per instant."""
        cmd, corr, _ = extra
        robot_cmd = cmd[:K + 1].reshape(K + 1, self.nR, 3)
        robot_cmd[K] = robot_cmd[K - 1]
        correction = np.repeat(corr, self.C, axis=0)[:K + 1].reshape(K + 1, self.n_out, 3)
        correction[K] = correction[K - 1]
        return robot_cmd, correction

    def guard_counts(self, extra: list, k0: int, K: int) -> dict:
        """{status: number of feedback periods} over the steps k0..K."""
        status = extra[2][k0 // self.C:max(k0 // self.C + 1, -(-K // self.C))]
        return {nm: int(np.sum(status == i)) for i, nm in enumerate(STATUS)}
