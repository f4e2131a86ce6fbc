"""The problem generator: SPEC-valid, deterministic problems whose certificates are real.

A certificate is re-checked here without the generator's or the planner's code paths:

* the witness's robot trajectories (sampled from the witness plan, Hermite-interpolated) drive
  the full point-mass dynamics (``CableSystem.accelerations`` + scipy's ``solve_ivp``) from the
  start rest state; the free cable points must follow the witness, and every limit is checked
  on the *simulated* motion with formulas written in this file (spring law, thrust from the
  cable's pull, tilt, obstacle distances, floor, separation, a body-rate lower bound);
* the straight robot path of an obstacle family must collide (statics solved here along it);
* the duration is binding: the same witness run 4x faster fails the dense check;
* hover thrust ratios, Crazyflie-class numbers, YAML round trip and determinism.

Fast tests use one seed per family; more seeds and hypothesis over seeds are marked slow.
"""
from __future__ import annotations

import argparse
import functools
import math

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from cableplan.equilibrium import equilibrium_from_robots
from cableplan.generator import (FAMILIES, SUITE, REQUIRED_MARGINS, generate_problem, problem_yaml,
                                 witness_plan)
from cableplan.generator.sampling import Reject, draw_draft
from cableplan.generator.statics import continuation_statics
from cableplan.generator.witness import tightened
from cableplan.problem import load_problem, parse_problem

from conftest import hand_forces, mbar_of

#: one seed per family for the fast tests (short witness durations: cheap to integrate)
FAST = {"a": 6, "b": 1, "c": 9, "a_obstacle": 6, "b_obstacle": 4, "c_obstacle": 0}
#: one more seed per family (larger n, two robots, order 12), marked slow
SLOW = {"a": 9, "b": 8, "c": 7, "a_obstacle": 11, "b_obstacle": 7, "c_obstacle": 7}
SPEC_TOP = {"name", "gravity", "cable", "robots", "outputs", "task", "constraints",
            "objective", "solver"}


@functools.lru_cache(maxsize=None)
def generated(family: str, seed: int):
    return generate_problem(seed, family)


def fast_cases():
    return [pytest.param(f, s, id=f"{f}-{s}") for f, s in FAST.items()]


def slow_cases():
    return [pytest.param(f, s, id=f"{f}-{s}", marks=pytest.mark.slow) for f, s in SLOW.items()]


# -- independent geometry and physics --------------------------------------------------------------
def distance(ob: dict, X: np.ndarray) -> np.ndarray:
    """Signed distance (m, < 0 inside) of points X (..., 3) to an obstacle dict of SPEC."""
    if ob["type"] == "sphere":
        return np.linalg.norm(X - np.array(ob["center"]), axis=-1) - ob["radius"]
    if ob["type"] == "cylinder":
        radial = np.linalg.norm(X[..., :2] - np.array(ob["center"]), axis=-1) - ob["radius"]
        z0, z1 = ob.get("z", [-1e3, 1e3])
        vertical = np.maximum(z0 - X[..., 2], X[..., 2] - z1)
        inside = (radial < 0) & (vertical < 0)
        return np.where(inside, np.maximum(radial, vertical),
                        np.hypot(np.clip(radial, 0, None), np.clip(vertical, 0, None)))
    lo, hi = np.array(ob["min"]), np.array(ob["max"])
    e = np.maximum(lo - X, X - hi)
    return np.where((e < 0).all(-1), e.max(-1), np.linalg.norm(np.clip(e, 0, None), axis=-1))


def clearance_penetration(problem: dict, P: np.ndarray) -> float:
    """Largest penetration (m) of shapes P (N, n, 3) into any obstacle grown by its clearance
    (robots, cable points, 9 points along every segment); <= 0 when clear."""
    cons = problem["constraints"]
    cl = cons.get("clearance", {})
    robot_pts = {r["point"] for r in problem["robots"]}
    c = np.array([cl.get("robot", 0.0) if q in robot_pts else cl.get("cable", 0.0)
                  for q in range(1, P.shape[1] + 1)])
    f = np.linspace(0.1, 0.9, 9)[:, None, None, None]
    seg = (1 - f) * P[None, :, :-1] + f * P[None, :, 1:]
    worst = -np.inf
    for ob in cons.get("obstacles", []):
        worst = max(worst, float((c - distance(ob, P)).max()),
                    float((cl.get("cable", 0.0) - distance(ob, seg)).max()))
    return worst


