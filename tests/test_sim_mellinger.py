"""The firmware's Mellinger controller (``--firmware-controller mellinger``) and the gyro's
low-pass: against a literal transcription of the firmware's C (its own frame conventions,
motor mixer and motor geometry), against scipy's Butterworth design, against hand-written
cable physics, and flying the shipped c1 plan's export within the issue's 5 mm.

The transcription below follows ``controllerMellinger`` (controller_mellinger.c) line by
line in the firmware's *legacy* frame (pitch inverted, the Mathematica-generated attitude
error, degrees in the setpoint and the gyro), then ``powerDistributionLegacy``
(power_distribution_quadrotor.c) to four motor commands, the battery-compensated thrust model
(motor force = command / 65535 * THRUST_MAX) and the quadrotor's geometry (arm 0.046 m at 45
degrees, drag ratio THRUST2TORQUE; the same matrix as Crazyswarm2's simulator) to a thrust and
a torque.  The product's version works in the simulator's frame with precomputed scale
factors; the two must agree.
"""
from __future__ import annotations

import json
import math
import runpy
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from cableplan.errors import ProblemError
from cableplan.sim import AnalyticReference, simulate
from cableplan.sim.firmware import FirmwareGains, lpf2p_apply, lpf2p_coefficients
from cableplan.sim.mellinger import MellingerGains, mellinger_control
from cableplan.sim.setpoints import FullStateStream, int16_milli

from conftest import G, get_case, hand_forces

DT = 1.0 / 500.0


# -- a literal transcription of the firmware ---------------------------------------------------
def _clamp(v, lo, hi):
    return min(max(v, lo), hi)


def _norm(v):
    return v / np.linalg.norm(v)


def _quat2rotmat(q):                               # math3d.h, q = (x, y, z, w)
    x, y, z, w = q
    return np.array([[1 - 2 * y * y - 2 * z * z, 2 * x * y - 2 * z * w, 2 * x * z + 2 * y * w],
                     [2 * x * y + 2 * z * w, 1 - 2 * x * x - 2 * z * z, 2 * y * z - 2 * x * w],
                     [2 * x * z - 2 * y * w, 2 * y * z + 2 * x * w, 1 - 2 * x * x - 2 * y * y]])


