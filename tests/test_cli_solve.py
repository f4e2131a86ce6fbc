"""``cableplan solve`` and ``cableplan export`` (docs/cli.md) in fresh interpreters.

The good run (c1_rest_to_rest) is solved once per module; the failing runs are started together
so they overlap.  Checked: exit codes 0 / 2 / 3, one stderr line without a traceback for user
errors, the files of the plan directory, ``export`` rewriting without re-solving, and that a failed
run leaves an earlier good directory byte-identical.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
C1 = ROOT / "problems" / "c1_rest_to_rest.yaml"
CLI = [sys.executable, "-m", "cableplan.cli"]
CHECK_KEYS = ("thrust", "tilt", "tension", "collision", "separation", "floor")
SUMMARY_KEYS = ("status", "success", "solve_time_s", "iterations", "duration_s", "objective",
                "flat_outputs", "check")


def run(args, cwd=None, timeout=300):
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def start(args, cwd=None):
    return subprocess.Popen(CLI + [str(a) for a in args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)


def finish(p, timeout=300):
    out, err = p.communicate(timeout=timeout)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def c1_data() -> dict:
    return yaml.safe_load(C1.read_text())


def write_yaml(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def digest(d: Path) -> dict:
    """{relative path: sha256} of every file below d."""
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file()}


def one_line_error(err: str):
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# -- one good solve plus the failing runs, all started at once ----------------------------------
@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("cli_solve")
    good = base / "good"
    d = c1_data()
    for r in d["robots"]:
        r["thrust_max"] = 0.2
    infeasible = write_yaml(base / "infeasible.yaml", d)
    d = c1_data()
    d["cable"]["colour"] = "red"
    unknown = write_yaml(base / "unknown_key.yaml", d)
    cases = {
        "good": ["solve", C1, "--out", good, "--quiet"],
        "infeasible": ["solve", infeasible, "--out", base / "infeasible", "--quiet"],
        "infeasible_verbose": ["solve", infeasible, "--out", base / "infeasible_v"],
        "unknown_key": ["solve", unknown, "--out", base / "unknown"],
        "missing": ["solve", base / "no_such_file.yaml", "--out", base / "missing"],
        "rate0": ["solve", C1, "--out", base / "rate0", "--rate", "0"],
    }
    t0 = time.perf_counter()
    procs = {k: start(a, cwd=base) for k, a in cases.items()}
    res = {k: finish(p) for k, p in procs.items()}
    res["wall_s"] = time.perf_counter() - t0
    res["base"], res["good_dir"] = base, good
    return res


def test_solve_exit_0_and_files(runs):
    r = runs["good"]
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    d = runs["good_dir"]
    for f in ("summary.json", "robots/cf1.csv", "robots/cf2.csv", "robots/cf1.poly.csv",
              "robots/cf2.poly.csv", "cable.csv", "problem.yaml", "plan.npz", "plan.png"):
        assert (d / f).is_file() and (d / f).stat().st_size > 0, f
    assert (d / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # no temp files left behind by the atomic writes
    assert not [p for p in d.rglob("*") if p.name.endswith(".tmp")]


def test_solve_summary(runs):
    s = json.loads((runs["good_dir"] / "summary.json").read_text())
    for k in SUMMARY_KEYS:
        assert k in s, k
    assert s["status"] == "solved" and s["success"] is True
    assert isinstance(s["solve_time_s"], (int, float)) and s["solve_time_s"] > 0
    assert isinstance(s["iterations"], int) and s["iterations"] > 0
    assert s["duration_s"] == pytest.approx(6.0)
    assert isinstance(s["objective"], (int, float)) and np.isfinite(s["objective"])
    assert s["flat_outputs"]["points"] == [3, 4]
    assert s["flat_outputs"]["yaw"] == ["cf1", "cf2"]
    for k in CHECK_KEYS:
        assert s["check"][k] == 0.0, (k, s["check"])


def test_solve_files_are_consistent(runs):
    """The dense files and problem.yaml reproduce the run (independently of the product)."""
    d = runs["good_dir"]
    prob = yaml.safe_load((d / "problem.yaml").read_text())
    assert prob["cable"] == c1_data()["cable"]
    assert prob["robots"] == c1_data()["robots"]
    text = (d / "robots" / "cf1.csv").read_text()
    header = text.splitlines()[0].split(",")
    assert header[:29] == ("t,x,y,z,vx,vy,vz,ax,ay,az,jx,jy,jz,sx,sy,sz,yaw,yaw_rate,thrust,"
                           "qw,qx,qy,qz,wx,wy,wz,tau_x,tau_y,tau_z").split(",")
    assert header[29:] == ["ax_cmd", "ay_cmd", "az_cmd"]  # beside the SPEC's
    A = np.loadtxt(d / "robots" / "cf1.csv", delimiter=",", skiprows=1)
    assert A.shape == (601, 32)  # 6 s at the default 100 Hz, both ends included
    np.testing.assert_allclose(A[0, 1:4], [0.0, -0.2, 1.0], atol=1e-6)
    np.testing.assert_allclose(A[-1, 1:4], [1.5, -0.2, 1.0], atol=1e-6)
    C = np.loadtxt(d / "cable.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(C[:, 1:4], A[:, 1:4], atol=1e-9)  # cf1 holds point 1
    header_c = (d / "cable.csv").read_text().splitlines()[0].split(",")
    assert header_c[-5:] == [f"tension_{k}" for k in range(1, 6)]
    assert "tension_0" not in header_c


def test_export_rewrites_without_resolving(runs, tmp_path):
    d = tmp_path / "plan"
    shutil.copytree(runs["good_dir"], d)
    before = digest(d)
    summary_before = json.loads((d / "summary.json").read_text())
    plan_mtime = (d / "plan.npz").stat().st_mtime_ns
    for f in ("robots/cf1.poly.csv", "robots/cf2.poly.csv", "robots/cf1.csv", "cable.csv"):
        (d / f).unlink()
    time.sleep(0.05)
    r = run(["export", d, "--format", "crazyswarm"], timeout=120)
    assert r.returncode == 0, r.stderr
    # the polynomial files are back, identical to the solve's (same plan, same fit)
    after = digest(d)
    for f in ("robots/cf1.poly.csv", "robots/cf2.poly.csv"):
        assert after[f] == before[f]
    # csv at another rate: rows at 50 Hz, same values at shared instants
    r = run(["export", d, "--format", "csv", "--rate", "50"], timeout=120)
    assert r.returncode == 0, r.stderr
    A = np.loadtxt(d / "robots" / "cf1.csv", delimiter=",", skiprows=1)
    assert A.shape == (301, 32)
    np.testing.assert_allclose(np.diff(A[:, 0]), 0.02, atol=1e-9)
    B = np.loadtxt(runs["good_dir"] / "robots" / "cf1.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(A, B[::2], rtol=1e-9, atol=1e-9)
    assert (d / "cable.csv").is_file()
    # npz: the sample file appears
    r = run(["export", d, "--format", "npz"], timeout=120)
    assert r.returncode == 0, r.stderr
    z = np.load(d / "plan_samples.npz")
    assert {"t", "p", "tension", "cf1/thrust", "cf1/quaternion_wxyz"} <= set(z.files)
    # nothing was re-solved: the plan is untouched, the solver's numbers are the same
    assert (d / "plan.npz").stat().st_mtime_ns == plan_mtime
    assert digest(d)["plan.npz"] == before["plan.npz"]
    assert digest(d)["problem.yaml"] == before["problem.yaml"]
    s = json.loads((d / "summary.json").read_text())
    for k in ("status", "success", "solve_time_s", "iterations", "objective", "check"):
        assert s[k] == summary_before[k], k


def test_export_bad_input(tmp_path):
    r = run(["export", tmp_path, "--format", "csv"])
    assert r.returncode == 2
    assert "plan" in one_line_error(r.stderr)
    r = run(["export", tmp_path, "--format", "pdf"])
    assert r.returncode == 2
    one_line_error(r.stderr)


def test_infeasible_exits_3(runs):
    r = runs["infeasible"]
    assert r.returncode == 3, (r.returncode, r.stderr)
    line = one_line_error(r.stderr.replace("\r", ""))
    assert "thrust_max" in line
    s = json.loads((runs["base"] / "infeasible" / "summary.json").read_text())
    assert s["success"] is False
    assert "thrust_max" in s["status"]
    for k in SUMMARY_KEYS:
        assert k in s, k
    assert not (runs["base"] / "infeasible" / "plan.npz").exists()
    # without --quiet the progress lines come first; the reason is still the last line
    r = runs["infeasible_verbose"]
    assert r.returncode == 3 and "Traceback" not in r.stderr
    assert "thrust_max" in r.stderr.strip().splitlines()[-1]


@pytest.mark.parametrize("case,word", [("unknown_key", "colour"), ("missing", "no_such_file"),
                                       ("rate0", "--rate")])
def test_bad_input_exits_2(runs, case, word):
    r = runs[case]
    assert r.returncode == 2, (case, r.returncode, r.stderr)
    line = one_line_error(r.stderr)
    assert word in line, line
    assert "Traceback" not in r.stdout
    out = runs["base"] / {"unknown_key": "unknown", "missing": "missing",
                          "rate0": "rate0"}[case]
    assert not (out / "plan.npz").exists()


def test_failed_run_keeps_earlier_good_dir(runs, tmp_path):
    d = tmp_path / "keep"
    shutil.copytree(runs["good_dir"], d)
    before = digest(d)
    data = c1_data()
    for r in data["robots"]:
        r["thrust_max"] = 0.2
    bad = write_yaml(tmp_path / "bad.yaml", data)
    r = run(["solve", bad, "--out", d])
    assert r.returncode == 3
    after = digest(d)
    for f, h in before.items():
        assert after.get(f) == h, f
    assert set(after) - set(before) == {"failed_summary.json"}
    fs = json.loads((d / "failed_summary.json").read_text())
    assert fs["success"] is False and "thrust_max" in fs["status"]
    # a bad-input run into the same directory changes nothing at all
    r = run(["solve", C1, "--out", d, "--rate", "-5"])
    assert r.returncode == 2
    one_line_error(r.stderr)
    assert digest(d) == after


def test_script_entry_point(tmp_path):
    exe = shutil.which("cableplan")
    if exe is None:
        pytest.skip("cableplan script not on PATH")
    r = subprocess.run([exe, "solve", str(C1), "--out", str(tmp_path), "--rate", "0"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    one_line_error(r.stderr)
