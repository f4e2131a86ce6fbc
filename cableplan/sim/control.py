"""Geometric tracking control on SE(3) (Lee, Leok & McClamroch, CDC 2010) for each robot.

For a robot holding cable point j, with measured position x, velocity v, attitude R and body rate
W, and a reference from the plan (position x_d, velocity v_d, thrust vector f_d = R_d f e3 of the
flatness map, yaw psi_d, body rate W_d and angular acceleration W_d' from the map)::

    e_x = x - x_d,  e_v = v - v_d
    F   = f_d - m_bar (K_x e_x + K_v e_v)           desired force (N); f_d already holds
                                                    m_bar (a_d + g e3), the damping and the
                                                    planned cable forces (paper eq. 2a)
    b3c = F / |F|,  b2c = b3c x b1d / |b3c x b1d|,  b1c = b2c x b3c,
    b1d = (cos psi_d, sin psi_d, 0)
    R_c = [b1c b2c b3c]
    f   = clip(F . R e3, thrust_min, thrust_max)    collective thrust (N)
    e_R = vee(R_c^T R - R^T R_c) / 2,  e_W = W - R^T R_c W_d
    M   = -K_R e_R - K_W e_W + W x J W - J (hat(W) R^T R_c W_d - R^T R_c W_d')

Lee's Omega_c is the body rate of R_c; here, as usual in flight code, the plan's W_d and W_d'
(exact, from the flatness map) are fed forward instead: they coincide with Omega_c when the
position errors vanish.  ``m_bar`` is the planning model's robot + point mass.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .dynamics import hat, vee

__all__ = ["Gains", "lee_control", "REF_SIZE"]

# per-robot reference vector: x_d (3), v_d (3), f_d (3), psi_d (1), W_d (3), W_d' (3)
REF_SIZE = 16


@dataclass(frozen=True)
class Gains:
    """Controller gains, Crazyflie-size defaults (Crazyflie firmware ``controller_lee.c``).

    kx : (3,) position gain in 1/s^2 (multiplied by the mass: N/m per kg).
    kv : (3,) velocity gain in 1/s (N s/m per kg).
    kR : (3,) attitude gain in N m/rad.
    kW : (3,) body-rate gain in N m s/rad.

    With J = diag(1.66e-5, 1.66e-5, 2.93e-5) kg m^2 the attitude loop has a natural frequency of
    ~20 rad/s (roll/pitch, damping ratio ~1.7); the position loop ~2.6 rad/s (ratio ~0.76).
    """

    kx: tuple = (7.0, 7.0, 7.0)
    kv: tuple = (4.0, 4.0, 4.0)
    kR: tuple = (0.007, 0.007, 0.008)
    kW: tuple = (0.00115, 0.00115, 0.002)

    def __post_init__(self):
        for k in ("kx", "kv", "kR", "kW"):
            v = np.broadcast_to(np.asarray(getattr(self, k), float), (3,))
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"gain {k} must be three numbers >= 0")
            object.__setattr__(self, k, tuple(float(a) for a in v))

    def to_dict(self) -> dict:
        return {"kx_1_per_s2": list(self.kx), "kv_1_per_s": list(self.kv),
                "kR_Nm_per_rad": list(self.kR), "kW_Nms_per_rad": list(self.kW)}


def lee_control(x, v, R, W, ref, mbar: float, inertia, gains: Gains,
                thrust_min: float, thrust_max: float):
    """Symbolic (CasADi) Lee controller for one robot.

    Parameters
    ----------
    x, v, W : 3x1 measured position (m), velocity (m/s), body rate (rad/s).
    R : 3x3 measured attitude (body to world).
    ref : REF_SIZE x 1 reference (see ``REF_SIZE``).
    mbar : robot + point mass of the planning model, kg.
    inertia : (3,) kg m^2.

    Returns
    -------
    (f, M, f_unsat) : saturated collective thrust (N), torque 3x1 (N m), unsaturated thrust.
    """
    xd, vd, fd = ref[0:3], ref[3:6], ref[6:9]
    psi, Wd, dWd = ref[9], ref[10:13], ref[13:16]
    kx, kv = ca.DM(gains.kx), ca.DM(gains.kv)
    kR, kW = ca.DM(gains.kR), ca.DM(gains.kW)
    J = ca.DM(np.asarray(inertia, float))
    ex = x - xd
    ev = v - vd
    F = fd - mbar * (kx * ex + kv * ev)
    b3c = F / ca.sqrt(ca.dot(F, F) + 1e-30)
    b1d = ca.vertcat(ca.cos(psi), ca.sin(psi), 0)
    c = ca.cross(b3c, b1d)
    b2c = c / ca.sqrt(ca.dot(c, c) + 1e-30)
    b1c = ca.cross(b2c, b3c)
    Rc = ca.horzcat(b1c, b2c, b3c)
    f_unsat = ca.dot(F, R[:, 2])
    f = ca.fmin(ca.fmax(f_unsat, thrust_min), thrust_max)
    eR = 0.5 * vee(Rc.T @ R - R.T @ Rc)
    RtRc = R.T @ Rc
    eW = W - RtRc @ Wd
    JW = J * W
    M = (-kR * eR - kW * eW + ca.cross(W, JW)
         - J * (hat(W) @ RtRc @ Wd - RtRc @ dWd))
    return f, M, f_unsat
