"""The Crazyflie's onboard geometric controller, as the firmware runs it (``controller_lee.c``,
``stabilizer.controller = 5``), and the gyro's low-pass every onboard controller sees.

A reproduction, written from the firmware's source (bitcraze/crazyflie-firmware,
``src/modules/src/controller/controller_lee.c``, function ``controllerLee``:
Lee-Leok-McClamroch 2010 with the firmware's integral terms), of what a Crazyflie computes
from a setpoint and its state estimate.  It knows only the mass parameter ``ctrlLee.mass``
and its own inertia parameter ``ctrlLee.J``: no cable.  Every 1/500 s (``ATTITUDE_RATE``),
with the setpoint's position p_d, velocity v_d, acceleration a_d, jerk j_d, yaw psi_d and yaw
rate r_d (``attitudeRate.yaw``; the setpoint's roll and pitch rates are *not* used)::

    e_p = clamp(p_d - p, +-Kpos_P_limit),  e_v = clamp(v_d - v, +-Kpos_D_limit)
    i_p <- i_p + dt e_p                                  (no clamp in the firmware)
    F_d = a_d + g e3 + Kpos_D e_v + Kpos_P e_p + Kpos_I i_p          (per unit mass, m/s^2)
    f   = mass F_d . R e3                                (collective thrust, N)
    z_d = F_d / |F_d|,  y_d = unit(z_d x (cos psi_d, sin psi_d, 0)),  x_d = y_d x z_d
    e_R = vee(R_d^T R - R^T R_d) / 2
    h_w = mass / f (j_d - (z_d . j_d) z_d),  w_d = (-h_w . y_d, h_w . x_d, r_d z_d . e3)
    e_w = w - R^T R_d w_d
    i_R <- i_R + dt e_R                                  (no clamp in the firmware)
    M   = -KR e_R - Komega e_w - KI i_R + w x J w        (N m)

The rate feed-forward ``w_d`` comes from the jerk only: ``cmdFullState`` carries none (the
decoder sets it to 0), so a streamed trajectory gets none (the high-level commander's pieces
do give a jerk); the Mellinger controller (:mod:`cableplan.sim.mellinger`) uses the packet's
body rates instead.

The gyro w is what the sensor driver delivers: every sample of the 1 kHz IMU passes a
second-order Butterworth low-pass at 80 Hz (``sensors_bmi088_bmp3xx.c``,
``GYRO_LPF_CUTOFF_FREQ``; ``lpf2pApply`` of ``utils/src/filter.c``): :func:`lpf2p_apply`.

Gains are the firmware's defaults (:class:`FirmwareGains`); ``g`` is the firmware's 9.81 m/s^2.
Not reproduced: the integrals' reset below 0.01 N of thrust (on the ground only), the power
distribution's per-motor clipping (the collective thrust is clipped to the robot's
[thrust_min, thrust_max] instead, as in plan mode), the state estimator (the controller sees
the true state, plus the simulation's noise) and the float32 arithmetic of the controller
itself (CasADi computes in float64; its rounding, ~1e-7 relative, is far below the
setpoints' quantization, which *is* reproduced in :mod:`cableplan.sim.setpoints`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..export.csv import CRAZYFLIE_GRAVITY
from .dynamics import vee

__all__ = ["FirmwareGains", "firmware_lee_control", "SETPOINT_SIZE", "STATE_SIZE",
           "FIRMWARE_GRAVITY", "ATTITUDE_RATE_HZ", "GYRO_LPF_HZ", "GYRO_RATE_HZ",
           "GYRO_FILTER_SIZE", "lpf2p_coefficients", "lpf2p_apply", "check_onboard_settings"]

#: per-robot setpoint vector (the firmware's ``setpoint_t`` in SI units): position (3) m,
#: velocity (3) m/s, acceleration (3) m/s^2, jerk (3) m/s^3, yaw (1) rad, body rates roll,
#: pitch, yaw (3) rad/s (``attitudeRate``, which the firmware holds in deg/s)
SETPOINT_SIZE = 16
#: per-robot controller state: position integral (3) m s, attitude integral (3) rad s
STATE_SIZE = 6
#: ``GRAVITY_MAGNITUDE`` of the firmware (physicalConstants.h), m/s^2
FIRMWARE_GRAVITY = CRAZYFLIE_GRAVITY
#: ``ATTITUDE_RATE`` of the firmware (stabilizer_types.h): the controller's rate, Hz
ATTITUDE_RATE_HZ = 500.0
#: ``GYRO_LPF_CUTOFF_FREQ`` (sensors_bmi088_bmp3xx.c): cutoff of the gyro's low-pass, Hz
GYRO_LPF_HZ = 80.0
#: the IMU task's rate (``lpf2pInit(&gyroLpf[i], 1000, GYRO_LPF_CUTOFF_FREQ)``), Hz
GYRO_RATE_HZ = 1000.0
#: per-robot gyro filter state: the two delay elements of each axis
GYRO_FILTER_SIZE = 6


def check_onboard_settings(mass, gyro_lpf_hz) -> None:
    """Raise ValueError unless ``mass`` is None, a number > 0 or {robot name: kg > 0} and
    ``gyro_lpf_hz`` is 0 (off) or below the IMU's Nyquist frequency (both controllers)."""
    if not (math.isfinite(float(gyro_lpf_hz)) and 0 <= float(gyro_lpf_hz) < GYRO_RATE_HZ / 2):
        raise ValueError("gyro_lpf_hz must be 0 (off) or in (0, 500) Hz")
    if mass is not None:
        vals = mass.values() if isinstance(mass, dict) else [mass]
        if not all(math.isfinite(float(m)) and float(m) > 0 for m in vals):
            raise ValueError("firmware mass must be > 0 kg")


