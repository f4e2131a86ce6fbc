"""Flying the exports (--setpoints fullstate|poly): the files as the firmware reads them, the
acceleration setpoint of the export, and the firmware controller against physics.

The readers here are independent of the product's: the CSV files are parsed with ``csv`` by
column name and the polynomial pieces evaluated in float64 with numpy's polynomial module, on
the local time given by the cumulative durations.
"""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableplan.errors import ProblemError
from cableplan.export.writer import render_exports, write_files
from cableplan.sim import AnalyticReference, simulate
from cableplan.sim.firmware import FirmwareGains
from cableplan.sim.setpoints import (FullStateStream, PolyCommander, int16_milli,
                                     poly_eval_float32, quat_compress, quat_decompress)

from conftest import G, get_case, hand_forces
from test_sim_output import _make_plan_dir, _run


# -- independent readers ---------------------------------------------------------------------
def read_columns(path) -> dict:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def read_pieces(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    dur = np.array([float(r["duration"]) for r in rows])
    coef = {a: np.array([[float(r[f"{a}^{k}"]) for k in range(8)] for r in rows])
            for a in ("x", "y", "z", "yaw")}
    return dur, coef


def eval_pieces(dur, coef, t, nu=0):
    """nu-th derivative of the piecewise polynomial at t (float64); after the end: the end."""
    from numpy.polynomial import polynomial as Pn
    ends = np.cumsum(dur)
    out = np.zeros((len(t), 3))
    for n, tt in enumerate(t):
        k = int(np.searchsorted(ends, tt - 1e-12))
        if k >= len(dur):
            k, s = len(dur) - 1, dur[-1]
            if nu:
                continue
        else:
            s = tt - (ends[k] - dur[k])
        for a, ax in enumerate("xyz"):
            c = coef[ax][k]
            out[n, a] = Pn.polyval(s, Pn.polyder(c, nu) if nu else c)
    return out


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    d, _ = _make_plan_dir(tmp_path_factory.mktemp("fly"), duration=6.0, dx=1.0)
    from cableplan.plan import load_plan
    plan = load_plan(d)
    files, _ = render_exports(plan, rate=100.0, formats=("csv", "crazyswarm"))
    write_files(d, files)
    return d, plan


# -- the export's acceleration setpoint -------------------------------------------------------
def test_accel_cmd_gives_the_planned_thrust_vector(plan_dir):
    """m (a_cmd + 9.81 e3) equals thrust * R e3 of the same rows (SPEC columns), and the SPEC
    columns come first, unchanged."""
    d, plan = plan_dir
    for r in plan.system.robots:
        path = d / "robots" / f"{r.name}.csv"
        head = open(path).readline().strip().split(",")
        assert head[:29] == ("t,x,y,z,vx,vy,vz,ax,ay,az,jx,jy,jz,sx,sy,sz,yaw,yaw_rate,thrust,"
                             "qw,qx,qy,qz,wx,wy,wz,tau_x,tau_y,tau_z").split(",")
        assert head[29:] == ["ax_cmd", "ay_cmd", "az_cmd"]
        c = read_columns(path)
        w, x, y, z = c["qw"], c["qx"], c["qy"], c["qz"]
        zb = np.column_stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        f = c["thrust"][:, None] * zb
        a = np.column_stack([c["ax_cmd"], c["ay_cmd"], c["az_cmd"]])
        np.testing.assert_allclose(r.mass * (a + [0, 0, 9.81]), f, atol=2e-8)
        # the cable pulls: the setpoint differs from the kinematic acceleration by ~1 m/s^2
        akin = np.column_stack([c["ax"], c["ay"], c["az"]])
        assert np.abs(a - akin).max() > 0.5


# -- the files as the firmware reads them -----------------------------------------------------
def test_fullstate_stream_reads_the_rows_as_packets(plan_dir):
    d, plan = plan_dir
    names = [r.name for r in plan.system.robots]
    lat = 0.013
    src = FullStateStream.from_dir(d, names, latency=lat)
    t = np.arange(0, 6.6, 0.002)
    sp = src.setpoints(t, names)
    for a, nm in enumerate(names):
        c = read_columns(d / "robots" / f"{nm}.csv")
        j = np.maximum(np.floor((t - lat) * 100 + 1e-9).astype(int), 0)
        row = np.minimum(j, len(c["t"]) - 1)           # 100 Hz file: tick j sends row j
        for k, col in enumerate(("x", "y", "z", "vx", "vy", "vz", "ax_cmd", "ay_cmd",
                                 "az_cmd")):
            want = np.trunc(c[col][row] * 1000) / 1000   # int16 milli-units, toward zero
            np.testing.assert_allclose(sp[:, a, k], want, atol=2e-6, err_msg=col)
        assert np.all(sp[:, a, 9:12] == 0)               # no jerk in the packet
        np.testing.assert_allclose(sp[:, a, 12], c["yaw"][row], atol=3e-3)
        for k, col in zip((13, 14, 15), ("wx", "wy", "wz")):   # body rates, mrad/s
            np.testing.assert_allclose(sp[:, a, k], np.trunc(c[col][row] * 1000) / 1000,
                                       atol=2e-6, err_msg=col)
        assert np.abs(c["wy"]).max() > 0.05                # the move along x pitches
    kin = FullStateStream.from_dir(d, names, accel="kinematic").setpoints(t, names)
    c = read_columns(d / "robots" / f"{names[0]}.csv")
    row = np.minimum(np.floor(t * 100 + 1e-9).astype(int), len(c["t"]) - 1)
    np.testing.assert_allclose(kin[:, 0, 8], np.trunc(c["az"][row] * 1000) / 1000, atol=2e-6)


def test_poly_commander_reads_the_pieces(plan_dir):
    d, plan = plan_dir
    names = [r.name for r in plan.system.robots]
    src = PolyCommander.from_dir(d, names)
    t = np.arange(0, 6.8, 0.002)
    sp = src.setpoints(t, names)
    tick = np.floor(t * 100 + 1e-9) / 100                 # 100 Hz, held for the controller
    for a, nm in enumerate(names):
        dur, coef = read_pieces(d / "robots" / f"{nm}.poly.csv")
        assert dur.sum() == pytest.approx(plan.duration, abs=1e-9)
        for nu, sl, tol in ((0, slice(0, 3), 2e-6), (1, slice(3, 6), 2e-5),
                            (2, slice(6, 9), 2e-4), (3, slice(9, 12), 5e-3)):
            np.testing.assert_allclose(sp[:, a, sl], eval_pieces(dur, coef, tick, nu),
                                       atol=tol, err_msg=f"derivative {nu}")
        np.testing.assert_allclose(sp[:, a, 12], coef["yaw"][0][0], atol=1e-6)
        # body rates from the jerk (pptraj.c poly4d_eval), with g = 9.81 and yaw 0
        acc, jerk = eval_pieces(dur, coef, tick, 2), eval_pieces(dur, coef, tick, 3)
        thr = acc + [0, 0, 9.81]
        zb = thr / np.linalg.norm(thr, axis=1, keepdims=True)
        yb = np.cross(zb, [1.0, 0.0, 0.0])
        yb /= np.linalg.norm(yb, axis=1, keepdims=True)
        xb = np.cross(yb, zb)
        hw = (jerk - np.sum(jerk * zb, 1, keepdims=True) * zb) / np.linalg.norm(
            thr, axis=1, keepdims=True)
        np.testing.assert_allclose(sp[:, a, 13], -np.sum(hw * yb, 1), atol=5e-4)
        np.testing.assert_allclose(sp[:, a, 14], np.sum(hw * xb, 1), atol=5e-4)
        np.testing.assert_allclose(sp[:, a, 15], 0.0, atol=1e-9)
        # and the pieces are the plan: within the export's 2 mm
        P = plan.sample(tick[tick <= plan.duration])["p"][:, plan.system.robots[a].point - 1]
        assert np.abs(sp[tick <= plan.duration, a, 0:3] - P).max() < 2e-3
    late = PolyCommander.from_dir(d, names, latency=0.05).setpoints(t, names)
    k = np.searchsorted(t, 1.0)
    np.testing.assert_allclose(late[k, 0, 0:3], sp[np.searchsorted(t, 0.95), 0, 0:3],
                               atol=1e-5)


def _host_packet(row) -> bytes:
    """The host's cmdFullState packet for one row of robots/NAME.csv, as crazyflie_cpp's
    ``crtpFullStateSetpointRequest`` builds it: ``struct fullStatePacket_s`` (packed,
    little-endian: int16 x, y, z, vx, vy, vz, ax, ay, az; int32 quat; int16 rateRoll,
    ratePitch, rateYaw), floats truncated toward zero into the int16 fields."""
    import struct
    i16 = [int(math.trunc(1000.0 * v)) for v in row[:9]]
    yaw = row[9]
    q = [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]                # x, y, z, w
    comp = int(quat_compress(np.array([q]))[0])
    rates = [int(math.trunc(1000.0 * v)) for v in row[10:13]]
    return struct.pack("<9hi3h", *i16, np.array(comp, np.uint32).view(np.int32), *rates)


def _firmware_decode(payload: bytes) -> dict:
    """``fullStateDecoder`` (crtp_commander_generic.c) on the packet bytes, in float32: the
    setpoint's position/velocity/acceleration (value / 1000.0f), the quaternion's yaw (the
    9-bit smallest-three of quatcompress.h, decoded here bit by bit) and ``attitudeRate`` =
    millirad2deg * rate in deg/s; then ``radians()`` as the controllers take it."""
    import struct
    f32 = np.float32
    v = struct.unpack("<9hI3h", payload)
    pva = [float(f32(a) / f32(1000.0)) for a in v[:9]]
    comp, big, q, ss = v[9], v[9] >> 30, [0.0] * 4, 0.0
    for i in (3, 2, 1, 0):
        if i != big:
            mag, neg = comp & 511, (comp >> 9) & 1
            comp >>= 10
            q[i] = (-1 if neg else 1) * math.sqrt(0.5) * mag / 511
            ss += q[i] ** 2
    q[big] = math.sqrt(max(0.0, 1 - ss))
    x, y, z, w = q
    m2d = f32(180.0) / (f32(math.pi) * f32(1000.0))
    deg = [f32(m2d * f32(r)) for r in v[10:13]]
    return {"pva": pva, "yaw": math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
            "rates": [float(f32(f32(math.pi) / f32(180.0) * d)) for d in deg]}


def test_fullstate_packet_is_the_firmwares_layout(plan_dir):
    """Each row, packed as the host sends it (28 bytes + the type byte within CRTP's 30) and
    decoded as the firmware does, gives exactly the setpoint the stream hands the controller."""
    d, plan = plan_dir
    nm = plan.system.robots[0].name
    c = read_columns(d / "robots" / f"{nm}.csv")
    src = FullStateStream.from_dir(d, [nm])
    pk = src.packets(nm, len(c["t"]))
    cols = ("x", "y", "z", "vx", "vy", "vz", "ax_cmd", "ay_cmd", "az_cmd", "yaw", "wx", "wy",
            "wz")
    for k in range(0, len(c["t"]), 7):
        payload = _host_packet([c[col][k] for col in cols])
        assert len(payload) == 28 and 1 + len(payload) <= 30
        dec = _firmware_decode(payload)
        np.testing.assert_allclose(pk[k, 0:9], dec["pva"], rtol=0, atol=1e-7)
        assert pk[k, 12] == pytest.approx(dec["yaw"], abs=1e-6)
        np.testing.assert_allclose(pk[k, 13:16], dec["rates"], rtol=0, atol=1e-7)
        assert np.all(pk[k, 9:12] == 0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=8, max_size=8),
       st.floats(0.2, 3.0), st.floats(0.0, 1.0))
