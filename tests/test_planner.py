"""The planner (cableplan/planner) on the shipped problems, checked against physics.

Every plan is re-checked here on a grid of our own (3000 instants of ``Plan.sample``):

* the robots' thrust vectors are recomputed from the cable alone, ``f = m̄ p̈ - (springs +
  damping + gravity)`` with a spring law written in this file, and compared with the limits
  (thrust range, tilt from the vertical), and with the plan's own thrust and attitude;
* tensions from the point positions, k (|d| - l) >= tension_min;
* obstacle distances (sphere, vertical cylinder, box) computed here for robots, cable points,
  segment midpoints and finer points along each segment, plus clearances;
* robot separation and floor;
* rest at both ends, robots at the problem's positions, static force balance.

Each shipped problem is solved once per session (:func:`solved`, shared with test_export).
"""
from __future__ import annotations

import dataclasses

import functools
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from cableplan.errors import InfeasibleError, ProblemError
from cableplan.planner import Planner
from cableplan.problem import load_problem, parse_problem

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
FAST = ("c1_rest_to_rest", "a1_circle", "b_paper")
FAMILIES = ("thrust", "tilt", "tension", "collision", "separation", "floor")
NDENSE = 3000


# -- solving once per session -------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def solved(name: str):
    """(problem, planner, plan) of a shipped problem, solved once per test session."""
    prob = load_problem(PROBLEMS / f"{name}.yaml")
    planner = Planner(prob)
    plan = planner.solve()
    return prob, planner, plan


def raw(name: str) -> dict:
    return yaml.safe_load((PROBLEMS / f"{name}.yaml").read_text())


# -- independent physics ------------------------------------------------------------------------
def mbar(system) -> np.ndarray:
    m = np.array(system.masses, float).copy()
    for r in system.robots:
        m[r.point - 1] += r.mass
    return m


def cable_forces(system, P, V) -> np.ndarray:
    """Springs (paper eq. 1), viscous damping on every point and gravity; (N, n, 3)."""
    N, n = P.shape[:2]
    f = np.zeros((N, n, 3))
    for s in range(1, n):  # segment s joins points s and s+1 (0-based s-1, s)
        d = P[:, s] - P[:, s - 1]
        L = np.linalg.norm(d, axis=1, keepdims=True)
        pull = system.stiffness[s - 1] * (L - system.rest_lengths[s - 1]) * d / L
        f[:, s - 1] += pull
        f[:, s] -= pull
    if system.anchor is not None:
        d0 = P[:, 0] - np.asarray(system.anchor.position, float)
        L0 = np.linalg.norm(d0, axis=1, keepdims=True)
        f[:, 0] -= system.anchor.stiffness * (L0 - system.anchor.rest_length) * d0 / L0
    f -= np.asarray(system.damping)[None, :, None] * V
    f[:, :, 2] -= mbar(system)[None] * system.gravity
    return f


def tensions(system, P) -> np.ndarray:
    d = np.linalg.norm(np.diff(P, axis=1), axis=-1)
    T = system.stiffness[None] * (d - system.rest_lengths[None])
    if system.anchor is not None:
        d0 = np.linalg.norm(P[:, 0] - np.asarray(system.anchor.position), axis=-1)
        T = np.hstack([(system.anchor.stiffness * (d0 - system.anchor.rest_length))[:, None], T])
    return T


def distance(ob, X) -> np.ndarray:
    """Distance (m) of points X (..., 3) to a solid obstacle; <= 0 inside."""
    X = np.asarray(X, float)
    if ob.type == "sphere":
        return np.linalg.norm(X - np.asarray(ob.center), axis=-1) - ob.radius
    if ob.type == "cylinder":
        dxy = np.linalg.norm(X[..., :2] - np.asarray(ob.center), axis=-1) - ob.radius
        dz = np.maximum(ob.z[0] - X[..., 2], X[..., 2] - ob.z[1])
        out = np.hypot(np.maximum(dxy, 0.0), np.maximum(dz, 0.0))
        return np.where((dxy <= 0) & (dz <= 0), np.maximum(dxy, dz), out)
    lo, hi = np.asarray(ob.lo), np.asarray(ob.hi)
    nearest = np.clip(X, lo, hi)
    out = np.linalg.norm(X - nearest, axis=-1)
    inside = np.all((X >= lo) & (X <= hi), axis=-1)
    depth = np.min(np.minimum(X - lo, hi - X), axis=-1)
    return np.where(inside, -depth, out)


