"""Flight exports (cableplan/export) against the plan and against independent readers.

* ``NAME.poly.csv`` is read by a Crazyswarm reader written here from the format's description
  (header ``duration,x^0..x^7,y^0..y^7,z^0..z^7,yaw^0..yaw^7``, one row per piece, ascending
  powers of the time since the piece's start) - the writer's own evaluation code is not used;
* the dense ``robots/NAME.csv`` and ``cable.csv`` are parsed as text and compared with
  ``Plan.sample``, the quaternion with a rotation matrix built here, omega and torque with
  finite differences of the plan's attitude and Euler's equation;
* ``plan_samples.npz`` / ``plan.npz`` keys and round trip.
"""
from __future__ import annotations

import functools
import io
import math
import re

import numpy as np
import pytest

from cableplan.export.writer import render_exports
from cableplan.plan import load_plan

from test_planner import FAST, cable_forces, mbar, solved, tensions

SPEC_ROBOT_COLUMNS = ("t,x,y,z,vx,vy,vz,ax,ay,az,jx,jy,jz,sx,sy,sz,yaw,yaw_rate,thrust,"
                      "qw,qx,qy,qz,wx,wy,wz,tau_x,tau_y,tau_z").split(",")
POS_TOL, VEL_TOL, ACC_TOL = 2e-3, 2e-2, 0.2  # README / task: the Crazyflie fit's bounds


# -- an independent Crazyswarm reader -----------------------------------------------------------
class PolyTrajectory:
    """Piecewise degree-7 polynomials of the Crazyswarm ``*.poly.csv`` format."""

    HEADER = ["duration"] + [f"{a}^{k}" for a in ("x", "y", "z", "yaw") for k in range(8)]

    def __init__(self, text: str):
        lines = [ln for ln in text.strip().splitlines() if ln.strip()]
        header = [h.strip() for h in lines[0].split(",")]
        assert header == self.HEADER, header
        rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
        assert rows.shape[1] == 33
        self.durations = rows[:, 0]
        self.coeffs = rows[:, 1:].reshape(-1, 4, 8)  # piece, axis (x, y, z, yaw), power
        self.starts = np.concatenate([[0.0], np.cumsum(self.durations)[:-1]])

    @property
    def duration(self) -> float:
        return float(self.durations.sum())

    def __len__(self):
        return len(self.durations)

    @staticmethod
    def _poly(c, s, nu):
        """nu-th derivative of sum_k c_k s^k."""
        out = np.zeros_like(s)
        for k in range(nu, 8):
            out = out + c[..., k] * (math.factorial(k) // math.factorial(k - nu)) * s ** (k - nu)
        return out

    def piece_eval(self, i, s, nu):
        """(N, 4) nu-th derivative of piece i at local times s."""
        return np.stack([self._poly(self.coeffs[i, a], s, nu) for a in range(4)], axis=1)

    def eval(self, t, nu=0):
        """(N, 4) nu-th derivative (x, y, z, yaw) at global times t."""
        t = np.atleast_1d(np.asarray(t, float))
        idx = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self) - 1)
        s = t - self.starts[idx]
        out = np.zeros((t.size, 4))
        for i in np.unique(idx):
            m = idx == i
            out[m] = self.piece_eval(i, s[m], nu)
        return out


# -- fixtures -----------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def exports(name: str, rate: float = 100.0, formats=("csv", "crazyswarm", "npz")):
    prob, _, plan = solved(name)
    files, report = render_exports(plan, rate=rate, formats=formats)
    return prob, plan, files, report


@pytest.fixture(scope="module", params=FAST)
def poly(request):
    prob, plan, files, report = exports(request.param, 100.0, ("crazyswarm",))
    return prob, plan, files, report


def read_csv(data: bytes):
    text = data.decode()
    header = text.splitlines()[0].split(",")
    arr = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
    return header, arr, text


