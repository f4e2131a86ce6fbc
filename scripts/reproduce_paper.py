#!/usr/bin/env python
"""Reproduce the paper's simulations (a1, b) and validation tests (A, B) with cableplan.

One command, everything computed on this machine (about 2-4 minutes on 2 cores):

    python scripts/reproduce_paper.py [--out results] [--quick]

Writes results/paper_reproduction.md (tables, the paper's numbers beside), .json, and the
figures paper_a1_error.png, paper_b_error.png, paper_testA_error.png.

* a1 (n = 3, one robot, anchored; problems/a1_circle.yaml's cable, the paper gives none): the
  output p1 on the circle r = 0.460 m at 0.08 Hz for three revolutions, the system started on
  the circle at rest (the paper's initial velocity error).
* b (n = 5, robots on 2 and 5): the paper's initial state; rest length and stiffness (common to
  the segments, 5 g per point as problems/b_paper.yaml) are fitted so that this state is the
  rest shape; both outputs (p1, p3) move 0.5 m along y by a quintic in 60 s; robot 5 starts
  1 cm off (the paper's initial error; its size is not given).
* Each is flown in cableplan's closed-loop simulator with the robots' references from
  (i) the exact flatness map (jets) and (ii) the paper's method, the chain with low-pass
  filtered numerical differentiation (cableplan.baselines.numdiff), for several filter
  bandwidths; the output error's RMS with the initial error (the paper's protocol), after it
  has decayed, and without it (the references' own quality).
* Tests A and B: the outputs p3, p4 of the Table I cable (two Crazyflies) planned with
  cableplan (Gaussian rest-to-rest moves, 3D figure eight; narrow / wide = robots 0.3 / 0.5 m
  apart), the planned robot trajectories replayed on a finer cable (same length, mass and
  stiffness, 26 and 51 points), and the average output error beside the paper's Table.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import platform
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from cableplan import FlatMap  # noqa: E402
from cableplan.baselines import (NumDiffReference, OutputReference, StartAtRest,  # noqa: E402
                                 circle_path, quintic_path, refine_cable, replay)
from cableplan.equilibrium import equilibrium_from_robots  # noqa: E402
from cableplan.planner import Planner  # noqa: E402
from cableplan.problem import load_problem, parse_problem  # noqa: E402
from cableplan.sim import simulate  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CUTOFFS = (10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0)   # rad/s, N of N s/(s+N)
HEADLINE_CUTOFF = 100.0                               # Simulink's PID derivative default
PAPER_B_STATE = np.array([[0.6, 0, 0.697], [0.6, 0, 1.2], [0.75, 0, 0.7193],
                          [1.251, 0, 0.7193], [1.4, 0, 1.2]])
# Table II of the paper (average ||p_sim - p_meas|| in m), tests A and B
PAPER_TABLE = {"A narrow slow": (0.044, 0.038), "A narrow fast": (0.071, 0.057),
               "A wide slow": (0.037, 0.029), "A wide fast": (0.050, 0.041),
               "B narrow": (0.030, 0.014), "B wide": (0.027, 0.021)}
PAPER_SPEED = {"slow": 1.70, "fast": 2.60}             # paper's max UAV speed, m/s


def rms(x):
    return float(np.sqrt(np.mean(np.asarray(x) ** 2))) if np.size(x) else float("nan")


def err_stats(res, after: float):
    e = np.linalg.norm(res.output_error, axis=-1)
    return {"rms_m": rms(e), "rms_after_m": rms(e[res.t > after]), "max_m": float(e.max()),
            "diverged": bool(res.diverged), "reason": res.reason}


def fly(ref, after, initial_error=None, start_at_rest=False):
    r = StartAtRest(ref) if start_at_rest else ref
    return simulate(r, initial_error=initial_error)


def compare(ref, after, protocol: dict, cutoffs):
    """Exact map vs numerical differentiation: with the paper's initial error and without."""
    out, runs = {}, {}
    refs = [("exact", ref)] + [(f"numdiff N={N:g}", NumDiffReference(ref, cutoff=N))
                               for N in cutoffs]
    for name, R in refs:
        t0 = time.perf_counter()
        paper = fly(R, after, **protocol)
        nominal = fly(R, after)
        out[name] = {"paper_protocol": err_stats(paper, after),
                     "no_initial_error": err_stats(nominal, after),
                     "wall_s": time.perf_counter() - t0}
        if name != "exact":
            out[name]["filter"] = R.describe()
        runs[name] = paper
        print(f"  {name:18s} paper-protocol RMS {out[name]['paper_protocol']['rms_m']:.3e} m,"
              f" after {after:g} s {out[name]['paper_protocol']['rms_after_m']:.3e} m,"
              f" no initial error {out[name]['no_initial_error']['rms_m']:.3e} m")
    return out, runs


