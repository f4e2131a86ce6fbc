"""What simulate writes (SPEC section 4) and the ``simulate`` subcommand."""
from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest
import yaml

from cableplan.errors import CableplanError, ProblemError
from cableplan.sim import AnalyticReference, simulate, write_sim
from cableplan.sim.cli import load_true_system, register

from conftest import get_case

SUMMARY_KEYS = ("output_rms_m", "output_max_m", "robot_rms_m", "min_tension_N", "max_thrust_N",
                "diverged")


def _read_csv(path):
    with open(path) as f:
        head = f.readline().strip().split(",")
        first = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return head, first, data


def test_write_sim_layout_and_values(tmp_path):
    c = get_case("c1")
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [0.3, 0.0, 0.0], 2.0)
    r = simulate(ref, t_end=2.5)
    files = write_sim(r, tmp_path, rate=100.0)
    d = tmp_path / "sim"
    for name in ("summary.json", "trajectory.csv", "outputs.png", "errors.png", "forces.png"):
        assert (d / name).is_file() and (d / name).stat().st_size > 0, name
    assert "animation" not in files
    head, first, data = _read_csv(d / "trajectory.csv")
    n = c.system.n
    want = (["t"] + [f"p{i}_{a}" for i in range(1, n + 1) for a in "xyz"]
            + [f"tension_{s}" for s in range(1, n)]
            + [f"{nm}_{a}" for nm in ("cf1", "cf2") for a in "xyz"])
    assert head[:len(want)] == want
    assert all(len(v.split(".")[1]) >= 6 for v in first)  # >= 6 decimals everywhere
    assert data.shape == (251, len(head))
    np.testing.assert_allclose(data[:, 0], np.arange(251) / 100.0, atol=1e-9)
    k = np.arange(0, r.t.size, 10)
    np.testing.assert_allclose(data[:, 1:1 + 3 * n], r.P[k].reshape(k.size, -1), atol=1e-9)
    np.testing.assert_allclose(data[:, 1 + 3 * n:n + 3 * n], r.tension[k], atol=1e-9)
    np.testing.assert_allclose(data[:, want.index("cf2_x"):want.index("cf2_z") + 1], r.P[k, 5],
                               atol=1e-9)
    s = json.loads((d / "summary.json").read_text())
    for key in SUMMARY_KEYS:
        assert key in s
    assert s["diverged"] is False and s["reason"] is None
    assert s["output_rms_m"] == pytest.approx(r.summary["output_rms_m"])
    assert s["settings"]["integrator"].startswith("RKMK4")


def test_anchored_cable_tension_0_and_tracking(tmp_path):
    """Class (a): the anchor spring acts in the dynamics and tension_0 is written."""
    c = get_case("a1")
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [0.005, 0.005, 0.005], 2.0)
    r = simulate(ref, t_end=2.5)
    assert not r.diverged
    assert r.summary["output_rms_m"] < 1e-5
    write_sim(r, tmp_path, rate=50.0, plots=False)
    head, _, data = _read_csv(tmp_path / "sim" / "trajectory.csv")
    assert head[10:13] == ["tension_0", "tension_1", "tension_2"]
    np.testing.assert_allclose(data[:, 10:13], r.tension[::20], atol=1e-9)
    assert data[:, 10].min() > 0


def test_divergence_written_to_summary(tmp_path):
    c = get_case("c1")
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [0.3, 0.0, 0.0], 2.0)
    robots = tuple(dataclasses.replace(rb, thrust_max=0.15) for rb in c.system.robots)
    r = simulate(ref, true_system=dataclasses.replace(c.system, robots=robots), t_end=4.0)
    write_sim(r, tmp_path, plots=True, animate=True)
    s = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert s["diverged"] is True and "floor" in s["reason"]
    assert (tmp_path / "sim" / "animation.gif").stat().st_size > 1000