def physics_report(prob, plan, n=NDENSE, t=None) -> dict:
    """Margins (>= 0 when met) of every constraint family on our own grid; see module doc."""
    s = prob.system
    t = np.linspace(0.0, plan.duration, n) if t is None else t
    S = plan.sample(t)
    P, V, A = S["p"], S["v"], S["acc"]
    need = mbar(s)[None, :, None] * A - cable_forces(s, P, V)  # what the robots must supply
    rep = {"S": S, "t": t, "margin": {}}
    free = [q for q in range(1, s.n + 1) if s.robot_at(q) is None]
    rep["free_point_residual"] = float(np.abs(need[:, [q - 1 for q in free]]).max()) if free \
        else 0.0
    thr, tilt = {}, {}
    for r in s.robots:
        f = need[:, r.point - 1]
        thr[r.name] = np.linalg.norm(f, axis=1)
        tilt[r.name] = np.arccos(np.clip(f[:, 2] / thr[r.name], -1, 1))
    rep["thrust"], rep["tilt"] = thr, tilt
    m = rep["margin"]
    m["thrust"] = min(min(thr[r.name].min() - r.thrust_min, r.thrust_max - thr[r.name].max())
                      for r in s.robots)
    m["tilt"] = min(r.tilt_max - tilt[r.name].max() for r in s.robots)
    m["tension"] = float(tensions(s, P).min() - prob.tension_min)
    if prob.obstacles:
        rob = [r.point - 1 for r in s.robots]
        cab = [i for i in range(s.n) if i not in rob]
        mids = 0.5 * (P[:, 1:] + P[:, :-1])
        fine = np.concatenate([(1 - f) * P[:, :-1] + f * P[:, 1:]
                               for f in np.linspace(0.05, 0.95, 19)], axis=1)
        mr, mc, mm, mf = [], [], [], []
        for ob in prob.obstacles:
            d = distance(ob, P)
            mr.append(d[:, rob].min() - prob.clearance_robot)
            if cab:
                mc.append(d[:, cab].min() - prob.clearance_cable)
            mm.append(distance(ob, mids).min() - prob.clearance_cable)
            mf.append(distance(ob, fine).min() - prob.clearance_cable)
        m["collision_robots"], m["collision_midpoints"] = min(mr), min(mm)
        m["collision_cable_points"] = min(mc) if mc else np.inf
        m["collision_along_segments"] = min(mf)
    if prob.robot_separation_min is not None and len(s.robots) > 1:
        m["separation"] = min(
            np.linalg.norm(P[:, a.point - 1] - P[:, b.point - 1], axis=1).min()
            - prob.robot_separation_min for a, b in itertools.combinations(s.robots, 2))
    if prob.floor is not None:
        m["floor"] = float(P[..., 2].min() - prob.floor)
    return rep


def assert_limits(prob, plan, rep=None, seg_tol=3e-3):
    """Every margin of :func:`physics_report` is met (the whole segment within ``seg_tol``:
    the NLP samples three points per segment)."""
    rep = rep or physics_report(prob, plan)
    m = rep["margin"]
    for k, v in m.items():
        tol = seg_tol if k == "collision_along_segments" else 0.0
        assert v >= -tol, f"{prob.name}: {k} violated by {-v:.3g} (margins {m})"
    assert rep["free_point_residual"] < 1e-8, rep["free_point_residual"]
    return rep


def robots_at(S, system, i):
    return {r.name: S["p"][i, r.point - 1] for r in system.robots}


# -- c1_rest_to_rest ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def c1():
    return solved("c1_rest_to_rest")


@pytest.fixture(scope="module")
def c1_report(c1):
    prob, _, plan = c1
    return physics_report(prob, plan)


def test_c1_solves_and_its_own_check_is_clean(c1):
    prob, planner, plan = c1
    assert plan.success and plan.status == "solved", plan.status
    assert plan.duration == pytest.approx(6.0)
    chk = plan.info["check"]
    for fam in FAMILIES + ("body_rate",):
        assert chk[fam] == 0.0, (fam, chk)
    assert chk["finite"]
    # the check grid is at least 10x denser than collocation (docs/cli.md, summary.json)
    assert chk["grid_points"] >= 10 * planner.N


