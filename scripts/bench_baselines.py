#!/usr/bin/env python
"""Planner baselines side by side, timed in one run: flatness planner vs multiple shooting.

    python scripts/bench_baselines.py [--repeats 3] [--ms-repeats 2] [--out results]

Problems (rest to rest, the same limits for both planners):

* ``c1``: problems/c1_rest_to_rest.yaml (Table I cable, two Crazyflies, 1.5 m in 6 s over a
  sphere; thrust, tilt, tension, obstacle, floor, separation, body-rate limits);
* ``a``: problems/a1_circle.yaml's anchored cable, its output p1 moved a quarter turn
  ([0.46, 0, 0.5] -> [0, 0.46, 0.5]) in 4 s;
* ``b``: problems/b_paper.yaml's cable, both robots 0.5 m along y in 10 s.

For each: cableplan's flatness planner (``Planner(problem).solve(warm=False)``: compiled
derivatives from the cache, and ``compile: false``, interpreted) and direct multiple shooting
(cableplan.baselines.multiple_shooting: states = every point's position and velocity, thrust
vectors as controls, RK4, intervals of 0.1 s with 10 RK4 steps; interpreted CasADi, IPOPT with
the exact Hessian).  Medians of repeats of the solve alone (builds reported apart), the
iterations, and the dynamic consistency of each result flown in cableplan's closed-loop
simulator (output RMS against the plan).  Also the minimum-snap outputs without constraints
through the exact map and the limits they violate (``plan.dense_check``).  Writes
results/baselines.md and results/baselines.json.  The machine is shared (2 cores, other
agents working): compare ratios within this run.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import time
from pathlib import Path

import yaml

from cableplan.baselines import MinSnapReference, MultipleShooting, ShootingReference
from cableplan.plan import dense_check
from cableplan.planner import Planner
from cableplan.problem import parse_problem
from cableplan.sim import simulate

ROOT = Path(__file__).resolve().parent.parent
FAMILIES = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
UNITS = {"thrust": "N", "tilt": "rad", "tension": "N", "collision": "m", "separation": "m",
         "floor": "m", "body_rate": "rad/s"}


def _load(name):
    return yaml.safe_load((ROOT / "problems" / name).read_text())


def problems() -> dict:
    c1 = _load("c1_rest_to_rest.yaml")
    a = _load("a1_circle.yaml")
    a["name"] = "a_quarter_turn"
    a["task"] = {"duration": 4.0, "start": {"points": {1: [0.46, 0.0, 0.5]}},
                 "goal": {"points": {1: [0.0, 0.46, 0.5]}}}
    b = _load("b_paper.yaml")
    b["name"] = "b_rest_to_rest"
    b["task"] = {"duration": 10.0,
                 "start": {"robots": {"cf1": [0.6, 0.0, 1.2], "cf2": [1.4, 0.0, 1.2]}},
                 "goal": {"robots": {"cf1": [0.6, 0.5, 1.2], "cf2": [1.4, 0.5, 1.2]}}}
    return {"c1": c1, "a": a, "b": b}


def with_compile(d, flag):
    d = copy.deepcopy(d)
    d.setdefault("solver", {})["compile"] = flag
    return parse_problem(d)


def flatness(d, compile_flag, repeats):
    prob = with_compile(d, compile_flag)
    t0 = time.perf_counter()
    planner = Planner(prob)
    build = time.perf_counter() - t0
    plan = planner.solve(warm=False)  # first solve: warms caches (not timed in the median)
    times, iters = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan = planner.solve(warm=False)
        times.append(time.perf_counter() - t0)
        iters.append(plan.info.get("iterations"))
    sim = simulate(plan)
    return {"build_s": build, "solve_s_median": statistics.median(times), "solve_s": times,
            "iterations": iters[-1], "success": plan.success, "status": plan.status,
            "compiled": plan.info.get("compiled_derivatives"),
            "check": {k: plan.info["check"][k] for k in FAMILIES},
            "sim_output_rms_m": sim.summary["output_rms_m"],
            "sim_robot_tracking_rms_m": sim.summary["robot_tracking_rms_m"],
            "sim_diverged": sim.diverged}


def shooting(d, repeats, substeps=10, interval=0.1):
    prob = parse_problem(d)
    N = int(round(prob.duration / interval))
    ms = MultipleShooting(prob, intervals=N, substeps=substeps)
    times, res = [], None
    for _ in range(repeats):
        res = ms.solve()
        times.append(res.solve_time_s)
    sim = simulate(ShootingReference(ms, res))
    return {"build_s": ms.build_time_s, "solve_s_median": statistics.median(times),
            "solve_s": times, "iterations": res.iterations, "success": res.success,
            "status": res.status, "intervals": N, "substeps": substeps,
            "variables": res.info["nx"], "constraints": res.info["ng"],
            "sim_output_rms_m": sim.summary["output_rms_m"],
            "sim_robot_tracking_rms_m": sim.summary["robot_tracking_rms_m"],
            "sim_diverged": sim.diverged, "sim_reason": sim.reason}


def minsnap(d):
    prob = parse_problem(d)
    ref = MinSnapReference(prob)
    chk = dense_check(ref, samples=4000)
    return {"violations": {k: chk[k] for k in FAMILIES}, "binding": chk["binding"],
            "finite": chk["finite"]}


def write_md(out: Path, data: dict):
    L = ["# Planner baselines (one run, this machine)", "",
         f"`python scripts/bench_baselines.py` ({data['machine']}, {data['date']}; load "
         f"average at the end {data['loadavg']}). Shared 2-core machine: compare the ratios "
         "within this run. Solve times are medians of "
         f"{data['repeats']} (flatness) and {data['ms_repeats']} (multiple shooting) solves "
         "from the same initial point; builds apart.", "",
         "| problem | method | solve s (median) | iterations | build s | success | closed-loop "
         "output RMS (mm) | multiple shooting / flatness (compiled / interpreted) |",
         "|---|---|---|---|---|---|---|---|"]
    for name, r in data["problems"].items():
        ms = r["multiple_shooting"]
        for key, label in (("flatness_compiled", "flatness, compiled derivatives"),
                           ("flatness_interpreted", "flatness, interpreted"),
                           ("multiple_shooting", f"multiple shooting (N = {ms['intervals']}, "
                                                 f"{ms['substeps']} RK4/interval)")):
            v = r[key]
            sp = ""
            if key == "multiple_shooting":
                fc, fi = r["flatness_compiled"], r["flatness_interpreted"]
                t_ms = ms["solve_s_median"]
                sp = (f"{t_ms / fc['solve_s_median']:.0f}x / {t_ms / fi['solve_s_median']:.0f}x "
                      f"time, {ms['iterations'] / max(1, fc['iterations']):.1f}x iterations")
            div = " (diverged)" if v["sim_diverged"] else ""
            L.append(f"| {name} | {label} | {v['solve_s_median']:.3f} | {v['iterations']} | "
                     f"{v['build_s']:.2f} | {v['success']} | "
                     f"{1e3 * v['sim_output_rms_m']:.4f}{div} | {sp} |")
    L += ["", "Closed-loop output RMS: the plan flown in cableplan's simulator (Lee control, "
          "1 ms), the flat outputs against the plan's. The flatness plan carries its exact "
          "feed-forward (thrust vector, body rates, angular acceleration); the multiple-shooting "
          "plan has piecewise-constant thrust vectors and no attitude (zero body-rate "
          "feed-forward), and its RK4 states are an approximation of the dynamics.",
          "", "Multiple shooting states the same thrust, tilt, tension, obstacle (robots, points "
          "and segment midpoints), floor and separation limits at its nodes; it cannot state "
          "the body-rate limit (no attitude in the translational model).", "",
          "## Minimum snap without constraints", "",
          "Flat outputs from start to goal as one degree-7 minimum-snap polynomial (rest at "
          "both ends), pushed through the exact map; largest violation of each limit on 4000 "
          "instants (0 = met):", "",
          "| problem | " + " | ".join(f"{k} ({UNITS[k]})" for k in FAMILIES) + " | binding |",
          "|---|" + "---|" * (len(FAMILIES) + 1)]
    for name, r in data["problems"].items():
        v = r["min_snap"]["violations"]
        L.append(f"| {name} | " + " | ".join(f"{v[k]:.3g}" for k in FAMILIES) +
                 f" | {r['min_snap']['binding'] or '-'} |")
    (out / "baselines.md").write_text("\n".join(L) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ms-repeats", type=int, default=2)
    ap.add_argument("--only", nargs="*", default=None, help="problem names (c1, a, b)")
    ap.add_argument("--out", default=str(ROOT / "results"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = {"problems": {}, "repeats": args.repeats, "ms_repeats": args.ms_repeats,
            "machine": f"{platform.machine()}, Python {platform.python_version()}",
            "date": time.strftime("%Y-%m-%d")}
    for name, d in problems().items():
        if args.only and name not in args.only:
            continue
        r = {"flatness_compiled": flatness(d, True, args.repeats),
             "flatness_interpreted": flatness(d, False, args.repeats),
             "multiple_shooting": shooting(d, args.ms_repeats),
             "min_snap": minsnap(d)}
        data["problems"][name] = r
        fc, fi, ms = r["flatness_compiled"], r["flatness_interpreted"], r["multiple_shooting"]
        print(f"{name}: flatness {fc['solve_s_median']:.3f} s ({fc['iterations']} it.), "
              f"interpreted {fi['solve_s_median']:.3f} s; multiple shooting "
              f"{ms['solve_s_median']:.2f} s ({ms['iterations']} it., {ms['status']}); "
              f"ratio {ms['solve_s_median'] / fc['solve_s_median']:.0f}x; min-snap binding: "
              f"{r['min_snap']['binding']}")
    data["loadavg"] = [round(v, 2) for v in os.getloadavg()]
    (out / "baselines.json").write_text(json.dumps(data, indent=1, default=float))
    write_md(out, data)
    print(f"wrote {out / 'baselines.md'}")


if __name__ == "__main__":
    main()
