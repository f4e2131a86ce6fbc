"""The collision-free front end (OMPL): its paths clear the obstacle at rest, checked here with
an independent sphere distance and a cold statics solve at every centimetre; same seed, same
path; and the cold solve of the blocked problem starts from it."""
from __future__ import annotations

import numpy as np
import pytest

from cableplan.equilibrium import equilibrium_from_robots
from cableplan.planner import Planner, frontend
from cableplan.planner.rest_check import RestChecker
from cableplan.problem import parse_problem, rest_positions

pytestmark = pytest.mark.skipif(not frontend.available(), reason="OMPL not installed")

SPHERE = {"center": [0.8, 0.0, 0.6216], "radius": 0.08}  # at the lowest points' height
C1_BLOCKED = {
    "name": "c1_sphere_low",
    "cable": {"points": 6, "mass": 1.16e-3,
              "rest_length": [0.1950, 0.1942, 0.1827, 0.1943, 0.1977],
              "stiffness": [11.312, 5.411, 15.519, 7.008, 14.477], "damping": 0.002},
    "robots": [{"name": "cf1", "point": 1, "mass": 0.032, "thrust_max": 0.6,
                "thrust_min": 0.05, "tilt_max_deg": 35, "body_rate_max": 10.0},
               {"name": "cf2", "point": 6, "mass": 0.032, "thrust_max": 0.6,
                "thrust_min": 0.05, "tilt_max_deg": 35, "body_rate_max": 10.0}],
    "task": {"duration": 5.0,
             "start": {"robots": {"cf1": [0.0, -0.2, 1.0], "cf2": [0.0, 0.2, 1.0]}},
             "goal": {"robots": {"cf1": [1.6, -0.2, 1.0], "cf2": [1.6, 0.2, 1.0]}}},
    "constraints": {"tension_min": 0.001, "floor": 0.0, "robot_separation_min": 0.25,
                    "clearance": {"robot": 0.10, "cable": 0.02},
                    "obstacles": [dict(type="sphere", **SPHERE)]},
}


@pytest.fixture(scope="module")
def blocked():
    prob = parse_problem(C1_BLOCKED)
    P0, P1 = rest_positions(prob, prob.start), rest_positions(prob, prob.goal)
    R0, R1 = P0[[0, 5]], P1[[0, 5]]
    res = frontend.search(prob, R0, R1, time_limit=10.0, seed=0)
    return prob, R0, R1, res


def _clearance(prob, P):
    """Smallest distance to the sphere minus the clearance, over points and segment samples."""
    c, r = np.asarray(SPHERE["center"]), SPHERE["radius"]
    d = np.linalg.norm(P - c, axis=1) - r
    cl = np.array([prob.clearance_robot if i in (0, 5) else prob.clearance_cable
                   for i in range(6)])
    seg = np.concatenate([(1 - f) * P[:-1] + f * P[1:] for f in np.linspace(0, 1, 11)])
    return min(float((d - cl).min()),
               float((np.linalg.norm(seg - c, axis=1) - r - prob.clearance_cable).min()))


def test_straight_motion_is_blocked_and_the_path_clears_the_sphere(blocked):
    prob, R0, R1, res = blocked
    chk = RestChecker(prob, 0.0)
    straight = R0[None] + np.linspace(0, 1, 41)[:, None, None] * (R1 - R0)[None]
    assert min(_clearance(prob, chk.shape(R)) for R in straight) < -0.05  # deep inside
    assert res["status"] == "found", res
    path = res["path"]
    np.testing.assert_allclose(path[0], R0)
    np.testing.assert_allclose(path[-1], R1)
    for R in frontend.resample(path, 0.01):
        P = equilibrium_from_robots(prob.system, {"cf1": R[0], "cf2": R[1]}, None)
        assert _clearance(prob, P) >= 0.0
        assert prob.system.tensions(P).min() >= prob.tension_min


