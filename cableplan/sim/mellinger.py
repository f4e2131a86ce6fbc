"""The Crazyflie's onboard Mellinger controller, as the firmware runs it
(``controller_mellinger.c``, ``stabilizer.controller = 2``).

A reproduction, written from the firmware's source (bitcraze/crazyflie-firmware,
``src/modules/src/controller/controller_mellinger.c``, function ``controllerMellinger``, and
``src/modules/src/power_distribution_quadrotor.c``, ``powerDistributionLegacy``), of what a
Crazyflie computes from a setpoint and its state estimate.  Unlike ``controller_lee.c`` it
feeds the setpoint's *body rates* (``setpoint.attitudeRate``: what ``cmdFullState`` transmits
as ``rateRoll, ratePitch, rateYaw``) forward into its attitude loop.  It knows only the
robot's mass parameter (``ctrlMel.mass``): no cable.

Every 1/500 s (``ATTITUDE_RATE``), with the setpoint's position p_d, velocity v_d,
acceleration a_d, yaw psi_d and body rates w_d, in the world frame of the simulator (the
firmware's "legacy" pitch inversion, applied to the pitch error, the pitch rates and the pitch
command alike, cancels and is left out)::

    e_p = p_d - p,  e_v = v_d - v
    i_p <- clamp(i_p + dt e_p, +-(i_range_xy, i_range_xy, i_range_z))           (m s)
    F   = mass (a_d + g e3) + kp e_p + kd e_v + ki i_p                           (N)
    T   = F . R e3                                                (current thrust, N)
    z_d = F / |F|,  y_d = unit(z_d x (cos psi_d, sin psi_d, 0)),  x_d = y_d x z_d
    e_R = vee(R_d^T R - R^T R_d)                       (no factor 1/2, unlike Lee's)
    e_w = w_d - w
    d_w = ((w_d - w_d_prev) - (w - w_prev)) / dt                 (roll and pitch only)
    i_R <- clamp(i_R - dt e_R, +-(i_range_m_xy, i_range_m_xy, i_range_m_z))
    u   = -kR e_R + kw e_w + ki_m i_R + kd_omega_rp d_w         (PWM units, +-32000)
    thrust command = massThrust T                                           (PWM units)

The commands are PWM units of the motor mixer (``powerDistributionLegacy``: motor i gets
thrust -+ roll/2 -+ pitch/2 -+ yaw); with the firmware's battery-compensated thrust model
(``motorsCompensateBatteryVoltage``, default on the Crazyflie 2.x) a motor's force is its
command / 65535 * ``THRUST_MAX`` (0.12 N, ``platform_defaults_cf2.h``, 2.1+ propellers), so
the collective thrust is ``4 k massThrust T`` and the torques ``(2 a k u_x, 2 a k u_y,
4 c k u_z)`` with ``k = THRUST_MAX / 65535`` N, ``a = ARM_LENGTH / sqrt(2)`` and ``c =
THRUST2TORQUE`` (the arm and drag factors of ``powerDistributionForceTorque``).  The
firmware's default ``massThrust`` = 132000 gives 0.967 N per newton asked (its thrust is
3.3 % short; the z integral absorbs it in a hover); 65535 / (4 THRUST_MAX) = 136531.25 makes
it exact.

Not reproduced (as for :mod:`cableplan.sim.firmware`): the reset of the integrals on the
ground, the per-motor clipping (the collective thrust is clipped to the robot's
[thrust_min, thrust_max] instead), the int16 truncation of roll/2 and pitch/2 in the mixer
(below 1e-6 N m), and the float32 arithmetic of the controller itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .dynamics import vee
from .firmware import FIRMWARE_GRAVITY, GYRO_LPF_HZ, check_onboard_settings

__all__ = ["MellingerGains", "mellinger_control", "mellinger_hover_state",
           "MELLINGER_STATE_SIZE", "PWM_MAX",
           "CF_THRUST_MAX", "CF_ARM_LENGTH", "CF_THRUST2TORQUE"]

#: per-robot controller state: position integral (3) m s, attitude integral (3) rad s,
#: previous setpoint body rate roll, pitch (2) rad/s, previous gyro roll, pitch (2) rad/s
MELLINGER_STATE_SIZE = 10
#: ``UINT16_MAX``: a motor command at full power
PWM_MAX = 65535.0
#: ``THRUST_MAX`` (N per motor), ``ARM_LENGTH`` (m), ``THRUST2TORQUE`` (m) of
#: ``platform_defaults_cf2.h`` (Crazyflie 2.1+ propellers, battery compensation on)
CF_THRUST_MAX = 0.12
CF_ARM_LENGTH = 0.046
CF_THRUST2TORQUE = 0.0069928948992470565


@dataclass(frozen=True)
class MellingerGains:
    """The parameters of ``controller_mellinger.c`` (firmware parameter group ``ctrlMel``).

    kp_xy, kp_z N/m; kd_xy, kd_z N s/m; ki_xy, ki_z N/(m s); i_range_xy, i_range_z m s
    (clamps of the position integral); kR_xy, kR_z PWM/rad-ish (per unit of e_R); kw_xy,
    kw_z PWM s/rad; ki_m_xy, ki_m_z PWM/(rad s); i_range_m_xy, i_range_m_z rad s;
    kd_omega_rp PWM s^2/rad; massThrust PWM/N.  ``mass``: None (each controller uses its
    robot's ``robots[].mass``), a number, or {robot name: kg} (``ctrlMel.mass``).
    thrust_max_motor N, arm_length m, thrust2torque m: the platform's thrust model (not
    parameters of the controller; ``platform_defaults_cf2.h``); gyro_lpf_hz: the gyro's
    low-pass (sensor driver, 0 = off).  Defaults: the firmware's.
    """

    kp_xy: float = 0.4
    kd_xy: float = 0.2
    ki_xy: float = 0.05
    i_range_xy: float = 2.0
    kp_z: float = 1.25
    kd_z: float = 0.4
    ki_z: float = 0.05
    i_range_z: float = 0.4
    kR_xy: float = 70000.0
    kw_xy: float = 20000.0
    ki_m_xy: float = 0.0
    i_range_m_xy: float = 1.0
    kR_z: float = 60000.0
    kw_z: float = 12000.0
    ki_m_z: float = 500.0
    i_range_m_z: float = 1500.0
    kd_omega_rp: float = 200.0
    massThrust: float = 132000.0
    mass: object = None
    thrust_max_motor: float = CF_THRUST_MAX
    arm_length: float = CF_ARM_LENGTH
    thrust2torque: float = CF_THRUST2TORQUE
    gyro_lpf_hz: float = GYRO_LPF_HZ
    controller: str = "mellinger"

    def __post_init__(self):
        for k in ("kp_xy", "kd_xy", "ki_xy", "i_range_xy", "kp_z", "kd_z", "ki_z",
                  "i_range_z", "kR_xy", "kw_xy", "ki_m_xy", "i_range_m_xy", "kR_z", "kw_z",
                  "ki_m_z", "i_range_m_z", "kd_omega_rp"):
            v = float(getattr(self, k))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"Mellinger gain {k} must be a number >= 0")
            object.__setattr__(self, k, v)
        for k in ("massThrust", "thrust_max_motor", "arm_length", "thrust2torque"):
            v = float(getattr(self, k))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Mellinger parameter {k} must be > 0")
            object.__setattr__(self, k, v)
        if self.controller != "mellinger":
            raise ValueError("MellingerGains.controller is 'mellinger'")
        check_onboard_settings(self.mass, self.gyro_lpf_hz)

    @property
    def state_size(self) -> int:
        """Controller state per robot (:data:`MELLINGER_STATE_SIZE`)."""
        return MELLINGER_STATE_SIZE

    @property
    def newton_per_pwm(self) -> float:
        """k: a motor's force per unit of its command, N (``THRUST_MAX / UINT16_MAX``)."""
        return self.thrust_max_motor / PWM_MAX

    def torque_scale(self) -> np.ndarray:
        """(3,) N m per PWM unit of the roll, pitch and yaw commands (legacy mixer)."""
        k = self.newton_per_pwm
        a = self.arm_length / math.sqrt(2.0)
        return np.array([2 * a * k, 2 * a * k, 4 * self.thrust2torque * k])

    def thrust_scale(self) -> float:
        """Collective thrust (N) per newton of the controller's T: 4 k massThrust."""
        return 4.0 * self.newton_per_pwm * self.massThrust

    def position_gains(self):
        """((3,) kp N/m, (3,) kd N s/m, (3,) ki N/(m s), (3,) integral clamps m s)."""
        return (np.array([self.kp_xy, self.kp_xy, self.kp_z]),
                np.array([self.kd_xy, self.kd_xy, self.kd_z]),
                np.array([self.ki_xy, self.ki_xy, self.ki_z]),
                np.array([self.i_range_xy, self.i_range_xy, self.i_range_z]))

    def describe(self) -> str:
        return ("Crazyflie firmware controller_mellinger.c (stabilizer.controller = 2; onboard: "
                "robot mass only; body-rate feed-forward), 500 Hz")

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in (
            "kp_xy", "kd_xy", "ki_xy", "i_range_xy", "kp_z", "kd_z", "ki_z", "i_range_z",
            "kR_xy", "kw_xy", "ki_m_xy", "i_range_m_xy", "kR_z", "kw_z", "ki_m_z",
            "i_range_m_z", "kd_omega_rp", "massThrust", "thrust_max_motor", "arm_length",
            "thrust2torque", "gyro_lpf_hz")}
        d["controller"] = "mellinger"
        d["mass_kg"] = dict(self.mass) if isinstance(self.mass, dict) else self.mass
        return d


