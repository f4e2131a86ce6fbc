"""The flatness map against physics: eqs. (1)-(2d) of the paper, finite differences, a forward
simulation written here, an independent solvability oracle, and its CasADi twin."""
from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from cableplan import Anchor, CableSystem, FlatMap, NotFlatError
from cableplan.equilibrium import equilibrium_from_robots
from cableplan.flatness import scheme_for_outputs

from conftest import (CASE_NAMES, G, chain, crazyflie, dynamics_residual, fd,
                      get_case, hand_forces, hat, mbar_of, propagate_orders, smooth_outputs,
                      thrust_forces)

T_GRID = np.linspace(0.0, 2.0, 41)


def _traj(case, t=T_GRID, seed=0):
    return smooth_outputs(case.flatmap, case.rest, t, seed=seed)


# -- the forward model itself ----------------------------------------------------------------
@pytest.mark.parametrize("name", ["a2", "c1", "b"])
def test_model_forces_match_eq1(name):
    """model.py's point forces equal a hand-written eq. (1) + damping + gravity."""
    s = get_case(name).system
    rng = np.random.default_rng(7)
    P = get_case(name).rest + 0.01 * rng.normal(size=(s.n, 3))
    V = rng.normal(size=(s.n, 3))
    np.testing.assert_allclose(s.point_forces(P, V), hand_forces(s, P, V), rtol=0,
                               atol=1e-13)
    # tension k (|d| - l) and the force's direction along the segment
    d = np.linalg.norm(np.diff(P, axis=0), axis=1)
    T = s.stiffness * (d - s.rest_lengths)
    Ts = s.tensions(P)
    np.testing.assert_allclose(Ts[-(s.n - 1):], T, rtol=1e-13, atol=1e-15)
    F, _ = s.segment_forces(P)
    np.testing.assert_allclose(np.linalg.norm(F, axis=1), np.abs(T), rtol=1e-12)


# -- dynamics residual and attitude ---------------------------------------------------------
@pytest.mark.parametrize("name", CASE_NAMES)
def test_dynamics_residual(name):
    case = get_case(name)
    s, fm = case.system, case.flatmap
    traj, ev = _traj(case)
    pts, yaws = traj.derivs(T_GRID)
    # the output points are reproduced exactly
    for q in fm.outputs:
        for k, key in enumerate(("p", "v", "acc", "jerk", "snap")):
            np.testing.assert_allclose(ev[key][:, q - 1], pts[q][k], rtol=0, atol=1e-12)
    # eqs. (2a), (2d): mbar p'' = springs + damping + gravity (+ R e3 thrust at robots)
    assert dynamics_residual(s, ev) < 1e-8
    # tensions as the spring law gives them from the positions; all stretched here
    np.testing.assert_allclose(ev["tension"], s.tensions(ev["p"]), rtol=1e-9, atol=1e-14)
    assert ev["tension"].min() > 0
    for r in s.robots:
        R = ev["robots"][r.name]
        Rm = R["R"]
        N = Rm.shape[0]
        # R in SO(3)
        np.testing.assert_allclose(np.einsum("nji,njk->nik", Rm, Rm),
                                   np.broadcast_to(np.eye(3), (N, 3, 3)), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(Rm), 1.0, atol=1e-12)
        # R e3 along the thrust vector, thrust = its norm, positive
        tv = R["thrust_vector"]
        assert np.all(R["thrust"] > 0)
        np.testing.assert_allclose(R["thrust"], np.linalg.norm(tv, axis=1), rtol=1e-12)
        np.testing.assert_allclose(Rm[:, :, 2] * R["thrust"][:, None], tv, rtol=0,
                                   atol=1e-12 * np.abs(tv).max())
        np.testing.assert_allclose(R["tilt"], np.arccos(Rm[:, 2, 2]), atol=1e-9)
        # yaw (Mellinger & Kumar, Z-X-Y): y_B is orthogonal to x_C = [cos psi, sin psi, 0]
        psi = yaws[r.name][0]
        np.testing.assert_allclose(R["yaw"], psi, atol=1e-14)
        np.testing.assert_allclose(R["yaw_rate"], yaws[r.name][1], atol=1e-14)
        xc = np.stack([np.cos(psi), np.sin(psi), 0 * psi], axis=1)
        np.testing.assert_allclose(np.einsum("ni,ni->n", Rm[:, :, 1], xc), 0, atol=1e-12)
        assert np.all(np.einsum("ni,ni->n", Rm[:, :, 0], xc) > 0)
        yaw_zxy = np.arctan2(-Rm[:, 0, 1], Rm[:, 1, 1])
        np.testing.assert_allclose(np.angle(np.exp(1j * (yaw_zxy - psi))), 0, atol=1e-12)
        # (2b): J alpha + omega x J omega = tau
        J = np.asarray(r.inertia)
        w, a = R["omega"], R["alpha"]
        np.testing.assert_allclose(J * a + np.cross(w, J * w), R["torque"], rtol=0,
                                   atol=1e-12 * (np.abs(R["torque"]).max() + 1e-9))


