"""Closed-loop simulation of a plan: full dynamics, Lee control, disturbances, output feedback.

``simulate(reference, ...)`` flies the robots of ``reference`` (a Plan, or any object with the
reference protocol of :mod:`cableplan.sim.reference`) on the *true* system (the planning one, or
another cable), each robot tracking its flatness-map reference with the geometric controller of
:mod:`cableplan.sim.control`, integrated by the RKMK4 scheme of :mod:`cableplan.sim.dynamics`.

Timing: the controller runs at every integration step ``dt`` (default 1 ms, zero-order hold;
``substeps`` integration steps per control step are possible).  The nominal reference is
sampled once per distinct instant and spread on the control grid.  The closed loop
(controller + integrator, with the output feedback when asked) is one CasADi function
accumulated over chunks of steps, generated to C and compiled once (:mod:`.codegen`; the true
cable's numbers are an input), so Python runs once per chunk.

The true side: a segment shorter than its rest length carries no force (``slack=True``: a
real cable cannot push); the summary gives the slack time per segment.  The planner and
``Plan.check()`` keep their tension_min.

Cable-output feedback (paper, *Cable Manipulation Control*; :mod:`.feedback`): every
1/``feedback_rate`` s (100 Hz) the measured flat outputs are compared with the plan and a
correction of the output references is integrated and pushed through the planning model's
exact flatness map.  ``'integral'`` (default) integrates only the directions the chain
realizes with bounded robot motion, rate-limited and bounded, every corrected reference
guarded (tensions, thrust, tilt, separation, robot reference speed), and by default starts
settled after a simulated hover at the start; ``'integral-literal'`` is the paper's equation
(the integral added at the next point of the propagation); ``'integral-outputs'`` corrects each
output on its own (the spacing too: a fraction of a millimetre of spacing costs centimetres
of robot motion; it crashed the robots in the issue's case).

Measured (tests/test_sim_closed_loop.py, tests/test_sim_feedback.py, c1 Table I cable):
nominal output RMS 1e-6 m; with noise, light gusts, 20 ms motor lag and a 5 mm initial offset
~3 mm; a 20 s move on a cable with rest lengths x1.05, stiffness x0.7, masses x1.3: open loop
69 mm, ``'integral'`` 4.8 mm (24.4 mm when switched on at t = 0), ``'integral-outputs'``
diverges at 0.7 s (results/feedback_closed_loop.md).  Speed (scripts/bench_sim.py): 110-170x
real time per loaded core for a single run, ~270x for a Monte-Carlo sample (4-7 us per 1 ms
step).

Divergence (NaN, a robot below the floor, a segment collapsed to less than ``collapse_ratio`` of
its rest length or torn beyond ``stretch_ratio``, a robot upside down, a robot more than
``max_error`` m from its reference) stops the run; the result says so (``diverged``, ``reason``).

Layout: :mod:`.options` (Wind, Noise, InitialError, Limits, Feedback), :mod:`.initial` (the
reference on the grid, the start state), :mod:`.loop` (the compiled step and the chunked
loop), :mod:`.codegen` (compiled to C, cached), :mod:`.feedback` (the output feedback's
period) and :mod:`.guard` (its feasibility margins), :mod:`.divergence`, :mod:`.result`
(SimResult, the summary).  This module wires them together.
"""
from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np

from ..model import CableSystem
from .control import Gains
from .divergence import first_divergence
from .dynamics import Dynamics
from .codegen import describe
from .feedback import FeedbackChunks, map_function, taylor_matrix
from .firmware import ATTITUDE_RATE_HZ, FirmwareGains
from .guard import guard_limits
from .initial import (check_true_system, initial_state, reference_grid, robot_refs,
                      same_cable, sample_grid)
from .loop import (NOISE_SIZE, OUT_SIZE, Progress, closed_loop_function, nominal_chunk,
                   plant_spec, run_loop)
from .onboard import hover_integrals, onboard_chunk, onboard_masses, onboard_step_function
from .options import FEEDBACK_MODES, Feedback, InitialError, Limits, Noise, Wind, coerce
from .result import SimResult, summarize

__all__ = ["simulate", "SimResult", "Wind", "Noise", "InitialError", "Limits", "Feedback"]

# names of the module before its split, still imported by tests and scripts
_map_function, _taylor_matrix, _robot_refs = map_function, taylor_matrix, robot_refs
_first_divergence, _coerce, _sample_grid = first_divergence, coerce, sample_grid


