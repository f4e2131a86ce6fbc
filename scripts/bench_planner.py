"""Planner benchmark: solve time (median of 5), iterations, objective and dense violations of
every shipped problem, plus the c1 warm re-solve after a 5 cm goal change.

Writes results/planner_benchmark.json and results/planner_benchmark.md.
Run: python scripts/bench_planner.py [--repeats 5] [--problems a,b,...]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from cableplan.planner import Planner
from cableplan.problem import parse_problem

ROOT = Path(__file__).resolve().parents[1]
FAMILIES = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")


def _load(path: Path, compile_mode):
    d = yaml.safe_load(path.read_text())
    d.setdefault("solver", {})["compile"] = compile_mode
    return parse_problem(d, source=str(path))


def bench_problem(path: Path, repeats: int, interpreted: bool) -> dict:
    prob = _load(path, True)  # wait for gcc: the cache is empty at the start of the benchmark
    t0 = time.perf_counter()
    Planner(prob)
    first_build = time.perf_counter() - t0
    times, builds, walls, plan = [], [], [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        pl = Planner(prob)  # includes the guide: rest shapes, front end, segment choice
        builds.append(time.perf_counter() - t0)
        plan = pl.solve()
        walls.append(time.perf_counter() - t0)
        times.append(plan.info["solve_time_s"])
    vm, vm_durations = [], []
    if interpreted:
        prob_vm = _load(path, False)
        for _ in range(repeats):
            t0 = time.perf_counter()
            p_vm = Planner(prob_vm).solve()
            vm.append(time.perf_counter() - t0)
            vm_durations.append(p_vm.duration)
    chk = plan.info["check"]
    return {"problem": path.stem, "class": prob.system.system_class, "n": prob.system.n,
            "robots": len(prob.system.robots), "derivative_order": prob.flatmap.order,
            "samples": plan.info["samples"], "segments": plan.info.get("segments"),
            "status": plan.status, "verdict": plan.info.get("verdict"),
            "optimal": plan.info.get("optimal"),
            "attempts": [a["strategy"] for a in plan.info.get("attempts", [])],
            "solve_time_median_s": statistics.median(times), "solve_times_s": times,
            "wall_median_s": statistics.median(walls), "wall_times_s": walls,
            "interpreted_wall_median_s": statistics.median(vm) if vm else None,
            "interpreted_durations_s": vm_durations,
            "build_time_median_s": statistics.median(builds),
            "first_build_with_compile_s": first_build,
            "iterations": plan.info["iterations"], "objective": plan.info["objective"],
            "duration_s": plan.duration, "max_violation": max(chk[k] for k in FAMILIES),
            "shorter_check": plan.info.get("shorter_check"),
            "check": {k: chk[k] for k in FAMILIES}}


def bench_warm(path: Path, repeats: int) -> dict:
    prob = _load(path, True)
    pl = Planner(prob)
    cold = pl.solve()
    prepare = pl.prepare_warm()
    goal = pl.rest_outputs(prob.goal)
    moved = {q: v + np.array([0.05, 0.0, 0.0]) for q, v in goal.items()}
    times, totals, iters, ok, methods = [], [], [], [], []
    for k in range(repeats + 1):
        t0 = time.perf_counter()
        plan = pl.solve(goal=moved if k % 2 == 0 else goal, warm=True)
        total = time.perf_counter() - t0
        if k == 0:  # the first one (after prepare_warm) is reported apart
            first = {"solve_s": plan.info["solve_time_s"], "total_s": total}
            continue
        times.append(plan.info["solve_time_s"])
        totals.append(total)
        iters.append(plan.info["iterations"])
        methods.append(plan.info["method"])
        ok.append(plan.success)
    return {"problem": path.stem, "cold_solve_s": cold.info["solve_time_s"],
            "warm_solve_median_s": statistics.median(times), "warm_solve_times_s": times,
            "warm_total_median_s": statistics.median(totals),
            "first_warm": first, "prepare_warm_s": prepare, "warm_iterations": iters,
            "methods": methods,
            "all_solved": all(ok)}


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
    os.environ["CABLEPLAN_CACHE"] = tempfile.mkdtemp(prefix="cableplan-bench-")
    for f in files:
        slow = f.stem in ("c3_obstacles", "c1_min_time")
        hard = f.stem in ("a7_sideways", "c3_thin_cylinder")  # tens of seconds each
        reps = 1 if hard else (args.repeats if not slow else max(1, args.repeats // 2))
        # c1_min_time: interpreted too, to show the same duration whatever the derivatives
        rows.append(bench_problem(f, reps, interpreted=not hard))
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
             f"{out['date']}, {out['machine']['cpus']} cores, medians of repeated cold solves.  "
             "*wall s*: `Planner(problem)` (the NLP build and the guide: rest shapes, the "
             "collision-free front end, the segment choice) plus `solve()`, with the "
             "constraint Jacobian compiled to C (cached); *solve s*: `solve()` alone; "
             "*interpreted wall s*: the same with solver.compile false; *first build s*: "
             "`Planner(problem)` including gcc on an empty cache (once per topology).", "",
             "| problem | class | n | order | segments | samples | status | wall s | solve s | "
             "interpreted wall s | first build s | iterations | duration s | "
             "max dense violation | attempts |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        vm = (f"{r['interpreted_wall_median_s']:.2f}"
              if r["interpreted_wall_median_s"] is not None else "-")
        status = r["status"] if len(r["status"]) < 60 else r["status"][:57] + "..."
        lines.append(f"| {r['problem']} | {r['class']} | {r['n']} | {r['derivative_order']} | "
                     f"{r['segments']} | {r['samples']} | {status} | {r['wall_median_s']:.2f} | "
                     f"{r['solve_time_median_s']:.2f} | {vm} | "
                     f"{r['first_build_with_compile_s']:.1f} | {r['iterations']} | "
                     f"{r['duration_s']:.4f} | {r['max_violation']:.2g} | "
                     f"{len(r['attempts'])} |")
    mt = [r for r in rows if r["problem"] == "c1_min_time"]
    if mt:
        r = mt[0]
        sc = r["shorter_check"] or {}
        lines += ["", f"c1_min_time (free duration): {r['duration_s']:.6f} s compiled; "
                  f"interpreted runs: {', '.join(f'{d:.6f}' for d in r['interpreted_durations_s'])}"
                  f" s; shorter check at {sc.get('duration_s', float('nan')):.4f} s: "
                  f"{'feasible' if sc.get('feasible') else 'no plan found'} "
                  f"({sc.get('status')})."]
    lines += ["", f"Warm re-solve of c1_rest_to_rest after a 5 cm goal change (alternating "
              f"goals, SQP from the previous solution): median "
              f"{warm['warm_solve_median_s'] * 1e3:.1f} ms solver time, "
              f"{warm['warm_total_median_s'] * 1e3:.1f} ms including the dense check "
              f"({warm['warm_iterations']} iterations, methods {sorted(set(warm['methods']))}; "
              f"Planner.prepare_warm(), once, beforehand: {warm['prepare_warm_s'] * 1e3:.0f} ms; "
              f"the first re-solve after it: {warm['first_warm']['total_s'] * 1e3:.0f} ms; "
              f"cold {warm['cold_solve_s']:.3f} s)."]
    (res / "planner_benchmark.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