def test_searches_stop_once_a_path_is_as_short_as_any(blocked):
    """The reported length is the path's own (summed largest coordinate step), never below the
    start-to-goal bound; the searches go on only while no path reached that bound."""
    prob, R0, R1, res = blocked
    path, lengths = res["path"], res["lengths_m"]
    own = float(np.abs(np.diff(path, axis=0)).max(axis=(1, 2)).sum())
    assert res["length_m"] == pytest.approx(own) == pytest.approx(min(lengths))
    bound = float(np.abs(R1 - R0).max())
    assert res["shortest_possible_m"] == pytest.approx(bound)
    assert min(lengths) >= bound * (1 - 1e-9)
    assert 1 <= len(lengths) <= res["tries"] <= frontend.TRIES
    at_bound = [i for i, v in enumerate(lengths) if v <= bound * (1 + 1e-9)]
    if at_bound:  # the earliest at the bound is reported; no try began after it ended
        assert res["length_m"] == lengths[at_bound[0]]
        assert res["tries"] <= max(frontend.workers(), at_bound[0] + 1)


def test_same_seed_same_path(blocked):
    prob, R0, R1, res = blocked
    again = frontend.search(prob, R0, R1, time_limit=10.0, seed=0)
    np.testing.assert_array_equal(again["path"], res["path"])


def test_the_path_does_not_depend_on_the_load(blocked, monkeypatch):
    """Every state check 1.5 ms slower (a loaded machine: 2-3x the idle time here): the
    searches' budgets count states checked, not seconds, so the path is the same bit for bit.
    With the former time limits (RRT-Connect 5 s, simplification 1 s per try) the slowed
    search was another search: 3540 states checked instead of 3177."""
    import time as _time
    prob, R0, R1, res = blocked
    valid = RestChecker.valid

    def slow(self, R):
        if np.asarray(R, float).tobytes() not in self._decided:
            _time.sleep(1.5e-3)
        return valid(self, R)

    monkeypatch.setattr(RestChecker, "valid", slow)
    again = frontend.search(prob, R0, R1, time_limit=10.0, seed=0)
    assert not again["stopped_by_time"] and not res["stopped_by_time"]
    assert again["checks"] == res["checks"]
    np.testing.assert_array_equal(again["path"], res["path"])


def test_the_reports_do_not_depend_on_which_try_finishes_first(blocked, monkeypatch):
    """Tries run in parallel: the first try made 1 s slower lets the second finish first (and
    a third start).  The result and what is reported of it (tries, their lengths, the states
    checked) are those of the tries one after another, as without the delay: a later try
    that only finished first is left out (it was counted, and the counts differed between
    runs on a loaded machine)."""
    import time as _time
    if frontend.workers() < 2:
        pytest.skip("one core: the tries run one after another")
    prob, R0, R1, res = blocked
    child = frontend._child_try

    def first_slow(conn, args, k, time_limit):
        if k == 0:
            _time.sleep(1.0)
        return child(conn, args, k, time_limit)

    monkeypatch.setattr(frontend, "_child_try", first_slow)
    again = frontend.search(prob, R0, R1, time_limit=10.0, seed=0)
    np.testing.assert_array_equal(again["path"], res["path"])
    assert again["tries"] == res["tries"]
    assert again["lengths_m"] == res["lengths_m"]
    assert again["checks"] == res["checks"]


def test_smoothing_keeps_the_ends_and_shortens(blocked):
    _, R0, R1, res = blocked
    sm = frontend.smooth_path(res["path"], 0.2)
    np.testing.assert_allclose(sm[0], R0)
    np.testing.assert_allclose(sm[-1], R1)
    length = lambda p: np.abs(np.diff(p, axis=0)).max(axis=(1, 2)).sum()  # noqa: E731
    assert length(sm) <= length(frontend.resample(res["path"], 0.01)) + 1e-9


def test_blocked_problem_starts_from_the_detour_and_solves():
    d = dict(C1_BLOCKED, solver={"compile": False})
    pl = Planner(parse_problem(d))
    assert pl.guide.blocked and pl.guide.primary.kind == "detour"
    plan = pl.solve()
    assert plan.success, plan.status
    assert plan.info["attempts"][0]["strategy"].startswith("quasi-static, detour")
    S = plan.sample(np.linspace(0, plan.duration, 1500))
    prob = pl.problem
    assert min(_clearance(prob, P) for P in S["p"]) >= -1e-6


