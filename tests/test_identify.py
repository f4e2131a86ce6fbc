"""Cable parameter identification (cableplan.identify): model, data files, synthetic data, the
fit on a short record of the paper's Table I cable, and the command line.

The full 60 s record of the acceptance test is in test_identify_slow.py (marked slow).
"""
from __future__ import annotations

import math
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from cableplan import identify as I
from cableplan.errors import ProblemError
from cableplan.model import CableSystem

# the paper's Table I cable
MASS = 1.16e-3
REST = np.array([0.1950, 0.1942, 0.1827, 0.1943, 0.1977])
STIFF = np.array([11.312, 5.411, 15.519, 7.008, 14.477])
DAMP = 0.002
TABLE1 = CableSystem(np.full(6, MASS), REST, STIFF, np.full(6, DAMP))
ROOT = Path(__file__).resolve().parents[1]


@lru_cache(maxsize=None)
def record(duration=15.0, seed=0, noise=1e-3, jitter=0.0, dropout=0.0):
    return I.synthesize(TABLE1, duration=duration, noise=noise, seed=seed, jitter=jitter,
                        dropout=dropout)


def rel_err(est, true):
    return np.abs(np.atleast_1d(est) / np.atleast_1d(true) - 1.0)


# --------------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), t=st.floats(0.0, 12.0), ramp=st.sampled_from([0.0, 2.0]))
def test_end_motion_velocity_is_its_time_derivative(seed, t, ramp):
    """EndMotion.velocity (the synthetic record's end velocities) against a central difference
    of the motion itself (the ramp is C2 at both of its ends, so the difference is accurate)."""
    m = I.hand_motion(np.random.default_rng(seed), [0.0, 0.1, 1.0], 0.1, ramp_time=ramp)
    h = 1e-5
    fd = (m(t + h) - m(t - h)) / (2 * h)
    np.testing.assert_allclose(m.velocity(t), fd, rtol=0, atol=1e-7)
    T = np.linspace(0, 5, 7)
    assert m.velocity(T).shape == (7, 3)


