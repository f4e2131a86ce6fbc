"""Cable-output feedback (issue 11): the well-posed integral never makes things worse; the
paper's literal variant; the guard, rate limit and bound; a true cable that cannot push.

Reference: the paper's c1 system (Table I cable, Crazyflies on points 1 and 6), flat outputs
p3, p4 moving 1.5 m rest to rest (C^8 smoothstep).  The issue's case: 20 s, true cable with
rest lengths x1.05, stiffness x0.7, masses x1.3 (open loop ~69 mm, almost all common sag).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableplan.errors import ProblemError
from cableplan.jets import Jet
from cableplan.sim import AnalyticReference, Feedback, simulate
from cableplan.sim.feedback import corrected_map_function, realizable_function, taylor_matrix
from cableplan.sim.guard import guard_limits, margins_sampled

from conftest import get_case


@pytest.fixture(scope="module")
def c1():
    c = get_case("c1")
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [1.5, 0.0, 0.0], 20.0)
    return c, ref


@pytest.fixture(scope="module")
def issue(c1):
    c, ref = c1
    s = c.system
    true = s.with_cable(stiffness=s.stiffness * 0.7, masses=s.masses * 1.3,
                        rest_lengths=s.rest_lengths * 1.05)
    return true, simulate(ref, true_system=true).summary


def test_issue_case_well_posed_feedback(c1, issue):
    """Open loop ~69 mm; the well-posed integral (K_I 0.2, hover start) <= 0.3x open loop
    and no divergence; switched on at t = 0 it still never diverges and cuts the error."""
    _, ref = c1
    true, so = issue
    assert not so["diverged"] and 0.06 < so["output_rms_m"] < 0.08
    sc = simulate(ref, true_system=true, feedback="integral").summary
    assert not sc["diverged"]
    assert sc["output_rms_m"] <= 0.3 * so["output_rms_m"], (sc["output_rms_m"],
                                                            so["output_rms_m"])
    assert sc["settings"]["feedback_settle_s"] == pytest.approx(25.0)
    assert sc["min_robot_separation_m"] > 0.35 and sc["slack_total_s"] == 0.0
    sz = simulate(ref, true_system=true, feedback=Feedback(start="zero")).summary
    assert not sz["diverged"] and sz["output_rms_m"] < 0.5 * so["output_rms_m"]
    assert sz["output_error_final_m"] < 0.1 * so["output_error_final_m"]


def test_issue_case_per_output_integral_crashes(c1, issue):
    """What the issue reported: correcting each output on its own (the spacing too) crashes
    the robots into each other within seconds, the cable going slack on the way."""
    _, ref = c1
    true, _ = issue
    s = simulate(ref, true_system=true, feedback="integral-outputs").summary
    assert s["diverged"] and s["t_diverged_s"] < 3.0
    assert s["min_robot_separation_m"] < 0.05
    assert s["slack_total_s"] > 0 and s["min_tension_N"] == 0.0


def test_literal_variant_runs_and_is_recorded(c1, issue):
    _, ref = c1
    true, so = issue
    s = simulate(ref, true_system=true, feedback="integral-literal").summary
    assert s["settings"]["feedback"] == "integral-literal"
    assert s["settings"]["feedback_settle_s"] == 0.0 and s["feedback_guard"] is None
    assert not s["diverged"] and s["output_rms_m"] < so["output_rms_m"]


@settings(max_examples=5, deadline=None, derandomize=True)
@given(st.lists(st.floats(0.0, 1.0), min_size=22, max_size=22))
def test_never_worse_than_open_loop(u):
    """Sweep of the issue (per segment / point: stiffness x0.5-1.5, mass x0.7-1.5, rest
    length x0.95-1.05, damping x0.5-1.5), 6 s move + 2 s hold: where the open loop does not
    diverge the well-posed feedback does not either, and its output RMS is not larger."""
    c = get_case("c1")
    s = c.system
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [1.5, 0.0, 0.0], 6.0)
    u = np.asarray(u)
    true = s.with_cable(stiffness=s.stiffness * (0.5 + u[0:5]),
                        masses=s.masses * (0.7 + 0.8 * u[5:11]),
                        rest_lengths=s.rest_lengths * (0.95 + 0.1 * u[11:16]),
                        damping=s.damping * (0.5 + u[16:22]))
    so = simulate(ref, true_system=true, t_end=8.0).summary
    sc = simulate(ref, true_system=true, t_end=8.0, feedback="integral").summary
    if not so["diverged"]:
        assert not sc["diverged"], sc["reason"]
        assert sc["output_rms_m"] <= so["output_rms_m"] + 1e-4


def test_guard_holds_an_ill_posed_integral(c1, issue):
    """With the realizable weighting switched off (amplification 1e6: the spacing integrated
    like the rest) the guard alone keeps the run as good as open loop: the candidates that
    would throw the robots (references moving faster than robot_rate_limit, planning-model
    tensions below tension_min) are rejected and the correction held."""
    _, ref = c1
    true, so = issue
    s = simulate(ref, true_system=true, t_end=6.0,
                 feedback=Feedback(amplification=1e6, start="zero")).summary
    assert not s["diverged"]
    g = s["feedback_guard"]
    assert g["intervened_fraction"] > 0.5 and g["periods"]["held"] > 0
    assert s["output_rms_m"] <= 1.02 * so["output_rms_m"]
    assert s["min_robot_separation_m"] > 0.35


def test_rate_limit_and_bound(c1, issue):
    """|dc/dt| <= rate_limit per output and |c| <= max_correction, period by period."""
    _, ref = c1
    true, _ = issue
    fb = Feedback(start="zero", rate_limit=0.004, max_correction=0.03, ki=2.0)
    r = simulate(ref, true_system=true, t_end=12.0, feedback=fb)
    c = r.correction[::10]                        # one row per 10 ms period
    step = np.linalg.norm(np.diff(c, axis=0), axis=-1)
    assert step.max() <= 0.004 * 0.01 * (1 + 1e-9)
    assert np.linalg.norm(c, axis=-1).max() <= 0.03 * (1 + 1e-9)
    assert np.linalg.norm(c[-1], axis=-1).max() == pytest.approx(0.03, rel=1e-6)  # bound hit
    # rate limit binding early on: the faster output moves exactly at the limit
    assert step[:200].max(axis=1).min() == pytest.approx(0.004 * 0.01, rel=1e-6)


def test_corrected_map_is_the_exact_map_of_the_corrected_outputs(c1):
    """The compiled corrected map (numeric call) equals FlatMap.evaluate of the outputs
    shifted by the correction's jet (c, r, 0, ...), and its margins equal margins_sampled."""
    c, ref = c1
    fm = ref.flatmap
    t = np.array([0.0, 3.0, 7.5, 11.0])
    pd, yd = ref.output_derivs(t)
    Y = taylor_matrix(fm, pd, yd)
    lim = guard_limits(ref)
    f = corrected_map_function(fm, lim, literal=False)
    rng = np.random.default_rng(3)
    for k in range(t.size):
        cc, rr = rng.normal(scale=1e-3, size=6), rng.normal(scale=1e-3, size=6)
        vals, marg = (np.asarray(v).ravel() for v in f(Y[:, k], cc, rr))
        shifted = {q: pd[q][:, k:k + 1].copy() for q in fm.outputs}
        for a, q in enumerate(fm.outputs):
            shifted[q][0, 0] += cc[3 * a:3 * a + 3]
            shifted[q][1, 0] += rr[3 * a:3 * a + 3]
        S = fm.evaluate(shifted, {nm: d[:, k:k + 1] for nm, d in yd.items()})
        for j, rb in enumerate(fm.system.robots):
            R = S["robots"][rb.name]
            np.testing.assert_allclose(vals[15 * j:15 * j + 3], S["p"][0, rb.point - 1],
                                       atol=1e-12)
            np.testing.assert_allclose(vals[15 * j + 6:15 * j + 9], R["thrust_vector"][0],
                                       atol=1e-12)
            np.testing.assert_allclose(vals[15 * j + 9:15 * j + 12], R["omega"][0], atol=1e-9)
        np.testing.assert_allclose(marg, margins_sampled(S, fm.system, lim)[0], atol=1e-12)