def tensions(problem: dict, P: np.ndarray) -> np.ndarray:
    """k (|d| - l) of every segment (anchor segment first when anchored), (N, segments)."""
    cab = problem["cable"]
    n = cab["points"]
    per = lambda v: np.full(n - 1, v) if np.isscalar(v) else np.asarray(v, float)
    T = per(cab["stiffness"]) * (np.linalg.norm(np.diff(P, axis=1), axis=-1)
                                 - per(cab["rest_length"]))
    if cab.get("anchor"):
        a = cab["anchor"]
        d0 = np.linalg.norm(P[:, 0] - np.array(a["position"]), axis=-1)
        T = np.concatenate([(a["stiffness"] * (d0 - a["rest_length"]))[:, None], T], axis=1)
    return T


def simulate_witness(problem: dict, cert, n_eval: int = 400):
    """Drive the point-mass dynamics with the witness's robot trajectories; returns
    (times, simulated P, simulated V, witness samples at the times)."""
    prob = parse_problem(problem)
    plan = witness_plan(prob, cert)
    s = prob.system
    T = plan.duration
    rob = [r.point - 1 for r in s.robots]
    free = [i for i in range(s.n) if i not in rob]
    tg = np.linspace(0.0, T, int(max(2000, 300 * T)) + 1)
    Sg = plan.sample(tg)
    Rp = CubicHermiteSpline(tg, Sg["p"][:, rob], Sg["v"][:, rob])
    Rv = CubicHermiteSpline(tg, Sg["v"][:, rob], Sg["acc"][:, rob])
    m = len(free)

    def rhs(t, y):
        P = np.empty((s.n, 3))
        V = np.empty((s.n, 3))
        P[free], V[free] = y[:3 * m].reshape(m, 3), y[3 * m:].reshape(m, 3)
        P[rob], V[rob] = Rp(t), Rv(t)
        return np.concatenate([V[free].ravel(), s.accelerations(P, V)[free].ravel()])

    y0 = np.concatenate([Sg["p"][0, free].ravel(), np.zeros(3 * m)])
    te = np.linspace(0.0, T, n_eval)
    sol = solve_ivp(rhs, (0.0, T), y0, method="DOP853", rtol=1e-9, atol=1e-12, t_eval=te)
    assert sol.success, sol.message
    S = plan.sample(te)
    P, V = S["p"].copy(), S["v"].copy()
    P[:, free] = sol.y[:3 * m].T.reshape(-1, m, 3)
    V[:, free] = sol.y[3 * m:].T.reshape(-1, m, 3)
    return te, P, V, S


# -- the tests --------------------------------------------------------------------------------------
@pytest.mark.parametrize("family, seed", fast_cases() + slow_cases())
def test_problem_is_valid_and_plausible(family, seed, tmp_path):
    problem, cert = generated(family, seed)
    assert set(problem) <= SPEC_TOP and {"cable", "robots", "task"} <= set(problem)
    assert "coefficients" not in yaml.safe_dump(problem)  # the witness stays out
    prob = parse_problem(problem)
    assert prob.system.system_class == family[0] == cert.system_class
    assert prob.flatmap.order == cert.derivative_order and prob.duration == cert.duration_s
    n = prob.system.n
    assert {"a": (3, 8), "b": (3, 7), "c": (4, 10)}[family[0]][0] <= n
    assert n <= {"a": (3, 8), "b": (3, 7), "c": (4, 10)}[family[0]][1]
    assert len(prob.system.robots) in {"a": (1, 2), "b": (1, 2), "c": (2, 3)}[family[0]]
    for r in prob.system.robots:  # Crazyflie-class
        assert 0.027 <= r.mass <= 0.034 and 0.55 <= r.thrust_max <= 0.65
    assert prob.tension_min == 1e-3 and prob.floor == 0.0
    obstacles = problem["constraints"].get("obstacles", [])
    assert (1 <= len(obstacles) <= 2) if family.endswith("_obstacle") else not obstacles
    # hover with the cable at start and goal: thrust/weight >= 1.4 (statics + forces here)
    for key in ("start", "goal"):
        P = equilibrium_from_robots(prob.system, getattr(prob, key)["robots"])
        F = hand_forces(prob.system, P, np.zeros_like(P))
        for r in prob.system.robots:
            assert r.thrust_max >= 1.4 * np.linalg.norm(F[r.point - 1])
    # YAML round trip through the product's loader
    f = tmp_path / "p.yaml"
    f.write_text(problem_yaml(problem, cert))
    again = load_problem(f)
    assert again.raw == problem and again.duration == prob.duration
    assert again.obstacles == prob.obstacles


@pytest.mark.parametrize("family", ["a", "c_obstacle"])
def test_deterministic_for_a_seed(family):
    seed = FAST[family]
    p1, c1 = generated(family, seed)
    p2, c2 = generate_problem(seed, family)
    assert p1 == p2
    d1, d2 = c1.to_dict(), c2.to_dict()
    d1.pop("generation_time_s"), d2.pop("generation_time_s")
    assert d1 == d2
    assert generated(family, SLOW[family]).problem != p1  # another seed, another problem


