"""The closed-loop step when each robot flies its *onboard* controller (``--setpoints
fullstate|poly``): one controller period of the firmware, then the plant's integration steps.

:func:`onboard_step_function` has the signature of
:func:`cableplan.sim.loop.closed_loop_function` (``x, ref, noise, wind -> x_next, y``), so the
chunked loop runs it unchanged; its state is the plant's (``dyn.layout``) followed by every
robot's onboard state (:func:`onboard_state_size` each: the controller's, i.e. the firmware's
integrals and for Mellinger the previous body rates, then the gyro filter's), and its ``ref`` is every robot's setpoint
(:data:`~cableplan.sim.firmware.SETPOINT_SIZE` each), as the radio or the high-level commander
delivered it (:mod:`cableplan.sim.setpoints`).  The controller is the one the gains name:
:class:`~cableplan.sim.firmware.FirmwareGains` (``controller_lee.c``) or
:class:`~cableplan.sim.mellinger.MellingerGains` (``controller_mellinger.c``).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .dynamics import Dynamics
from .firmware import (FIRMWARE_GRAVITY, GYRO_FILTER_SIZE, GYRO_RATE_HZ, SETPOINT_SIZE,
                       FirmwareGains, firmware_lee_control, lpf2p_apply, lpf2p_coefficients)
from .loop import NOISE_SIZE, measured_state
from .mellinger import MellingerGains, mellinger_control, mellinger_hover_state

__all__ = ["onboard_step_function", "onboard_chunk", "onboard_masses", "hover_integrals",
           "onboard_control", "onboard_state_size", "gyro_filter"]


def onboard_masses(system, gains) -> list:
    """The mass parameter (kg) each robot's controller uses: ``gains.mass`` when given (one
    number, or {robot name: kg}), else the robot's own ``mass`` (what ``ctrlLee.mass`` or
    ``ctrlMel.mass`` is set to)."""
    m = gains.mass
    if m is None:
        return [float(r.mass) for r in system.robots]
    if isinstance(m, dict):
        return [float(m.get(r.name, r.mass)) for r in system.robots]
    return [float(m)] * len(system.robots)


def onboard_state_size(gains) -> int:
    """Onboard state per robot: the controller's (``gains.state_size``), then the gyro
    filter's delay elements (:data:`~.firmware.GYRO_FILTER_SIZE`)."""
    return gains.state_size + GYRO_FILTER_SIZE


def gyro_filter(gains):
    """The coefficients of the gyro's low-pass at the IMU rate (None when
    ``gains.gyro_lpf_hz`` is 0)."""
    hz = float(getattr(gains, "gyro_lpf_hz", 0.0))
    return lpf2p_coefficients(GYRO_RATE_HZ, hz) if hz > 0 else None


def hover_integrals(system, gains, thrust_vectors, accel_setpoints,
                    masses=None) -> np.ndarray:
    """(gains.state_size nR,) the controllers' state after a long hover at the plan's start.

    On every axis with a position integral gain > 0 the position integral has converged to
    what balances the planned start thrust vector ``thrust_vectors`` (nR, 3) N against the
    controller's ``mass (a_sp + g e3)`` with the start setpoint's acceleration
    ``accel_setpoints`` (nR, 3) m/s^2 (before a flight the drone hovers at its start, e.g. the
    script's ``goTo``); on axes without integral the hover's error is left to the run.  The
    attitude integrals start at 0.  Mellinger: :func:`~.mellinger.mellinger_hover_state`
    (within the firmware's integral clamps).
    """
    masses = onboard_masses(system, gains) if masses is None else list(masses)
    nR = len(system.robots)
    out = np.zeros((nR, onboard_state_size(gains)))    # the gyro filter at rest: zeros
    if isinstance(gains, MellingerGains):
        for j in range(nR):
            out[j, :gains.state_size] = mellinger_hover_state(
                thrust_vectors[j], accel_setpoints[j], masses[j], gains)
        return out.ravel()
    ki = np.asarray(gains.Kpos_I, float)
    for j in range(nR):
        need = (np.asarray(thrust_vectors[j], float) / masses[j]
                - np.asarray(accel_setpoints[j], float) - np.array([0, 0, FIRMWARE_GRAVITY]))
        out[j, 0:3] = np.where(ki > 0, need / np.where(ki > 0, ki, 1.0), 0.0)
    return out.ravel()


def onboard_control(p, v, R, W, sp, c, mass: float, robot, gains, dt: float):
    """One robot's firmware controller step (Lee or Mellinger, after ``gains``'s type):
    ``(f, M, f_unsat, c_next)`` (see :func:`~.firmware.firmware_lee_control`)."""
    if isinstance(gains, MellingerGains):
        return mellinger_control(p, v, R, W, sp, c, mass, gains, dt, robot.thrust_min,
                                 robot.thrust_max)
    if isinstance(gains, FirmwareGains):
        return firmware_lee_control(p, v, R, W, sp, c, mass, gains.J, gains, dt,
                                    robot.thrust_min, robot.thrust_max)
    raise TypeError(f"firmware gains must be FirmwareGains or MellingerGains, got {gains!r}")