def test_synthetic_rhs_is_the_model_of_cableplan_model():
    rng = np.random.default_rng(3)
    e1 = I.hand_motion(rng, [0, -0.3, 1.0])
    e2 = I.hand_motion(rng, [0, 0.3, 1.0])
    rhs = I._synth_rhs(TABLE1, e1, e2)
    for t in (0.3, 2.5, 7.1):
        P = np.empty((6, 3))
        P[0], P[-1] = e1(t), e2(t)
        P[1:-1] = np.linspace(P[0], P[-1], 6)[1:-1] + rng.normal(scale=0.05, size=(4, 3))
        V = np.zeros((6, 3))
        V[1:-1] = rng.normal(size=(4, 3))
        y = np.concatenate([P[1:-1].ravel(), V[1:-1].ravel()])
        A = TABLE1.accelerations(P, V)[1:-1]
        np.testing.assert_allclose(rhs(t, y)[12:], A.ravel(), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(rhs(t, y)[:12], V[1:-1].ravel())


@pytest.mark.parametrize("substeps", [1, 2, 4])
def test_rk4_step_matches_a_tight_integration_of_cableplan_model(substeps):
    """One sample interval of the CasADi RK4 step against DOP853 on CableSystem.accelerations,
    from states of a synthetic record, the ends moving along straight lines (so that their
    positions inside the step are exact)."""
    dt = 0.01
    n, ni = 6, 4
    r = record()
    worst = 0.0
    for k in (300, 700, 1100):
        P0, V0 = r.true_positions[k], r.true_velocities[k]
        a0, b0, va, vb = P0[0], P0[-1], V0[0], V0[-1]
        got, ref = _one_step(substeps, dt, n, ni, a0, b0, va, vb, P0, V0)
        worst = max(worst, np.abs(got[:12] - ref[:12]).max())
    # RK4's local error is O(h^5): micrometres for one substep of 10 ms
    assert worst < {1: 2e-5, 2: 2e-6, 4: 2e-7}[substeps]


def _one_step(substeps, dt, n, ni, a0, b0, va, vb, P0, V0):
    def rhs(t, y):
        P = np.vstack([a0 + va * t, y[:12].reshape(ni, 3), b0 + vb * t])
        V = np.vstack([va, y[12:].reshape(ni, 3), vb])
        return np.concatenate([y[12:], TABLE1.accelerations(P, V)[1:-1].ravel()])

    y0 = np.concatenate([P0[1:-1].ravel(), V0[1:-1].ravel()])
    ref = solve_ivp(rhs, (0, dt), y0, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    step = I._step(n, substeps, 1)
    tau = dt * np.arange(2 * substeps + 1) / (2 * substeps)
    U = np.concatenate([np.concatenate([a0 + va * s, b0 + vb * s]) for s in tau])
    q = I._q(REST, np.full(n, MASS), 9.81, dt)
    return np.array(step(y0, U, np.r_[STIFF, DAMP], q)).ravel(), ref


def test_uncompiled_and_compiled_steps_agree():
    a = I._step(6, 2, 1, compile=False)
    b = I._step(6, 2, 1, compile=True)
    rng = np.random.default_rng(0)
    x = np.concatenate([np.linspace([0, -0.2, 0.8], [0, 0.2, 0.8], 4).ravel(),
                        rng.normal(size=12)])
    U = np.tile([0, -0.3, 1.0, 0, 0.3, 1.0], 5)
    q = I._q(REST, np.full(6, MASS), 9.81, 0.01)
    np.testing.assert_allclose(np.array(a(x, U, np.r_[STIFF, DAMP], q)),
                               np.array(b(x, U, np.r_[STIFF, DAMP], q)), rtol=1e-12,
                               atol=1e-12)


# --------------------------------------------------------------------------------------------
# synthetic data
# --------------------------------------------------------------------------------------------
def test_synthesize_is_seeded_sampled_and_noisy():
    r1 = I.synthesize(TABLE1, duration=3.0, rate=100.0, noise=1e-3, seed=7)
    r2 = I.synthesize(TABLE1, duration=3.0, rate=100.0, noise=1e-3, seed=7)
    r3 = I.synthesize(TABLE1, duration=3.0, rate=100.0, noise=1e-3, seed=8)
    assert r1.t.shape == (301,) and r1.positions.shape == (301, 6, 3)
    np.testing.assert_allclose(np.diff(r1.t), 0.01, atol=1e-12)
    np.testing.assert_array_equal(r1.positions, r2.positions)
    assert np.abs(r1.true_positions - r3.true_positions).max() > 1e-3
    noise = r1.positions - r1.true_positions
    assert 0.9e-3 < noise.std() < 1.1e-3 and abs(noise.mean()) < 1e-4
    # starts at rest, at the stable rest shape: the inner points barely move in the first 0.1 s
    assert np.abs(r1.true_positions[:10, 1:-1] - r1.true_positions[0, 1:-1]).max() < 1e-3
    # the velocities are those of the positions
    dP = np.gradient(r1.true_positions, r1.t, axis=0)
    assert np.abs(dP[5:-5] - r1.true_velocities[5:-5]).max() < 0.05 * np.abs(
        r1.true_velocities).max()


def test_synthesize_motion_is_hand_like_and_keeps_the_cable_in_shape():
    r = record()
    sep = np.linalg.norm(r.true_positions[:, -1] - r.true_positions[:, 0], axis=1)
    assert 0.25 < sep.min() and sep.max() < REST.sum() * 1.05
    speed = np.linalg.norm(np.diff(r.true_positions[:, 0], axis=0), axis=1) / 0.01
    assert 0.2 < speed.mean() < 2.0          # m/s: a hand, not a shaker
    L = np.linalg.norm(np.diff(r.true_positions, axis=1), axis=-1)
    assert np.all(L > 0.5 * REST) and np.all(L < 1.5 * REST)


def test_synthesize_jitter_and_dropouts():
    r = record(duration=5.0, jitter=0.003, dropout=0.05)
    dt = np.diff(r.t)
    assert dt.min() > 0 and dt.std() > 5e-4
    lost = np.isnan(r.positions[..., 0]).mean()
    assert 0.04 < lost < 0.08
    assert np.isnan(r.positions).any(axis=2).sum() == np.isnan(r.positions[..., 0]).sum()


def test_synthesize_rejects_bad_values():
    with pytest.raises(ProblemError, match="duration"):
        I.synthesize(TABLE1, duration=-1)
    with pytest.raises(ProblemError, match="noise"):
        I.synthesize(TABLE1, duration=1, noise=float("nan"))
    with pytest.raises(ProblemError, match="jitter"):
        I.synthesize(TABLE1, duration=1, jitter=0.01)


# --------------------------------------------------------------------------------------------
# data files
# --------------------------------------------------------------------------------------------
def header(n=6):
    return "t," + ",".join(f"p{i}_{a}" for i in range(1, n + 1) for a in "xyz")


def test_write_read_round_trip(tmp_path):
    r = record(duration=2.0)
    f = tmp_path / "d.csv"
    I.write_data(f, r.t, r.positions)
    assert f.read_text().splitlines()[0] == header()
    d = I.read_data(f, 6)
    np.testing.assert_allclose(d.t, r.t, atol=1e-6)
    np.testing.assert_allclose(d.positions, r.positions, atol=6e-7)
    assert not list(tmp_path.glob(".*.tmp"))


def test_read_data_keeps_dropouts_and_ignores_extra_columns(tmp_path):
    f = tmp_path / "d.csv"
    rows = [header() + ",tension_1"]
    for k in range(60):
        vals = [f"{0.01 * k:.2f}"] + [f"{0.1 * i:.3f}" for i in range(18)] + ["0.5"]
        if k == 10:
            vals[1:19] = [""] * 18                # the whole row lost
        if k == 20:
            vals[4:7] = ["nan", "NaN", ""]        # point 2 lost
        rows.append(",".join(vals))
    f.write_text("\n".join(rows) + "\n")
    d = I.read_data(f, 6)
    assert d.positions.shape == (60, 6, 3)
    assert np.isnan(d.positions[10]).all() and np.isnan(d.positions[20, 1]).all()
    assert np.isfinite(d.positions[20, [0, 2, 3, 4, 5]]).all()


@pytest.mark.parametrize("text, n, match", [
    ("", 6, "empty"),
    ("t,p1_x,p1_y,p1_z\n0,0,0,0\n", 6, "missing p2_x"),
    (header(7) + "\n" + "\n".join(",".join(["0"] * 22) for _ in range(60)), 6,
     r"point\(s\) \[7\]"),
    (header() + "\n" + "\n".join(f"{0.01 * k}," + ",".join(["0"] * 18) for k in range(10)), 6,
     "at least 50 rows"),
    (header() + "\n" + "\n".join(f"{0.01 * (k if k != 30 else 5)}," + ",".join(["0"] * 18)
                                 for k in range(60)), 6, "strictly increasing"),
    (header() + "\n" + "\n".join(f"{0.01 * (k if k != 30 else 29)}," + ",".join(["0"] * 18)
                                 for k in range(60)), 6, "strictly increasing"),
    (header() + "\n0.0," + ",".join(["0"] * 17) + ",abc\n", 6, "line 2, column p6_z"),
    (header() + "\n0.0,1,2\n", 6, "line 2"),
])
def test_read_data_rejects_unusable_files(tmp_path, text, n, match):
    f = tmp_path / "d.csv"
    f.write_text(text)
    with pytest.raises(ProblemError, match=match):
        I.read_data(f, n)


def test_read_data_missing_file(tmp_path):
    with pytest.raises(ProblemError, match="no file"):
        I.read_data(tmp_path / "nope.csv", 6)


def test_resample_uneven_stamps_and_dropouts_onto_a_uniform_grid():
    r = record(duration=5.0, noise=0.0, jitter=0.003, dropout=0.05)
    g = I.resample(I.IdentificationData(r.t, r.positions))
    assert g.resampled and g.dt == pytest.approx(0.01)
    np.testing.assert_allclose(np.diff(g.t), 0.01, atol=1e-12)
    assert np.isfinite(g.P).all()
    truth = I.synthesize(TABLE1, duration=5.0, noise=0.0, seed=0)     # same motion, on the grid
    m = int(min(len(g.t), len(truth.t)))
    np.testing.assert_allclose(g.t[:m], truth.t[:m], atol=1e-12)
    err = np.linalg.norm(g.P[:m] - truth.true_positions[:m], axis=-1)
    seen = g.seen[:m]
    # where a sample is within half a step: the cubic spline through jittered samples is exact to
    # micrometres; inside dropouts of up to 10 samples (not "seen", out of the fit's cost) mm
    assert np.percentile(err[seen], 99) < 2e-5 and err[seen].max() < 2e-4
    assert err.max() < 2e-2
    assert (~g.seen).sum() > 0 and g.seen.mean() > 0.9


def test_noise_level_estimate():
    r = record()
    for s in (1e-3, 3e-4):
        P = r.true_positions + np.random.default_rng(1).normal(scale=s, size=r.positions.shape)
        est = I._noise_level(P, np.ones(P.shape[:2], bool))
        assert est == pytest.approx(s, rel=0.15)


# --------------------------------------------------------------------------------------------
# identification
# --------------------------------------------------------------------------------------------
def test_equation_error_guess_is_a_fair_start():
    r = record()
    prep = I._prepare(r.to_data(), 2, "auto", 0.11, 0.1)
    k0, c0 = I._equation_error_guess(prep, np.full(6, MASS), REST, 9.81, 1)
    assert np.all(rel_err(k0, STIFF) < 0.25) and rel_err(c0, DAMP)[0] < 0.3
    prep = I._prepare(I.IdentificationData(r.t, r.true_positions), 2, "auto", 0.11, 0.1)
    k0, c0 = I._equation_error_guess(prep, np.full(6, MASS), REST, 9.81, 1)
    assert np.all(rel_err(k0, STIFF) < 0.01) and rel_err(c0, DAMP)[0] < 0.01


def test_auto_cutoff_follows_the_motion_band():
    r = record()
    prep = I._prepare(r.to_data(), 2, "auto", 0.11, 0.1)
    assert 2.0 <= prep.cutoff <= 6.0          # hand motion up to 1.5 Hz, 1 mm noise
    clean = I._prepare(I.IdentificationData(r.t, r.true_positions), 2, "auto", 0.11, 0.1)
    assert clean.cutoff is None or clean.cutoff > 20.0


@pytest.fixture(scope="module")
def short_fit():
    r = record(duration=30.0)
    return I.identify(r.to_data(), MASS, REST)


def test_identify_short_record_recovers_table1(short_fit):
    res = short_fit
    print("\nshort record (30 s, 1 mm): stiffness error %",
          np.round(100 * (res.stiffness / STIFF - 1), 2), "damping error %",
          np.round(100 * (res.damping / DAMP - 1), 2), "mean error per point mm",
          np.round(1e3 * res.fit_error, 3), f"time {res.solve_time_s:.1f} s")
    assert res.success, res.status
    assert np.all(rel_err(res.stiffness, STIFF) < 0.05), res.stiffness
    assert rel_err(res.damping, DAMP)[0] < 0.20, res.damping
    # the measurement noise alone gives E|n| = 1.596 mm for sigma = 1 mm in 3D; the paper < 20 mm
    assert np.all(res.fit_error < 2.2e-3) and np.all(res.fit_error > 1.3e-3)
    assert res.fit_error.shape == (4,)
    assert [s["lambda"] for s in res.stages] == [0.9, 0.5, 0.1, 0.01]


def test_identify_result_is_consistent(short_fit):
    res = short_fit
    assert res.rest_length_source == "config"
    np.testing.assert_allclose(res.rest_lengths, REST)
    assert res.damping_per_point.shape == (6,) and np.allclose(res.damping_per_point,
                                                               res.damping)
    assert res.fitted.shape == (len(res.t), 4, 3) and np.isfinite(res.fitted).all()
    assert len(res.stderr) == 6 and all(s > 0 for s in res.stderr)
    assert res.options["windows"] == 60 and res.options["compiled"] is True


def test_identify_is_homogeneous_in_the_masses():
    """m a = sum k G - c v - m g: doubling every mass must double stiffness and damping."""
    r = record(duration=6.0, seed=1)
    a = I.identify(r.to_data(), MASS, REST)
    b = I.identify(r.to_data(), 2 * MASS, REST)
    np.testing.assert_allclose(b.stiffness, 2 * a.stiffness, rtol=2e-3)
    assert b.damping == pytest.approx(2 * a.damping, rel=2e-3)


def test_identify_with_dropouts_and_uneven_stamps():
    r = record(duration=30.0, jitter=0.003, dropout=0.05)
    res = I.identify(I.IdentificationData(r.t, r.positions), MASS, REST)
    print("\njitter 3 ms + 5 % dropouts: stiffness error %",
          np.round(100 * (res.stiffness / STIFF - 1), 2), "damping error %",
          np.round(100 * (res.damping / DAMP - 1), 2))
    assert res.success and res.options["resampled"]
    assert res.options["rate"] == pytest.approx(100.0)
    assert res.options["unmeasured_samples"] > 0
    assert np.all(rel_err(res.stiffness, STIFF) < 0.05)
    assert rel_err(res.damping, DAMP)[0] < 0.20


def test_identify_rest_lengths_from_the_data():
    r = record(duration=4.0)
    res = I.identify(r.to_data(), MASS, None, lambdas=(0.5, 0.01), max_iter=30)
    assert res.rest_length_source == "data mean"
    L = np.linalg.norm(np.diff(r.positions, axis=1), axis=-1).mean(axis=0)
    np.testing.assert_allclose(res.rest_lengths, L)


def test_identify_rejects_bad_options():
    d = record(duration=2.0).to_data()
    for kw, key in ((dict(hessian="newton"), "hessian"), (dict(lambdas=(1.0,)), "lambdas"),
                    (dict(damping="each"), "damping"), (dict(window=0), "window"),
                    (dict(substeps=0), "substeps"), (dict(input_cutoff="low"), "input_cutoff")):
        with pytest.raises(ProblemError, match=key):
            I.identify(d, MASS, REST, **kw)
    two = I.IdentificationData(d.t, d.positions[:, [0, -1]])
    with pytest.raises(ProblemError, match="at least 3 points"):
        I.identify(two, MASS, REST[:1])


# --------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------
def run_cli(argv):
    """``cableplan ARGV`` as the user runs it, in a fresh interpreter."""
    code = "import sys\nfrom cableplan import cli\nsys.exit(cli.main(sys.argv[1:]))\n"
    return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)


def test_cli_synth_data_then_identify(tmp_path):
    cfg = ROOT / "problems" / "cable_table1.yaml"
    data = tmp_path / "data.csv"
    r = run_cli(["synth-data", "--config", str(cfg), "--out", str(data), "--duration", "20",
                 "--noise", "0.001", "--seed", "2"])
    assert r.returncode == 0, r.stderr
    assert data.read_text().splitlines()[0] == header()
    assert len(data.read_text().splitlines()) == 2002
    out = tmp_path / "res" / "RESULT.yaml"
    r = run_cli(["identify", str(data), "--config", str(cfg), "--out", str(out)])
    assert r.returncode == 0, r.stderr
    assert "stiffness" in r.stdout
    doc = yaml.safe_load(out.read_text())
    cab = doc["cable"]
    assert set(cab) == {"points", "mass", "rest_length", "stiffness", "damping"}
    assert cab["points"] == 6 and len(cab["stiffness"]) == 5
    assert np.all(rel_err(cab["stiffness"], STIFF) < 0.1)
    assert abs(cab["damping"] / DAMP - 1) < 0.2
    err = doc["fit"]["mean_position_error_m"]
    assert list(err) == ["p2", "p3", "p4", "p5"] and all(v < 0.02 for v in err.values())
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.parent.glob(".*.tmp"))
    # the cable: block is a valid problem cable block
    from cableplan.problem import parse_cable
    c = parse_cable(cab)
    assert c["n"] == 6