def test_c1_limits_on_our_own_grid(c1, c1_report):
    prob, _, plan = c1
    assert_limits(prob, plan, c1_report)
    S = c1_report["S"]
    # the plan's own thrust and attitude agree with the thrust vectors recomputed here
    for r in prob.system.robots:
        R = S["robots"][r.name]
        np.testing.assert_allclose(R["thrust"], c1_report["thrust"][r.name], rtol=1e-9,
                                   atol=1e-12)
        np.testing.assert_allclose(R["tilt"], c1_report["tilt"][r.name], atol=1e-7)
        assert np.all(R["thrust"] <= r.thrust_max) and np.all(R["thrust"] >= r.thrust_min)
        # body rates within body_rate_max (the plan's omega is checked against R in test_export)
        assert np.linalg.norm(R["omega"], axis=1).max() <= r.body_rate_max


def test_c1_obstacle_is_actually_in_the_way(c1, c1_report):
    """The straight line would hit the sphere: the plan had to avoid it (non-trivial test)."""
    prob, _, _ = c1
    ob = prob.obstacles[0]
    S = c1_report["S"]
    straight = np.linspace(S["p"][0], S["p"][-1], 200)  # every point moved in a straight line
    mids = 0.5 * (straight[:, 1:] + straight[:, :-1])
    assert (distance(ob, np.concatenate([straight, mids], axis=1)).min()
            < prob.clearance_cable)
    assert c1_report["margin"]["collision_midpoints"] >= 0.0


def test_c1_rest_at_both_ends(c1):
    prob, _, plan = c1
    s = prob.system
    S = plan.sample(np.array([0.0, plan.duration]))
    for i, key in ((0, "start"), (1, "goal")):
        want = getattr(prob, key)["robots"]
        got = robots_at(S, s, i)
        for nm, p in want.items():
            np.testing.assert_allclose(got[nm], p, atol=1e-6, err_msg=f"{key} {nm}")
        for k in ("v", "acc", "jerk", "snap"):
            assert np.abs(S[k][i]).max() < 1e-8, (key, k, np.abs(S[k][i]).max())
        # static balance: every robot-free point is balanced by its springs and its weight,
        # the robots hold the rest (vertical thrust total = total weight)
        f = cable_forces(s, S["p"][i:i + 1], np.zeros_like(S["p"][i:i + 1]))[0]
        free = [q - 1 for q in range(1, s.n + 1) if s.robot_at(q) is None]
        assert np.abs(f[free]).max() < 1e-9
        lift = sum(S["robots"][r.name]["thrust_vector"][i] for r in s.robots)
        np.testing.assert_allclose(lift, [0, 0, s.total_mass * s.gravity], atol=1e-9)
        assert tensions(s, S["p"][i:i + 1]).min() >= prob.tension_min
    # outside [0, T] the plan holds its rest states
    out = plan.sample(np.array([-1.0, plan.duration + 1.0]))
    np.testing.assert_allclose(out["p"], S["p"], atol=1e-12)
    assert np.abs(out["v"]).max() == 0.0


def test_c1_satisfies_the_dynamics(c1):
    """m̄ p̈ = springs + damping + gravity + thrust R e3 (robots) at random instants."""
    prob, _, plan = c1
    s = prob.system
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, plan.duration, 64))
    S = plan.sample(t)
    ext = np.zeros_like(S["p"])
    for r in s.robots:
        R = S["robots"][r.name]
        ext[:, r.point - 1] = R["R"][:, :, 2] * R["thrust"][:, None]
        np.testing.assert_allclose(R["R"][:, :, 2] * R["thrust"][:, None], R["thrust_vector"],
                                   atol=1e-12)
    lhs = mbar(s)[None, :, None] * S["acc"]
    rhs = s.point_forces(S["p"], S["v"], ext)
    scale = mbar(s).max() * s.gravity
    assert np.abs(lhs - rhs).max() < 1e-9 * scale
    # the product's force model agrees with the one written here
    np.testing.assert_allclose(s.point_forces(S["p"], S["v"]), cable_forces(s, S["p"], S["v"]),
                               atol=1e-12)
    # R is a rotation with the commanded yaw: x_b lies in the vertical plane of the heading
    for r in s.robots:
        R = S["robots"][r.name]["R"]
        np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(
            np.eye(3), R.shape), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
        psi = prob.yaw[r.name]
        heading = np.array([math.cos(psi), math.sin(psi), 0.0])
        assert np.abs(R[:, :, 1] @ heading).max() < 1e-12  # y_b is orthogonal to the heading
        assert np.all(R[:, :, 0] @ heading > 0)