def error_figure(runs, names, title, path):
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    for name in names:
        r = runs[name]
        e = r.output_error[:, 0]  # the first output point
        for k, ax in enumerate(axes):
            ax.plot(r.t, 1e3 * e[:, k], lw=1.0, label=name)
    for k, ax in enumerate(axes):
        ax.set_ylabel(f"e_{'xyz'[k]} [mm]")
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- a1 ------------------------------------------------------------------------------------
def run_a1(cutoffs, revolutions):
    prob = load_problem(ROOT / "problems" / "a1_circle.yaml")
    fm = prob.flatmap
    f, r = 0.08, 0.460
    T = revolutions / f
    p1 = np.asarray(prob.start["points"][1], float)
    ref = OutputReference(fm, {1: circle_path(p1 - [r, 0, 0], r, f)}, T, problem=prob)
    print(f"a1: circle r = {r} m, {f} Hz, {revolutions} revolutions ({T:g} s)")
    res, runs = compare(ref, min(2.0, revolutions - 1.0) / f, {"start_at_rest": True}, cutoffs)
    # the product's own path: the planner's plan of problems/a1_circle.yaml, flown nominally
    plan = Planner(prob).solve()
    sim = simulate(plan)
    product = {"plan_success": plan.success, "solve_time_s": plan.info.get("solve_time_s"),
               "sim_output_rms_m": sim.summary["output_rms_m"]}
    return {"system": _system_dict(prob.system), "duration_s": T, "radius_m": r,
            "frequency_Hz": f, "methods": res, "planner": product}, runs


# -- b -------------------------------------------------------------------------------------
def fit_b_cable():
    """Common rest length and stiffness for which the paper's initial state is a rest shape."""
    s0 = load_problem(ROOT / "problems" / "b_paper.yaml").system
    rob = {"cf1": PAPER_B_STATE[1], "cf2": PAPER_B_STATE[4]}

    def res(x):
        s = s0.with_cable(rest_lengths=np.full(4, x[0]), stiffness=np.full(4, x[1]))
        return (equilibrium_from_robots(s, rob) - PAPER_B_STATE)[[0, 2, 3]].ravel()

    fit = least_squares(res, [0.5, 10.0])
    l, k = float(fit.x[0]), float(fit.x[1])
    s = s0.with_cable(rest_lengths=np.full(4, l), stiffness=np.full(4, k))
    P = equilibrium_from_robots(s, rob)
    return s, P, {"rest_length_m": l, "stiffness_N_per_m": k,
                  "max_distance_to_paper_state_m": float(np.abs(P - PAPER_B_STATE).max())}


def run_b(cutoffs):
    s, P, fit = fit_b_cable()
    fm = FlatMap(s)
    T = 60.0
    d = [0.0, 0.5, 0.0]
    ref = OutputReference(fm, {q: quintic_path(P[q - 1], d, T) for q in fm.outputs}, T)
    offset = [0.0, 0.01, 0.0]
    print(f"b: fitted l = {fit['rest_length_m']:.5f} m, k = {fit['stiffness_N_per_m']:.3f} N/m "
          f"(paper state within {1e3 * fit['max_distance_to_paper_state_m']:.2f} mm); "
          f"outputs {fm.outputs} move {d} m in {T:g} s")
    res, runs = compare(ref, 30.0, {"initial_error": {"robot_offset": {"cf2": offset}}},
                        cutoffs)
    return {"system": _system_dict(s), "fit": fit, "outputs": list(fm.outputs),
            "initial_error_robot5_m": offset, "duration_s": T, "methods": res}, runs