def simulate(reference, true_system: CableSystem | None = None, feedback: str | None = None,
             ki=0.2, dt: float = 1e-3, t_end: float | None = None, wind=None, noise=None,
             initial_error=None, motor_tau: float | None = None, seed: int = 0,
             gains: Gains | None = None, substeps: int = 1, feedback_rate: float = 100.0,
             limits: Limits | None = None, chunk: float = 0.5, progress: bool = False,
             setpoints=None, firmware_gains: FirmwareGains | None = None,
             slack: bool = True, compile: bool | None = None) -> SimResult:
    """Simulate the closed loop on ``reference`` (see the module docstring).

    Parameters
    ----------
    reference : a Plan or any object with ``system, flatmap, duration, output_derivs(t),
        sample(t)`` (physical time, at rest outside [0, duration]).
    true_system : the system flown (default: the planning one); same points, anchor and robots.
        Its robots' thrust limits apply.
    feedback : None (open loop on the cable: robots track the plan), a mode of
        :class:`Feedback` (``'integral'``: the well-posed default; ``'integral-literal'``: the
        paper's equation; ``'integral-outputs'``), a :class:`Feedback` or a dict of its fields.
    ki : K_I of the output feedback, 1/s (a number or a (3,) diagonal); paper: 0.2 (used
        when ``feedback`` is a mode name).
    dt : control and integration step, s.
    t_end : simulated time, s (default the plan's duration); past it the reference is at rest.
    wind : :class:`Wind`, a dict of its fields, a (3,) constant force per point, or None.
    noise : :class:`Noise`, a dict, a number (position and output std in m) or None.
    initial_error : :class:`InitialError`, a dict of its fields or None.
    motor_tau : s, first-order lag of thrust and torque (None: none).
    seed : seed of the wind gust and noise draws.
    gains : :class:`~cableplan.sim.control.Gains` (default Crazyflie-size).
    substeps : integration steps per control step.
    feedback_rate : Hz, the output feedback's update rate (with a mode name).
    limits : :class:`Limits` of divergence.
    chunk : s of simulated time per compiled call (open loop on the cable).
    progress : print a progress bar on stderr.
    setpoints : None or ``'plan'`` (each controller gets the plan's exact references, Lee
        control with the cable forces fed forward), or a setpoint source of
        :mod:`cableplan.sim.setpoints` (``FullStateStream``, ``PolyCommander``): each robot
        then flies the firmware's controller (:mod:`cableplan.sim.firmware`) at 500 Hz on what
        the source delivers, ``dt`` being the integration step (a divisor of 2 ms).
    firmware_gains : :class:`~cableplan.sim.firmware.FirmwareGains` of the onboard controller
        (default the firmware's).
    slack : the true cable cannot push: a segment shorter than its rest length carries no
        force (default).  False: linear springs both ways (the planning model's law).
    compile : compile the loop to C (None: when a C compiler is found; see
        :mod:`cableplan.sim.codegen`).
    """
    t_wall0 = time.perf_counter()
    planning, fm = reference.system, reference.flatmap
    true = planning if true_system is None else true_system
    check_true_system(planning, true)
    fb = _feedback(feedback, ki, feedback_rate)
    source = None if setpoints in (None, "plan") else setpoints
    if source is not None and not hasattr(source, "setpoints"):
        raise ValueError(f"setpoints must be None, 'plan' or a setpoint source, got "
                         f"{setpoints!r}")
    if source is not None and fb is not None and (
            source.mode != "fullstate" or getattr(source, "accel", "cmd") != "cmd"):
        raise ValueError(f"feedback {fb.mode!r} needs setpoints 'plan' or 'fullstate' with "
                         "accel 'cmd' (the output feedback recomputes the streamed "
                         "references; a trajectory uploaded for the high-level commander "
                         "cannot be corrected)")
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
    wind = coerce(Wind, wind, "wind")
    noise = coerce(Noise, noise, "noise")
    ie = coerce(InitialError, initial_error, "initial_error")
    limits = coerce(Limits, limits, "limits")
    gains = Gains() if gains is None else gains
    rng = np.random.default_rng(seed)
    floor = _floor(limits, reference)
    h, n_sub = (dt, substeps) if source is None else _onboard_period(dt, substeps)
    K = int(round(t_end / h))
    if K < 1:
        raise ValueError(f"t_end ({t_end:g} s) must be at least one control step ({h:g} s)")
    k0 = int(round(fb.settle_s / h)) if fb is not None else 0   # steps of hover before t = 0
    K += k0
    t = (np.arange(K + 1) - k0) * h
    nR, n = len(true.robots), true.n
    names = tuple(r.name for r in true.robots)

    # -- nominal reference on the whole grid, once; the start state ---------------------------
    # ref_nom (K+1, nR, 16), y_ref (K+1, n_out, 3), robot_ref (K+1, nR, 3), S0: t[0] (shared)
    ref_nom, y_ref, robot_ref, S0 = reference_grid(reference, t, duration, planning)
    dyn = Dynamics(true, motor_tau, slack=slack)
    theta = dyn.cable_values()
    L = dyn.layout
    limits_g = guard_limits(reference, fb.tension_min, fb.separation_min) if fb else None
    x0, start_note = initial_state(dyn, planning, S0, ie)

    # -- disturbances, drawn up front (reproducible) ----------------------------------------
    wind_f = wind.forces(K, h, true, rng).reshape(K, 3 * n)
    meas_noise = _measurement_noise(noise, K, nR, rng)

    # -- compile the loop and run it chunk by chunk -------------------------------------------
    t_setup = time.perf_counter()
    block = None
    if source is not None:
        fw_gains = FirmwareGains() if firmware_gains is None else firmware_gains
    if fb is not None and source is None:
        block = FeedbackChunks(
            lambda: closed_loop_function(dyn, planning, gains, dt, substeps),
            describe(plant_spec(dyn), planning, gains, dt, substeps), reference, t[0], K, dt,
            chunk, fb, limits_g, noise.output, rng, ref_nom, compile)
        run, steps = block.run, block.steps
        refs = ref_nom.reshape(K + 1, -1)
    elif fb is not None:                  # offboard feedback on the cmdFullState stream
        masses = [float(r.mass) for r in planning.robots]
        block = FeedbackChunks(
            lambda: onboard_step_function(dyn, fw_gains, h, n_sub),
            describe(plant_spec(dyn), "onboard", fw_gains, onboard_masses(true, fw_gains),
                     h, n_sub), reference, t[0], K, h, chunk, fb, limits_g, noise.output,
            rng, ref_nom, compile, stream_masses=masses)
        run, steps = block.run, block.steps
    elif source is None:
        steps = max(1, int(round(chunk / dt)))
        run = nominal_chunk(dyn, planning, gains, dt, substeps, steps, compile)
        refs = ref_nom.reshape(K + 1, -1)
    else:                                 # the firmware's controller on the files' setpoints
        steps = max(1, int(round(chunk / h)))
        run = onboard_chunk(dyn, fw_gains, h, n_sub, steps, compile=compile)
    if source is not None:
        refs = source.setpoints(t, names).reshape(K + 1, -1)
        sp0 = refs[0].reshape(nR, -1)
        x0 = np.concatenate([x0, hover_integrals(true, fw_gains, ref_nom[0, :, 6:9],
                                                 sp0[:, 6:9])])
    seg_rest = true.rest_lengths

    def check(xs, k):
        return first_divergence(xs[:, :L.size], L, true, floor, limits,
                                robot_ref[k + 1:k + 1 + len(xs)], seg_rest)

    bar = Progress(t_end, progress, t0=float(t[0]))
    t_loop = time.perf_counter()
    out = run_loop(run, x0, [refs, meas_noise, wind_f], K, steps, check, bar, t, block,
                   const=[theta])
    K_eff = out.K_eff
    if block is not None:
        robot_cmd, correction = block.commands(out.extra, K)
    else:
        robot_cmd, correction = robot_ref.copy(), np.zeros_like(y_ref)
        if source is not None:            # the position setpoints the robots were given
            robot_cmd = refs.reshape(K + 1, nR, -1)[:, :, 0:3].copy()
    bar.close(t[K_eff])

    # -- the result, trimmed to the simulated part --------------------------------------------
    t_post = time.perf_counter()
    if K_eff >= 1:
        out.Y[K_eff] = out.Y[K_eff - 1]
    sl = slice(k0 if K_eff > k0 else 0, K_eff + 1)      # the hover before t = 0 left out
    X, Y = out.X[sl], out.Y[sl]
    st = L.unpack(X[:, :L.size])
    Yr = Y.reshape(-1, nR, OUT_SIZE)
    if L.motor_lag:
        thrust, torque = st["motor"][..., 0], st["motor"][..., 1:4]
    else:
        thrust, torque = Yr[..., 0].copy(), Yr[..., 1:4].copy()
    with np.errstate(all="ignore"):
        spring = true.tensions(st["P"])        # k (|d| - l): negative = shorter than rest
    tension = np.maximum(spring, 0.0) if slack else spring
    slack_s = (np.sum(spring[:-1] < 0, axis=0) * h if spring.shape[0] > 1
               else np.zeros(spring.shape[1]))
    guard = (block.guard_counts(out.extra, sl.start, K_eff)
             if block is not None and fb.mode == "integral" else None)
    wall = time.perf_counter() - t_wall0
    timing = {"setup_s": t_setup - t_wall0, "compile_s": t_loop - t_setup,
              "loop_s": t_post - t_loop, "post_s": time.perf_counter() - t_post}
    settings = {
        "feedback": fb.mode if fb else "none", "ki_1_per_s": list(fb.ki) if fb else None,
        "dt_s": dt, "substeps": substeps, "feedback_rate_Hz": fb.rate if fb else None,
        "feedback_options": fb.to_dict() if fb else None,
        "feedback_guard_limits": asdict(limits_g) if fb else None,
        "feedback_settle_s": float(-t[0]),
        "true_cable_slack": bool(slack),
        "t_end_s": t_end, "plan_duration_s": duration, "motor_tau_s": motor_tau,
        "seed": seed, "wind": asdict(wind), "noise": asdict(noise),
        "initial_error": ie.to_dict(), "gains": gains.to_dict(),
        "integrator": "RKMK4 (Runge-Kutta-Munthe-Kaas, order 4) on SO(3) x R^m, fixed step",
        "controller": "Lee-Leok-McClamroch 2010 geometric tracking, flatness feed-forward"
        if source is None else fw_gains.describe(),
        "setpoints": "plan" if source is None else source.mode,
        "setpoint_source": None if source is None else source.describe(),
        "control_period_s": h,
        "firmware_gains": None if source is None else fw_gains.to_dict(),
        "floor_m": floor, "true_cable_differs": not same_cable(planning, true),
        "start": start_note,
        "true_cable": {"masses": true.masses.tolist(), "rest_lengths": true.rest_lengths.tolist(),
                       "stiffness": true.stiffness.tolist(), "damping": true.damping.tolist()},
    }
    diverged = out.divergence is not None
    reason = out.divergence
    if diverged and K_eff <= k0 and k0 > 0:
        reason += " (during the feedback's hover before the plan)"
    res = SimResult(
        t=t[sl], P=st["P"], V=st["V"], R=st["R"], W=st["W"], thrust=thrust, torque=torque,
        thrust_cmd_unsat=Yr[..., 4].copy(), tension=tension, outputs=tuple(fm.outputs),
        y_ref=y_ref[sl].copy(), robot_ref=robot_ref[sl].copy(), robot_cmd=robot_cmd[sl],
        correction=correction[sl], system=true, planning_system=planning, robot_names=names,
        duration=duration, diverged=diverged, reason=reason,
        t_diverged=float(t[K_eff]) if diverged else None,
        settings=settings, wall_time_s=wall, timing=timing, slack_s=slack_s,
        guard_counts=guard)
    res.summary = summarize(res)
    return res