def test_guard_margins_against_hand_values(c1):
    """margins_sampled from first principles: k(|d| - l) - tension_min, thrust limits, cos
    tilt, robot distance - separation_min."""
    c, ref = c1
    S = ref.sample(np.array([0.0, 10.0]))
    lim = guard_limits(ref, tension_min=0.002, separation_min=0.3)
    m = margins_sampled(S, c.system, lim)
    s = c.system
    d = np.linalg.norm(np.diff(S["p"], axis=1), axis=-1)
    np.testing.assert_allclose(m[:, :5], s.stiffness * (d - s.rest_lengths) - 0.002,
                               atol=1e-12)
    f1 = S["robots"]["cf1"]["thrust"]
    np.testing.assert_allclose(m[:, 5], 0.6 - f1)
    np.testing.assert_allclose(m[:, 6], f1 - 0.0)
    np.testing.assert_allclose(m[:, 7], S["robots"]["cf1"]["R"][:, 2, 2] - math.cos(
        s.robots[0].tilt_max), atol=1e-12)
    sep = np.linalg.norm(S["p"][:, 0] - S["p"][:, 5], axis=-1)
    np.testing.assert_allclose(m[:, -1], sep - 0.3)


def test_realizable_weights_against_finite_differences_of_the_statics(c1):
    """W from the map's AD Jacobian equals W built (in the test) from central differences of
    the rest shape's robot positions; the common translation passes (>= 0.99), the spacing's
    length does not (< 1e-4)."""
    c, ref = c1
    fm = ref.flatmap
    pd, yd = ref.output_derivs(np.array([0.0]))
    y0 = {q: pd[q][0, 0] for q in fm.outputs}
    h = 1e-7
    J = np.zeros((6, 6))
    for col in range(6):
        a, i = divmod(col, 3)
        plus = {q: v.copy() for q, v in y0.items()}
        minus = {q: v.copy() for q, v in y0.items()}
        plus[fm.outputs[a]][i] += h
        minus[fm.outputs[a]][i] -= h
        rp = fm.static_state(plus)["p"][0, [0, 5]].ravel()
        rm = fm.static_state(minus)["p"][0, [0, 5]].ravel()
        J[:, col] = (rp - rm) / (2 * h)
    A = (J.T @ J) / 16.0
    W = np.linalg.inv(np.eye(6) + A @ A)
    f = realizable_function(fm, 4.0)
    coef = taylor_matrix(fm, pd, yd)[:, 0]
    rng = np.random.default_rng(0)
    for e in [np.tile([0.0, 0.0, 1.0], 2), np.tile([1.0, 0.0, 0.0], 2)] + \
            [rng.normal(size=6) for _ in range(3)]:
        We = np.asarray(f(coef, e)).ravel()
        np.testing.assert_allclose(We, W @ e, rtol=1e-4, atol=1e-6 * np.linalg.norm(e))
    common = np.asarray(f(coef, np.tile([0.0, 0.0, 1.0], 2))).ravel()
    assert common @ np.tile([0.0, 0.0, 1.0], 2) / 2 >= 0.99
    d = y0[4] - y0[3]
    spacing = np.concatenate([-d, d]) / np.linalg.norm(d) / math.sqrt(2)
    assert abs(np.asarray(f(coef, spacing)).ravel() @ spacing) < 1e-4


