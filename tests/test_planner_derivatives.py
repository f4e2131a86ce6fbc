"""The planner's own constraint derivatives (cableplan/planner/derivatives.py) against CasADi's
automatic differentiation of the whole NLP graph, compiled and interpreted."""
from __future__ import annotations

import copy
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import yaml

from cableplan.plan import Plan
from cableplan.planner import Planner
from cableplan.problem import load_problem, parse_problem

ROOT = Path(__file__).resolve().parents[1]


def _raw(name):
    return yaml.safe_load((ROOT / "problems" / f"{name}.yaml").read_text())


def _compiled(name, d=None):
    """A shipped problem (or ``d``) with solver.compile: true (wait for gcc; cached)."""
    d = copy.deepcopy(d or _raw(name))
    d.setdefault("solver", {})["compile"] = True
    return parse_problem(d)


def _point(pl, seed):
    """A random decision vector near the initial guess, and the parameter vector."""
    rng = np.random.default_rng(seed)
    prob = pl.problem
    start = pl.rest_outputs(prob.start)
    goal = pl.rest_outputs(prob.goal) if prob.goal is not None else None
    T = prob.duration
    _, C0 = pl._guess(start, goal, T)
    x = pl._pack(C0, T) + 0.02 * rng.standard_normal(pl.nx)
    P = pl._params(start, goal or {q: C0[q][-1] for q in pl.outputs}, T)
    ref = np.zeros(pl.nlp["p"].numel() - P.size - 1 - len(prob.system.robots) - pl.theta.size)
    p = np.concatenate([P, [1.0], np.zeros(len(prob.system.robots)), ref, pl.theta])
    return x, p


def _compile_o0(monkeypatch, build, key, name):
    """A per-instant Hessian compiled here, waiting for gcc, without optimization (-O0: its
    own cache entry; what is checked is the generated code, not the optimizer)."""
    from cableplan import compiled as cc
    monkeypatch.setattr(cc, "FLAGS", ("-O0",) + cc.FLAGS[1:])
    return cc.compile_functions("cableplan_hessian", lambda: [build()], key=key,
                                names=[name])[name]


def _free_point(pl, seed):
    """A random (x, s) near the guess of a free-duration planner at T = 2 s, s = 1/1.7 away
    from the parameters' 1/T, and the parameter vector."""
    prob = pl.problem
    start, goal = pl.rest_outputs(prob.start), pl.rest_outputs(prob.goal)
    T = 2.0
    _, C0 = pl._guess(start, goal, T)
    pl.set_scale(C0, start, goal, T)
    x = pl._pack(C0, T) + 0.02 * np.random.default_rng(seed).standard_normal(pl.nx)
    p = pl.parameters(start, goal, np.full(len(prob.system.robots), 0.3), T)
    return np.concatenate([x, [1.0 / 1.7]]), p


def _ad(pl):
    X, Pp, g = pl.nlp["x"], pl.nlp["p"], pl.nlp["g"]
    return ca.Function("ad", [X, Pp], [g, ca.jacobian(g, X)])


def _waypoint_problem():
    d = _raw("c1_rest_to_rest")
    d["task"]["waypoints"] = [{"t": 3.0, "point": 3, "position": [0.75, -0.3, 0.8]}]
    return _compiled(None, d)