def _unit(v):
    return v / ca.sqrt(ca.dot(v, v) + 1e-30)


def _clamp(v, lim):
    return ca.fmin(ca.fmax(v, -lim), lim)


def mellinger_control(p, v, R, W, sp, c, mass: float, gains: MellingerGains, dt: float,
                      thrust_min: float, thrust_max: float):
    """Symbolic (CasADi) ``controllerMellinger`` step for one robot (module docstring).

    Parameters
    ----------
    p, v, W : 3x1 estimated position (m), velocity (m/s), gyro body rate (rad/s).
    R : 3x3 estimated attitude (body to world).
    sp : SETPOINT_SIZE x 1 setpoint (:data:`cableplan.sim.firmware.SETPOINT_SIZE`: position,
        velocity, acceleration, jerk (unused), yaw, body rates).
    c : MELLINGER_STATE_SIZE x 1 controller state.
    mass : kg, ``ctrlMel.mass``.  dt : s, the controller period (1 / ATTITUDE_RATE).

    Returns
    -------
    (f, M, f_unsat, c_next) : saturated thrust (N), torque 3x1 (N m), thrust before
    saturation (N), next controller state.
    """
    pd, vd, ad = sp[0:3], sp[3:6], sp[6:9]
    psi, wd = sp[12], sp[13:16]
    kp, kd, ki, irange = (ca.DM(a) for a in gains.position_gains())
    e_p = pd - p
    e_v = vd - v
    i_p = _clamp(c[0:3] + dt * e_p, irange)
    F = mass * (ad + ca.vertcat(0, 0, FIRMWARE_GRAVITY)) + kp * e_p + kd * e_v + ki * i_p
    T = ca.dot(F, R[:, 2])
    zd = _unit(F)
    xc = ca.vertcat(ca.cos(psi), ca.sin(psi), 0)
    yd = _unit(ca.cross(zd, xc))
    xd = ca.cross(yd, zd)
    Rd = ca.horzcat(xd, yd, zd)
    eR = vee(Rd.T @ R - R.T @ Rd)
    ew = wd - W
    d_w = ((wd[0:2] - c[6:8]) - (W[0:2] - c[8:10])) / dt
    i_R = _clamp(c[3:6] - dt * eR, ca.DM([gains.i_range_m_xy, gains.i_range_m_xy,
                                         gains.i_range_m_z]))
    kR = ca.DM([gains.kR_xy, gains.kR_xy, gains.kR_z])
    kw = ca.DM([gains.kw_xy, gains.kw_xy, gains.kw_z])
    kim = ca.DM([gains.ki_m_xy, gains.ki_m_xy, gains.ki_m_z])
    u = -kR * eR + kw * ew + kim * i_R + gains.kd_omega_rp * ca.vertcat(d_w, 0)
    u = _clamp(u, 32000.0)
    M = ca.DM(gains.torque_scale()) * u
    f_unsat = gains.thrust_scale() * T
    f = ca.fmin(ca.fmax(f_unsat, thrust_min), thrust_max)
    return f, M, f_unsat, ca.vertcat(i_p, i_R, wd[0:2], W[0:2])


def mellinger_hover_state(thrust_vector, accel_setpoint, mass: float,
                          gains: MellingerGains) -> np.ndarray:
    """(MELLINGER_STATE_SIZE,) the controller state after a long hover at the plan's start.

    The position integral has converged (within its clamps) to what makes the collective
    thrust ``thrust_scale * F`` equal the planned start thrust vector ``thrust_vector`` (3,) N
    with the start setpoint's acceleration ``accel_setpoint`` (3,) m/s^2; the attitude
    integral and the previous rates are 0 (at rest).
    """
    _, _, ki, irange = gains.position_gains()
    need = (np.asarray(thrust_vector, float) / gains.thrust_scale()
            - mass * (np.asarray(accel_setpoint, float) + [0.0, 0.0, FIRMWARE_GRAVITY]))
    i_p = np.where(ki > 0, need / np.where(ki > 0, ki, 1.0), 0.0)
    out = np.zeros(MELLINGER_STATE_SIZE)
    out[0:3] = np.clip(i_p, -irange, irange)
    return out