# -- the subcommand --------------------------------------------------------------------------
def _make_plan_dir(tmp_path, duration=2.0, dx=0.4):
    """A real Plan (B-spline outputs through the smoothstep move of ``dx`` m along x in
    ``duration`` s) saved with Plan.save."""
    import cableplan.planner  # noqa: F401  (plan <-> planner import order, see report)
    from cableplan.bspline import BSplineBasis
    from cableplan.plan import Plan
    from cableplan.problem import parse_problem, rest_positions
    from cableplan.sim.reference import smoothstep
    c = get_case("c1")
    s = c.system
    data = {
        "name": "sim_cli",
        "cable": {"points": 6, "mass": float(s.masses[0]),
                  "rest_length": s.rest_lengths.tolist(), "stiffness": s.stiffness.tolist(),
                  "damping": float(s.damping[0])},
        "robots": [{"name": r.name, "point": r.point, "mass": r.mass,
                    "inertia": list(r.inertia), "thrust_max": r.thrust_max}
                   for r in s.robots],
        "task": {"duration": duration,
                 "start": {"robots": {"cf1": [0.0, -0.2, 1.0], "cf2": [0.0, 0.2, 1.0]}},
                 "goal": {"robots": {"cf1": [dx, -0.2, 1.0], "cf2": [dx, 0.2, 1.0]}}},
        "constraints": {"floor": 0.0},
    }
    prob = parse_problem(data)
    fm = prob.flatmap
    P0, P1 = rest_positions(prob, prob.start), rest_positions(prob, prob.goal)
    basis = BSplineBasis(fm.order + 2, 10)
    tau = np.linspace(0, 1, 300)
    sv = smoothstep(fm.order)(tau)
    coeffs = {q: basis.rest_fit(tau, P0[q - 1] + (P1[q - 1] - P0[q - 1]) * sv[:, None],
                                P0[q - 1], P1[q - 1], fm.order) for q in fm.outputs}
    plan = Plan(prob, basis, coeffs, duration, info={"success": True, "status": "solved"})
    d = tmp_path / "plan"
    plan.save(d)
    return d, data


def _run(argv):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command", required=True)
    register(sub)
    args = p.parse_args(argv)
    return args.func(args)


def _run_cli(argv):
    """``cableplan ARGV`` through the package's parser, errors raised (not turned into exit
    codes) so that tests can read the key a ProblemError names."""
    from cableplan.cli import build_parser
    args = build_parser().parse_args(argv)
    return args.func(args)


def test_cli_simulate_with_other_cable(tmp_path, capsys):
    d, data = _make_plan_dir(tmp_path)
    other = tmp_path / "other.yaml"
    cab = dict(data["cable"])
    cab["stiffness"] = [0.75 * k for k in cab["stiffness"]]
    cab["mass"] = "1.5e-3"  # YAML 1.1 reads this as a string: accepted as a number
    other.write_text(yaml.safe_dump({"cable": cab}))
    rc = _run(["simulate", str(d), "--cable", str(other), "--feedback", "integral", "--ki",
               "0.3", "--hold", "1.0", "--noise", "0.0002", "--seed", "2", "--quiet"])
    assert rc == 0
    assert capsys.readouterr().err == ""  # --quiet: no progress bar
    s = json.loads((d / "sim" / "summary.json").read_text())
    assert s["settings"]["feedback"] == "integral" and s["settings"]["ki_1_per_s"] == [0.3] * 3
    assert s["settings"]["true_cable_differs"] is True
    assert s["settings"]["true_cable"]["masses"] == [1.5e-3] * 6
    assert s["simulated_s"] == pytest.approx(3.0)
    assert s["diverged"] is False
    _, _, rows = _read_csv(d / "sim" / "trajectory.csv")
    assert rows.shape[0] == 301


def test_cli_progress_bar_on_stderr(tmp_path, capsys):
    d, _ = _make_plan_dir(tmp_path)
    assert _run(["simulate", str(d), "--no-plots"]) == 0
    out = capsys.readouterr()
    assert "simulate [" in out.err and "100.0%" in out.err
    assert "output RMS" in out.out


@pytest.mark.parametrize("argv_extra, key", [
    (["--wind", "1,2"], "--wind"),
    (["--ki", "-1"], "--ki"),
    (["--dt", "0"], "--dt"),
])
def test_cli_bad_flags(tmp_path, argv_extra, key):
    d, _ = _make_plan_dir(tmp_path)
    with pytest.raises(ProblemError) as ei:
        _run(["simulate", str(d), "--quiet"] + argv_extra)
    assert ei.value.key == key


def test_true_cable_file_errors(tmp_path):
    c = get_case("c1")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"cable": {"points": 5, "mass": 1e-3, "rest_length": 0.2,
                                             "stiffness": 10.0}}))
    with pytest.raises(ProblemError, match="cable.points"):
        load_true_system(bad, c.system)
    bad.write_text(yaml.safe_dump({"cable": {"points": 6, "mass": -1.0, "rest_length": 0.2,
                                             "stiffness": 10.0}}))
    with pytest.raises(ProblemError, match="cable.mass"):
        load_true_system(bad, c.system)
    bad.write_text(yaml.safe_dump({"robots": []}))
    with pytest.raises(ProblemError, match="cable"):
        load_true_system(bad, c.system)
    with pytest.raises(ProblemError):
        load_true_system(tmp_path / "missing.yaml", c.system)
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump({"cable": {"points": 6, "mass": 2e-3, "rest_length": 0.2,
                                              "stiffness": 9.0, "damping": 0.001}}))
    true = load_true_system(good, c.system)
    assert true.robots == c.system.robots and np.all(true.stiffness == 9.0)


def test_cli_missing_plan_dir(tmp_path):
    with pytest.raises(CableplanError):
        _run(["simulate", str(tmp_path / "nope"), "--quiet"])