def _system_dict(s):
    out = {"n": s.n, "masses_kg": s.masses.tolist(), "rest_lengths_m": s.rest_lengths.tolist(),
           "stiffness_N_per_m": s.stiffness.tolist(), "damping_Ns_per_m": s.damping.tolist(),
           "robots": {r.name: r.point for r in s.robots}}
    if s.anchor is not None:
        out["anchor"] = {"rest_length_m": s.anchor.rest_length,
                         "stiffness_N_per_m": s.anchor.stiffness}
    return out


# -- tests A and B -------------------------------------------------------------------------
def test_problem(kind, width, speed=None):
    """The paper's Test A / B outputs on the Table I cable, robots 0.3 / 0.5 m apart."""
    d = yaml.safe_load((ROOT / "problems" / "c1_rest_to_rest.yaml").read_text())
    d = copy.deepcopy(d)
    for key in ("obstacles", "clearance"):
        d["constraints"].pop(key, None)
    d.pop("objective", None)
    sep = {"narrow": 0.3, "wide": 0.5}[width]
    d["name"] = f"test_{kind}_{width}" + (f"_{speed}" if speed else "")
    d["task"] = {"start": {"robots": {"cf1": [0.0, -sep / 2, 1.0], "cf2": [0.0, sep / 2, 1.0]}}}
    if kind == "A":
        C = {"slow": 1.0, "fast": 0.75}[speed]
        t0 = 3.0
        d["task"]["duration"] = 2 * t0
        d["task"]["path"] = {"type": "gaussian", "amplitude": [1.5, 0.0, 0.0], "t0": t0,
                             "width": C}
    else:
        w = 0.125
        Az = {"narrow": 0.010, "wide": 0.015}[width]
        d["task"]["duration"] = 2 * math.pi / w
        d["task"]["path"] = {"type": "figure8", "amplitude": [0.75, 0.75, Az], "omega": w}
    d["constraints"]["robot_separation_min"] = min(0.25, 0.8 * sep)
    return parse_problem(d)


def run_tests(per_segment=(5, 10), dt=1e-3):
    rows = {}
    traces = {}
    cases = [("A", w, v) for w in ("narrow", "wide") for v in ("slow", "fast")]
    cases += [("B", w, None) for w in ("narrow", "wide")]
    for kind, width, speed in cases:
        label = f"{kind} {width}" + (f" {speed}" if speed else "")
        prob = test_problem(kind, width, speed)
        t0 = time.perf_counter()
        plan = Planner(prob).solve()
        t_plan = time.perf_counter() - t0
        t = np.arange(0.0, plan.duration + 0.5 * dt, dt)
        S = plan.sample(t)
        coarse = prob.system
        held_pts = [r.point for r in coarse.robots]

        def held(q):
            def f(tt):
                Sq = plan.sample(tt)
                return Sq["p"][:, q - 1], Sq["v"][:, q - 1]
            return f

        row = {"plan_success": plan.success, "plan_status": plan.status,
               "plan_time_s": t_plan, "duration_s": plan.duration,
               "robot_speed_max_m_s": float(max(np.linalg.norm(S["v"][:, q - 1], axis=-1).max()
                                                for q in held_pts)),
               "robot_distance_m": float(np.linalg.norm(S["p"][0, 0] - S["p"][0, -1])),
               "fine": {}}
        # the replay on the planning cable itself: the plan's dynamic consistency
        rc = replay(coarse, {q: held(q) for q in held_pts}, t)
        row["replay_same_cable_max_m"] = float(np.abs(rc.P - S["p"]).max())
        for m in per_segment:
            fine, idx = refine_cable(coarse, m)
            hf = {int(idx[q - 1]): held(q) for q in held_pts}
            t1 = time.perf_counter()
            rf = replay(fine, hf, t)
            ev = {q: rf.P[:, idx[q - 1] - 1] - S["p"][:, q - 1] for q in prob.flatmap.outputs}
            e = {q: np.linalg.norm(v, axis=-1) for q, v in ev.items()}
            row["fine"][str(fine.n)] = {
                "mean_e_m": {str(q): float(v.mean()) for q, v in e.items()},
                "max_e_m": {str(q): float(v.max()) for q, v in e.items()},
                "rest_e_m": {str(q): float(v[0]) for q, v in e.items()},
                "dynamic_max_m": {str(q): float(np.linalg.norm(v - v[0], axis=-1).max())
                                  for q, v in ev.items()},
                "replay_wall_s": time.perf_counter() - t1}
            if label == "A narrow fast" and m == per_segment[0]:
                traces = {"t": t, "e": e, "n": fine.n}
        f0 = row["fine"][str((coarse.n - 1) * per_segment[0] + 1)]["mean_e_m"]
        print(f"  Test {label:14s} plan {plan.status} ({t_plan:.1f} s); mean |e3| "
              f"{f0['3']:.4f} m, |e4| {f0['4']:.4f} m; max robot speed "
              f"{row['robot_speed_max_m_s']:.2f} m/s")
        rows[label] = row
    return rows, traces