@dataclass(frozen=True)
class FirmwareGains:
    """The parameters of ``controller_lee.c`` (firmware parameter group ``ctrlLee``).

    Kpos_P (3,) 1/s^2, Kpos_D (3,) 1/s, Kpos_I (3,) 1/s^3: position PID per unit mass;
    Kpos_P_limit m, Kpos_D_limit m/s: clamps of the position and velocity errors;
    KR (3,) N m/rad, Komega (3,) N m s/rad, KI (3,) N m/(rad s): attitude PID.
    mass : None (each controller uses its robot's own ``robots[].mass``), a number, or
    {robot name: kg}: the firmware's ``ctrlLee.mass``.  J (3,) kg m^2: ``ctrlLee.J`` (used
    only in the gyroscopic term).  gyro_lpf_hz: the gyro's low-pass (sensor driver; 0 = off).
    Defaults: the firmware's (Kpos_P 7, Kpos_D 4, Kpos_I 0, limits 100, KR 0.007/0.007/0.008,
    Komega 0.00115/0.00115/0.002, KI 0.03, J 16.57/16.66/29.26e-6, gyro low-pass 80 Hz).
    """

    Kpos_P: tuple = (7.0, 7.0, 7.0)
    Kpos_D: tuple = (4.0, 4.0, 4.0)
    Kpos_I: tuple = (0.0, 0.0, 0.0)
    Kpos_P_limit: float = 100.0
    Kpos_D_limit: float = 100.0
    KR: tuple = (0.007, 0.007, 0.008)
    Komega: tuple = (0.00115, 0.00115, 0.002)
    KI: tuple = (0.03, 0.03, 0.03)
    mass: object = None
    J: tuple = (16.571710e-6, 16.655602e-6, 29.261652e-6)
    gyro_lpf_hz: float = GYRO_LPF_HZ
    controller: str = "lee"

    def __post_init__(self):
        for k in ("Kpos_P", "Kpos_D", "Kpos_I", "KR", "Komega", "KI", "J"):
            v = np.broadcast_to(np.asarray(getattr(self, k), float), (3,))
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"firmware gain {k} must be three numbers >= 0")
            object.__setattr__(self, k, tuple(float(a) for a in v))
        for k in ("Kpos_P_limit", "Kpos_D_limit"):
            if not float(getattr(self, k)) > 0:
                raise ValueError(f"firmware gain {k} must be > 0")
        if self.controller != "lee":
            raise ValueError("FirmwareGains.controller is 'lee' (see MellingerGains)")
        check_onboard_settings(self.mass, self.gyro_lpf_hz)

    @property
    def state_size(self) -> int:
        """Controller state per robot (:data:`STATE_SIZE`)."""
        return STATE_SIZE

    def describe(self) -> str:
        return ("Crazyflie firmware controller_lee.c (stabilizer.controller = 5; onboard: robot "
                "mass and inertia), 500 Hz")

    def to_dict(self) -> dict:
        return {"controller": "lee", "Kpos_P": list(self.Kpos_P), "Kpos_D": list(self.Kpos_D),
                "Kpos_I": list(self.Kpos_I), "Kpos_P_limit": self.Kpos_P_limit,
                "Kpos_D_limit": self.Kpos_D_limit, "KR": list(self.KR),
                "Komega": list(self.Komega), "KI": list(self.KI),
                "J": list(self.J), "gyro_lpf_hz": self.gyro_lpf_hz,
                "mass_kg": dict(self.mass) if isinstance(self.mass, dict) else self.mass}