@pytest.mark.parametrize("which", ["c1_rest_to_rest", "a1_circle", "waypoints"])
def test_jacobian_matches_casadi_ad(which):
    prob = _waypoint_problem() if which == "waypoints" else _compiled(which)
    pl = Planner(prob)
    assert pl.derivs.compiled  # a C compiler is on every machine we test on
    f = ca.Function("ours", [pl.nlp["x"], pl.nlp["p"]],
                    [pl.derivs.g, pl.derivs.jac, pl.derivs.jac_s])
    ad = _ad(pl)
    X, Pp, g = pl.nlp["x"], pl.nlp["p"], pl.nlp["g"]
    ad_s = ca.Function("ad_s", [X, Pp], [ca.jacobian(g, Pp)[:, pl.npar - 1]])  # s = 1/T
    for seed in range(2):
        x, p = _point(pl, seed)
        g1, J1, Js1 = (np.asarray(ca.densify(v)) for v in f(x, p))
        g2, J2 = (np.asarray(ca.densify(v)) for v in ad(x, p))
        Js2 = np.asarray(ca.densify(ad_s(x, p)))
        assert np.all(np.isfinite(J1))
        assert np.abs(Js2).max() > 0.0
        np.testing.assert_allclose(g1, g2, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(J1, J2, rtol=1e-9, atol=1e-9 * np.abs(J2).max())
        np.testing.assert_allclose(Js1, Js2, rtol=1e-9, atol=1e-9 * np.abs(Js2).max())
    if which == "a1_circle":
        # B-spline support: an instant sees only degree + 1 control points per coordinate
        assert pl.derivs.w < pl.nx
        assert pl.derivs.jac.nnz() < 0.5 * pl.ng * pl.nx


def test_interpreted_derivatives_equal_compiled():
    d = _raw("c1_rest_to_rest")
    d.setdefault("solver", {})["compile"] = False
    slow = Planner(parse_problem(d))
    fast = Planner(_compiled("c1_rest_to_rest"))
    assert not slow.derivs.compiled and fast.derivs.compiled
    x, p = _point(fast, 3)
    a = ca.Function("a", [slow.nlp["x"], slow.nlp["p"]], [slow.derivs.jac])(x, p)
    b = ca.Function("b", [fast.nlp["x"], fast.nlp["p"]], [fast.derivs.jac])(x, p)
    np.testing.assert_allclose(np.asarray(ca.densify(a)), np.asarray(ca.densify(b)),
                               rtol=1e-12, atol=1e-12)


def test_lagrangian_curvature_matches_casadi_hessian():
    pl = Planner(_compiled("c1_rest_to_rest"))
    x, p = _point(pl, 1)
    rng = np.random.default_rng(5)
    lam = np.zeros(pl.ng)
    for k in (3, 40, 77):  # multipliers at three instants, as at an SQP iterate
        lam[k * pl.m:(k + 1) * pl.m] = rng.standard_normal(pl.m)
    X, Pp, g = pl.nlp["x"], pl.nlp["p"], pl.nlp["g"]
    H_ad = np.asarray(ca.Function("h", [X, Pp], [ca.hessian(ca.dot(ca.DM(lam), g), X)[0]])(x, p))
    nout, nR = len(pl.outputs), len(pl.problem.system.robots)
    Y = np.asarray(pl.Ytau_fun(x, p))
    H = pl.derivs.curvature(Y, p[pl.npar - 1], p[6 * nout:6 * nout + nR], pl.theta, lam)
    np.testing.assert_allclose(H, H_ad, rtol=1e-8, atol=1e-9 * np.abs(H_ad).max())


def test_numbers_are_parameters_of_the_generated_code():
    """Changing the cable's and the obstacle's numbers reuses the compiled library (one per
    topology) and the new numbers reach it (same rows as CasADi's graph of the new problem)."""
    base = Planner(_compiled("c1_rest_to_rest"))
    d = copy.deepcopy(_raw("c1_rest_to_rest"))
    d["cable"]["stiffness"] = [1.2 * k for k in d["cable"]["stiffness"]]
    d["cable"]["mass"] = 1.5e-3
    d["robots"][0]["mass"] = 0.035
    ob = d["constraints"]["obstacles"][0]
    ob["center"] = [0.7, 0.1, 0.5]
    ob["radius"] = 0.1
    d["constraints"]["clearance"] = {"robot": 0.12, "cable": 0.03}
    edited = Planner(_compiled(None, d))
    assert edited.derivs.library == base.derivs.library is not None
    assert edited.derivs.compiled
    assert not np.allclose(edited.theta, base.theta)
    x, p = _point(edited, 2)
    g_ours = np.asarray(ca.Function("g", [edited.nlp["x"], edited.nlp["p"]],
                                    [edited.derivs.g])(x, p)).ravel()
    # independent: the numeric flatness map of the edited system (its numbers are plain
    # floats there) at the collocation instants, and the sphere rows written out here
    Cm = np.asarray(edited.C_fun(x, p[:edited.npar]))
    coeffs = {q: Cm[:, 3 * i:3 * i + 3] for i, q in enumerate(edited.outputs)}
    T = 1.0 / p[edited.npar - 1]
    prob = edited.problem
    S = Plan(prob, edited.basis, coeffs, T).sample(edited.tau * T)
    G = g_ours[:edited.m * edited.N].reshape(edited.N, edited.m)
    fam = np.array(edited.row_family)
    thrust = np.stack([S["robots"][r.name]["thrust"] for r in prob.system.robots], axis=1)
    np.testing.assert_allclose(G[:, fam == "thrust"], thrust, rtol=1e-9)
    np.testing.assert_allclose(G[:, fam == "tension"], S["tension"], rtol=1e-9, atol=1e-12)
    sphere = G[:, fam == "collision"][:, :prob.system.n]  # the cable points come first
    margin = 8e-3  # the obstacle rows' margin (ObstacleConstraint.margin, documented)
    cl = np.array([0.12 if prob.system.robot_at(q) else 0.03 for q in range(1, 7)]) + margin
    want = ((S["p"] - np.array([0.7, 0.1, 0.5])) ** 2).sum(-1) - (0.1 + cl) ** 2
    np.testing.assert_allclose(sphere, want, rtol=1e-9, atol=1e-12)
    g_base = np.asarray(ca.Function("g", [base.nlp["x"], base.nlp["p"]], [base.derivs.g])(
        x, np.concatenate([p[:p.size - base.theta.size], base.theta]))).ravel()
    assert np.abs(g_ours - g_base).max() > 1e-3  # the numbers do change the rows


def test_auto_compiles_in_the_background_and_switches(tmp_path, monkeypatch):
    """compile: auto with an empty cache: the first solve runs interpreted while gcc runs in
    the background; once the library is there, the same planner switches to it."""
    import time

    monkeypatch.setenv("CABLEPLAN_CACHE", str(tmp_path))
    monkeypatch.setenv("CABLEPLAN_BACKGROUND_COMPILE", "1")
    pl = Planner(load_problem(ROOT / "problems" / "c1_rest_to_rest.yaml"))
    assert pl.problem.solver["compile"] == "auto"
    assert pl.derivs.pending and not pl.derivs.compiled
    first = pl.solve()
    assert first.success and first.info["compiled_derivatives"] is False
    t0 = time.monotonic()
    while not pl.derivs.library_ready():
        assert time.monotonic() - t0 < 300, "background compile did not finish"
        time.sleep(0.5)
    again = pl.solve(warm=False)
    assert again.success and again.info["compiled_derivatives"] is True
    assert again.info["snap"] == pytest.approx(first.info["snap"], rel=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == [Path(pl.derivs.library).name]
    # a new planner of the same topology loads it directly
    assert Planner(load_problem(ROOT / "problems" / "c1_rest_to_rest.yaml")).derivs.compiled


def test_free_duration_jacobian_matches_casadi_ad():
    """The free-duration NLP (s = 1/T one more variable, see planner/mintime.py) uses the
    compiled per-instant Jacobian with the column of s; the interpreted planner's solver uses
    CasADi's AD of the graph.  Both at a point off the guess, s included."""
    from cableplan.planner.mintime import _free_solver
    d = _raw("c1_min_time")
    out = {}
    for compiled in (True, False):
        dd = copy.deepcopy(d)
        dd.setdefault("solver", {})["compile"] = compiled
        pl = Planner(parse_problem(dd))
        assert pl.derivs.compiled is compiled
        jac = _free_solver(pl).get_function("nlp_jac_g")
        x, p = _free_point(pl, 5)
        out[compiled] = [np.asarray(ca.densify(v)) for v in jac(x, p)]
    (g1, J1), (g2, J2) = out[True], out[False]
    assert J1.shape == (pl.ng, pl.nx + 1)
    assert np.abs(J2[:, -1]).max() > 1.0  # the rows do depend on s
    np.testing.assert_allclose(g1, g2, rtol=1e-11, atol=1e-12 * np.abs(g2).max())
    np.testing.assert_allclose(J1, J2, rtol=1e-9, atol=1e-9 * np.abs(J2).max())


def _lagrangian_hessian_ad(pl):
    X, Pp = pl.nlp["x"], pl.nlp["p"]
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", pl.nlp["g"].sparsity())
    L = lf * pl.nlp["f"] + ca.dot(lg, pl.nlp["g"])
    return ca.Function("h_ad", [X, Pp, lf, lg], [ca.triu(ca.hessian(L, X)[0])])


@pytest.mark.parametrize("which,weights,compiled", [
    ("c1_rest_to_rest", {}, True),
    ("c1_rest_to_rest", {"formation": 2.0, "thrust": 0.5}, False),
    ("b_paper", {"jerk": 3.0}, False),  # robots not outputs: the jerk through the chain
    ("a1_circle", {"thrust": 1.0}, False),
])
def test_exact_hessian_matches_casadi_ad(which, weights, compiled, monkeypatch):
    """The exact-Hessian solver's hess_lag (cableplan/planner/hessian.py: per-instant second
    derivatives of the rows and the objective's nonlinear terms, plus the quadratic terms'
    Hessian) equals CasADi's Hessian of the whole NLP's Lagrangian, interpreted and compiled;
    with the formation and thrust terms, whose Hessian goes through the flatness map too."""
    d = copy.deepcopy(_raw(which))
    d.setdefault("objective", {}).update(weights)
    d.setdefault("solver", {})["compile"] = False
    pl = Planner(parse_problem(d))
    eh = pl.exact_hessian
    assert not eh.compiled and eh.function() is None  # compile: false, CasADi's Hessian
    ours = eh.interpreted()
    ad = _lagrangian_hessian_ad(pl)
    x, p = _point(pl, 4)
    rng = np.random.default_rng(9)
    p[pl.npar] = 0.37  # the snap scale
    p[pl.npar + 1:pl.npar + 1 + len(pl.problem.system.robots)] = 0.3  # hover thrusts
    if pl._form_resid is not None:
        nref = pl.form_ref.numel()
        p[pl.npar + 1 + len(pl.problem.system.robots):][:nref] = 0.1 * rng.standard_normal(nref)
    lam = rng.standard_normal(pl.ng)
    H1 = np.asarray(ca.densify(ours(x, p, 0.8, lam)))
    H2 = np.asarray(ca.densify(ad(x, p, 0.8, lam)))
    assert np.abs(H2).max() > 0 and np.all(np.isfinite(H1))
    np.testing.assert_allclose(H1, H2, rtol=1e-8, atol=1e-10 * np.abs(H2).max())
    # the objective's part alone (lam_g = 0): the formation/thrust curvature is there
    H1f = np.asarray(ca.densify(ours(x, p, 1.0, 0 * lam)))
    H2f = np.asarray(ca.densify(ad(x, p, 1.0, 0 * lam)))
    np.testing.assert_allclose(H1f, H2f, rtol=1e-8, atol=1e-10 * np.abs(H2f).max())

    if not compiled:
        return
    # the compiled per-instant Hessian (built here directly, waiting for gcc) gives the same;
    # compiled without optimization (-O0, its own cache entry: gcc -O1 takes a minute on
    # this library, and what is checked is the generated code, not the optimizer)
    hk = _compile_o0(monkeypatch, eh._instant, eh.key, eh.name)
    H3 = np.asarray(ca.densify(eh._assemble(hk)(x, p, 0.8, lam)))
    np.testing.assert_allclose(H3, H1, rtol=1e-12, atol=1e-12 * np.abs(H1).max())


def test_exact_hessian_solver_uses_the_compiled_library_once_cached(monkeypatch):
    """Once the per-instant Hessian's library is in the cache, a planner's exact-Hessian
    solver uses it (compile auto; the solvers are keyed by it).  The libraries are compiled
    here, without optimization (-O0: their own cache entries, gcc -O1 takes a minute on the
    Hessian's), so the test does not depend on what other tests built before it."""
    from cableplan import compiled as cc
    monkeypatch.setattr(cc, "FLAGS", ("-O0",) + cc.FLAGS[1:])
    d = _raw("c1_rest_to_rest")
    d.setdefault("solver", {})["compile"] = True  # the constraint derivatives' library
    pl = Planner(parse_problem(d))
    assert pl.derivs.compiled
    eh = pl.exact_hessian
    cc.compile_functions("cableplan_hessian", lambda: [eh._instant()], key=eh.key,
                         names=[eh.name])
    d["solver"]["compile"] = "auto"
    pl2 = Planner(parse_problem(d))
    s = pl2.solver("exact")
    assert pl2.exact_hessian.compiled and pl2.exact_hessian.library
    assert s is pl2.solver("exact")


@pytest.mark.parametrize("weights", [{}, {"formation": 2.0}, {"jerk": 3.0}])
def test_free_duration_exact_hessian_matches_casadi_ad(weights, monkeypatch):
    """The free-duration NLP's hess_lag (s = 1/T a variable: the per-instant Hessian in the
    instant's Taylor coefficients and s, cableplan.planner.hessian_free) equals CasADi's
    Hessian of that NLP's Lagrangian in (x, s), interpreted (and compiled, without the
    formation and jerk terms), the row and column of s included; with a thrust term (its weight
    depends on s) there is none."""
    d = copy.deepcopy(_raw("c1_min_time"))
    d.setdefault("objective", {}).update(weights)
    d.setdefault("solver", {})["compile"] = False
    pl = Planner(parse_problem(d))
    from cableplan.planner.mintime import free_hessian
    eh = free_hessian(pl)
    assert eh.function() is None  # compile: false, CasADi's Hessian
    ours = eh.interpreted()
    # the free NLP as mintime._free_solver builds it: s from the parameters to the variables
    X, pp, f, g = pl.nlp["x"], pl.nlp["p"], pl.nlp["f"], pl.nlp["g"]
    nx, i = pl.nx, pl.npar - 1
    Xe, pe = ca.MX.sym("Xe", nx + 1), ca.MX.sym("pe", pp.numel())
    fe, ge = ca.Function("fg", [X, pp], [f, g])(Xe[:nx], ca.vertcat(pe[:i], Xe[nx],
                                                                     pe[i + 1:]))
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", ge.numel())
    ad = ca.Function("h_ad", [Xe, pe, lf, lg],
                     [ca.triu(ca.hessian(lf * fe + ca.dot(lg, ge), Xe)[0])])
    xe, p = _free_point(pl, 6)
    rng = np.random.default_rng(10)
    p[pl.npar] = 0.37  # the snap scale
    if pl._form_resid is not None:
        nref = pl.form_ref.numel()
        p[pl.npar + 1 + len(pl.problem.system.robots):][:nref] = 0.1 * rng.standard_normal(nref)
    lam = rng.standard_normal(pl.ng)
    H1 = np.asarray(ca.densify(ours(xe, p, 0.8, lam)))
    H2 = np.asarray(ca.densify(ad(xe, p, 0.8, lam)))
    assert H1.shape == (nx + 1, nx + 1) and np.abs(H2[:, -1]).max() > 1.0
    np.testing.assert_allclose(H1, H2, rtol=1e-8, atol=1e-10 * np.abs(H2).max())
    np.testing.assert_allclose(H1[:, -1], H2[:, -1], rtol=1e-8,
                               atol=1e-10 * np.abs(H2[:, -1]).max())
    d["objective"]["thrust"] = 0.5
    assert free_hessian(Planner(parse_problem(d))).function() is None
    if weights:
        return
    # compiled (-O0, its own cache entry: gcc takes about 20 s on it), the same numbers
    hk = _compile_o0(monkeypatch, eh.instant, eh.key, eh.name)
    H3 = np.asarray(ca.densify(eh.assemble(hk)(xe, p, 0.8, lam)))
    np.testing.assert_allclose(H3, H1, rtol=1e-12, atol=1e-12 * np.abs(H1).max())


def test_warm_sqp_hessian_with_the_jerk_term_matches_casadi_ad():
    """The warm-start SQP's objective Hessian with the jerk term (the rest by CasADi, the
    jerk term instant by instant, objective.JerkHessian, interpreted here) equals CasADi's
    Hessian of the whole objective; on b_paper, whose robots are not flat outputs."""
    from cableplan.planner.callbacks import LagrangianHessian
    d = copy.deepcopy(_raw("b_paper"))
    d.setdefault("objective", {})["jerk"] = 3.0
    d.setdefault("solver", {})["compile"] = False
    pl = Planner(parse_problem(d))
    cb = LagrangianHessian(pl)
    assert cb.jerk is not None and cb.jerk.function() is None  # compile: false
    x, p = _point(pl, 4)
    p[pl.npar] = 0.37  # the snap scale
    X, Pp = pl.nlp["x"], pl.nlp["p"]
    ad = np.asarray(ca.Function("h", [X, Pp], [ca.hessian(pl.nlp["f"], X)[0]])(x, p))
    ours = np.asarray(cb.Hf(x, p)) + np.asarray(cb.jerk.assemble(False)(x, p))
    assert np.abs(ad).max() > 0
    np.testing.assert_allclose(ours, ad, rtol=1e-8, atol=1e-10 * np.abs(ad).max())
