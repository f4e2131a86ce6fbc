"""``cableplan montecarlo`` (SPEC sections 2 and 6): sampled true cables, engines, files.

The engines must give the same numbers for the same seed: this process, two local worker
processes, and a local Dask cluster (skipped when ``distributed`` is not installed).  Every
sample is also re-simulated directly (``simulate`` on the sampled cable with the sample's
seed), so the engines are checked against the simulator itself, not only against each other.
"""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableplan.errors import ProblemError
from cableplan.plan import load_plan
from cableplan.sim import simulate
from cableplan.sim.montecarlo import (MonteCarloSpec, plan_payload, run_dask, run_local,
                                      sample_cable, sample_factors)
from cableplan.sim.montecarlo_cli import parse_spread

from conftest import get_case
from test_sim_output import _make_plan_dir

KEYS = ("output_rms_m", "output_max_m", "min_tension_N", "diverged", "slack_total_s",
        "seed", "factors", "robot_rms_m", "max_thrust_N")


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    d, _ = _make_plan_dir(tmp_path_factory.mktemp("mc"), duration=2.0, dx=0.4)
    return d


@pytest.fixture(scope="module")
def local_rows(plan_dir):
    _, ranges = parse_spread(None)
    spec = MonteCarloSpec(ranges=ranges, seed=11, sim={"t_end": 2.0})
    payload = plan_payload(plan_dir, False)
    return spec, payload, run_local(payload, spec, 6, workers=1)


def _same(a, b):
    assert [r["sample"] for r in a] == [r["sample"] for r in b]
    for x, y in zip(a, b):
        assert {k: x[k] for k in KEYS} == {k: y[k] for k in KEYS}


def test_samples_are_the_simulator_on_the_sampled_cable(local_rows, plan_dir):
    """Each row is simulate() on the base cable times its factors, with its own seed."""
    spec, _, rows = local_rows
    plan = load_plan(plan_dir)
    for r in rows[::2]:
        seed, f = sample_factors(plan.system, spec.ranges, spec.seed, r["sample"])
        assert seed == r["seed"]
        true = sample_cable(plan.system, f)
        np.testing.assert_allclose(true.stiffness, plan.system.stiffness * f["stiffness"])
        np.testing.assert_allclose(true.masses, plan.system.masses * f["mass"])
        s = simulate(plan, true_system=true, seed=seed, t_end=2.0).summary
        assert s["output_rms_m"] == r["output_rms_m"]
        assert s["min_tension_N"] == r["min_tension_N"]
    # the samples differ (the factors did act) and none diverged on this gentle move
    assert len({r["output_rms_m"] for r in rows}) == len(rows)
    assert not any(r["diverged"] for r in rows)


def test_two_local_workers_give_the_same_numbers(local_rows):
    spec, payload, rows = local_rows
    _same(rows, run_local(payload, spec, 6, workers=2))


def test_dask_local_cluster_gives_the_same_numbers(local_rows):
    distributed = pytest.importorskip("distributed")
    spec, payload, rows = local_rows
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        got, nw = run_dask(payload, spec, 6, client)
    assert nw == 2
    _same(rows, got)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 31), index=st.integers(0, 10 ** 6),
       rel=st.floats(0.0, 0.9), lo=st.floats(0.1, 2.0), width=st.floats(0.0, 1.0))
def test_factors_in_range_and_reproducible(seed, index, rel, lo, width):
    s = get_case("c1").system
    ranges = {"stiffness": (1 - rel, 1 + rel), "mass": (lo, lo + width)}
    a_seed, a = sample_factors(s, ranges, seed, index)
    b_seed, b = sample_factors(s, ranges, seed, index)
    assert a_seed == b_seed and all(np.array_equal(a[k], b[k]) for k in a)
    assert a["stiffness"].shape == (5,) and a["mass"].shape == (6,)
    assert np.all((a["stiffness"] >= 1 - rel) & (a["stiffness"] <= 1 + rel))
    assert np.all((a["mass"] >= lo) & (a["mass"] <= lo + width))
    assert np.all(a["rest_length"] == 1.0) and np.all(a["damping"] == 1.0)
    # another key's range never shifts this key's stream
    _, c = sample_factors(s, {"stiffness": (1 - rel, 1 + rel)}, seed, index)
    np.testing.assert_array_equal(c["stiffness"], a["stiffness"])