# -- Crazyswarm polynomials ---------------------------------------------------------------------
def test_poly_files_fit_the_plan(poly):
    prob, plan, files, report = poly
    names = [r.name for r in prob.system.robots]
    assert sorted(files) == sorted(f"robots/{nm}.poly.csv" for nm in names)
    t = np.linspace(0.0, plan.duration, 20001)
    S = plan.sample(t)
    for r in prob.system.robots:
        tr = PolyTrajectory(files[f"robots/{r.name}.poly.csv"].decode())
        assert 1 <= len(tr) <= 31
        assert np.all(tr.durations > 0)
        assert abs(tr.duration - plan.duration) <= 1e-9
        i = r.point - 1
        e_pos = np.abs(tr.eval(t, 0)[:, :3] - S["p"][:, i]).max()
        e_vel = np.abs(tr.eval(t, 1)[:, :3] - S["v"][:, i]).max()
        e_acc = np.abs(tr.eval(t, 2)[:, :3] - S["acc"][:, i]).max()
        assert e_pos <= POS_TOL, (r.name, e_pos)
        assert e_vel <= VEL_TOL, (r.name, e_vel)
        assert e_acc <= ACC_TOL, (r.name, e_acc)
        # the reported maxima are honest (measured here on a denser grid: at least as large)
        rep = report["crazyswarm"][r.name]
        assert rep["pieces"] == len(tr)
        assert rep["max_position_error_m"] <= POS_TOL
        # yaw: the plan's constant yaw, no motion
        np.testing.assert_allclose(tr.coeffs[:, 3, 0], plan.yaw[r.name], atol=1e-12)
        assert np.all(tr.coeffs[:, 3, 1:] == 0.0)


def test_poly_joints_are_continuous_and_ends_at_rest(poly):
    prob, plan, files, _ = poly
    for r in prob.system.robots:
        tr = PolyTrajectory(files[f"robots/{r.name}.poly.csv"].decode())
        for i in range(len(tr) - 1):
            h = tr.durations[i]
            for nu, tol in ((0, 1e-7), (1, 1e-6), (2, 1e-5), (3, 1e-4)):
                left = tr.piece_eval(i, np.array([h]), nu)[0, :3]
                right = tr.piece_eval(i + 1, np.array([0.0]), nu)[0, :3]
                assert np.abs(left - right).max() <= tol, (r.name, i, nu, left, right)
        S = plan.sample(np.array([0.0, plan.duration]))
        i = r.point - 1
        for k, tt in ((0, 0.0), (1, plan.duration)):
            np.testing.assert_allclose(tr.eval(tt, 0)[0, :3], S["p"][k, i], atol=1e-7)
            for nu in (1, 2, 3):
                assert np.abs(tr.eval(tt, nu)[0, :3]).max() < 1e-5, (r.name, tt, nu)
        # the first piece starts exactly where the robot rests, reading c_0 directly
        np.testing.assert_allclose(tr.coeffs[0, :3, 0], S["p"][0, i], atol=1e-9)


def test_poly_text_is_plain_numbers(poly):
    _, _, files, _ = poly
    for name, data in files.items():
        text = data.decode()
        assert not re.search(r"nan|inf", text, re.I)
        for ln in text.strip().splitlines()[1:]:
            vals = ln.split(",")
            assert len(vals) == 33


# -- dense robot CSV ----------------------------------------------------------------------------
def _rot_from_quat(q):
    """Rotation matrices (N, 3, 3) of scalar-first unit quaternions (w, x, y, z)."""
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def _fd(vals, h):
    """4th-order central difference from samples at -2h, -h, +h, +2h."""
    m2, m1, p1, p2 = vals
    return (m2 - 8 * m1 + 8 * p1 - p2) / (12 * h)


def _vee(M):
    return np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0],
                     M[:, 1, 0] - M[:, 0, 1]], axis=1) / 2