def test_c1_dynamics_by_finite_differences(c1):
    """The sampled velocity/acceleration are the time derivatives of the sampled positions."""
    _, _, plan = c1
    h = 1e-3
    t = np.linspace(0.5, 5.5, 11)
    Pm2, Pm1, Pp1, Pp2 = (plan.sample(t + k * h)["p"] for k in (-2, -1, 1, 2))
    S = plan.sample(t)
    v_fd = (Pm2 - 8 * Pm1 + 8 * Pp1 - Pp2) / (12 * h)
    np.testing.assert_allclose(v_fd, S["v"], atol=1e-7)
    Vm2, Vm1, Vp1, Vp2 = (plan.sample(t + k * h)["v"] for k in (-2, -1, 1, 2))
    np.testing.assert_allclose((Vm2 - 8 * Vm1 + 8 * Vp1 - Vp2) / (12 * h), S["acc"], atol=1e-6)


def test_c1_warm_resolve_after_goal_change(c1):
    prob, planner, plan = c1
    s = prob.system
    new_goal = {nm: np.asarray(p, float) + [0.05, 0.0, 0.0]
                for nm, p in prob.goal["robots"].items()}
    goal = planner.rest_outputs({"robots": new_goal})
    assert planner.prepare_warm() > 0 and planner._sqp is not None
    plan2 = planner.solve(goal=goal)
    assert plan2.success and plan2.status == "solved", plan2.status
    assert plan2.info["warm_start"] is True
    S = plan2.sample(np.array([0.0, plan2.duration]))
    for nm, p in robots_at(S, s, 1).items():
        np.testing.assert_allclose(p, new_goal[nm], atol=1e-6)
    for nm, p in robots_at(S, s, 0).items():
        np.testing.assert_allclose(p, prob.start["robots"][nm], atol=1e-6)
    assert np.abs(S["v"]).max() < 1e-8 and np.abs(S["acc"]).max() < 1e-8
    assert_limits(prob, plan2)
    # the new plan differs from the old one by about the goal change
    d = np.abs(plan2.sample(np.array([plan2.duration]))["p"]
               - plan.sample(np.array([plan.duration]))["p"]).max()
    assert 0.03 < d < 0.07
    # the warm re-solve is the SQP from the previous solution (IPOPT only as its fallback),
    # and it finds the optimum a cold IPOPT solve of the moved goal finds
    assert plan2.info["method"] == "sqp", plan2.info["method"]
    assert plan2.info["iterations"] <= 6
    # (the cold solve run to IPOPT's tol, not stopped when its objective is stationary)
    tight = dataclasses.replace(prob, solver={**prob.solver, "stationary": 0.0,
                                              "feasible_sqp": False})
    cold = Planner(tight).solve(goal=goal)
    assert cold.info["method"] == "ipopt" and cold.success
    assert plan2.info["snap"] == pytest.approx(cold.info["snap"], rel=1e-6)  # unscaled
    for q in plan2.coeffs:
        np.testing.assert_allclose(plan2.coeffs[q], cold.coeffs[q], atol=1e-5)
    # and back: the original goal again
    plan3 = planner.solve()
    assert plan3.info["method"] == "sqp" and plan3.success
    assert plan3.info["snap"] == pytest.approx(plan.info["snap"], rel=1e-6)


def test_c1_with_other_numbers_solves_against_its_own_physics():
    """Moved/resized obstacle and a stiffer, heavier cable: the same compiled code (numbers are
    NLP parameters) plans for the new numbers, checked with the physics of this file."""
    _, base, _ = solved("c1_rest_to_rest")
    d = raw("c1_rest_to_rest")
    d["cable"]["stiffness"] = [1.2 * k for k in d["cable"]["stiffness"]]
    d["robots"][1]["mass"] = 0.034
    d["constraints"]["obstacles"][0].update(center=[0.72, -0.03, 0.5], radius=0.13)
    prob = parse_problem(d)
    pl = Planner(prob)
    assert pl.derivs.library == base.derivs.library
    plan = pl.solve()
    assert plan.success, plan.status
    rep = assert_limits(prob, plan)
    # the enlarged sphere binds: the plan passes it close (it would not at the old size)
    assert rep["margin"]["collision_robots"] < 0.02 or rep["margin"]["collision_cable_points"] \
        < 0.02 or rep["margin"]["collision_along_segments"] < 0.02