def _feedback(feedback, ki, rate) -> Feedback | None:
    """The :class:`Feedback` of the ``feedback`` argument (None: open loop on the cable)."""
    if feedback in (None, "none", "open", False):
        return None
    if isinstance(feedback, Feedback):
        return feedback
    if isinstance(feedback, dict):
        return coerce(Feedback, feedback, "feedback")
    if feedback not in FEEDBACK_MODES:
        raise ValueError(f"feedback must be None or one of {FEEDBACK_MODES}, got {feedback!r}")
    return Feedback(mode=feedback, ki=ki, rate=float(rate))


def _onboard_period(dt: float, substeps: int) -> tuple:
    """(controller period 1/500 s, integration steps per period) for the onboard modes."""
    h = 1.0 / ATTITUDE_RATE_HZ
    m = int(round(h / dt))
    if m < 1 or abs(m * dt - h) > 1e-9 * h:
        raise ValueError(f"dt ({dt:g} s) must divide the firmware's controller period "
                         f"({h:g} s)")
    return h, m * substeps


def _floor(limits: Limits, reference) -> float:
    """z of the ground, m: ``limits.floor``, else the plan's ``constraints.floor``, else 0."""
    if limits.floor is not None:
        return float(limits.floor)
    prob = getattr(reference, "problem", None)
    floor = getattr(prob, "floor", None) if prob is not None else None
    return 0.0 if floor is None else float(floor)


def _measurement_noise(noise: Noise, K: int, nR: int, rng) -> np.ndarray:
    """(K, nR NOISE_SIZE) per-step measurement errors of every robot (position, velocity,
    attitude rotation vector, body rate; three axes each)."""
    nstd = np.repeat([noise.position, noise.velocity, noise.attitude, noise.body_rate], 3)
    if not np.any(nstd > 0):
        return np.zeros((K, nR * NOISE_SIZE))
    return (rng.standard_normal((K, nR, NOISE_SIZE)) * nstd).reshape(K, nR * NOISE_SIZE)
