#!/usr/bin/env python
"""Benchmark of the closed-loop simulator: real-time factor on the paper's c1 system.

c1: the Table I cable (n = 6), two Crazyflies on points 1 and 6, the flat outputs p3, p4 moving
1.5 m rest to rest (C^8 smoothstep), dt = 1 ms (controller and RKMK4 step).  Scenarios, each
run ``--runs`` times on one core (BLAS threads 1, CPU affinity one core when available):

* ``nominal``: Lee control on the planned cable, 6 s move + 4 s hover (10 s simulated);
* ``feedback``: the well-posed integral output feedback (K_I = 0.2, 100 Hz, switched on at
  t = 0) on a mismatched cable (stiffness x0.72, mass x1.3), 6 s move + 20 s hover (26 s);
* ``feedback_hover``: the same with the default hover start (25 s of simulated hover before
  t = 0, counted in the simulated time here);
* ``montecarlo_sample``: one Monte-Carlo sample as a worker runs it: a 20 s move on a new
  sampled true cable each run (same plan: the compiled loop and the sampled reference are
  reused), open loop; the other scenarios sample their reference in every run;
* ``nominal_vm``: ``nominal`` in CasADi's virtual machine (``compile=False``), for the ratio.

Real-time factor = simulated time / wall time of ``simulate()`` (everything included:
reference sampling, the start's statics, the loop, the summary); the loop alone too.  The
first (cold) run of each compiled function also pays gcc once: measured separately with an
empty cache.  Writes results/sim_benchmark.json and results/sim_benchmark.md.

    python scripts/bench_sim.py [--runs 5] [--out results]
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from cableplan import CableSystem, FlatMap, Robot  # noqa: E402
from cableplan.sim import AnalyticReference, Feedback, simulate  # noqa: E402
from cableplan.sim import codegen, initial  # noqa: E402
from cableplan.sim.montecarlo import sample_cable, sample_factors  # noqa: E402


def c1_system():
    robots = [Robot(name=nm, point=p, mass=0.032, inertia=(1.66e-5, 1.66e-5, 2.93e-5),
                    thrust_max=0.6) for nm, p in (("cf1", 1), ("cf2", 6))]
    return CableSystem(masses=[1.16e-3] * 6,
                       rest_lengths=[0.1950, 0.1942, 0.1827, 0.1943, 0.1977],
                       stiffness=[11.312, 5.411, 15.519, 7.008, 14.477], damping=[0.002] * 6,
                       robots=robots)


def c1_reference(duration=6.0):
    s = c1_system()
    fm = FlatMap(s)
    return s, AnalyticReference.from_robots(
        fm, {"cf1": [0.0, -0.2, 1.0], "cf2": [0.0, 0.2, 1.0]}, [1.5, 0.0, 0.0], duration)


def cold_compile_s(ref, **kw):
    """Wall time of a run that compiles its loop with gcc (empty cache)."""
    old = os.environ.get("CABLEPLAN_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["CABLEPLAN_CACHE"] = tmp
        codegen._MEMO.clear()
        try:
            t0 = time.perf_counter()
            r = simulate(ref, **kw)
            return time.perf_counter() - t0, r.timing["compile_s"]
        finally:
            codegen._MEMO.clear()
            if old is None:
                os.environ.pop("CABLEPLAN_CACHE", None)
            else:
                os.environ["CABLEPLAN_CACHE"] = old


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", default="results")
    args = ap.parse_args(argv)
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        pinned = True
    except (AttributeError, OSError):
        pinned = False
    s, ref = c1_reference()
    _, ref20 = c1_reference(20.0)
    true = s.with_cable(stiffness=s.stiffness * 0.72, masses=s.masses * 1.3)
    ranges = {"stiffness": (0.7, 1.3), "mass": (0.7, 1.3), "rest_length": (0.95, 1.05),
              "damping": (0.5, 1.5)}
    scenarios = {
        "nominal": lambda i: (ref, dict(t_end=10.0)),
        "feedback": lambda i: (ref, dict(t_end=26.0, true_system=true,
                                         feedback=Feedback(start="zero"))),
        "feedback_hover": lambda i: (ref, dict(t_end=26.0, true_system=true,
                                               feedback="integral")),
        "montecarlo_sample": lambda i: (ref20, dict(true_system=sample_cable(
            s, sample_factors(s, ranges, 0, i)[1]), seed=i)),
        "nominal_vm": lambda i: (ref, dict(t_end=10.0, compile=False)),
    }
    cold = {"nominal": cold_compile_s(ref, t_end=1.0),
            "feedback": cold_compile_s(ref, t_end=1.0, true_system=true,
                                       feedback=Feedback(start="zero"))}
    results = {}
    for name, make in scenarios.items():
        r0, kw0 = make(0)
        simulate(r0, **kw0)     # warm-up: imports, compiled loop, sampled reference
        rtf, rtf_loop, walls, summ = [], [], [], None
        for i in range(args.runs):
            r_, kw = make(i + 1)
            if name != "montecarlo_sample":
                initial._GRID.clear()  # a single run samples its reference
            t0 = time.perf_counter()
            r = simulate(r_, **kw)
            wall = time.perf_counter() - t0
            sim_t = float(r.t[-1]) + r.settings["feedback_settle_s"]
            rtf.append(sim_t / wall)
            rtf_loop.append(sim_t / r.timing["loop_s"])
            walls.append(wall)
            summ = r.summary
        results[name] = {
            "simulated_s": sim_t, "dt_s": 1e-3, "steps": int(round(sim_t / 1e-3)),
            "runs": args.runs,
            "real_time_factor_median": statistics.median(rtf),
            "real_time_factor_runs": rtf,
            "loop_only_real_time_factor_median": statistics.median(rtf_loop),
            "wall_s_median": statistics.median(walls),
            "us_per_step_median": 1e6 * statistics.median(walls) / (sim_t / 1e-3),
            "timing_s_last_run": r.timing, "output_rms_m": summ["output_rms_m"],
            "diverged": summ["diverged"]}
    meta = {"python": platform.python_version(), "machine": platform.machine(),
            "processor": platform.processor(), "pinned_to_one_core": pinned,
            "compiled": codegen.compile_enabled(),
            "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "target_real_time_factor": 100.0,
            "cold_first_run_s": {k: {"wall_s": v[0], "compile_s": v[1]}
                                 for k, v in cold.items()}}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sim_benchmark.json").write_text(json.dumps({"meta": meta, "results": results},
                                                       indent=2) + "\n")
    lines = ["# Closed-loop simulator benchmark (c1, Table I cable, n = 6, two Crazyflies)", "",
             "dt = 1 ms (Lee control + RKMK4 step), median of "
             f"{args.runs} runs on one core{' (pinned)' if pinned else ''}; the loop "
             f"{'compiled to C (gcc, cached)' if meta['compiled'] else 'in CasADi VM'}; load "
             f"average at the end {np.round(meta['load_average'], 2).tolist()} (the machine "
             "is shared: compare ratios within one run).", "",
             "| scenario | simulated s | real-time factor (all) | loop only | wall s | "
             "us/step | output RMS mm |", "|---|---|---|---|---|---|---|"]
    for name, v in results.items():
        lines.append(f"| {name} | {v['simulated_s']:.0f} | {v['real_time_factor_median']:.1f}x"
                     f" | {v['loop_only_real_time_factor_median']:.1f}x | "
                     f"{v['wall_s_median']:.3f} | {v['us_per_step_median']:.1f} | "
                     f"{1e3 * v['output_rms_m']:.3f} |")
    lines += ["", "Target: >= 100x real time per core on c1.  `nominal`: Lee control on the "
              "planned cable, 6 s move + 4 s hover. `feedback`: well-posed integral output "
              "feedback (K_I = 0.2, 100 Hz, on at t = 0) on a cable 28 % softer and 30 % "
              "heavier, 6 s move + 20 s hover; `feedback_hover`: the same after its default "
              "25 s hover (counted). `montecarlo_sample`: a 20 s move on a new sampled true "
              "cable per run, as a Monte-Carlo worker runs it. `nominal_vm`: CasADi's "
              "virtual machine instead of the compiled loop.", "",
              "First run of a new loop (empty cache, gcc): "
              + "; ".join(f"{k} {v[0]:.2f} s wall of which {v[1]:.2f} s building/compiling"
                          for k, v in cold.items()) + ".", ""]
    (out / "sim_benchmark.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