class FirmwareMellinger:
    """controllerMellinger + powerDistributionLegacy + the motors, in the firmware's units."""

    def __init__(self, mass, thrust_max=0.12, arm=0.046, t2t=0.0069928948992470565):
        self.mass = mass
        self.k = thrust_max / 65535.0
        self.arm, self.t2t = 0.707106781 * arm, t2t
        self.i = np.zeros(3)          # i_error_x, y, z
        self.im = np.zeros(3)         # i_error_m_x, y, z
        self.prev = np.zeros(4)       # prev_omega_roll, _pitch, prev_setpoint_omega_roll, _pitch

    def step(self, pos, vel, quat, gyro_deg, sp_pos, sp_vel, sp_acc, sp_yaw, sp_rate_deg):
        r_err, v_err = sp_pos - pos, sp_vel - vel
        self.i[2] = _clamp(self.i[2] + r_err[2] * DT, -0.4, 0.4)
        self.i[0] = _clamp(self.i[0] + r_err[0] * DT, -2.0, 2.0)
        self.i[1] = _clamp(self.i[1] + r_err[1] * DT, -2.0, 2.0)
        desired_yaw = math.degrees(sp_yaw)         # quat2rpy of the packet's yaw quaternion
        R = _quat2rotmat(quat)
        z_axis = R[:, 2]
        t = np.array([
            self.mass * sp_acc[0] + 0.4 * r_err[0] + 0.2 * v_err[0] + 0.05 * self.i[0],
            self.mass * sp_acc[1] + 0.4 * r_err[1] + 0.2 * v_err[1] + 0.05 * self.i[1],
            self.mass * (sp_acc[2] + 9.81) + 1.25 * r_err[2] + 0.4 * v_err[2] + 0.05 * self.i[2]])
        current = t @ z_axis
        zd = _norm(t)
        xc = np.array([math.cos(math.radians(desired_yaw)), math.sin(math.radians(desired_yaw)),
                       0.0])
        yd = _norm(np.cross(zd, xc))
        xd = np.cross(yd, zd)
        x, y, z, w = quat
        q2 = lambda a: a * a  # noqa: E731
        eRx = ((-1 + 2 * q2(x) + 2 * q2(y)) * yd[2] + zd[1]
               - 2 * (x * yd[0] * z + y * yd[1] * z - x * y * zd[0] + q2(x) * zd[1]
                      + q2(z) * zd[1] - y * z * zd[2])
               + 2 * w * (-(y * yd[0]) - z * zd[0] + x * (yd[1] + zd[2])))
        eRy = (xd[2] - zd[0]
               - 2 * (q2(x) * xd[2] + y * (xd[2] * y - xd[1] * z) - (q2(y) + q2(z)) * zd[0]
                      + x * (-(xd[0] * z) + y * zd[1] + z * zd[2])
                      + w * (x * xd[1] + z * zd[1] - y * (xd[0] + zd[2]))))
        eRz = (yd[0] - 2 * (y * (x * xd[0] + y * yd[0] - x * yd[1]) + w * (x * xd[2] + y * yd[2]))
               + 2 * (-(xd[2] * y) + w * (xd[0] + yd[1]) + x * yd[2]) * z - 2 * yd[0] * q2(z)
               + xd[1] * (-1 + 2 * q2(x) + 2 * q2(z)))
        eR = np.array([eRx, -eRy, eRz])            # "Account for Crazyflie coordinate system"
        s_roll, s_pitch, s_yaw = (math.radians(gyro_deg[0]), -math.radians(gyro_deg[1]),
                                  math.radians(gyro_deg[2]))
        ew = np.array([math.radians(sp_rate_deg[0]) - s_roll,
                       -math.radians(sp_rate_deg[1]) - s_pitch,
                       math.radians(sp_rate_deg[2]) - s_yaw])
        d_roll = ((math.radians(sp_rate_deg[0]) - self.prev[2]) - (s_roll - self.prev[0])) / DT
        d_pitch = ((-(math.radians(sp_rate_deg[1]) - self.prev[3]))
                   - (s_pitch - self.prev[1])) / DT
        self.prev = np.array([s_roll, s_pitch, math.radians(sp_rate_deg[0]),
                              math.radians(sp_rate_deg[1])])
        self.im[0] = _clamp(self.im[0] - eR[0] * DT, -1.0, 1.0)
        self.im[1] = _clamp(self.im[1] - eR[1] * DT, -1.0, 1.0)
        self.im[2] = _clamp(self.im[2] - eR[2] * DT, -1500.0, 1500.0)
        Mx = -70000 * eR[0] + 20000 * ew[0] + 0.0 * self.im[0] + 200 * d_roll
        My = -70000 * eR[1] + 20000 * ew[1] + 0.0 * self.im[1] + 200 * d_pitch
        Mz = -60000 * eR[2] + 12000 * ew[2] + 500 * self.im[2]
        thrust = 132000 * current
        roll, pitch, yaw = _clamp(Mx, -32000, 32000), _clamp(My, -32000, 32000), \
            _clamp(-Mz, -32000, 32000)
        r, p = roll / 2.0, pitch / 2.0              # powerDistributionLegacy
        m = np.array([thrust - r + p + yaw, thrust - r - p - yaw, thrust + r - p + yaw,
                      thrust + r + p - yaw])
        f = m * self.k                              # battery-compensated motor forces, N
        a, c = self.arm, self.t2t
        torque = np.array([a * (-f[0] - f[1] + f[2] + f[3]), a * (-f[0] + f[1] + f[2] - f[3]),
                           c * (-f[0] + f[1] - f[2] + f[3])])
        return f.sum(), torque