# -- prescribed paths ---------------------------------------------------------------------------
def test_a1_circle_follows_the_circle():
    prob, _, plan = solved("a1_circle")
    assert plan.success and plan.status == "solved", plan.status
    assert all(plan.info["check"][f] == 0.0 for f in FAMILIES)
    rep = assert_limits(prob, plan)
    S, t = rep["S"], rep["t"]
    # the paper's circle, written here: centre = start - r e_x, in the horizontal plane
    r_c, f_c = 0.46, 0.08
    start = np.array([0.46, 0.0, 0.5])
    centre = start - [r_c, 0, 0]
    w = 2 * np.pi * f_c
    ref = centre + r_c * np.stack([np.cos(w * t), np.sin(w * t), 0 * t], axis=1)
    p1 = S["p"][:, 0]
    np.testing.assert_allclose(p1[0], start, atol=1e-9)
    err = np.linalg.norm(p1 - ref, axis=1)
    window = (t >= 2.0) & (t <= 10.5)  # after the start transient, before braking to rest
    assert err[window].max() < 0.03, err[window].max()
    # geometrically on the circle (radius and height) from the transient to the very end
    radial = np.abs(np.linalg.norm(p1[:, :2] - centre[:2], axis=1) - r_c)
    assert radial[t >= 2.0].max() < 0.03, radial[t >= 2.0].max()
    assert np.abs(p1[:, 2] - 0.5).max() < 1e-3
    # it goes all the way round: the swept angle is most of a revolution
    ang = np.unwrap(np.arctan2(p1[:, 1] - centre[1], p1[:, 0] - centre[0]))
    assert ang[-1] - ang[0] > 1.8 * np.pi
    # ends at rest
    Z = plan.sample(np.array([plan.duration]))
    assert np.abs(Z["v"]).max() < 1e-8 and np.abs(Z["acc"]).max() < 1e-8
    # anchored cable: the anchor segment is in tension too
    assert tensions(prob.system, S["p"])[:, 0].min() >= prob.tension_min


def test_b_paper_follows_the_quintic():
    prob, planner, plan = solved("b_paper")
    assert plan.success and plan.status == "solved", plan.status
    assert all(plan.info["check"][f] == 0.0 for f in FAMILIES)
    rep = assert_limits(prob, plan)
    S, t = rep["S"], rep["t"]
    s = prob.system
    # start: robots where the problem puts them, at rest
    for nm, p in robots_at(S, s, 0).items():
        np.testing.assert_allclose(p, prob.start["robots"][nm], atol=1e-6)
    u = t / prob.duration
    sq = 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5
    disp = np.array([0.0, 0.5, 0.0])
    for q in prob.outputs:
        p0 = S["p"][0, q - 1]
        ref = p0 + sq[:, None] * disp
        assert np.abs(S["p"][:, q - 1] - ref).max() < 0.015
        end = S["p"][-1, q - 1] - p0
        np.testing.assert_allclose(end, disp, atol=0.01)
    # every point and robot moved by 0.5 m along y, nothing else
    moved = S["p"][-1] - S["p"][0]
    np.testing.assert_allclose(moved, np.broadcast_to(disp, moved.shape), atol=0.012)
    Z = plan.sample(np.array([plan.duration]))
    assert np.abs(Z["v"]).max() < 1e-8 and np.abs(Z["acc"]).max() < 1e-8


# -- failures -----------------------------------------------------------------------------------
def _hover_need(name):
    """Hover thrust (N) per robot at the start, from statics written here."""
    prob, _, plan = solved(name)
    s = prob.system
    S = plan.sample(np.array([0.0]))
    f = -cable_forces(s, S["p"], np.zeros_like(S["p"]))[0]
    return {r.name: float(np.linalg.norm(f[r.point - 1])) for r in s.robots}, s


def test_thrust_max_below_hover_need_is_infeasible():
    hover, s = _hover_need("c1_rest_to_rest")
    robot_weight = max(r.mass * s.gravity for r in s.robots)
    # between the robot's own weight and what it needs with its share of the cable
    tmax = 0.5 * (robot_weight + min(hover.values()))
    assert robot_weight < tmax < min(hover.values())
    d = raw("c1_rest_to_rest")
    for r in d["robots"]:
        r["thrust_max"] = round(tmax, 4)
    prob = parse_problem(d, source="thrust.yaml")
    with pytest.raises(InfeasibleError) as exc:
        Planner(prob).solve()
    assert "thrust_max" in str(exc.value)
    assert "thrust_max" in (exc.value.limit or "")