def test_literal_offsets_are_added_at_the_next_point_of_the_walk(c1):
    """FlatMap.jets(offsets={q: jet}): the point computed from q's equation (c1: p2 from p3,
    p5 from p4) moves by exactly the offset's jet; the outputs do not; without offsets the
    map is unchanged."""
    c, ref = c1
    fm = ref.flatmap
    pd, yd = ref.output_derivs(np.array([4.0, 9.0]))
    K = fm.order
    pts = {q: Jet.from_derivatives([pd[q][k].T for k in range(K + 1)]) for q in fm.outputs}
    yaws = {nm: Jet.from_derivatives([d[k] for k in range(K + 1)]) for nm, d in yd.items()}
    off3 = Jet([np.array([[1e-3], [2e-3], [-1e-3]]), np.array([[1e-4], [0.0], [0.0]])]
               + [np.zeros((3, 1))] * (K - 1))
    off4 = Jet([np.array([[0.0], [0.0], [3e-3]]), np.zeros((3, 1))] + [np.zeros((3, 1))] * (K - 1))
    J0 = fm.jets(pts, yaws)
    J1 = fm.jets(pts, yaws, offsets={3: off3, 4: off4})
    Jn = fm.jets(pts, yaws, offsets=None)
    for k in range(3):
        np.testing.assert_allclose(J1["P"][2].c[k] - J0["P"][2].c[k],
                                   np.broadcast_to(off3.c[k], (3, 2)), atol=1e-15)
        np.testing.assert_allclose(J1["P"][5].c[k] - J0["P"][5].c[k],
                                   np.broadcast_to(off4.c[k], (3, 2)), atol=1e-15)
    for q in (3, 4):
        np.testing.assert_array_equal(J1["P"][q].c[0], J0["P"][q].c[0])
    assert np.abs(J1["P"][1].c[0] - J0["P"][1].c[0]).max() > 1e-4  # the robots moved
    np.testing.assert_array_equal(Jn["P"][1].c[0], J0["P"][1].c[0])