def test_float32_evaluation_matches_float64(c, duration, frac):
    """The float32 walk of the firmware agrees with a float64 evaluation to float32 accuracy."""
    row = np.array([[duration] + c + [0.1 * v for v in c] + [1.0] + [0] * 7 + [0] * 8])
    s = frac * duration
    ev = poly_eval_float32(row, np.array([s]))
    from numpy.polynomial import polynomial as Pn
    scale = 1 + sum(abs(v) * max(duration, 1) ** k for k, v in enumerate(c))
    assert ev["pos"][0, 0] == pytest.approx(Pn.polyval(s, c), abs=2e-6 * scale)
    assert ev["vel"][0, 0] == pytest.approx(Pn.polyval(s, Pn.polyder(c)), abs=2e-5 * scale)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: sum(v * v for v in q) > 0.1))
def test_quaternion_compression_round_trip(q):
    q = np.array(q) / np.linalg.norm(q)
    back = quat_decompress(quat_compress(q[None]))[0].astype(float)
    if back @ q < 0:
        back = -back
    assert np.abs(back - q).max() < 3e-3       # 9 bits over [0, 1/sqrt(2)]


def test_int16_milli_truncates_toward_zero():
    v = int16_milli([0.0129, -0.0129, 1.0, 40.0, -40.0])
    np.testing.assert_allclose(v, [0.012, -0.012, 1.0, 32.767, -32.768], atol=1e-6)