def tests_figure(tr, path):
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for q, e in tr["e"].items():
        ax.plot(tr["t"], 1e3 * e, label=f"||p{q}(fine, n={tr['n']}) - p{q}(plan)||")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[mm]")
    ax.set_title("Test A narrow fast: planned robot paths replayed on a finer cable")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- report --------------------------------------------------------------------------------
def _mm(v):
    return f"{1e3 * v:.4g}" if v is not None and np.isfinite(v) else "diverged"


def method_table(res, after_label):
    lines = ["| references from | RMS, paper protocol (mm) | RMS " + after_label +
             " (mm) | max (mm) | RMS without initial error (mm) | ratio to exact (no init. "
             "error) |", "|---|---|---|---|---|---|"]
    ex = res["exact"]["no_initial_error"]["rms_m"]
    for name, v in res.items():
        p, n = v["paper_protocol"], v["no_initial_error"]
        ratio = "1" if name == "exact" else (f"{n['rms_m'] / ex:.0f}x" if not n["diverged"]
                                             else "diverged")
        pr = _mm(p["rms_m"]) if not p["diverged"] else "diverged"
        pa = _mm(p["rms_after_m"]) if not p["diverged"] else "diverged"
        nn = _mm(n["rms_m"]) if not n["diverged"] else "diverged"
        lines.append(f"| {name} | {pr} | {pa} | {_mm(p['max_m'])} | {nn} | {ratio} |")
    return lines


def best_numdiff(res, key):
    best = None
    for name, v in res.items():
        if name == "exact" or v[key]["diverged"]:
            continue
        if best is None or v[key]["rms_m"] < res[best][key]["rms_m"]:
            best = name
    return best


def _ratio_sentence(methods) -> str:
    ex = methods["exact"]["no_initial_error"]["rms_m"]
    hd = methods[f"numdiff N={HEADLINE_CUTOFF:g}"]["no_initial_error"]["rms_m"]
    bn = best_numdiff(methods, "no_initial_error")
    be = methods[bn]["no_initial_error"]["rms_m"]
    return (f"exact map {_mm(ex)} mm RMS; numerical differentiation {_mm(hd)} mm at "
            f"N = {HEADLINE_CUTOFF:g} ({hd / ex:.0f}x), {_mm(be)} mm at its best ({bn}, "
            f"{be / ex:.0f}x)")