@pytest.fixture(scope="module")
def product_step():
    g = MellingerGains()
    p, v, W = ca.SX.sym("p", 3), ca.SX.sym("v", 3), ca.SX.sym("W", 3)
    R = ca.SX.sym("R", 3, 3)
    sp, c = ca.SX.sym("sp", 16), ca.SX.sym("c", 10)
    f, M, fu, cn = mellinger_control(p, v, R, W, sp, c, 0.032, g, DT, 0.0, 10.0)
    return ca.Function("mel", [p, v, R, W, sp, c], [f, M, fu, cn])


vec3 = st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.array)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
           lambda q: abs(q[3]) > 0.6 and sum(a * a for a in q) > 0.4),
       vec3, vec3, vec3, vec3, vec3, st.floats(-3, 3), vec3, st.floats(0.0, 3.0))
def test_mellinger_matches_the_firmware_transcription(product_step, q, dp, dv, gyro, acc,
                                                      rate, yaw, dgyro, big):
    """Three consecutive controller periods (integrals and the rate derivative carried): the
    collective thrust and the torque of the product equal those of the transcription (motor
    forces through the quadrotor's geometry) to float rounding."""
    q = np.array(q) / np.linalg.norm(q)
    R = Rotation.from_quat(q).as_matrix()
    fw = FirmwareMellinger(0.032)
    c = np.zeros(10)
    pos, vel = np.array([0.3, -0.2, 1.0]), np.array([0.1, 0.0, -0.05])
    for k in range(3):
        sp_pos = pos + 0.05 * dp * (1 + 10 * big)            # big: the xy/z integral clamps
        sp_vel, sp_acc = vel + 0.3 * dv, 2.0 * acc
        W = 2.0 * gyro + 0.5 * k * dgyro                      # rad/s, body frame
        wd = 1.5 * rate - 0.2 * k * dgyro
        f_ref, M_ref = fw.step(pos, vel, q, np.degrees(W), sp_pos, sp_vel, sp_acc, yaw,
                               np.degrees(wd))
        sp = np.concatenate([sp_pos, sp_vel, sp_acc, np.zeros(3), [yaw], wd])
        f, M, fu, c = (np.asarray(a, float).ravel()
                       for a in product_step(pos, vel, R, W, sp, c))
        assert fu[0] == pytest.approx(f_ref, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(M, M_ref, rtol=1e-8, atol=1e-12)


def test_mellinger_thrust_and_torque_scales_by_hand():
    """At hover on the setpoint the thrust is 4 k massThrust m g (k = 0.12 N / 65535: 3.3 %
    short of m g with the firmware's massThrust); a pure roll error of 0.01 rad gives
    2 a k kR (2 x 0.01) N m (e_R has no factor 1/2), a = 0.046/sqrt(2)."""
    g = MellingerGains()
    p, v, W = ca.DM([0, 0, 1.0]), ca.DM.zeros(3), ca.DM.zeros(3)
    sp = ca.DM(np.r_[0, 0, 1.0, np.zeros(13)])
    k = 0.12 / 65535
    f, M, fu, _ = mellinger_control(p, v, ca.DM.eye(3), W, sp, ca.DM.zeros(10), 0.032, g, DT,
                                    0.0, 10.0)
    assert float(fu) == pytest.approx(4 * k * 132000 * 0.032 * 9.81, rel=1e-12)
    assert float(fu) / (0.032 * 9.81) == pytest.approx(0.9668, abs=1e-4)
    np.testing.assert_allclose(np.asarray(M).ravel(), 0, atol=1e-15)
    R = Rotation.from_rotvec([0.01, 0, 0]).as_matrix()
    _, M, _, _ = mellinger_control(p, v, ca.DM(R), W, sp, ca.DM.zeros(10), 0.032, g, DT,
                                   0.0, 10.0)
    a = 0.046 / math.sqrt(2)
    # vee(Rd^T R - R^T Rd) = 2 sin(0.01) about x (R_d is level: the tilt is not yet an error
    # of the thrust direction's setpoint)
    assert float(M[0]) == pytest.approx(-2 * a * k * 70000 * 2 * math.sin(0.01), rel=1e-6)


# -- the gyro's low-pass ---------------------------------------------------------------------
def test_gyro_lowpass_is_the_80_hz_butterworth():
    """lpf2pSetCutoffFreq's coefficients are scipy's 2nd-order Butterworth at 80 Hz / 1 kHz,
    and lpf2pApply is its direct form II (impulse response of scipy's lfilter)."""
    from scipy.signal import butter, lfilter
    b0, b1, b2, a1, a2 = lpf2p_coefficients(1000.0, 80.0)
    b, a = butter(2, 80.0, fs=1000.0)
    np.testing.assert_allclose([b0, b1, b2], b, rtol=1e-12)
    np.testing.assert_allclose([1.0, a1, a2], a, rtol=1e-12)
    x = np.zeros((50, 3))
    x[0] = [1.0, -2.0, 0.5]
    d, out = np.zeros(6), []
    for k in range(50):
        yk, d = lpf2p_apply(d, x[k], (b0, b1, b2, a1, a2))
        out.append(yk)
    np.testing.assert_allclose(np.array(out), lfilter(b, a, x, axis=0), atol=1e-14)


# -- against physics ---------------------------------------------------------------------------
def test_mellinger_hover_balances_the_cable_with_its_position_error():
    """Kinematic setpoints at rest, position integrals off (ctrlMel.ki_xy = ki_z = 0): each
    robot settles where the collective thrust 4 k massThrust (m g e3 + kp e) equals the
    hand-written cable and weight forces on its point."""
    c = get_case("c1")
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [0, 0, 0], 1.0)
    S = ref.sample(np.arange(0, 8.01, 0.01))
    z = 0 * S["t"]
    tabs = {}
    for r in c.system.robots:
        i = r.point - 1
        tabs[r.name] = {"t": S["t"], "x": S["p"][:, i, 0], "y": S["p"][:, i, 1],
                        "z": S["p"][:, i, 2], "vx": z, "vy": z, "vz": z, "ax": z, "ay": z,
                        "az": z, "yaw": z, "wx": z, "wy": z, "wz": z}
    g = MellingerGains(ki_xy=0.0, ki_z=0.0)
    res = simulate(ref, setpoints=FullStateStream(tabs, accel="kinematic"), t_end=8.0,
                   firmware_gains=g)
    assert res.settings["firmware_gains"]["controller"] == "mellinger"
    P, V = res.P[-1], res.V[-1]
    assert np.abs(V).max() < 1e-3
    F = hand_forces(c.system, P, V)
    kp = np.array([0.4, 0.4, 1.25])
    scale = 4 * 0.12 / 65535 * 132000
    for r in c.system.robots:
        e = np.array([tabs[r.name][a][0] for a in "xyz"])
        e = int16_milli(e).astype(float) - P[r.point - 1]
        thrust = scale * (r.mass * np.array([0, 0, G]) + kp * e)
        np.testing.assert_allclose(thrust, -F[r.point - 1], atol=3e-4 * r.mass * G)
        assert np.linalg.norm(e) > 0.02            # the unmodelled pull shows as sag