@pytest.mark.parametrize("argv, match", [
    (["identify", "missing.csv", "--config", "problems/cable_table1.yaml", "--out", "r.yaml"],
     "no file"),
    (["identify", "x.csv", "--config", "nope.yaml", "--out", "r.yaml"], "no file"),
    (["synth-data", "--config", "problems/cable_table1.yaml", "--out", "d.csv", "--duration",
      "-3"], "--duration"),
    (["synth-data", "--config", "problems/cable_table1.yaml", "--out", "d.csv", "--noise",
      "abc"], "--noise"),
    (["identify", "x.csv", "--config", "problems/cable_table1.yaml", "--out", "r.yaml",
      "--window", "-1"], "--window"),
])
def test_cli_bad_input_exits_2_with_one_line(tmp_path, argv, match):
    argv = [str(ROOT / a) if a.startswith("problems/") else
            (str(tmp_path / a) if a.endswith((".csv", ".yaml")) else a) for a in argv]
    r = run_cli(argv)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert match in lines[0]


def test_cli_identify_bad_data_file_and_config(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text(header() + "\n" + "\n".join(f"{0.01 * (60 - k)}," + ",".join(["0"] * 18)
                                               for k in range(60)))
    r = run_cli(["identify", str(bad), "--config", str(ROOT / "problems/cable_table1.yaml"),
                 "--out", str(tmp_path / "r.yaml")])
    assert r.returncode == 2 and "strictly increasing" in r.stderr
    cfg = tmp_path / "c.yaml"
    cfg.write_text("cable:\n  points: 6\n  mass: -1\n")
    r = run_cli(["identify", str(bad), "--config", str(cfg), "--out", str(tmp_path / "r.yaml")])
    assert r.returncode == 2 and "cable.mass" in r.stderr
    cfg.write_text("cable:\n  points: 6\n  mass: 1.16e-3\n")
    r = run_cli(["synth-data", "--config", str(cfg), "--out", str(tmp_path / "d.csv")])
    assert r.returncode == 2 and "cable.rest_length" in r.stderr
    assert not (tmp_path / "r.yaml").exists()


def test_long_end_point_dropout_cuts_the_record():
    """An end point lost for 0.3 s (> max_gap): the inputs are unknown there, the samples inside
    are out of the cost and the windows restart after the gap."""
    r = record(duration=8.0, seed=3)
    P = r.positions.copy()
    P[300:330, 0] = np.nan
    data = I.IdentificationData(r.t, P)
    prep = I._prepare(data, 2, "auto", 0.11, 0.1)
    assert prep.input_gap[301:329].all() and not prep.input_gap[:299].any()
    assert (prep.w[301:329] == 0).all()
    starts, L = I._windows(prep, 0.5)
    assert any(330 <= s <= 332 for s in starts)
    assert not any(300 < s < 330 for s in starts)
    res = I.identify(data, MASS, REST, lambdas=(0.5, 0.01))
    assert res.success and np.all(rel_err(res.stiffness, STIFF) < 0.3)


def test_cli_failed_identification_exits_3_and_keeps_the_earlier_result(tmp_path):
    cfg = ROOT / "problems" / "cable_table1.yaml"
    data = tmp_path / "data.csv"
    r = record(duration=4.0)
    I.write_data(data, r.t, r.positions)
    out = tmp_path / "RESULT.yaml"
    out.write_text("cable: {points: 6}\n")                 # an earlier result
    p = run_cli(["identify", str(data), "--config", str(cfg), "--out", str(out), "--max-iter",
                 "1", "--no-plot"])
    assert p.returncode == 3, (p.stdout, p.stderr)
    assert out.read_text() == "cable: {points: 6}\n"
    failed = yaml.safe_load((tmp_path / "RESULT.failed.yaml").read_text())
    assert failed["fit"]["success"] is False and "Maximum" in failed["fit"]["status"]