def test_evaluate_in_chunks_and_default_yaw():
    case = get_case("c1")
    fm = case.flatmap
    traj, _ = _traj(case)
    pts, yaws = traj.derivs(T_GRID)
    one, chunked = fm.evaluate(pts, yaws), fm.evaluate(pts, yaws, chunk=7)
    for k in ("p", "v", "acc", "jerk", "snap", "tension"):
        np.testing.assert_array_equal(one[k], chunked[k])
    for nm in one["robots"]:
        for k in one["robots"][nm]:
            np.testing.assert_array_equal(one["robots"][nm][k], chunked["robots"][nm][k])
    zero = fm.evaluate(pts)  # yaw defaults to 0: y_B orthogonal to the world's x axis
    for r in case.system.robots:
        R = zero["robots"][r.name]["R"]
        np.testing.assert_allclose(R[:, 0, 1], 0, atol=1e-14)  # x component of y_B
        np.testing.assert_allclose(zero["robots"][r.name]["thrust"],
                                   one["robots"][r.name]["thrust"], rtol=1e-13)


# -- derivatives against finite differences ---------------------------------------------------
@pytest.mark.parametrize("name", CASE_NAMES)
def test_derivatives_match_finite_differences(name):
    case = get_case(name)
    s, fm = case.system, case.flatmap
    h = 1e-3
    t0 = np.array([0.1, 0.7, 1.3])
    tt = (t0[None, :] + h * np.arange(-2, 3)[:, None]).ravel()  # (5*M,) stencil-major
    traj, _ = _traj(case, t=tt)
    ev = traj.evaluate(tt)
    M = len(t0)

    def stencil(x):
        return x.reshape((5, M) + x.shape[1:])

    def check(lower, exact, what):
        num = fd(stencil(lower), h)
        ex = stencil(exact)[2]
        scale = np.abs(ex).max() + 1e-6 * np.abs(lower).max()
        err = np.abs(num - ex).max()
        assert err < 2e-6 * scale, f"{what}: finite difference off by {err:.3g} (scale {scale:.3g})"

    for lo, hi in (("p", "v"), ("v", "acc"), ("acc", "jerk"), ("jerk", "snap")):
        check(ev[lo], ev[hi], f"d/dt {lo} vs {hi}")
    for r in s.robots:
        R = ev["robots"][r.name]
        Rm = stencil(R["R"])
        Rdot = fd(Rm, h)
        W = np.einsum("nji,njk->nik", Rm[2], Rdot)  # R^T R' = hat(omega)  (eq. 2c)
        w = stencil(R["omega"])[2]
        np.testing.assert_allclose(W, -np.transpose(W, (0, 2, 1)), atol=1e-7 * (1 + np.abs(w).max()))
        wfd = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
        assert np.abs(wfd - w).max() < 1e-7 * (1 + np.abs(w).max()), "omega vs R^T dR/dt"
        check(R["omega"], R["alpha"], "d/dt omega vs alpha")
        check(R["yaw"], R["yaw_rate"], "d/dt yaw vs yaw_rate")
        check(R["yaw_rate"], R["yaw_acc"], "d/dt yaw_rate vs yaw_acc")


# -- forward simulation with a model written here ---------------------------------------------
def _casadi_inputs(fm):
    """thrust (nR) and torque (3 nR) of the map as one CasADi Function of the Taylor
    coefficients (the same jets as ``evaluate``, compiled for speed in the ODE's RHS)."""
    y = ca.SX.sym("y", fm.symbolic_inputs())
    pts, yaws = fm.unpack(y)
    J = fm.jets(pts, yaws)
    outs = []
    for r in fm.system.robots:
        R = J["robots"][r.name]
        outs += [R["thrust"].c[0], R["torque"].c[0]]
    return ca.Function("u", [y], [ca.vertcat(*outs)])