def test_robots_too_close_for_tension_min_is_infeasible():
    d = raw("c1_rest_to_rest")
    d["task"]["start"]["robots"] = {"cf1": [0.0, -0.05, 1.0], "cf2": [0.0, 0.05, 1.0]}
    prob = parse_problem(d, source="close.yaml")
    with pytest.raises(InfeasibleError) as exc:
        Planner(prob).solve()
    assert "tension" in str(exc.value)
    assert exc.value.limit == "tension_min"


def test_too_few_segments_is_a_problem_error():
    d = raw("c1_rest_to_rest")
    d["solver"] = {"segments": 5}  # rest at both ends fixes 2 (order + 1) = 18 control points
    with pytest.raises(ProblemError) as exc:
        Planner(parse_problem(d, source="seg.yaml"))
    assert exc.value.key == "solver.segments"
    assert "solver.segments" in str(exc.value)


def test_unknown_init_is_a_problem_error():
    d = raw("c1_rest_to_rest")
    d["solver"] = {"init": "magic"}
    with pytest.raises(ProblemError) as exc:
        parse_problem(d, source="init.yaml")
    assert exc.value.key == "solver.init"
    assert "magic" in str(exc.value)


# -- slow problems ------------------------------------------------------------------------------
@pytest.mark.slow
def test_c3_obstacles():
    prob, _, plan = solved("c3_obstacles")
    assert plan.success and plan.status == "solved", plan.status
    assert all(plan.info["check"][f] == 0.0 for f in FAMILIES)
    rep = assert_limits(prob, plan)
    S = rep["S"]
    for i, key in ((0, "start"), (-1, "goal")):
        for nm, p in robots_at(S, prob.system, i).items():
            np.testing.assert_allclose(p, getattr(prob, key)["robots"][nm], atol=1e-6)
    # the beam is really in the way of a straight, level transfer of the middle robot at 1.05 m
    # plus clearance (box bottom at 1.35 m), and both poles are passed between
    assert rep["margin"]["collision_robots"] >= 0.0
    y = S["p"][:, :, 1]
    near = np.abs(S["p"][:, :, 0] - 1.0) < 0.1
    assert np.all(np.abs(y[near]) < 0.85 - 0.1)


#: close variants of the shipped problems that a user brought (shipped as problems): an
#: anchored chain of order 12 moved sideways; a thin cylinder right under a low cable point; c1
#: with a sphere at its lowest point's height, mid-route.  Before the quasi-static guess, the
#: front end and the ladder, the first two ended in exit 3 with a figure from a diverged
#: iterate and the third took 229 iterations.
USER_VARIANTS = ("a7_sideways", "c3_thin_cylinder", "c1_sphere_low")


@pytest.mark.slow
@pytest.mark.parametrize("name", USER_VARIANTS)
def test_user_variants_are_solved_within_every_limit(name):
    prob, _, plan = solved(name)
    assert plan.success and plan.info["verdict"] == "solved", plan.status
    assert all(plan.info["check"][f] == 0.0 for f in FAMILIES), plan.info["check"]
    rep = assert_limits(prob, plan)
    S = rep["S"]
    for i, key in ((0, "start"), (-1, "goal")):
        for nm, p in robots_at(S, prob.system, i).items():
            np.testing.assert_allclose(p, getattr(prob, key)["robots"][nm], atol=1e-6)


@pytest.mark.slow
def test_c1_min_time():
    from cableplan.planner.initial_guess import ruckig_guess
    prob, planner, plan = solved("c1_min_time")
    assert plan.success and plan.status == "solved", plan.status
    lo, hi = prob.duration_bounds
    assert lo <= plan.duration <= hi
    start = planner.rest_outputs(prob.start)
    goal = planner.rest_outputs(prob.goal)
    T_ruckig, _ = ruckig_guess(prob, start, goal, None)
    assert plan.duration <= min(max(T_ruckig, lo), hi) + 1e-9
    rep = assert_limits(prob, plan)
    S = rep["S"]
    for r in prob.system.robots:
        w = np.linalg.norm(S["robots"][r.name]["omega"], axis=1)
        assert w.max() <= r.body_rate_max
    for i, key in ((0, "start"), (-1, "goal")):
        for nm, p in robots_at(S, prob.system, i).items():
            np.testing.assert_allclose(p, getattr(prob, key)["robots"][nm], atol=1e-6)
    # minimum time: some limit is (nearly) active somewhere
    m = rep["margin"]
    tight = min(m["thrust"] / 0.55, m["tilt"] / math.radians(30),
                min(r.body_rate_max - np.linalg.norm(S["robots"][r.name]["omega"], axis=1).max()
                    for r in prob.system.robots) / 6.0)
    assert tight < 0.1, m