def onboard_step_function(dyn: Dynamics, gains, h: float, n_sub: int,
                          masses=None) -> ca.Function:
    """One controller period ``h`` (s): estimate (true state + noise), the gyro through the
    firmware's low-pass, the firmware's controller (:func:`onboard_control`), ``n_sub`` RKMK4
    steps of h / n_sub.

    The gyro filter runs at the IMU's 1 kHz (:data:`~.firmware.GYRO_RATE_HZ`): with h = 2 ms
    it takes a sample at the period's start (the controller uses the filtered value) and one
    after n_sub / 2 steps (n_sub must then be even).  Inputs ``x`` (L.size +
    :func:`onboard_state_size` nR), ``ref`` (SETPOINT_SIZE nR), ``noise`` (NOISE_SIZE nR),
    ``wind`` (3n, N), ``theta`` (the true cable's numbers); outputs ``x_next`` and ``y`` (per
    robot: thrust, torque (3), thrust before saturation).  ``masses``: the controllers' mass
    parameters (default :func:`onboard_masses`).
    """
    s = dyn.system
    L = dyn.layout
    nR = len(s.robots)
    masses = onboard_masses(s, gains) if masses is None else list(masses)
    ns, nt = gains.state_size, onboard_state_size(gains)
    coefs = gyro_filter(gains)
    samples = int(round(h * GYRO_RATE_HZ))
    if coefs is not None and (samples < 1 or abs(samples / GYRO_RATE_HZ - h) > 1e-9 * h
                              or n_sub % samples):
        raise ValueError(f"the gyro filter samples at {GYRO_RATE_HZ:g} Hz: the controller "
                         f"period ({h:g} s) must be a multiple of 1 ms split into a multiple "
                         f"of {samples} integration steps (got {n_sub})")
    x = ca.SX.sym("x", L.size + nt * nR)
    sp = ca.SX.sym("ref", SETPOINT_SIZE * nR)
    nz = ca.SX.sym("noise", NOISE_SIZE * nR)
    w = ca.SX.sym("wind", 3 * s.n)
    th = ca.SX.sym("theta", dyn.n_theta)
    xp = x[:L.size]
    u_parts, y_parts, c_next, d_next = [], [], [], []
    for j, r in enumerate(s.robots):
        pm, vm, Rm, Wm = measured_state(xp, L, s, j, nz)
        base = L.size + nt * j
        cj, dj = x[base:base + ns], x[base + ns:base + nt]
        Wf, dj = lpf2p_apply(dj, Wm, coefs)
        f, M, fu, cn = onboard_control(
            pm, vm, Rm, Wf, sp[SETPOINT_SIZE * j:SETPOINT_SIZE * (j + 1)], cj, masses[j], r,
            gains, h)
        u_parts += [f, M]
        y_parts += [f, M, fu]
        c_next.append(cn)
        d_next.append(dj)
    u = ca.vertcat(*u_parts)
    xn = xp
    per = n_sub if coefs is None else n_sub // samples
    for k in range(n_sub):
        xn = dyn.step_sym(xn, u, w, h / n_sub, th)
        if coefs is not None and (k + 1) % per == 0 and k + 1 < n_sub:
            for j in range(nR):                      # the IMU's next 1 kHz sample
                _, d_next[j] = lpf2p_apply(d_next[j], measured_state(xn, L, s, j, nz)[3],
                                           coefs)
    state_next = [v for j in range(nR) for v in (c_next[j], d_next[j])]
    return ca.Function("onboard_loop", [x, sp, nz, w, th],
                       [ca.vertcat(xn, *state_next), ca.vertcat(*y_parts)],
                       ["x", "ref", "noise", "wind", "theta"], ["x_next", "y"])


def onboard_chunk(dyn: Dynamics, gains, h: float, n_sub: int, steps: int,
                  masses=None, compile=None) -> ca.Function:
    """The compiled chunk (:func:`~cableplan.sim.loop.chunk_function`) of the onboard mode."""
    from .codegen import compiled_function, describe
    from .loop import chunk_function, plant_spec
    masses = onboard_masses(dyn.system, gains) if masses is None else list(masses)
    spec = describe(plant_spec(dyn), gains, masses, h, n_sub, steps)
    return compiled_function(
        "onboard_chunk",
        lambda: chunk_function(onboard_step_function(dyn, gains, h, n_sub, masses), steps,
                               "onboard_chunk"), spec, compile)