@pytest.mark.parametrize("family, seed", fast_cases() + slow_cases())
def test_certificate_holds_in_the_full_dynamics(family, seed):
    problem, cert = generated(family, seed)
    prob = parse_problem(problem)
    s = prob.system
    te, P, V, W = simulate_witness(problem, cert)
    # the cable follows the witness (the witness is an exact solution of the dynamics)
    assert np.abs(P - W["p"]).max() < 1e-4  # m
    # rest at both ends, at the problem's own rest start and goal
    for t_idx, key in ((0, "start"), (-1, "goal")):
        rest = equilibrium_from_robots(s, getattr(prob, key)["robots"])
        assert np.abs(W["p"][t_idx] - rest).max() < 1e-6
    # limits on the simulated motion, with the formulas of this file
    T = tensions(problem, P)
    assert T.min() >= 1.5 * prob.tension_min  # the witness keeps a margin (2x on its grid)
    acc = W["acc"]
    for r in s.robots:
        i = r.point - 1
        f = mbar_of(s)[i] * acc[:, i] - hand_forces_many(s, P, V)[:, i]
        thrust = np.linalg.norm(f, axis=1)
        tilt = np.arccos(np.clip(f[:, 2] / thrust, -1, 1))
        assert thrust.max() <= r.thrust_max and thrust.min() >= r.thrust_min
        assert tilt.max() <= r.tilt_max
        assert np.abs(thrust - W["robots"][r.name]["thrust"]).max() < 1e-3
        if r.body_rate_max is not None:  # |d z_b / dt| bounds the body rate from below
            zb = f / thrust[:, None]
            rate = np.linalg.norm(np.gradient(zb, te, axis=0), axis=1)
            assert rate.max() <= r.body_rate_max
    assert P[..., 2].min() > prob.floor
    if prob.robot_separation_min is not None:
        for a in s.robots:
            for b in s.robots:
                if a.point < b.point:
                    d = np.linalg.norm(P[:, a.point - 1] - P[:, b.point - 1], axis=1)
                    assert d.min() >= prob.robot_separation_min
    if problem["constraints"].get("obstacles"):
        assert clearance_penetration(problem, P) < 0


def hand_forces_many(system, P, V):
    return np.stack([hand_forces(system, p, v) for p, v in zip(P, V)])


@pytest.mark.parametrize("family, seed", [pytest.param(f, s, id=f"{f}-{s}")
                                          for f, s in FAST.items() if f.endswith("_obstacle")])
def test_obstacles_block_the_straight_path(family, seed):
    problem, cert = generated(family, seed)
    prob = parse_problem(problem)
    start, goal = prob.start["robots"], prob.goal["robots"]
    shapes = np.array([equilibrium_from_robots(prob.system, {k: (1 - u) * start[k] + u * goal[k]
                                                             for k in start})
                       for u in np.linspace(0.0, 1.0, 41)])
    assert clearance_penetration(problem, shapes) > 0  # the straight path collides
    assert clearance_penetration(problem, shapes[[0, -1]]) < 0  # start and goal are clear
    assert cert.straight_penetration_m > 0 and cert.detour is not None


@pytest.mark.parametrize("family, seed", fast_cases())
def test_certificate_checks_are_clean_and_the_duration_binds(family, seed):
    problem, cert = generated(family, seed)
    keys = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
    plan = witness_plan(problem, cert)
    chk = plan.check()
    assert all(chk[k] == 0 for k in keys) and chk["finite"]
    tight = witness_plan(tightened(problem), cert).check()
    assert all(tight[k] == 0 for k in keys)
    # at the planner's own collocation instants, against the tightened limits (recomputed)
    N = parse_problem(problem).solver["samples"]
    S = witness_plan(tightened(problem), cert).sample((np.arange(N) + 0.5) / N
                                                      * cert.duration_s)
    assert S["tension"].min() >= 2e-3
    assert all(cert.check_collocation[k] == 0 for k in keys)
    m = cert.margins
    assert m["tension_N"] >= (REQUIRED_MARGINS["tension_factor"] - 1) * 1e-3
    assert m["tilt_rad"] >= math.radians(REQUIRED_MARGINS["tilt_deg"])
    if m["collision_m"] is not None:
        assert m["collision_m"] >= REQUIRED_MARGINS["clearance_m"]
    assert cert.statics_agreement_m < 1e-8  # the product's statics and the continuation agree
    # the same witness 4x faster than its shortest passing duration fails: T is not decoration
    fast = dict(cert.to_dict(), duration_s=cert.shortest_passing_duration_s / 4)
    chk = witness_plan(problem, fast).check()
    assert any(chk[k] > 0 for k in keys) or not chk["finite"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 32 - 1), cls=st.sampled_from(("a", "b", "c")))