def test_the_taut_search_also_clears_the_sphere(blocked):
    """``taut``: OMPL's simplification and the elastic band on each try, a valid path too
    (checked here as the shortcut path is), at more states checked."""
    prob, R0, R1, res = blocked
    taut = frontend.search(prob, R0, R1, time_limit=10.0, seed=0, taut=True)
    assert taut["status"] == "found", taut
    np.testing.assert_allclose(taut["path"][[0, -1]], [R0, R1])
    for R in frontend.resample(taut["path"], 0.01):
        P = equilibrium_from_robots(prob.system, {"cf1": R[0], "cf2": R[1]}, None)
        assert _clearance(prob, P) >= 0.0
    assert taut["checks"] > res["checks"]


def test_shortcut_drops_only_what_a_valid_motion_skips(blocked):
    """Collinear vertices in free space go; the vertices kept are the input's, in order, and
    each motion between two kept ones is valid; a blocked chord is not taken."""
    prob, R0, R1, _ = blocked
    chk = RestChecker(prob, 1.0)
    A = np.array([[0.0, -0.2, 1.0], [0.0, 0.2, 1.0]])
    B = A + np.array([0.0, 0.0, 0.3])  # straight up, nothing in the way
    line = A[None] + np.linspace(0, 1, 7)[:, None, None] * (B - A)[None]
    np.testing.assert_array_equal(frontend.shortcut(chk, line), line[[0, -1]])
    # through the sphere's height, round it over the top: the chord start-goal is blocked
    top = 0.5 * (R0 + R1) + np.array([0.0, 0.0, 0.45])
    via = np.stack([R0, R0 + [0, 0, 0.45], top, R1 + [0, 0, 0.45], R1])
    assert all(frontend._motion_valid(chk, via[i], via[i + 1]) for i in range(4))
    out = frontend.shortcut(chk, via)
    assert 2 < len(out) < len(via)
    idx = [int(np.flatnonzero((via == v).all(axis=(1, 2)))[0]) for v in out]
    assert idx == sorted(idx) and idx[0] == 0 and idx[-1] == 4
    assert all(frontend._motion_valid(chk, out[i], out[i + 1]) for i in range(len(out) - 1))
    assert not frontend._motion_valid(chk, R0, R1)


def test_the_guide_falls_back_to_the_taut_detour(monkeypatch):
    """The shortcut path's guess on the base B-spline breaking a limit (made to, here), the
    cold solve starts from the taut path; a clean guess keeps the shortcut path."""
    from cableplan.planner.guide import Guide
    pl = Planner(parse_problem(dict(C1_BLOCKED, solver={"compile": False})))
    start, goal, _ = pl._boundaries(None, None)
    args = (pl.degree, pl.segments, pl.K, 5.0, pl.N)
    assert pl.guide.primary.kind == "detour" and not pl.guide.primary.taut  # a clean guess
    real = Guide.guess

    def guess(self, motion, basis, order, duration, samples):
        C, score, how = real(self, motion, basis, order, duration, samples)
        return C, (score if motion.taut else 1.0), how

    monkeypatch.setattr(Guide, "guess", guess)
    g = Guide(pl.problem, start, goal)
    assert g.blocked
    m = g.detour(*args)
    assert m is not None and m.taut
    assert [s for s, _, _ in g.log if s.startswith("front end")] == \
        ["front end (seed 0)", "front end (seed 0, taut)"]


