"""The stepping loop: one compiled closed-loop control step, accumulated over chunks of steps.

:func:`closed_loop_function` is one control step as a CasADi function (measure with noise, each
robot's Lee controller, ``substeps`` RKMK4 integration steps); CasADi's ``mapaccum`` repeats it
over a chunk, so Python runs once per chunk.  :func:`run_loop` drives the chunks, in place on
preallocated numpy arrays, checks each chunk for divergence and stops at the first diverged
state.  The output-feedback variant of a chunk is in :mod:`cableplan.sim.feedback`.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model import CableSystem
from .control import REF_SIZE, Gains, lee_control
from .dynamics import Dynamics, expm_so3

__all__ = ["closed_loop_function", "chunk_function", "plant_spec", "nominal_chunk",
           "measured_state", "run_loop", "LoopRun", "Buffered", "Progress", "NOISE_SIZE",
           "OUT_SIZE"]

NOISE_SIZE = 12  # per robot: position (3), velocity (3), attitude (3, rotation vector), rate (3)
OUT_SIZE = 5     # per robot: thrust command (saturated), torque (3), thrust before saturation


def measured_state(x, L, system, j: int, nz):
    """(position, velocity, attitude, body rate) of robot j as measured: the plant state ``x``
    (layout L) plus the noise ``nz`` (NOISE_SIZE per robot), symbolic."""
    i = system.robots[j].point - 1
    nj = nz[NOISE_SIZE * j:NOISE_SIZE * (j + 1)]
    n = system.n
    return (x[3 * i:3 * i + 3] + nj[0:3], x[3 * n + 3 * i:3 * n + 3 * i + 3] + nj[3:6],
            ca.reshape(x[L.R(j)], 3, 3) @ expm_so3(nj[6:9]), x[L.W(j)] + nj[9:12])


def closed_loop_function(dyn: Dynamics, planning: CableSystem, gains: Gains, h: float,
                         substeps: int) -> ca.Function:
    """One control step: measure (with noise), Lee control, ``substeps`` RKMK4 steps.

    The function maps ``x`` (plant state, ``dyn.layout``), ``ref`` (REF_SIZE nR references),
    ``noise`` (NOISE_SIZE nR measurement errors), ``wind`` (3n forces, N) and ``theta`` (the
    true cable's numbers, ``dyn.cable_values()``) to ``x_next`` and ``y`` (OUT_SIZE nR:
    thrust (N), torque (N m), thrust before saturation (N)).  The controllers use the planning
    model's masses (``planning``); ``h`` is the step in s.
    """
    s = dyn.system
    L = dyn.layout
    nR = len(s.robots)
    x = ca.SX.sym("x", L.size)
    ref = ca.SX.sym("ref", REF_SIZE * nR)
    nz = ca.SX.sym("noise", NOISE_SIZE * nR)
    w = ca.SX.sym("wind", 3 * s.n)
    th = ca.SX.sym("theta", dyn.n_theta)
    u_parts, y_parts = [], []
    for j, r in enumerate(s.robots):
        pm, vm, Rm, Wm = measured_state(x, L, s, j, nz)
        f, M, fu = lee_control(pm, vm, Rm, Wm, ref[REF_SIZE * j:REF_SIZE * (j + 1)],
                               planning.point_mass_total(r.point), r.inertia, gains,
                               r.thrust_min, r.thrust_max)
        u_parts += [f, M]
        y_parts += [f, M, fu]
    u = ca.vertcat(*u_parts)
    xn = x
    for _ in range(substeps):
        xn = dyn.step_sym(xn, u, w, h / substeps, th)
    return ca.Function("closed_loop", [x, ref, nz, w, th], [xn, ca.vertcat(*y_parts)],
                       ["x", "ref", "noise", "wind", "theta"], ["x_next", "y"])


def chunk_function(step: ca.Function, steps: int, name: str = "sim_chunk") -> ca.Function:
    """``steps`` control steps of ``step`` (x, ref, noise, wind, theta -> x_next, y) in one
    Function: (x0, refs, noise, wind (one column per step), theta) -> (states, y) with one
    column per step (states after each step); ``theta`` is held over the chunk."""
    acc = step.mapaccum("steps", steps)
    x = ca.MX.sym("x", step.size1_in(0))
    ins = [ca.MX.sym(step.name_in(i), step.size1_in(i), steps) for i in (1, 2, 3)]
    th = ca.MX.sym("theta", step.size1_in(4))
    X, Y = acc(x, *ins, ca.repmat(th, 1, steps))
    return ca.Function(name, [x, *ins, th], [X, Y], ["x", "refs", "noise", "wind", "theta"],
                       ["states", "y"])


def plant_spec(dyn: Dynamics) -> tuple:
    """What of the true system a compiled step bakes in (its cable's numbers are inputs)."""
    s = dyn.system
    return ("plant", s.n, s.robots, None if s.anchor is None else s.anchor.position,
            s.gravity, dyn.motor_tau, dyn.slack)


def nominal_chunk(dyn: Dynamics, planning: CableSystem, gains: Gains, dt: float,
                  substeps: int, steps: int, compile=None) -> ca.Function:
    """The compiled chunk (:func:`chunk_function`) of the plan-mode closed loop."""
    from .codegen import compiled_function, describe
    spec = describe(plant_spec(dyn), planning, gains, dt, substeps, steps)
    return compiled_function(
        "closed_loop_chunk",
        lambda: chunk_function(closed_loop_function(dyn, planning, gains, dt, substeps),
                               steps, "closed_loop_chunk"), spec, compile)



class Buffered:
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


class Progress:
    """Plain-text progress bar on stderr."""

    def __init__(self, total: float, enabled: bool, width: int = 30, t0: float = 0.0):
        self.total, self.enabled, self.width, self.t0_sim = total, enabled, width, t0
        self.t0 = time.perf_counter()
        self.last = -1.0

    def update(self, t: float, force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self.last < 0.2:
            return
        self.last = now
        span = self.total - self.t0_sim
        frac = min(max((t - self.t0_sim) / span, 0.0), 1.0) if span > 0 else 1.0
        nfill = int(round(frac * self.width))
        el = now - self.t0
        rtf = (t - self.t0_sim) / el if el > 0 else float("inf")
        sys.stderr.write(f"\rsimulate [{'#' * nfill}{'.' * (self.width - nfill)}] "
                         f"{100 * frac:5.1f}%  t={t:6.2f}/{self.total:.2f} s  "
                         f"{rtf:6.1f}x real time")
        sys.stderr.flush()

    def close(self, t: float):
        if self.enabled:
            self.update(t, force=True)
            sys.stderr.write("\n")
            sys.stderr.flush()


@dataclass
class LoopRun:
    """What :func:`run_loop` produced, up to the last simulated step ``K_eff``.

    X : (Kp+1, nx) states (rows past ``K_eff`` are scratch); Y : (Kp+1, ny) per-step outputs
    of the step function; extra : the other per-step or per-block outputs, in the order given;
    divergence : (reason) of the first diverged state or None.
    """

    X: np.ndarray
    Y: np.ndarray
    extra: list
    K_eff: int
    divergence: str | None


def _padded(a: np.ndarray, K: int, Kp: int) -> np.ndarray:
    """The first K rows of ``a`` as (Kp, -1), the last row repeated (a chunk past the end)."""
    a = np.ascontiguousarray(a[:K])
    return np.ascontiguousarray(np.concatenate(
        [a, np.repeat(a[-1:], Kp - K, axis=0)]).reshape(Kp, -1))


def run_loop(run: ca.Function, x0: np.ndarray, per_step: list, K: int, steps: int,
             check, progress: Progress, t: np.ndarray, block=None, const=()) -> LoopRun:
    """Advance ``run`` chunk by chunk over K steps, stopping at the first diverged state.

    Parameters
    ----------
    run : ``mapaccum`` of a step over ``steps`` steps: (x, *per_step chunks) -> (states, y),
        or with ``block`` the feedback chunk of :mod:`cableplan.sim.feedback`.
    x0 : (nx,) initial state.
    per_step : arrays (K, ...) with one row per step (references, noise, wind); the rows are
        C-order, i.e. exactly CasADi's column-major (size x steps) matrices.
    check : callable(states (m, nx), k0) -> reason or (index, reason) or None, the first
        diverged state of the m states after step k0.
    progress : :class:`Progress`; t : (K+1,) s, the logged instants.
    block : None, or a :class:`~cableplan.sim.feedback.FeedbackChunks`.
    const : arrays passed unchanged to every chunk after the per-step ones (the true cable's
        numbers ``theta``).
    """
    Kp = K + steps                     # padded by one chunk; the extra steps are discarded
    ins = [_padded(a, K, Kp) for a in per_step]
    nx = run.size1_in(0)
    X = np.empty((Kp + 1, nx))
    X[0] = x0
    ny = run.size1_out(1) if block is None else block.ny
    Y = np.zeros((Kp + 1, ny))
    runner = Buffered(run)
    extra = [] if block is None else block.allocate(Kp)
    const = [np.ascontiguousarray(c, dtype=float) for c in const]
    k, K_eff, reason = 0, K, None
    while k < K:
        m = min(steps, K - k)
        with np.errstate(all="ignore"):
            if block is None:
                runner([X[k]] + [a[k:k + steps] for a in ins] + list(const),
                       [X[k + 1:k + 1 + steps], Y[k:k + steps]])
            else:
                block.advance(runner, k, X, Y, ins, extra, const)
        bad = check(X[k + 1:k + 1 + m], k)
        if bad is not None:
            j, why = bad
            K_eff = k + 1 + j
            reason = f"{why} at t = {float(t[K_eff]):.3f} s"
            break
        k += m
        progress.update(t[k])
    return LoopRun(X=X, Y=Y, extra=extra, K_eff=K_eff, divergence=reason)