def _pack(fm, traj, t):
    pts, yaws = traj.derivs([t])
    K = fm.order
    fact = np.array([math.factorial(k) for k in range(K + 1)])
    parts = [(pts[q][:, 0, :] / fact[:, None]).ravel() for q in fm.outputs]
    parts += [yaws[r.name][:, 0] / fact for r in fm.system.robots]
    return np.concatenate(parts)


@pytest.mark.parametrize("name", ["c1", "a2", "b", pytest.param("b_mirror", marks=pytest.mark.slow),
                                  pytest.param("c3", marks=pytest.mark.slow)])
def test_forward_simulation_tracks_outputs(name):
    """Integrate points + robots' attitude open loop with the map's thrust and torque: the
    output points follow their targets."""
    case = get_case(name)
    s, fm = case.system, case.flatmap
    t_eval = np.linspace(0.0, 1.0, 11)
    traj, ev = _traj(case, t=t_eval)
    u = _casadi_inputs(fm)
    robots = s.robots
    # the compiled inputs are the map's: compare with evaluate on the output grid
    for i, t in enumerate(t_eval):
        uu = np.asarray(u(_pack(fm, traj, t))).ravel()
        for j, r in enumerate(robots):
            R = ev["robots"][r.name]
            np.testing.assert_allclose(uu[4 * j], R["thrust"][i], rtol=1e-11)
            np.testing.assert_allclose(uu[4 * j + 1:4 * j + 4], R["torque"][i], rtol=1e-9,
                                       atol=1e-12 * np.abs(R["torque"]).max())
    n = s.n
    mb = mbar_of(s)
    Js = [np.asarray(r.inertia, float) for r in robots]

    def rhs(t, x):
        P = x[:3 * n].reshape(n, 3)
        V = x[3 * n:6 * n].reshape(n, 3)
        f = hand_forces(s, P, V)
        uu = np.asarray(u(_pack(fm, traj, t))).ravel()
        rot = []
        off = 6 * n
        for j, r in enumerate(robots):
            R = x[off:off + 9].reshape(3, 3)
            w = x[off + 9:off + 12]
            off += 12
            thrust, tau = uu[4 * j], uu[4 * j + 1:4 * j + 4]
            f[r.point - 1] += R[:, 2] * thrust
            J = Js[j]
            rot += [(R @ hat(w)).ravel(), (tau - np.cross(w, J * w)) / J]
        return np.concatenate([V.ravel(), (f / mb[:, None]).ravel()] + rot)

    x0 = [ev["p"][0].ravel(), ev["v"][0].ravel()]
    for r in robots:
        x0 += [ev["robots"][r.name]["R"][0].ravel(), ev["robots"][r.name]["omega"][0]]
    sol = solve_ivp(rhs, (0.0, 1.0), np.concatenate(x0), method="DOP853", rtol=1e-11,
                    atol=1e-12, t_eval=t_eval)
    assert sol.success, sol.message
    P = sol.y[:3 * n].T.reshape(-1, n, 3)
    out_err = max(np.abs(P[:, q - 1] - ev["p"][:, q - 1]).max() for q in fm.outputs)
    assert out_err < 1e-4, f"outputs drift {out_err:.3g} m"
    # and the rest of the state follows the map too (robots, attitude)
    assert np.abs(P - ev["p"]).max() < 1e-4
    off = 6 * n
    for r in robots:
        Rsim = sol.y[off:off + 9].T.reshape(-1, 3, 3)
        off += 12
        assert np.abs(Rsim - ev["robots"][r.name]["R"]).max() < 1e-5


# -- flat-output selection ------------------------------------------------------------------
def _anchor():
    return Anchor((0.0, 0.0, 0.0), 0.15, 10.0)