def _unit(v):
    return v / ca.sqrt(ca.dot(v, v) + 1e-30)


def firmware_lee_control(p, v, R, W, sp, c, mass: float, inertia, gains: FirmwareGains,
                         dt: float, thrust_min: float, thrust_max: float):
    """Symbolic (CasADi) ``controller_lee.c`` step for one robot (see the module docstring).

    Parameters
    ----------
    p, v, W : 3x1 estimated position (m), velocity (m/s), gyro body rate (rad/s).
    R : 3x3 estimated attitude (body to world).
    sp : SETPOINT_SIZE x 1 setpoint.
    c : STATE_SIZE x 1 controller state (position and attitude integrals).
    mass : kg, the controller's mass parameter; inertia : (3,) kg m^2.
    dt : s, the controller period (1 / ATTITUDE_RATE_HZ).

    Returns
    -------
    (f, M, f_unsat, c_next) : saturated thrust (N), torque 3x1 (N m), thrust before
    saturation (N), next controller state.
    """
    pd, vd, ad, jd = sp[0:3], sp[3:6], sp[6:9], sp[9:12]
    psi, rd = sp[12], sp[15]            # attitudeRate.roll/pitch unused (as the firmware)
    kp, kd, ki = ca.DM(gains.Kpos_P), ca.DM(gains.Kpos_D), ca.DM(gains.Kpos_I)
    kR, kw, kI = ca.DM(gains.KR), ca.DM(gains.Komega), ca.DM(gains.KI)
    J = ca.DM(np.asarray(inertia, float))
    lp, ld = float(gains.Kpos_P_limit), float(gains.Kpos_D_limit)
    e_p = ca.fmin(ca.fmax(pd - p, -lp), lp)
    e_v = ca.fmin(ca.fmax(vd - v, -ld), ld)
    i_p = c[0:3] + dt * e_p
    F = ad + ca.vertcat(0, 0, FIRMWARE_GRAVITY) + kd * e_v + kp * e_p + ki * i_p
    f_unsat = mass * ca.dot(F, R[:, 2])
    zd = ca.if_else(f_unsat > 0, _unit(F), ca.DM([0, 0, 1]))
    xc = ca.vertcat(ca.cos(psi), ca.sin(psi), 0)
    yd = _unit(ca.cross(zd, xc))
    xd = ca.cross(yd, zd)
    Rd = ca.horzcat(xd, yd, zd)
    eR = 0.5 * vee(Rd.T @ R - R.T @ Rd)
    jo = jd - ca.dot(zd, jd) * zd
    hw = ca.if_else(f_unsat != 0, mass / f_unsat, 0) * jo
    wd = ca.vertcat(-ca.dot(hw, yd), ca.dot(hw, xd), rd * zd[2])
    e_w = W - R.T @ Rd @ wd
    i_R = c[3:6] + dt * eR
    M = -kR * eR - kw * e_w - kI * i_R + ca.cross(W, J * W)
    f = ca.fmin(ca.fmax(f_unsat, thrust_min), thrust_max)
    return f, M, f_unsat, ca.vertcat(i_p, i_R)


def lpf2p_coefficients(sample_hz: float, cutoff_hz: float) -> tuple:
    """(b0, b1, b2, a1, a2) of the firmware's second-order Butterworth low-pass
    (``lpf2pSetCutoffFreq``, utils/src/filter.c: bilinear transform, prewarped)."""
    ohm = math.tan(math.pi * cutoff_hz / sample_hz)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    return (b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c,
            (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c)


def lpf2p_apply(d, sample, coefs):
    """One ``lpf2pApply`` on three axes (symbolic or numpy): ``d`` (6,) the delay elements
    (element 1 of x, y, z, then element 2), ``sample`` (3,); returns (output (3,), next d).
    ``coefs`` None: no filter (output = sample, d unchanged)."""
    if coefs is None:
        return sample, d
    b0, b1, b2, a1, a2 = coefs
    d1, d2 = d[0:3], d[3:6]
    d0 = sample - a1 * d1 - a2 * d2
    out = b0 * d0 + b1 * d1 + b2 * d2
    nxt = ca.vertcat(d0, d1) if isinstance(d, (ca.SX, ca.MX, ca.DM)) else np.concatenate(
        [d0, d1])
    return out, nxt