# -- the target: the shipped c1 plan's export, streamed ---------------------------------
@pytest.fixture(scope="module")
def c1_dir(tmp_path_factory):
    from test_planner import solved

    from cableplan.export.writer import render_exports, summary_dict, write_files
    _, _, plan = solved("c1_rest_to_rest")
    assert plan.success
    d = tmp_path_factory.mktemp("c1fly")
    plan.save(d)
    files, report = render_exports(plan, 100.0, ("csv", "crazyswarm"))
    write_files(d, files, summary_dict(plan, report))
    return d, plan


def test_c1_fullstate_with_mellinger_within_5mm(c1_dir):
    """Issue 12's target: robots/NAME.csv streamed with cmdFullState (ax_cmd, body rates) into
    the firmware's Mellinger controller flies c1 within 5 mm output RMS; Lee, which ignores
    the packet's body rates, does worse; without the body rates Mellinger does worse too."""
    d, plan = c1_dir
    names = [r.name for r in plan.system.robots]
    src = FullStateStream.from_dir(d, names)
    mel = simulate(plan, setpoints=src, firmware_gains=MellingerGains()).summary
    lee = simulate(plan, setpoints=src, firmware_gains=FirmwareGains()).summary
    assert not mel["diverged"]
    assert mel["output_rms_m"] < 5e-3 and mel["robot_rms_m"] < 5e-3
    assert lee["output_rms_m"] > 1.3 * mel["output_rms_m"]
    no_rates = {nm: dict(tab) for nm, tab in
                ((nm, dict(zip(("t", "x", "y", "z", "vx", "vy", "vz", "ax_cmd", "ay_cmd",
                                "az_cmd", "yaw", "wx", "wy", "wz"), src.tables[nm].T)))
                 for nm in names)}
    for tab in no_rates.values():
        tab["wx"] = tab["wy"] = tab["wz"] = 0 * tab["t"]
    bare = simulate(plan, setpoints=FullStateStream(no_rates),
                    firmware_gains=MellingerGains()).summary
    assert bare["output_rms_m"] > 1.3 * mel["output_rms_m"]