def test_progress_callback_survives_other_solvers(capfd):
    """Regression: every solver built after the first freed the first one's progress callback,
    and IPOPT then stopped at iteration 0 (User_Requested_Stop): the CLI's duration search
    fell back to the exact Hessian on every trial."""
    prob = load_problem(PROBLEMS / "c1_rest_to_rest.yaml")
    prob = dataclasses.replace(prob, solver={**prob.solver, "feasible_sqp": False})  # IPOPT's
    pl = Planner(prob, progress=True)
    pl._make_solver(warm=False, exact=True)  # as the duration search and the retries do
    plan = pl.solve()
    assert plan.success and plan.info["method"] == "ipopt", plan.info["status"]
    assert len(plan.info["attempts"]) == 1  # no fallback to the exact Hessian
    pl.solve(goal={q: v + [0.05, 0, 0] for q, v in pl.rest_outputs(pl.problem.goal).items()})
    cold = pl.solve(warm=False)  # after the SQP's solver exists too
    assert cold.success and cold.info["method"] == "ipopt"
    assert cold.info["iterations"] == plan.info["iterations"]
    assert "iter    1" in capfd.readouterr().err


def test_exceeded_instants_are_where_the_plan_breaks_a_row(c1):
    """The refinement's instants (rows of the NLP evaluated on a dense grid) are exactly where
    the plan, sampled independently, exceeds a tightened thrust bound."""
    prob, planner, plan = c1
    fam = np.array(planner.row_family)
    lb, ub = (b.copy() for b in planner.instant_rows)
    # rows whose margin is eaten between collocation instants (not the limits themselves)
    base = planner._exceeded_instants(plan, n=801)
    S = plan.sample(np.linspace(0.0, plan.duration, 801))
    thrust = S["robots"]["cf1"]["thrust"][1:-1]
    level = float(np.quantile(thrust, 0.95))
    first = np.flatnonzero(fam == "thrust")[0]  # cf1's thrust row comes first
    ub[first] = level
    saved = planner.instant_rows
    planner.instant_rows = (lb, ub)
    try:
        tau = planner._exceeded_instants(plan, n=801)
    finally:
        planner.instant_rows = saved
    want = np.union1d(base, np.linspace(0.0, 1.0, 801)[1:-1][thrust > level])
    assert base.size < 20 and want.size > base.size + 30 and want.size <= planner.N
    np.testing.assert_allclose(tau, want, atol=1e-12)


def test_exceeded_instants_with_their_neighbours(c1):
    """With ``neighbours=1`` the refinement also gets the dense-grid instant either side of
    each exceeded one (a narrow peak then cannot move to the side of its own instant)."""
    from cableplan.planner.refine import exceeded_instants
    prob, planner, plan = c1
    fam = np.array(planner.row_family)
    lb, ub = (b.copy() for b in planner.instant_rows)
    S = plan.sample(np.linspace(0.0, plan.duration, 801))
    thrust = S["robots"]["cf1"]["thrust"][1:-1]
    ub[np.flatnonzero(fam == "thrust")[0]] = float(np.max(thrust)) - 1e-6  # one narrow peak
    saved = planner.instant_rows
    planner.instant_rows = (lb, ub)
    try:
        alone = exceeded_instants(planner, plan, n=801)
        wide = exceeded_instants(planner, plan, n=801, neighbours=1)
    finally:
        planner.instant_rows = saved
    grid = np.linspace(0.0, 1.0, 801)[1:-1]
    k = np.flatnonzero(np.isin(grid, alone))
    want = grid[np.unique(np.clip(np.concatenate([k - 1, k, k + 1]), 0, grid.size - 1))]
    assert alone.size >= 1
    np.testing.assert_allclose(wide, want, atol=1e-12)
    assert set(np.round(alone, 12)) <= set(np.round(wide, 12)) and wide.size > alone.size