def test_warm_start_memory_is_the_nearest_solved_shape(monkeypatch):
    """The statics' warm start comes from the remembered configuration nearest in the largest
    coordinate (brute force here), among the newest ones once the memory wrapped."""
    from cableplan.planner import rest_check
    monkeypatch.setattr(rest_check, "MEMORY", 8)
    prob = parse_problem(C1_BLOCKED)
    chk = RestChecker(prob, 0.0)
    rng = np.random.default_rng(3)
    Rs = [rng.uniform(-0.1, 0.1, (2, 3)) for _ in range(11)]
    for k, R in enumerate(Rs):
        chk._remember(R, np.full((6, 3), float(k)))
    kept = list(range(4, 11))  # 8 stored, the oldest half dropped at the 9th: 4..10 remain
    for _ in range(20):
        q = rng.uniform(-0.1, 0.1, (2, 3))
        d = [np.abs(Rs[k] - q).max() for k in kept]
        k = kept[int(np.argmin(d))]
        P = chk._nearest(q)
        # each point moved by the blend of the two end robots' displacements along the chain
        u = np.arange(6)[:, None] / 5.0
        dR = q - Rs[k]
        np.testing.assert_allclose(P, k + (1 - u) * dR[0] + u * dR[1])
    assert chk._nearest(np.full((2, 3), 5.0)) is None  # farther than 0.3 m from any


def test_blend_weights_follow_the_chain():
    """Each point moves with the held points (and the fixed anchor) on either side of it,
    linearly along the chain; past the last held point, with it."""
    from cableplan.planner.rest_check import _blend_weights
    from tests.conftest import chain
    from cableplan.model import Anchor
    W = _blend_weights(chain(7, {2: 0.03, 5: 0.03}))  # free ends on both sides
    np.testing.assert_allclose(W, [[1, 0], [1, 0], [2 / 3, 1 / 3], [1 / 3, 2 / 3], [0, 1],
                                   [0, 1], [0, 1]])
    W = _blend_weights(chain(4, {4: 0.03}, anchor=Anchor((0, 0, 0), 0.15, 10.0)))
    np.testing.assert_allclose(W[:, 0], [0.25, 0.5, 0.75, 1.0])  # the anchor does not move
    W = _blend_weights(chain(5, {5: 0.03}))
    np.testing.assert_allclose(W, np.ones((5, 1)))  # a free end: a rigid shift


def test_blended_warm_start_is_closer_than_a_rigid_shift():
    """Moving one end robot of a two-robot cable: the blended warm start puts the robots'
    points where they are and the free points nearer the new rest shape than the old shape
    shifted by the robots' mean displacement."""
    prob = parse_problem(C1_BLOCKED)
    chk = RestChecker(prob, 0.0)
    R = np.array([[0.0, -0.2, 1.0], [0.0, 0.2, 1.0]])
    P = chk.shape(R)
    rng = np.random.default_rng(0)
    for _ in range(10):
        Q = R + np.vstack([np.zeros(3), rng.uniform(-0.05, 0.05, 3)])
        truth = chk.statics.solve(dict(zip(chk.names, Q)), guess=P)
        blended = chk._nearest(Q)
        rigid = P + (Q - R).mean(axis=0)[None]
        np.testing.assert_allclose(blended[[0, 5]], Q)  # the robots' points exactly
        assert np.abs(blended - truth)[1:5].max() < np.abs(rigid - truth)[1:5].max()


def test_repeated_configurations_are_answered_from_memory():
    prob = parse_problem(C1_BLOCKED)
    chk = RestChecker(prob, 1.0)
    R_ok = np.array([[0.0, -0.2, 1.0], [0.0, 0.2, 1.0]])
    R_bad = np.array([[0.8, -0.2, 1.0], [0.8, 0.2, 1.0]])  # the cable through the sphere
    answers = [chk.valid(R) for R in (R_ok, R_bad, R_ok.copy(), R_bad.copy())]
    assert answers == [True, False, True, False]
    assert (chk.calls, chk.repeats) == (2, 2)
    assert chk.valid(R_ok + 1e-12) and chk.calls == 3  # another configuration: decided anew


