"""Dense full-state references (docs/cli.md): robots/NAME.csv and cable.csv, and the NPZ.

robots/NAME.csv has the SPEC's columns, then ``ax_cmd, ay_cmd, az_cmd``: the acceleration
setpoint to stream with ``cmdFullState``.  A Crazyflie's onboard controller commands the thrust
vector ``m (a_sp + g e3)`` from its own mass ``m`` (the firmware's ``ctrlLee.mass``, set to the
robot's ``mass``) and its ``g`` = 9.81 m/s^2; with ``a_cmd = f_d / m - g e3``, f_d the planned
thrust vector (cable forces and the held point's mass included), that is exactly the planned
thrust.  ``ax, ay, az`` stay the robot's true (kinematic) acceleration.
"""
from __future__ import annotations

import io

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["ROBOT_COLUMNS", "SPEC_ROBOT_COLUMNS", "CRAZYFLIE_GRAVITY", "robot_table",
           "accel_setpoint", "cable_table", "table_text", "npz_bytes",
           "quaternions"]

SPEC_ROBOT_COLUMNS = ("t,x,y,z,vx,vy,vz,ax,ay,az,jx,jy,jz,sx,sy,sz,yaw,yaw_rate,thrust,"
                      "qw,qx,qy,qz,wx,wy,wz,tau_x,tau_y,tau_z").split(",")
ROBOT_COLUMNS = SPEC_ROBOT_COLUMNS + ["ax_cmd", "ay_cmd", "az_cmd"]
#: ``GRAVITY_MAGNITUDE`` of the Crazyflie firmware, m/s^2
CRAZYFLIE_GRAVITY = 9.81


def accel_setpoint(thrust_vector: np.ndarray, mass: float) -> np.ndarray:
    """(N, 3) m/s^2: the acceleration setpoint a with mass (a + g e3) = thrust_vector (N, 3) N,
    g = CRAZYFLIE_GRAVITY, ``mass`` the onboard controller's mass parameter in kg."""
    a = np.asarray(thrust_vector, float) / float(mass)
    a[:, 2] -= CRAZYFLIE_GRAVITY
    return a


def quaternions(R: np.ndarray) -> np.ndarray:
    """(N, 4) scalar-first unit quaternions of rotations (N, 3, 3), sign-continuous, qw >= 0
    at the first sample."""
    q = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    if q[0, 0] < 0:
        q[0] = -q[0]
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def robot_table(S: dict, robot, point: int) -> np.ndarray:
    """(N, 32) rows of one robot's full-state reference in ROBOT_COLUMNS order (the acceleration
    setpoint with the robot's own ``mass``)."""
    i = point - 1
    R = S["robots"][robot.name]
    cols = [S["t"][:, None], S["p"][:, i], S["v"][:, i], S["acc"][:, i], S["jerk"][:, i],
            S["snap"][:, i], R["yaw"][:, None], R["yaw_rate"][:, None], R["thrust"][:, None],
            quaternions(R["R"]), R["omega"], R["torque"],
            accel_setpoint(R["thrust_vector"], robot.mass)]
    return np.hstack(cols)


def cable_columns(system) -> list[str]:
    cols = ["t"] + [f"p{q}_{a}" for q in range(1, system.n + 1) for a in "xyz"]
    if system.anchor is not None:
        cols.append("tension_0")
    cols += [f"tension_{s}" for s in range(1, system.n)]
    return cols


def cable_table(S: dict, system) -> tuple[list[str], np.ndarray]:
    N = S["t"].size
    data = np.hstack([S["t"][:, None], S["p"].reshape(N, -1), S["tension"]])
    return cable_columns(system), data


def table_text(columns, data: np.ndarray, fmt: str = "%.10g", position_cols=()) -> str:
    """CSV text; positions with 9 decimals (users differentiate them).  Refuses NaN/inf."""
    if not np.all(np.isfinite(data)):
        bad = [columns[j] for j in np.where(~np.all(np.isfinite(data), axis=0))[0]]
        raise ValueError(f"non-finite values in columns {bad[:5]}: refusing to export")
    fmts = [("%.9f" if c in position_cols else fmt) for c in columns]
    buf = io.StringIO()
    buf.write(",".join(columns) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt=fmts)
    return buf.getvalue()


def npz_bytes(S: dict, system) -> bytes:
    """Every sampled quantity of robots and cable in one NPZ (keys documented in the README)."""
    arrays = {"t": S["t"], "p": S["p"], "v": S["v"], "acc": S["acc"], "jerk": S["jerk"],
              "snap": S["snap"], "tension": S["tension"]}
    for name, R in S["robots"].items():
        for k, v in R.items():
            arrays[f"{name}/{k}"] = v
        arrays[f"{name}/quaternion_wxyz"] = quaternions(R["R"])
    for k, v in arrays.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"non-finite values in {k}: refusing to export")
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()
