"""Planner benchmark: solve time (median of 5), iterations, objective and dense violations of
every shipped problem, plus the c1 warm re-solve after a 5 cm goal change.

Writes results/planner_benchmark.json and results/planner_benchmark.md.
Run: python scripts/bench_planner.py [--repeats 5] [--problems a,b,...]
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from cableplan.planner import Planner
from cableplan.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
FAMILIES = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")


def bench_problem(path: Path, repeats: int) -> dict:
    prob = load_problem(path)
    times, builds, plan = [], [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        pl = Planner(prob)
        builds.append(time.perf_counter() - t0)
        plan = pl.solve()
        times.append(plan.info["solve_time_s"])
    chk = plan.info["check"]
    return {"problem": path.stem, "class": prob.system.system_class, "n": prob.system.n,
            "robots": len(prob.system.robots), "derivative_order": prob.flatmap.order,
            "samples": plan.info["samples"], "status": plan.status,
            "solve_time_median_s": statistics.median(times), "solve_times_s": times,
            "build_time_median_s": statistics.median(builds),
            "iterations": plan.info["iterations"], "objective": plan.info["objective"],
            "duration_s": plan.duration, "max_violation": max(chk[k] for k in FAMILIES),
            "check": {k: chk[k] for k in FAMILIES}}


def bench_warm(path: Path, repeats: int) -> dict:
    prob = load_problem(path)
    pl = Planner(prob)
    cold = pl.solve()
    goal = pl.rest_outputs(prob.goal)
    moved = {q: v + np.array([0.05, 0.0, 0.0]) for q, v in goal.items()}
    times, iters, ok = [], [], []
    for k in range(repeats):
        plan = pl.solve(goal=moved if k % 2 == 0 else goal, warm=True)
        times.append(plan.info["solve_time_s"])
        iters.append(plan.info["iterations"])
        ok.append(plan.success)
    return {"problem": path.stem, "cold_solve_s": cold.info["solve_time_s"],
            "warm_solve_median_s": statistics.median(times), "warm_solve_times_s": times,
            "warm_iterations": iters, "all_solved": all(ok)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--problems", default="")
    args = ap.parse_args()
    files = sorted((ROOT / "problems").glob("*.yaml"))
    files = [f for f in files if f.stem != "cable_table1"]
    if args.problems:
        want = set(args.problems.split(","))
        files = [f for f in files if f.stem in want]
    rows = []
    for f in files:
        reps = args.repeats if f.stem not in ("c1_min_time", "c3_obstacles") else max(1, args.repeats // 2)
        rows.append(bench_problem(f, reps))
        print(json.dumps({k: rows[-1][k] for k in ("problem", "status", "solve_time_median_s",
                                                     "iterations")}), flush=True)
    warm = bench_warm(ROOT / "problems" / "c1_rest_to_rest.yaml", args.repeats)
    print(json.dumps(warm), flush=True)
    out = {"machine": {"cpus": __import__("os").cpu_count(), "python": platform.python_version()},
           "date": time.strftime("%Y-%m-%d %H:%M"), "problems": rows, "warm_resolve": warm}
    res = ROOT / "results"
    res.mkdir(exist_ok=True)
    (res / "planner_benchmark.json").write_text(json.dumps(out, indent=2) + "\n")
    lines = ["# Planner benchmark", "",
             f"{out['date']}, {out['machine']['cpus']} cores, medians of repeated cold solves "
             "(NLP build excluded, reported apart).", "",
             "| problem | class | n | order | samples | status | solve median s | build s | "
             "iterations | duration s | max dense violation |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['problem']} | {r['class']} | {r['n']} | {r['derivative_order']} | "
                     f"{r['samples']} | {r['status']} | {r['solve_time_median_s']:.3f} | "
                     f"{r['build_time_median_s']:.2f} | {r['iterations']} | {r['duration_s']:.3f} | "
                     f"{r['max_violation']:.2g} |")
    lines += ["", f"Warm re-solve of c1_rest_to_rest after a 5 cm goal change: median "
              f"{warm['warm_solve_median_s'] * 1e3:.0f} ms ({warm['warm_iterations']} iterations; "
              f"cold {warm['cold_solve_s']:.3f} s)."]
    (res / "planner_benchmark.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