def test_drafts_are_valid_or_rejected(seed, cls):
    rng = np.random.default_rng(seed)
    try:
        draft = draw_draft(rng, cls, far=bool(seed % 2))
    except Reject:
        return
    prob = parse_problem(draft.data)  # every draw that is not rejected is SPEC-valid
    assert prob.system.system_class == cls
    assert set(draft.start) == {r.name for r in prob.system.robots}


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_continuation_statics_match_the_product(seed):
    rng = np.random.default_rng(seed)
    problem, _ = generated("a", FAST["a"]) if seed % 2 else generated("c", FAST["c"])
    prob = parse_problem(problem)
    start = prob.start["robots"]
    off = rng.uniform(-0.1, 0.1, 3)
    path = {k: v[None] + np.linspace(0, 1, 8)[:, None] * off[None] for k, v in start.items()}
    P0 = equilibrium_from_robots(prob.system, start)
    P = continuation_statics(prob.system, path, P0)
    ref = np.array([equilibrium_from_robots(prob.system, {k: v[i] for k, v in path.items()},
                                            tension_min=None) for i in range(8)])
    assert np.abs(P - ref).max() < 1e-8


@pytest.mark.slow
@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10 ** 6), family=st.sampled_from(FAMILIES))
def test_any_seed_gives_a_certified_problem(seed, family):
    problem, cert = generate_problem(seed, family)
    keys = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
    assert all(witness_plan(problem, cert).check()[k] == 0 for k in keys)
    assert all(witness_plan(tightened(problem), cert).check()[k] == 0 for k in keys)
    assert parse_problem(problem).duration == cert.duration_s


def test_bad_arguments():
    with pytest.raises(ValueError, match="family"):
        generate_problem(0, "d")
    with pytest.raises(ValueError, match="seed"):
        generate_problem(-1, "a")
    with pytest.raises(ValueError, match="segments"):
        generate_problem(0, "a", segments="many")


# -- the command line -------------------------------------------------------------------------------
def _main(monkeypatch, argv):
    """cableplan's own main with the generate subcommand registered (as the lead wires it)."""
    import cableplan.cli as cli
    from cableplan.generator.cli import register
    orig = cli.build_parser

    def build():
        p = orig()
        sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
        if "generate" not in sub.choices:
            register(sub)
        return p

    monkeypatch.setattr(cli, "build_parser", build)
    return cli.main(argv)


def test_cli_writes_a_problem_and_certificate(monkeypatch, tmp_path, capsys):
    import json
    out, cert = tmp_path / "sub" / "p.yaml", tmp_path / "c.json"
    rc = _main(monkeypatch, ["generate", "--family", "c", "--seed", str(FAST["c"]), "--out",
                             str(out), "--certificate", str(cert)])
    assert rc == 0
    problem, c = generated("c", FAST["c"])
    assert load_problem(out).raw == problem
    assert json.loads(cert.read_text())["duration_s"] == c.duration_s
    assert "wrote" in capsys.readouterr().out
    assert _main(monkeypatch, ["check", str(out), "--json"]) == 0


@pytest.mark.parametrize("argv, flag", [
    (["--family", "d", "--seed", "1"], "--family"),
    (["--family", "a", "--seed", "-1"], "--seed"),
    (["--family", "a", "--seed", "x"], "--seed"),
    (["--family", "a", "--seed", "1", "--max-attempts", "0"], "--max-attempts"),
])
def test_cli_bad_input_is_one_line_exit_2(monkeypatch, tmp_path, capsys, argv, flag):
    with pytest.raises(SystemExit) as exc:
        rc = _main(monkeypatch, ["generate", *argv, "--out", str(tmp_path / "p.yaml")])
        raise SystemExit(rc)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err and "Traceback" not in err


def test_cli_out_must_be_a_file(monkeypatch, tmp_path, capsys):
    assert _main(monkeypatch, ["generate", "--family", "a", "--seed", "1", "--out",
                               str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err


@pytest.mark.parametrize("seed", [1, 7, 15])
def test_suite_family_is_certified_and_in_range(seed):
    """The suite's draws (any class, 0-3 obstacles, class c up to n 12 and 4 robots): valid,
    the witness clean on the problem and on the tightened copy, obstacles on the straight
    path, and the certificate's class the problem's own."""
    problem, cert = generate_problem(seed, SUITE)
    prob = parse_problem(problem)
    assert prob.system.system_class == cert.system_class
    assert len(prob.obstacles) == len(cert.obstacles) <= 3
    assert 3 <= prob.system.n <= 12 and 1 <= len(prob.system.robots) <= 4
    if prob.obstacles:
        assert cert.straight_penetration_m > 0
    keys = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
    assert all(witness_plan(problem, cert).check()[k] == 0 for k in keys)
    assert all(witness_plan(tightened(problem), cert).check()[k] == 0 for k in keys)
    assert generate_problem(seed, SUITE).problem == problem  # deterministic