SELECTION_TABLE = [
    # id, system, class, default outputs, derivative order (torques)
    ("c1", lambda: get_case("c1").system, "c", (3, 4), 8),
    ("a7_r4_r7", lambda: get_case("a2").system, "a", (1, 5), 12),
    ("a1_n3", lambda: get_case("a1").system, "a", (1,), 8),
    ("b_n5_r2_r5", lambda: get_case("b").system, "b", (1, 3), 8),
    ("b_mirror_n5_r1_r4", lambda: get_case("b_mirror").system, "b", (3, 5), 8),
    ("b1_n4_r4", lambda: chain(4, {4: 0.03}), "b", (1,), 10),
    ("b1_n5_r1", lambda: chain(5, {1: 0.03}), "b", (5,), 12),
    ("c_n2", lambda: chain(2, {1: 0.03, 2: 0.03}), "c", (1, 2), 4),
    ("a_n2_r1_r2", lambda: chain(2, {1: 0.03, 2: 0.03}, anchor=_anchor()), "a", (1, 2), 4),
    ("c_n9_r1_r5_r9", lambda: get_case("c3").system, "c", None, None),
]


def _paper_outputs(system, scheme_pair=None):
    """The output set of Results 1-3 (Result 3 relaxed to pairs containing a robot)."""
    R = set(system.robot_points)
    n = system.n
    if scheme_pair is None:
        if system.anchor is not None or system.robot_at(1) is None:  # Results 1, 2
            return tuple(sorted({1} | {j + 1 for j in R if j < n}))
        return tuple(sorted({n} | {k - 1 for k in R if k > 1}))  # Result 2 mirrored
    i = scheme_pair
    return tuple(sorted({i, i + 1} | {j + 1 for j in R if i + 1 <= j < n}
                        | {k - 1 for k in R if 1 < k <= i}))


@pytest.mark.parametrize("row", SELECTION_TABLE, ids=[r[0] for r in SELECTION_TABLE])
def test_default_flat_outputs(row):
    _, build, cls, outputs, order = row
    s = build()
    fm = FlatMap(s)
    assert fm.class_ == cls == s.system_class
    assert len(fm.outputs) == len(s.robots)  # 4 nR flat outputs: 3 per point + one yaw each
    oracle = propagate_orders(s, fm.outputs)
    assert oracle is not None, f"outputs {fm.outputs} do not determine the state"
    if outputs is not None:
        assert tuple(fm.outputs) == outputs
        assert fm.order == order
    if cls == "c":
        pairs = [i for i in range(1, s.n) if i in fm.outputs and i + 1 in fm.outputs]
        assert any(_paper_outputs(s, i) == tuple(fm.outputs) for i in pairs)
        if s.n >= 4 and len([q for q in range(1, s.n + 1) if s.robot_at(q) is None]) >= 2:
            # Result 3 proper: a pair of consecutive points without robots
            assert any(s.robot_at(i) is None and s.robot_at(i + 1) is None for i in pairs)
    else:
        assert tuple(fm.outputs) == _paper_outputs(s)
    assert fm.order == oracle["torque"]
    assert fm.orders["torque"] == oracle["torque"]
    assert fm.orders["thrust"] == oracle["thrust"]
    assert fm.orders["position"] == oracle["position"]
    assert fm.orders["tension"] == oracle["tension"]
    # the chosen set is accepted when given explicitly
    assert tuple(FlatMap(s, fm.outputs).outputs) == tuple(fm.outputs)


@given(n=st.integers(4, 13), data=st.data())
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_default_class_c_pair_has_the_lowest_order(n, data):
    """Among the Result 3 pairs (two consecutive robot-free points), the default needs the
    lowest derivative order (the oracle's count), e.g. n = 11 on 1, 6, 11: (4, 5) needs 12,
    the middle of the first stretch (3, 4) would need 14."""
    inner = data.draw(st.sets(st.integers(2, n - 1), max_size=min(2, n - 4)))
    pts = sorted({1, n} | inner)
    s = chain(n, {p: 0.032 for p in pts})
    free = [i for i in range(1, n) if s.robot_at(i) is None and s.robot_at(i + 1) is None]
    if not free:
        return
    fm = FlatMap(s)
    orders = {i: propagate_orders(s, _paper_outputs(s, i))["torque"] for i in free}
    assert fm.order == min(orders.values())
    assert any(tuple(fm.outputs) == _paper_outputs(s, i) for i in free if orders[i] == fm.order)


def test_default_outputs_n11_three_robots():
    s = chain(11, {1: 0.032, 6: 0.032, 11: 0.032})
    fm = FlatMap(s)
    assert tuple(fm.outputs) == (4, 5, 7) and fm.order == 12


@pytest.mark.parametrize("outputs,order", [((1, 2), 12), ((2, 3), 10), ((3, 4), 8),
                                           ((4, 5), 10), ((5, 6), 12)])