def test_without_fork_the_tries_run_in_process(blocked, monkeypatch):
    """No ``fork`` start method: the same tries one after another in this process."""
    prob, R0, R1, _ = blocked

    def no_fork(method):
        raise ValueError(method)

    monkeypatch.setattr(frontend.mp, "get_context", no_fork)
    res = frontend.search(prob, R0, R1, time_limit=10.0, seed=0)
    assert res["status"] == "found" and res["length_m"] >= res["shortest_possible_m"]
    np.testing.assert_allclose(res["path"][[0, -1]], [R0, R1])


def test_in_a_daemon_process_the_tries_run_in_process(blocked, monkeypatch):
    """A pool's (daemonic) worker may not start processes: the tries run in-process."""
    prob, R0, R1, _ = blocked

    class Daemon:
        daemon = True

    monkeypatch.setattr(frontend.mp, "current_process", lambda: Daemon())
    monkeypatch.setattr(frontend, "_search_parallel",
                        lambda *a, **k: pytest.fail("forked from a daemon"))
    res = frontend.search(prob, R0, R1, time_limit=10.0, seed=0)
    assert res["status"] == "found"


def test_smoothed_guess_is_smoother_and_still_clean(monkeypatch):
    """Guide.smoothed: a robot-tracking fit (labelled so here) whose dense check is clean is
    replaced by a smoothed fit with a lower snap whose dense check (independently run) is
    clean too; any other guess comes back as it is."""
    from cableplan.plan import Plan, dense_check
    from cableplan.planner.guide import Guide, violation_score
    pl = Planner(parse_problem(dict(C1_BLOCKED, solver={"compile": False})))
    start, goal, _ = pl._boundaries(None, None)
    T = pl.problem.duration
    g = Guide(pl.problem, start, goal)
    m = g.motion("detour")
    C, score, how = g.guess(m, pl.basis, pl.K, T, pl.N)
    assert score <= 0.0
    assert g.smoothed(m, pl.basis, pl.K, T, pl.N)[2] == how  # not a tracking fit: as it is
    real = Guide.guess

    def guess(self, motion, basis, order, duration, samples):
        C, score, how = real(self, motion, basis, order, duration, samples)
        return C, score, "robot-tracking fit (labelled)"

    from cableplan.planner import guide as guide_mod
    monkeypatch.setattr(Guide, "guess", guess)
    monkeypatch.setattr(guide_mod, "SMOOTH_MIN_GAIN", 1.0)  # any gain taken
    g2 = Guide(pl.problem, start, goal)
    m2 = g2.motion("detour")
    Cs, s2, how2 = g2.smoothed(m2, pl.basis, pl.K, T, pl.N)
    assert "smoothed (snap weight" in how2 and s2 == 0.0
    # the planner's rows met by the plain fit and not by any smoothed one: the plain fit
    g4 = Guide(pl.problem, start, goal)
    m4 = g4.motion("detour")
    plain = g4.guess(m4, pl.basis, pl.K, T, pl.N)[0]
    asked = []

    def accept(Cx):
        asked.append(Cx is plain)
        return Cx is plain

    assert g4.smoothed(m4, pl.basis, pl.K, T, pl.N, accept)[0] is plain
    assert asked == [True, False]  # the plain fit, then the first smoothed one
    monkeypatch.setattr(guide_mod, "SMOOTH_MIN_GAIN", 1e-12)  # no gain is enough
    g3 = Guide(pl.problem, start, goal)
    m3 = g3.motion("detour")
    assert g3.smoothed(m3, pl.basis, pl.K, T, pl.N)[2] == "robot-tracking fit (labelled)"
    G = pl.basis.gram(4)

    def snap(C):
        return sum(float(C[q][:, d] @ G @ C[q][:, d]) for q in C for d in range(3))

    assert snap(Cs) < snap(C)
    chk = dense_check(Plan(pl.problem, pl.basis, Cs, T, info={"samples": pl.N}))
    assert violation_score(chk, pl.problem.tension_min) <= 0.0
    for q in C:  # the rest states are kept
        np.testing.assert_allclose(Cs[q][:pl.K + 1], C[q][:pl.K + 1])
        np.testing.assert_allclose(Cs[q][-pl.K - 1:], C[q][-pl.K - 1:])
