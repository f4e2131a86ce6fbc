"""Cable-output feedback (paper, *Cable Manipulation Control*): the compiled feedback period.

``feedback='integral'``: every 1/``feedback_rate`` s the measured flat outputs y_m are compared
with the plan, ``e = y_d - y_m``, the output references are corrected to ``y_d + K_I int e dt``
(first derivative corrected by ``K_I e``; higher ones unchanged) and pushed through the planning
model's exact flatness map (:func:`map_function`) to get new robot references; between two
updates the robots follow the nominal reference plus the correction's effect, extrapolated
linearly in position.  :func:`feedback_block_function` is one such period followed by its C
control steps, :class:`FeedbackChunks` drives chunks of B periods for
:func:`cableplan.sim.loop.run_loop`.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .control import REF_SIZE
from .loop import NOISE_SIZE

__all__ = ["map_function", "taylor_matrix", "feedback_block_function", "FeedbackChunks"]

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


def feedback_block_function(step: ca.Function, flatmap, C: int, dt: float,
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
    fmap = map_function(flatmap)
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



class FeedbackChunks:
    """Chunks of B feedback periods of C control steps each, for :func:`run_loop`.

    Parameters
    ----------
    step : the control step (:func:`~cableplan.sim.loop.closed_loop_function`).
    reference : the reference protocol object (its ``output_derivs``).
    t0 : s, the first instant; K : number of control steps; dt : s.
    chunk : s of simulated time per compiled call; feedback_rate : Hz; ki : (3,) 1/s.
    out_noise_std : m, noise of the measured outputs; rng : numpy Generator (drawn here).
    """

    def __init__(self, step: ca.Function, reference, t0: float, K: int, dt: float,
                 chunk: float, feedback_rate: float, ki: np.ndarray, out_noise_std: float,
                 rng):
        fm = reference.flatmap
        C = int(round(1.0 / (feedback_rate * dt)))
        if C < 1 or abs(C * dt * feedback_rate - 1.0) > 1e-6:
            raise ValueError(f"1/feedback_rate ({1 / feedback_rate:g} s) must be a multiple "
                             f"of dt ({dt:g} s)")
        B = max(1, int(round(chunk / (C * dt))))
        self.C, self.B, self.steps = C, B, B * C
        self.n_out = len(fm.outputs)
        self.nx = step.size1_in(0)
        self.ny = step.size1_out(1)
        self.nR = step.size1_in(1) // REF_SIZE
        block = feedback_block_function(step, fm, C, dt, ki)
        self.run = block.mapaccum("feedback_loop", B, 2)
        fb_idx = np.arange(0, K + self.steps, C)      # block starts (padded past the end)
        pd_fb, yd_fb = reference.output_derivs(t0 + fb_idx * dt)
        self.coef = np.ascontiguousarray(taylor_matrix(fm, pd_fb, yd_fb).T)  # (blocks, nc)
        self.out_noise = rng.standard_normal((len(fb_idx), self.n_out * 3)) * out_noise_std
        self.integ = np.zeros(3 * self.n_out)
        self._xacc = np.zeros((B, self.nx))
        self._iacc = np.zeros((B, 3 * self.n_out))

    def allocate(self, Kp: int) -> list:
        """[robot position commands (Kp+1, 3 nR), corrections (blocks, 3 n_out)]."""
        return [np.zeros((Kp + 1, 3 * self.nR)), np.zeros((self.coef.shape[0], 3 * self.n_out))]

    def advance(self, runner, k: int, X, Y, ins: list, extra: list):
        """Run the chunk of B periods starting at step k (a multiple of C) in place."""
        b0, B, steps = k // self.C, self.B, self.steps
        refs, noise, wind = ins
        cmd, corr = extra
        runner([X[k], self.integ, self.coef[b0:b0 + B], refs[k:k + steps], noise[k:k + steps],
                wind[k:k + steps], self.out_noise[b0:b0 + B]],
               [self._xacc, self._iacc, X[k + 1:k + 1 + steps], Y[k:k + steps],
                cmd[k:k + steps], corr[b0:b0 + B]])
        self.integ = self._iacc[-1].copy()

    def commands(self, extra: list, K: int):
        """(robot position commands (K+1, nR, 3), corrections (K+1, n_out, 3)) per instant."""
        cmd, corr = extra
        robot_cmd = cmd[:K + 1].reshape(K + 1, self.nR, 3)
        robot_cmd[K] = robot_cmd[K - 1]
        correction = np.repeat(corr, self.C, axis=0)[:K + 1].reshape(K + 1, self.n_out, 3)
        correction[K] = correction[K - 1]
        return robot_cmd, correction