def test_cli_firmware_controller(c1_dir):
    """``--firmware-controller mellinger`` on the command line: recorded in the summary; the
    Lee-only --firmware-ki and a controller without onboard setpoints are refused by name."""
    from test_sim_output import _run
    d, _ = c1_dir
    assert _run(["simulate", str(d), "--setpoints", "poly", "--firmware-controller",
                 "mellinger", "--firmware-mass", "hover", "--t-end", "1", "--quiet",
                 "--no-plots"]) == 0
    s = json.loads((d / "sim" / "summary.json").read_text())
    fw = s["settings"]["firmware_gains"]
    assert fw["controller"] == "mellinger" and fw["massThrust"] == 132000
    assert fw["mass_kg"]["cf1"] > 0.033                  # the hover mass: cable share included
    assert "controller_mellinger.c" in s["settings"]["controller"]
    for argv, key in ((["--setpoints", "fullstate", "--firmware-controller", "mellinger",
                        "--firmware-ki", "2"], "--firmware-ki"),
                      (["--firmware-controller", "mellinger"], "--firmware-controller")):
        with pytest.raises(ProblemError) as ei:
            _run(["simulate", str(d), "--quiet"] + argv)
        assert ei.value.key == key


def test_fly_script_sets_the_controller(c1_dir, capsys):
    """scripts/fly_crazyswarm.py --dry-run: Mellinger (stabilizer.controller = 2) with
    ctrlMel.mass by default, Lee (5) with ctrlLee.mass and Kpos_I on request."""
    d, plan = c1_dir
    script = Path(__file__).resolve().parents[1] / "scripts" / "fly_crazyswarm.py"
    main = runpy.run_path(str(script))["main"]
    assert main([str(d), "--dry-run"]) == 0
    out = capsys.readouterr().out
    m = plan.system.robots[0].mass
    assert f"{{'stabilizer.controller': 2, 'ctrlMel.mass': {m}}}" in out
    assert main([str(d), "--dry-run", "--controller", "lee", "--mode", "poly",
                 "--compensate"]) == 0
    out = capsys.readouterr().out
    assert "'stabilizer.controller': 5" in out and "'ctrlLee.Kpos_Ix': 2.0" in out
    with pytest.raises(SystemExit):
        main([str(d), "--dry-run", "--ki", "1"])         # --ki is Lee's