# -- the firmware controller against physics ---------------------------------------------------
def test_firmware_hover_balances_the_cable_pull_with_its_position_error():
    """Kinematic setpoints (a = 0) and no integral: the robot settles where the firmware's
    m (g e3 + Kp e) equals the cable's pull plus the held point's weight (hand-written
    forces), i.e. a sag of ~(pull / m) / Kp."""
    c = get_case("c1")
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [0, 0, 0], 1.0)
    tabs = {}
    S = ref.sample(np.arange(0, 8.01, 0.01))
    for r in c.system.robots:
        i = r.point - 1
        tabs[r.name] = {"t": S["t"], "x": S["p"][:, i, 0], "y": S["p"][:, i, 1],
                        "z": S["p"][:, i, 2], "vx": 0 * S["t"], "vy": 0 * S["t"],
                        "vz": 0 * S["t"], "ax": 0 * S["t"], "ay": 0 * S["t"], "az": 0 * S["t"],
                        "yaw": 0 * S["t"], "wx": 0 * S["t"], "wy": 0 * S["t"], "wz": 0 * S["t"]}
    res = simulate(ref, setpoints=FullStateStream(tabs, accel="kinematic"), t_end=8.0)
    P, V = res.P[-1], res.V[-1]
    assert np.abs(V).max() < 1e-3
    F = hand_forces(c.system, P, V)
    for j, r in enumerate(c.system.robots):
        e = tabs[r.name]["x"][0], tabs[r.name]["y"][0], tabs[r.name]["z"][0]
        e = int16_milli(np.array(e)).astype(float) - P[r.point - 1]
        thrust = r.mass * (np.array([0, 0, 9.81]) + 7.0 * e)
        np.testing.assert_allclose(thrust, -F[r.point - 1], atol=3e-4 * r.mass * G)
        assert np.linalg.norm(e) > 0.05          # the pull shows as centimetres of sag


