"""The closed-loop step when each robot flies its *onboard* controller (``--setpoints
fullstate|poly``): one controller period of the firmware, then the plant's integration steps.

:func:`onboard_step_function` has the signature of
:func:`cableplan.sim.loop.closed_loop_function` (``x, ref, noise, wind -> x_next, y``), so the
chunked loop runs it unchanged; its state is the plant's (``dyn.layout``) followed by every
robot's controller state (:data:`~cableplan.sim.firmware.STATE_SIZE` each: the firmware's
integrals), and its ``ref`` is every robot's setpoint
(:data:`~cableplan.sim.firmware.SETPOINT_SIZE` each), as the radio or the high-level commander
delivered it (:mod:`cableplan.sim.setpoints`).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .dynamics import Dynamics
from .firmware import (FIRMWARE_GRAVITY, SETPOINT_SIZE, STATE_SIZE, FirmwareGains,
                       firmware_lee_control)
from .loop import NOISE_SIZE, measured_state

__all__ = ["onboard_step_function", "onboard_chunk", "onboard_masses", "hover_integrals"]


def onboard_masses(system, gains: FirmwareGains) -> list:
    """The mass parameter (kg) each robot's controller uses: ``gains.mass`` when given (one
    number, or {robot name: kg}), else the robot's own ``mass`` (what ``ctrlLee.mass`` is set
    to)."""
    m = gains.mass
    if m is None:
        return [float(r.mass) for r in system.robots]
    if isinstance(m, dict):
        return [float(m.get(r.name, r.mass)) for r in system.robots]
    return [float(m)] * len(system.robots)


def hover_integrals(system, gains: FirmwareGains, thrust_vectors, accel_setpoints,
                    masses=None) -> np.ndarray:
    """(STATE_SIZE nR,) the controllers' state after a long hover at the plan's start.

    On every axis with Kpos_I > 0 the position integral has converged to what balances the
    planned start thrust vector ``thrust_vectors`` (nR, 3) N against the controller's
    ``mass (a_sp + g e3)`` with the start setpoint's acceleration ``accel_setpoints`` (nR, 3)
    m/s^2 (before a flight the drone hovers at its start, e.g. the script's ``goTo``); on axes
    without integral the hover's error is left to the run.  The attitude integrals start at 0.
    """
    masses = onboard_masses(system, gains) if masses is None else list(masses)
    ki = np.asarray(gains.Kpos_I, float)
    out = np.zeros((len(system.robots), STATE_SIZE))
    for j in range(len(system.robots)):
        need = (np.asarray(thrust_vectors[j], float) / masses[j]
                - np.asarray(accel_setpoints[j], float) - np.array([0, 0, FIRMWARE_GRAVITY]))
        out[j, 0:3] = np.where(ki > 0, need / np.where(ki > 0, ki, 1.0), 0.0)
    return out.ravel()


def onboard_step_function(dyn: Dynamics, gains: FirmwareGains, h: float, n_sub: int,
                          masses=None) -> ca.Function:
    """One controller period ``h`` (s): estimate (true state + noise), firmware Lee control,
    ``n_sub`` RKMK4 steps of h / n_sub.

    Inputs ``x`` (L.size + STATE_SIZE nR), ``ref`` (SETPOINT_SIZE nR), ``noise`` (NOISE_SIZE
    nR), ``wind`` (3n, N), ``theta`` (the true cable's numbers); outputs ``x_next`` and ``y`` (per robot: thrust, torque (3), thrust
    before saturation).  ``masses``: the controllers' mass parameters (default
    :func:`onboard_masses`).
    """
    s = dyn.system
    L = dyn.layout
    nR = len(s.robots)
    masses = onboard_masses(s, gains) if masses is None else list(masses)
    x = ca.SX.sym("x", L.size + STATE_SIZE * nR)
    sp = ca.SX.sym("ref", SETPOINT_SIZE * nR)
    nz = ca.SX.sym("noise", NOISE_SIZE * nR)
    w = ca.SX.sym("wind", 3 * s.n)
    th = ca.SX.sym("theta", dyn.n_theta)
    xp = x[:L.size]
    u_parts, y_parts, c_next = [], [], []
    for j, r in enumerate(s.robots):
        pm, vm, Rm, Wm = measured_state(xp, L, s, j, nz)
        cj = x[L.size + STATE_SIZE * j:L.size + STATE_SIZE * (j + 1)]
        f, M, fu, cn = firmware_lee_control(
            pm, vm, Rm, Wm, sp[SETPOINT_SIZE * j:SETPOINT_SIZE * (j + 1)], cj, masses[j],
            r.inertia, gains, h, r.thrust_min, r.thrust_max)
        u_parts += [f, M]
        y_parts += [f, M, fu]
        c_next.append(cn)
    u = ca.vertcat(*u_parts)
    xn = xp
    for _ in range(n_sub):
        xn = dyn.step_sym(xn, u, w, h / n_sub, th)
    return ca.Function("onboard_loop", [x, sp, nz, w, th],
                       [ca.vertcat(xn, *c_next), ca.vertcat(*y_parts)],
                       ["x", "ref", "noise", "wind", "theta"], ["x_next", "y"])


def onboard_chunk(dyn: Dynamics, gains: FirmwareGains, h: float, n_sub: int, steps: int,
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