def write_report(out: Path, data: dict):
    a1, b, tests = data["a1"], data["b"], data["tests"]
    L = ["# Reproduction of the paper's results", "",
         f"Generated by `python scripts/reproduce_paper.py` on this machine "
         f"({data['machine']}, {data['date']}; {data['wall_s']:.0f} s in all). The paper is "
         "*Manipulation of Elasto-Flexible Cables with Single or Multiple UAVs* (Gabellieri, "
         "Teeuwen, Shen, Franchi); its simulations show error plots only, so the simulation "
         "rows have no paper number beside them; its Table of Tests A and B does.", "",
         "Closed loop: cableplan's simulator (full cable + quadrotor dynamics, RKMK4 at 1 ms, "
         "Lee geometric control with the references' feed-forward). Two ways of computing the "
         "robots' references from the same desired outputs:", "",
         "- **exact**: cableplan's flatness map on jets (exact derivatives of every order);",
         "- **numdiff N=...**: the paper's method (`cableplan.baselines.numdiff`): the chain "
         "of eqs. (1), (2a), (2d) with every derivative of a computed quantity (next point, "
         "thrust vector, body frame, body rate) from a first-order filtered derivative "
         "N s/(s+N), Tustin at 1 kHz, cascaded (the flat outputs' own derivatives exact). "
         f"N = {HEADLINE_CUTOFF:g} rad/s is Simulink's PID-block default filter coefficient.",
         "", "## a1: one robot, anchored cable, output on a circle", "",
         f"n = 3, problems/a1_circle.yaml's cable (the paper gives no parameters), output p1 on "
         f"the circle r = {a1['radius_m']} m at {a1['frequency_Hz']} Hz for "
         f"{a1['duration_s']:g} s (three revolutions), started on the circle at rest (the "
         "paper's initial velocity error). Error of p1 against the circle:", ""]
    L += method_table(a1["methods"], "after two revolutions")
    L += ["", "Without the initial error: " + _ratio_sentence(a1["methods"]) + ". "
          "Larger N amplifies rounding in the cascaded differences (the angular "
          "acceleration needs four of them), so the error stops falling and then diverges. "
          "With the paper's initial error, the first revolutions are dominated by the transient "
          "that both methods share (same RMS over the whole run within a factor of a few); "
          "after two revolutions it has decayed and the ratio approaches the references' own.",
          "", f"cableplan's own path (the planner's plan of problems/a1_circle.yaml, starting and "
          f"ending at rest): solved {a1['planner']['plan_success']}, closed-loop output RMS "
          f"{_mm(a1['planner']['sim_output_rms_m'])} mm.", "",
          "![a1 error](paper_a1_error.png)", "",
          "## b: two robots, free end", "",
          f"n = 5, robots on 2 and 5, outputs p{b['outputs'][0]} and p{b['outputs'][1]}. "
          "The paper's initial state (p1 [0.6, 0, 0.697], pR2 [0.6, 0, 1.2], p3 [0.75, 0, "
          "0.7193], p4 [1.251, 0, 0.7193], pR5 [1.4, 0, 1.2]) is the rest shape of a cable "
          f"with 5 g per point, rest length {b['fit']['rest_length_m']:.5f} m and stiffness "
          f"{b['fit']['stiffness_N_per_m']:.3f} N/m per segment (fitted here; within "
          f"{1e3 * b['fit']['max_distance_to_paper_state_m']:.2f} mm of the paper's numbers), "
          f"damping 0.003 N s/m. Quintic move of both outputs by 0.5 m along y in 60 s; robot "
          f"5 starts {1e3 * b['initial_error_robot5_m'][1]:g} mm off along y (the paper's "
          "initial error, size not given).", ""]
    L += method_table(b["methods"], "after 30 s")
    L += ["", "Without the initial error: " + _ratio_sentence(b["methods"]) + ". "
          "With the initial error the 60 s run is dominated by its transient, the same for "
          "both; after 30 s it has decayed and the ratio is the references' own.",
          "", "![b error](paper_b_error.png)", "",
          "## Tests A and B: the lumped model against a finer cable", "",
          "The paper fed the measured robot trajectories to its 6-point model and compared the "
          "outputs with the measured cable (its error mixes model, sensor and tracking errors). "
          "Here the outputs p3, p4 of the Table I cable are planned by cableplan (Test A: x = "
          "x0 - 1.5 (exp(-(t-3)^2/C) - exp(-9/C)), C = 1 s slow, 0.75 s fast, 6 s; Test B: "
          "(0.75 sin 2wt, 0.75 sin wt, Az sin wt), w = 0.125 rad/s, Az = 0.010 / 0.015 m, one "
          "period 50.3 s; narrow / wide: robots 0.3 / 0.5 m apart along y, moving along x), and "
          "the planned robot trajectories are replayed on a finer cable: each segment split "
          "into springs in series (same rest length and stiffness), the cable's mass spread "
          "uniformly along it, damping per unit mass kept (`cableplan.baselines.replay`). The "
          "error is the distance between the fine cable's point at the place of p3 (p4) and "
          "the plan's p3 (p4), averaged over the test, as the paper's e-bar.", ""]
    fine_keys = list(next(iter(tests.values()))["fine"])
    hdr = "| test | paper e3 / e4 (m) | " + " | ".join(
        f"n = {k}: e3 / e4 (m)" for k in fine_keys) + \
        " | at rest (t = 0), n = " + fine_keys[0] + " (m) | max change from rest, n = " + \
        fine_keys[0] + " (m) | max robot speed (m/s) | replay on the 6-point cable, max (m) |"
    L += [hdr, "|" + "---|" * (6 + len(fine_keys))]
    for label, row in tests.items():
        pe = PAPER_TABLE[label]
        cells = [f"{row['fine'][k]['mean_e_m']['3']:.4f} / {row['fine'][k]['mean_e_m']['4']:.4f}"
                 for k in fine_keys]
        r0 = row["fine"][fine_keys[0]]["rest_e_m"]
        dy = row["fine"][fine_keys[0]]["dynamic_max_m"]
        sp = label.split()[-1]
        ps = f", paper {PAPER_SPEED[sp]:.2f}" if sp in PAPER_SPEED else ""
        ok = "" if row["plan_success"] else f" (plan: {row['plan_status']})"
        L.append(f"| {label}{ok} | {pe[0]:.3f} / {pe[1]:.3f} | " + " | ".join(cells) +
                 f" | {r0['3']:.4f} / {r0['4']:.4f} | {dy['3']:.4f} / {dy['4']:.4f} | "
                 f"{row['robot_speed_max_m_s']:.2f}{ps} | "
                 f"{row['replay_same_cable_max_m']:.1e} |")
    L += ["", "Reading: the lumped 6-point model's discretization error alone is the n = 26 / 51 "
          "columns (where they agree, the finer cable has converged); a large part of it is "
          "already there at rest (t = 0: the coarse model hangs its end masses on the robots, "
          "the continuous cable spreads them along the span); the column *max change from "
          "rest* is the largest |e(t) - e(0)| (vector), the part the motion adds. The paper's "
          "measured errors also "
          "contain motion-capture, robot-tracking and identification errors and its real "
          "cable's bending stiffness; they are larger. The last column replays the plan on the "
          "planning cable itself: the plan is dynamically consistent to that level. Test A's "
          "stated C values give lower robot speeds than the paper reports (its formula or units "
          "may differ); Test B's x amplitude is not given in the paper (0.75 m used), and its "
          "narrow/wide is read as both the robot spacing and the stated Az.", "",
          "![Test A error](paper_testA_error.png)", ""]
    (out / "paper_reproduction.md").write_text("\n".join(L) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "results"))
    ap.add_argument("--quick", action="store_true",
                    help="fewer filter bandwidths, one revolution, 26-point cable only")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cutoffs = (10.0, 100.0, 1000.0) if args.quick else CUTOFFS
    a1, runs_a1 = run_a1(cutoffs, 1 if args.quick else 3)
    error_figure(runs_a1, ["exact", f"numdiff N={HEADLINE_CUTOFF:g}", "numdiff N=10"],
                 "a1: output error, started on the circle at rest", out / "paper_a1_error.png")
    b, runs_b = run_b(cutoffs)
    error_figure(runs_b, ["exact", f"numdiff N={HEADLINE_CUTOFF:g}", "numdiff N=10"],
                 "b: error of p1, robot 5 started 1 cm off", out / "paper_b_error.png")
    print("Tests A and B (planned on the 6-point Table I cable, replayed on finer cables)")
    tests, tr = run_tests(per_segment=(5,) if args.quick else (5, 10))
    tests_figure(tr, out / "paper_testA_error.png")
    data = {"a1": a1, "b": b, "tests": tests, "wall_s": time.perf_counter() - t0,
            "machine": f"{platform.machine()}, {platform.python_version()}",
            "date": time.strftime("%Y-%m-%d")}
    (out / "paper_reproduction.json").write_text(json.dumps(data, indent=1, default=float))
    write_report(out, data)
    print(f"wrote {out / 'paper_reproduction.md'} ({data['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