def test_factors_are_uniform_and_independent():
    """2000 samples: each factor's mean and variance of a uniform on [0.7, 1.3]; two
    factors and two samples uncorrelated."""
    s = get_case("c1").system
    F = np.array([sample_factors(s, {"stiffness": (0.7, 1.3)}, 5, i)[1]["stiffness"]
                  for i in range(2000)])
    assert np.abs(F.mean(axis=0) - 1.0).max() < 0.02
    assert np.abs(F.var(axis=0) - 0.6 ** 2 / 12).max() < 0.006
    assert abs(np.corrcoef(F[:, 0], F[:, 1])[0, 1]) < 0.08
    assert abs(np.corrcoef(F[:-1, 0], F[1:, 0])[0, 1]) < 0.08


def test_cli_montecarlo_files(plan_dir, capsys):
    from test_sim_output import _run_cli
    rc = _run_cli(["montecarlo", str(plan_dir), "--samples", "4", "--workers", "1", "--seed",
                   "3", "--spread", "mass=0.2,rest_length=0.97:1.03", "--t-end", "1.5"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "montecarlo [" in err and "4/4 samples" in err
    d = plan_dir / "montecarlo"
    s = json.loads((d / "summary.json").read_text())
    for k in ("samples", "seed", "spread", "diverged_fraction", "output_rms_m", "output_max_m",
              "min_tension_N", "wall_time_s", "engine"):
        assert k in s, k
    assert s["samples"] == 4 and s["seed"] == 3 and s["engine"] == "local"
    assert s["spread"] == {"stiffness": 0.3, "mass": 0.2, "rest_length": [0.97, 1.03],
                           "damping": 0.5}
    assert set(s["output_rms_m"]) == {"p50", "p90", "max"}
    with open(d / "samples.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    head = list(rows[0])
    assert head[:2] == ["sample", "seed"]
    assert head[-6:-2] == ["output_rms_m", "output_max_m", "min_tension_N", "diverged"]
    rest = np.array([[float(r[f"rest_length_{i}"]) for i in range(1, 6)] for r in rows])
    assert rest.min() >= 0.97 and rest.max() <= 1.03
    rms = [float(r["output_rms_m"]) for r in rows]
    assert max(rms) == pytest.approx(s["output_rms_m"]["max"])
    assert min(float(r["min_tension_N"]) for r in rows) == pytest.approx(s["min_tension_N"])
    assert (d / "montecarlo.png").stat().st_size > 5000


@pytest.mark.parametrize("argv, key", [
    (["--spread", "length=0.1"], "--spread"),
    (["--spread", "mass=1.5"], "--spread"),
    (["--spread", "mass=2:1"], "--spread"),
    (["--samples", "0"], "--samples"),
    (["--workers", "0"], "--workers"),
    (["--ki", "-1"], "--ki"),
])
def test_cli_montecarlo_bad_flags(plan_dir, argv, key):
    from test_sim_output import _run_cli
    base = ["montecarlo", str(plan_dir), "--quiet"]
    if "--samples" not in argv:
        base += ["--samples", "2"]
    with pytest.raises(ProblemError) as ei:
        _run_cli(base + argv)
    assert ei.value.key == key


@pytest.mark.slow
def test_cli_montecarlo_unknown_scheduler_is_one_line(plan_dir, capsys):
    """Through the real entry point: exit 2, one line naming --scheduler, no traceback."""
    pytest.importorskip("distributed")
    from cableplan.cli import main
    rc = main(["montecarlo", str(plan_dir), "--samples", "1", "--quiet", "--scheduler",
               "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--scheduler" in err[0]


def test_montecarlo_with_fullstate_setpoints(tmp_path):
    """Samples flown through the firmware's controller on the exported robots/NAME.csv
    streams: each row equals simulate() with the same stream on the sampled cable."""
    from cableplan.export.writer import render_exports, write_files
    from cableplan.sim.setpoints import setpoint_source
    d, _ = _make_plan_dir(tmp_path, duration=2.0, dx=0.4)
    plan = load_plan(d)
    files, _ = render_exports(plan, rate=100.0, formats=("csv",))
    write_files(d, files)
    _, ranges = parse_spread("mass=0.2,stiffness=0.2")
    spec = MonteCarloSpec(ranges=ranges, seed=4, sim={"t_end": 2.0},
                          setpoints={"mode": "fullstate", "accel": None, "latency": 0.01})
    rows = run_local(plan_payload(d, True), spec, 2, workers=1)
    names = [r.name for r in plan.system.robots]
    src = setpoint_source("fullstate", d, names, latency=0.01)
    for r in rows:
        seed, f = sample_factors(plan.system, ranges, 4, r["sample"])
        s = simulate(plan, true_system=sample_cable(plan.system, f), seed=seed, t_end=2.0,
                     setpoints=src).summary
        assert s["setpoints"] == "fullstate"
        assert s["output_rms_m"] == r["output_rms_m"] and not r["diverged"]