def test_user_outputs_c1(outputs, order):
    """Every pair of consecutive points is flat for c1; order grows off-centre (oracle)."""
    s = get_case("c1").system
    fm = FlatMap(s, list(outputs))
    assert tuple(fm.outputs) == outputs
    assert fm.order == order == propagate_orders(s, outputs)["torque"]
    traj, ev = smooth_outputs(fm, get_case("c1").rest, np.linspace(0, 1, 11), amp=0.01)
    assert dynamics_residual(s, ev) < 1e-8


def test_reject_class_a_without_robot_on_last_point():
    s = chain(4, {2: 0.03}, anchor=_anchor())
    with pytest.raises(NotFlatError, match=r"last point 4"):
        FlatMap(s)


def test_reject_no_robots():
    s = chain(4, {})
    with pytest.raises(NotFlatError, match="no robots"):
        FlatMap(s)
    with pytest.raises(NotFlatError, match="no robots"):
        FlatMap(s, [1])


def test_reject_no_robot_at_an_end_and_no_anchor():
    s = chain(5, {3: 0.03})
    assert s.system_class is None
    with pytest.raises(NotFlatError, match="either end"):
        FlatMap(s)


@pytest.mark.parametrize("bad", [[2, 4], [3], [3, 4, 5], [1, 6], [3, 3], [4, 3, 2]])
def test_reject_non_flat_user_outputs_c1(bad):
    s = get_case("c1").system
    assert propagate_orders(s, tuple(sorted(bad))) is None or len(set(bad)) != len(bad)
    with pytest.raises(NotFlatError) as exc:
        FlatMap(s, bad)
    msg = str(exc.value)
    assert "not a flat set" in msg and "[3, 4]" in msg  # names the valid alternatives


def _small_topologies(nmax):
    for n in range(2, nmax + 1):
        for anch in (False, True):
            for k in range(1, n + 1):
                for rs in itertools.combinations(range(1, n + 1), k):
                    yield n, anch, rs


def test_output_sets_exhaustive_small():
    """For every topology of n <= 3 points and every set of nR points: the map accepts only
    sets that determine the state (oracle), with the oracle's derivative order; for the
    paper's classes it accepts all of them."""
    for n, anch, rs in _small_topologies(3):
        _compare_with_oracle(chain(n, {p: 0.03 for p in rs}, anchor=_anchor() if anch else None),
                             itertools.combinations(range(1, n + 1), len(rs)))


def _paper_sets(s):
    """The output sets Results 1-3 name for this topology (Result 3 relaxed to pairs that
    contain a robot), empty outside the paper's classes."""
    n, R = s.n, set(s.robot_points)
    cls = s.system_class
    if cls == "a":
        return {_paper_outputs(s)} if n in R else set()
    if cls == "b":
        return {_paper_outputs(s)}
    if cls == "c":
        return {_paper_outputs(s, i) for i in range(1, n)}
    return set()


def _compare_with_oracle(s, subsets):
    """Accepted sets determine the state (oracle) with the oracle's order; sets the paper
    names and the oracle confirms are accepted."""
    n, rs = s.n, set(s.robot_points)
    paper = _paper_sets(s)
    for sub in subsets:
        sub = tuple(sub)
        oracle = propagate_orders(s, sub)
        try:
            fm = FlatMap(s, list(sub))
        except NotFlatError:
            assert not (sub in paper and oracle is not None), (n, s.anchor is not None, rs, sub)
            continue
        assert oracle is not None, (n, s.anchor is not None, rs, sub)
        assert fm.order == oracle["torque"], (n, s.anchor is not None, rs, sub)


@st.composite
def topology_and_subset(draw):
    n = draw(st.integers(2, 8))
    robots = draw(st.sets(st.integers(1, n), min_size=1, max_size=min(n, 4)))
    anch = draw(st.booleans())
    s = chain(n, {p: 0.03 for p in robots}, anchor=_anchor() if anch else None)
    # a third of the time a set the paper names, a third one the oracle accepts, else any
    # set of nR points
    subsets = list(itertools.combinations(range(1, n + 1), len(robots)))
    pick = draw(st.sampled_from(["paper", "oracle", "any"]))
    if pick == "paper" and _paper_sets(s):
        return s, draw(st.sampled_from(sorted(_paper_sets(s))))
    if pick == "oracle":
        flat = [c for c in subsets if propagate_orders(s, c) is not None]
        if flat:
            return s, draw(st.sampled_from(flat))
    return s, draw(st.sampled_from(subsets))