def test_fullstate_flies_the_plan_and_kinematic_does_not(plan_dir):
    d, plan = plan_dir
    names = [r.name for r in plan.system.robots]
    on = simulate(plan, setpoints=FullStateStream.from_dir(d, names))
    off = simulate(plan, setpoints=FullStateStream.from_dir(d, names, accel="kinematic"))
    assert not on.diverged and not off.diverged
    assert on.summary["setpoints"] == "fullstate"
    assert on.summary["output_rms_m"] < 5e-3 and on.summary["robot_rms_m"] < 5e-3
    assert off.summary["output_rms_m"] > 10 * on.summary["output_rms_m"]


def test_poly_with_hover_mass_and_integral(plan_dir):
    d, plan = plan_dir
    names = [r.name for r in plan.system.robots]
    src = PolyCommander.from_dir(d, names)
    raw = simulate(plan, setpoints=src)
    S = plan.sample(np.array([0.0]))
    mass = {nm: float(S["robots"][nm]["thrust_vector"][0, 2]) / 9.81 for nm in names}
    comp = simulate(plan, setpoints=src,
                    firmware_gains=FirmwareGains(mass=mass, Kpos_I=(2.0,) * 3))
    assert raw.summary["output_rms_m"] > 0.05          # the unmodelled pull: centimetres
    assert comp.summary["output_rms_m"] < 0.2 * raw.summary["output_rms_m"]


# -- the command line ---------------------------------------------------------------------------
def test_cli_setpoints_and_errors(plan_dir, tmp_path):
    d, _ = plan_dir
    assert _run(["simulate", str(d), "--setpoints", "fullstate", "--latency", "0.01",
                 "--quiet", "--no-plots"]) == 0
    s = json.loads((d / "sim" / "summary.json").read_text())
    assert s["setpoints"] == "fullstate" and s["diverged"] is False
    assert s["settings"]["setpoint_source"]["latency_s"] == 0.01
    assert math.isfinite(s["output_rms_m"])
    for argv, key in ((["--latency", "0.01"], "--latency"),
                      (["--setpoints", "poly", "--firmware-mass", "x"], "--firmware-mass"),
                      (["--setpoints", "poly", "--latency", "-1"], "--latency"),
                      (["--setpoints", "poly", "--feedback", "integral"], "--feedback")):
        with pytest.raises(ProblemError) as ei:
            _run(["simulate", str(d), "--quiet"] + argv)
        assert ei.value.key == key
    bare, _ = _make_plan_dir(tmp_path)                   # no exports in it
    with pytest.raises(ProblemError) as ei:
        _run(["simulate", str(bare), "--quiet", "--setpoints", "poly"])
    assert "poly.csv" in ei.value.key