def test_true_cable_goes_slack_and_summary_reports_it(c1):
    """cf1 starts 12 cm towards cf2: segment 1 is shorter than its rest length for a while.
    The slack cable carries no force there (min tension exactly 0, slack time per segment);
    with slack=False the spring pushes (negative tension)."""
    c, _ = c1
    ref = AnalyticReference.from_robots(c.flatmap, c.robot_positions, [0.2, 0.0, 0.0], 2.0)
    init = {"robot_offset": {"cf1": (0.0, 0.12, 0.05)}}
    s = simulate(ref, t_end=2.0, initial_error=init).summary
    assert s["slack_time_s"]["1"] > 0.01 and s["slack_total_s"] >= s["slack_time_s"]["1"]
    assert s["min_tension_N"] == 0.0
    assert set(s["slack_time_s"]) == {"1", "2", "3", "4", "5"}
    p = simulate(ref, t_end=2.0, initial_error=init, slack=False).summary
    assert p["min_tension_N"] < -1e-3 and p["settings"]["true_cable_slack"] is False


def test_feedback_option_errors(c1):
    _, ref = c1
    with pytest.raises(ValueError, match="mode"):
        Feedback(mode="pid")
    with pytest.raises(ValueError, match="rate_limit"):
        Feedback(rate_limit=0)
    with pytest.raises(TypeError, match="unknown keys"):
        simulate(ref, t_end=0.1, feedback={"gain": 1})
    with pytest.raises(ValueError, match="start"):
        Feedback(start="later")


def test_cli_feedback_flags(tmp_path):
    from test_sim_output import _make_plan_dir, _run_cli
    import json
    d, _ = _make_plan_dir(tmp_path)
    assert _run_cli(["simulate", str(d), "--feedback", "integral-literal", "--quiet",
                     "--no-plots", "--no-slack"]) == 0
    s = json.loads((d / "sim" / "summary.json").read_text())
    assert s["settings"]["feedback"] == "integral-literal"
    assert s["settings"]["true_cable_slack"] is False
    assert _run_cli(["simulate", str(d), "--feedback", "integral", "--feedback-settle", "1",
                     "--quiet", "--no-plots"]) == 0
    s = json.loads((d / "sim" / "summary.json").read_text())
    assert s["settings"]["feedback_settle_s"] == pytest.approx(1.0)
    assert s["feedback_guard"]["periods"]["accepted"] == 200
    with pytest.raises(ProblemError) as ei:
        _run_cli(["simulate", str(d), "--feedback-start", "zero", "--quiet"])
    assert ei.value.key.startswith("--feedback-start")


def test_feedback_on_the_fullstate_stream(tmp_path):
    """The paper's set-up: the corrected references streamed with cmdFullState (100 Hz,
    int16 packets, 20 ms latency) to the firmware's controller.  On the issue's cable the
    well-posed feedback cuts the error as in plan mode; poly cannot be corrected (error)."""
    from cableplan.export.writer import render_exports, write_files
    from cableplan.plan import load_plan
    from cableplan.sim.setpoints import setpoint_source
    from test_sim_output import _make_plan_dir
    d, _ = _make_plan_dir(tmp_path, duration=6.0, dx=1.0)
    plan = load_plan(d)
    files, _ = render_exports(plan, rate=100.0, formats=("csv", "crazyswarm"))
    write_files(d, files)
    s = plan.system
    true = s.with_cable(stiffness=s.stiffness * 0.7, masses=s.masses * 1.3,
                        rest_lengths=s.rest_lengths * 1.05)
    src = setpoint_source("fullstate", d, [r.name for r in s.robots], latency=0.02)
    so = simulate(plan, true_system=true, setpoints=src, t_end=8.0).summary
    sc = simulate(plan, true_system=true, setpoints=src, t_end=8.0,
                  feedback="integral").summary
    assert sc["setpoints"] == "fullstate" and sc["settings"]["feedback"] == "integral"
    assert not so["diverged"] and not sc["diverged"]
    assert sc["output_rms_m"] <= 0.3 * so["output_rms_m"], (sc["output_rms_m"],
                                                            so["output_rms_m"])
    poly = setpoint_source("poly", d, [r.name for r in s.robots])
    with pytest.raises(ValueError, match="fullstate"):
        simulate(plan, setpoints=poly, t_end=1.0, feedback="integral")