@settings(max_examples=30, deadline=None)
@given(topology_and_subset())
def test_output_sets_random_against_oracle(sys_sub):
    s, sub = sys_sub
    _compare_with_oracle(s, [sub])


# -- hypothesis: random topologies ----------------------------------------------------------
@st.composite
def random_systems(draw):
    n = draw(st.integers(2, 10))
    cls = draw(st.sampled_from("abc"))
    inner = draw(st.sets(st.integers(1, n), max_size=3))
    if cls == "a":
        robots = {n} | inner
    elif cls == "b":
        end = draw(st.sampled_from([1, n]))
        other = n + 1 - end
        robots = {end} | (inner - {other})
    else:
        robots = {1, n} | inner
    mass = draw(st.floats(5e-4, 5e-3))
    rest = draw(st.floats(0.08, 0.25))
    stiff = draw(st.floats(3.0, 20.0))
    damp = draw(st.floats(0.0, 0.01))
    seed = draw(st.integers(0, 10 ** 6))
    anchor = Anchor((0.0, 0.0, 0.0), rest, stiff) if cls == "a" else None
    rng = np.random.default_rng(seed)
    s = CableSystem(masses=mass * rng.uniform(0.5, 1.5, n),
                    rest_lengths=rest * rng.uniform(0.7, 1.3, n - 1),
                    stiffness=stiff * rng.uniform(0.7, 1.3, n - 1),
                    damping=damp * rng.uniform(0.5, 1.5, n),
                    robots=[crazyflie(f"r{p}", p, float(rng.uniform(0.02, 0.05)))
                            for p in sorted(robots)],
                    anchor=anchor, gravity=G)
    # robots on a tilted straight line, every stretch between them 8% beyond rest
    u = np.array([1.0, rng.uniform(-0.5, 0.5), rng.uniform(0.2, 0.8)])
    u /= np.linalg.norm(u)
    if anchor is not None:
        base, first = np.zeros(3), 0
        arc = np.r_[0.0, np.cumsum(np.r_[anchor.rest_length, s.rest_lengths])]  # arc[q]
    else:
        first = min(robots)
        base = np.array([0.0, 0.0, 1.5])
        arc = np.r_[0.0, 0.0, np.cumsum(s.rest_lengths)]  # arc[q] from point 1
        arc = arc - arc[first]
    pos = {f"r{p}": base + 1.08 * arc[p] * u for p in robots}
    return s, pos


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_systems(), st.integers(0, 1000))
def test_random_topologies(sys_pos, seed):
    s, pos = sys_pos
    fm = FlatMap(s)
    # outputs: a flat set per scheme_for_outputs and the independent oracle, nR points
    assert scheme_for_outputs(s, fm.outputs) is not None
    assert len(fm.outputs) == len(s.robots)
    oracle = propagate_orders(s, fm.outputs)
    assert oracle is not None and fm.order == oracle["torque"]
    # statics: the rest shape held by the robots ...
    P0 = equilibrium_from_robots(s, pos, tension_min=0.0)
    weight = mbar_of(s) * s.gravity
    net = s.point_forces(P0, np.zeros_like(P0))
    free = [q - 1 for q in range(1, s.n + 1) if s.robot_at(q) is None]
    assert np.abs(net[free]).max(initial=0.0) < 1e-9 * weight.max()
    assert s.tensions(P0).min() > 0
    # ... is the map's static state for its output points
    stt = fm.static_state({q: P0[q - 1] for q in fm.outputs})
    Pst = stt["p"][0]
    assert np.abs(Pst - P0).max() < 1e-8
    ext = thrust_forces(s, stt)[0]
    res = s.point_forces(Pst, np.zeros_like(Pst), ext)
    assert np.abs(res).max() < 1e-9 * weight.max()
    total_thrust = ext.sum(axis=0)
    if s.anchor is None:  # the robots carry everything
        np.testing.assert_allclose(total_thrust, [0, 0, weight.sum()], atol=1e-9 * weight.sum())
    # a random smooth trajectory satisfies the dynamics
    t = np.linspace(0.0, 1.5, 13)
    traj, ev = smooth_outputs(fm, P0, t, amp=0.02, seed=seed)
    assert dynamics_residual(s, ev) < 1e-8