@pytest.mark.parametrize("name,rate", [("c1_rest_to_rest", 50.0), ("a1_circle", 100.0)])
def test_robot_csv(name, rate):
    prob, plan, files, report = exports(name, rate, ("csv",))
    s = prob.system
    n_expected = int(math.floor(plan.duration * rate + 1e-9)) + 1
    for r in s.robots:
        header, A, text = read_csv(files[f"robots/{r.name}.csv"])
        assert header[:len(SPEC_ROBOT_COLUMNS)] == SPEC_ROBOT_COLUMNS  # extra columns after
        assert not re.search(r"nan|inf", text, re.I)
        assert np.all(np.isfinite(A))
        col = {c: A[:, k] for k, c in enumerate(header)}
        t = col["t"]
        # rows at the requested rate, from 0 to the duration
        assert len(t) == n_expected
        np.testing.assert_allclose(t, np.arange(len(t)) / rate, atol=1e-9)
        assert t[-1] == pytest.approx(plan.duration)
        S = plan.sample(t)
        i = r.point - 1
        R = S["robots"][r.name]
        for keys, ref, tol in ((("x", "y", "z"), S["p"][:, i], 1e-6),
                               (("vx", "vy", "vz"), S["v"][:, i], 1e-8),
                               (("ax", "ay", "az"), S["acc"][:, i], 1e-8),
                               (("jx", "jy", "jz"), S["jerk"][:, i], 1e-7),
                               (("sx", "sy", "sz"), S["snap"][:, i], 1e-6)):
            got = np.stack([col[k] for k in keys], 1)
            np.testing.assert_allclose(got, ref, atol=tol, rtol=1e-8, err_msg=str(keys))
        np.testing.assert_allclose(col["yaw"], plan.yaw[r.name], atol=1e-9)
        np.testing.assert_allclose(col["yaw_rate"], 0.0, atol=1e-12)
        # thrust: what the robot must supply to its cable point, recomputed from the cable
        need = mbar(s)[None, i, None] * S["acc"][:, i] - cable_forces(s, S["p"], S["v"])[:, i]
        np.testing.assert_allclose(col["thrust"], np.linalg.norm(need, axis=1), rtol=1e-8)
        # quaternion: unit, scalar first, body-to-world (its z axis is the thrust direction)
        q = np.stack([col[k] for k in ("qw", "qx", "qy", "qz")], 1)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
        Rq = _rot_from_quat(q)
        np.testing.assert_allclose(Rq, R["R"], atol=1e-8)
        zb = need / np.linalg.norm(need, axis=1, keepdims=True)
        np.testing.assert_allclose(Rq[:, :, 2], zb, atol=1e-8)
        # sign-continuous (no jumps between q and -q)
        assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0.9)
        # omega: body rates from finite differences of the plan's attitude, R^T dR/dt = [w]x
        h = 5e-4
        k = np.arange(1, len(t) - 1, max(1, len(t) // 40))
        # the stencil must not straddle a knot (derivatives of order degree jump there)
        knots = np.linspace(0.0, plan.duration, plan.basis.segments + 1)
        k = k[np.abs(t[k][:, None] - knots[None]).min(1) > 3 * 5e-4]
        assert len(k) > 20
        tk = t[k]
        near = [plan.sample(tk + j * h)["robots"][r.name] for j in (-2, -1, 1, 2)]
        Rdot = _fd([x["R"] for x in near], h)
        w_fd = _vee(np.einsum("nji,njk->nik", R["R"][k], Rdot))
        w = np.stack([col[c] for c in ("wx", "wy", "wz")], 1)
        np.testing.assert_allclose(w[k], w_fd, atol=1e-7 + 1e-6 * np.abs(w_fd).max())
        # torque: Euler's equation with the body rates' finite-difference derivative
        alpha = _fd([x["omega"] for x in near], h)
        J = np.asarray(r.inertia)
        tau_ref = alpha * J + np.cross(w[k], w[k] * J)
        tau = np.stack([col[c] for c in ("tau_x", "tau_y", "tau_z")], 1)
        np.testing.assert_allclose(tau[k], tau_ref, rtol=1e-5,
                                   atol=1e-12 + 1e-5 * np.abs(tau_ref).max())
        # positions written with at least 6 decimals
        first = text.splitlines()[1].split(",")
        for c in ("x", "y", "z"):
            dec = first[header.index(c)].split(".")
            assert len(dec) == 2 and len(dec[1]) >= 6, first[header.index(c)]
    assert report["rate_hz"] == rate and report["samples"] == n_expected


# -- cable.csv ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", FAST)
def test_cable_csv(name):
    prob, plan, files, _ = exports(name, 100.0, ("csv",))
    s = prob.system
    header, A, text = read_csv(files["cable.csv"])
    want = ["t"] + [f"p{q}_{a}" for q in range(1, s.n + 1) for a in "xyz"]
    if s.anchor is not None:
        want.append("tension_0")
    want += [f"tension_{k}" for k in range(1, s.n)]
    assert header == want
    assert ("tension_0" in header) == (name == "a1_circle")
    assert not re.search(r"nan|inf", text, re.I)
    assert np.all(np.isfinite(A))
    # every position field has at least 6 decimals
    pos_idx = [k for k, c in enumerate(header) if c.startswith("p")]
    for ln in text.splitlines()[1:50]:
        vals = ln.split(",")
        for k in pos_idx:
            parts = vals[k].split(".")
            assert len(parts) == 2 and len(parts[1]) >= 6 and "e" not in vals[k].lower(), vals[k]
    t = A[:, 0]
    S = plan.sample(t)
    P = A[:, 1:1 + 3 * s.n].reshape(len(t), s.n, 3)
    np.testing.assert_allclose(P, S["p"], atol=1e-6)
    T = A[:, 1 + 3 * s.n:]
    np.testing.assert_allclose(T, tensions(s, S["p"]), atol=1e-8, rtol=1e-8)
    # the tensions follow from the written positions themselves (users differentiate these)
    np.testing.assert_allclose(T, tensions(s, P), atol=1e-6 * s.stiffness.max())
    assert T.min() >= prob.tension_min


# -- NPZ ----------------------------------------------------------------------------------------
def test_plan_samples_npz():
    prob, plan, files, _ = exports("c1_rest_to_rest", 100.0, ("npz",))
    assert list(files) == ["plan_samples.npz"]
    z = np.load(io.BytesIO(files["plan_samples.npz"]), allow_pickle=False)
    keys = set(z.files)
    for k in ("t", "p", "v", "acc", "jerk", "snap", "tension"):
        assert k in keys
    for r in prob.system.robots:
        for k in ("thrust", "R", "omega", "alpha", "torque", "quaternion_wxyz"):
            assert f"{r.name}/{k}" in keys
    t = z["t"]
    S = plan.sample(t)
    N, n = t.size, prob.system.n
    assert z["p"].shape == (N, n, 3) and z["tension"].shape == (N, n - 1)
    np.testing.assert_allclose(z["p"], S["p"], atol=1e-12)
    for r in prob.system.robots:
        q = z[f"{r.name}/quaternion_wxyz"]
        np.testing.assert_allclose(_rot_from_quat(q), S["robots"][r.name]["R"], atol=1e-9)
    for k in keys:
        assert np.all(np.isfinite(z[k])), k


def test_plan_npz_round_trip(tmp_path):
    prob, _, plan = solved("c1_rest_to_rest")
    plan.save(tmp_path)
    z = np.load(tmp_path / "plan.npz", allow_pickle=False)
    assert {"degree", "segments", "duration", "points", "coeffs", "yaw_names", "yaw",
            "info"} <= set(z.files)
    assert (tmp_path / "problem.yaml").is_file()
    back = load_plan(tmp_path)
    assert back.duration == plan.duration
    assert back.success and back.status == "solved"
    t = np.linspace(0, plan.duration, 301)
    a, b = plan.sample(t), back.sample(t)
    for k in ("p", "v", "acc", "tension"):
        np.testing.assert_allclose(b[k], a[k], atol=1e-12)
    for r in prob.system.robots:
        np.testing.assert_allclose(b["robots"][r.name]["torque"], a["robots"][r.name]["torque"],
                                   atol=1e-12)


def test_exports_refuse_nan():
    from cableplan.export.crazyswarm import poly_text
    from cableplan.export.csv import table_text
    with pytest.raises(ValueError):
        table_text(["t", "x"], np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError):
        poly_text([(0.0, 1.0, np.full((4, 8), np.inf))])
    _, plan, _, _ = exports("c1_rest_to_rest", 100.0, ("csv",))
    with pytest.raises(ValueError):
        render_exports(plan, rate=0.0)