# -- the symbolic map ---------------------------------------------------------------------
@pytest.mark.parametrize("name", CASE_NAMES)
def test_casadi_function_matches_evaluate(name):
    case = get_case(name)
    s, fm = case.system, case.flatmap
    f = fm.casadi_function()
    t = np.array([0.0, 0.37, 1.21])
    traj, ev = _traj(case, t=t)
    for i, ti in enumerate(t):
        out = f(y=_pack(fm, traj, ti))
        thrust = np.asarray(out["thrust"]).ravel()
        cos_tilt = np.asarray(out["cos_tilt"]).ravel()
        omega2 = np.asarray(out["omega2"]).ravel()
        for j, r in enumerate(s.robots):
            R = ev["robots"][r.name]
            np.testing.assert_allclose(thrust[j], R["thrust"][i], rtol=1e-10)
            np.testing.assert_allclose(cos_tilt[j], R["R"][i, 2, 2], rtol=0, atol=1e-10)
            np.testing.assert_allclose(omega2[j], np.sum(R["omega"][i] ** 2), rtol=1e-10,
                                       atol=1e-12)
        np.testing.assert_allclose(np.asarray(out["tension"]).ravel(), ev["tension"][i],
                                   rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(np.asarray(out["points"]).ravel(), ev["p"][i].ravel(),
                                   rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", CASE_NAMES)
def test_parametric_system_matches_evaluate(name):
    """The map with the system's numbers as symbols (ParametricSystem, what the planner
    compiles) equals the numeric map once those symbols get the numbers; and other numbers
    (a heavier, stiffer cable) give other results."""
    from cableplan.flatness import ParametricSystem

    case = get_case(name)
    s, fm = case.system, case.flatmap
    ps = ParametricSystem(s)
    y = ca.SX.sym("y", fm.symbolic_inputs())
    pts, yaws = fm.unpack(y)
    J = fm.jets(pts, yaws, system=ps)
    rob = [J["robots"][r.name] for r in s.robots]
    segs = ([0] if s.anchor is not None else []) + list(range(1, s.n))
    f = ca.Function("pm", [y, ps.theta], [
        ca.vertcat(*[R["thrust"].c[0] for R in rob]),
        ca.vertcat(*[R["torque"].c[0] for R in rob]),
        ca.vertcat(*[J["tension"][g].c[0] for g in segs]),
        ca.vertcat(*[J["P"][q].c[0] for q in range(1, s.n + 1)])])
    t = np.array([0.0, 0.37, 1.21])
    traj, ev = _traj(case, t=t)
    theta = ps.values(s)
    for i, ti in enumerate(t):
        thrust, torque, tension, points = (np.asarray(v).ravel()
                                           for v in f(_pack(fm, traj, ti), theta))
        for j, r in enumerate(s.robots):
            R = ev["robots"][r.name]
            np.testing.assert_allclose(thrust[j], R["thrust"][i], rtol=1e-10)
            np.testing.assert_allclose(torque[3 * j:3 * j + 3], R["torque"][i], rtol=1e-8,
                                       atol=1e-12)
        np.testing.assert_allclose(tension, ev["tension"][i], rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(points, ev["p"][i].ravel(), rtol=0, atol=1e-10)
    other = s.with_cable(masses=1.3 * s.masses, stiffness=1.2 * s.stiffness)
    th2 = np.asarray(f(_pack(fm, traj, t[1]), ps.values(other))[0]).ravel()
    pts1, yaws1 = traj.derivs([t[1]])
    ev2 = FlatMap(other, outputs=fm.outputs).evaluate(pts1, yaws1)
    np.testing.assert_allclose(th2, [ev2["robots"][r.name]["thrust"][0] for r in s.robots],
                               rtol=1e-10)
    assert np.abs(th2 - [ev["robots"][r.name]["thrust"][1] for r in s.robots]).max() > 1e-4


def test_casadi_function_select():
    fm = get_case("c1").flatmap
    f = fm.casadi_function(select=["thrust", "tension"])
    assert f.n_out() == 2 and f.name_out() == ["thrust", "tension"]
    assert f.size1_out(0) == 2 and f.size1_out(1) == 5
    assert f.size1_in(0) == fm.symbolic_inputs() == 3 * 9 * 2 + 9 * 2
