#!/usr/bin/env python
"""Benchmark of the closed-loop simulator: real-time factor on the paper's c1 system.

c1: the Table I cable (n = 6), two Crazyflies on points 1 and 6, the flat outputs p3, p4 moving
1.5 m rest to rest in 6 s (C^8 smoothstep), dt = 1 ms (controller and RKMK4 step).  Scenarios:

* ``nominal``: Lee control on the planned cable, 6 s move + 4 s hover (10 s simulated);
* ``feedback``: the paper's integral output feedback (K_I = 0.2, 100 Hz) on a mismatched cable
  (stiffness x0.72, mass x1.3), 6 s move + 20 s hover (26 s simulated).

Each is run 5 times on one core (BLAS threads 1, CPU affinity one core when available); the
median real-time factor (simulated time / wall time, everything included: reference sampling,
compilation, the loop, the summary) is reported, and the loop alone.  Writes
results/sim_benchmark.json and results/sim_benchmark.md.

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
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from cableplan import CableSystem, FlatMap, Robot  # noqa: E402
from cableplan.sim import AnalyticReference, simulate  # noqa: E402


def c1_reference():
    robots = [Robot(name=nm, point=p, mass=0.032, inertia=(1.66e-5, 1.66e-5, 2.93e-5),
                    thrust_max=0.6) for nm, p in (("cf1", 1), ("cf2", 6))]
    s = CableSystem(masses=[1.16e-3] * 6, rest_lengths=[0.1950, 0.1942, 0.1827, 0.1943, 0.1977],
                    stiffness=[11.312, 5.411, 15.519, 7.008, 14.477], damping=[0.002] * 6,
                    robots=robots)
    fm = FlatMap(s)
    ref = AnalyticReference.from_robots(fm, {"cf1": [0.0, -0.2, 1.0], "cf2": [0.0, 0.2, 1.0]},
                                        [1.5, 0.0, 0.0], 6.0)
    return s, ref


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
    true = s.with_cable(stiffness=s.stiffness * 0.72, masses=s.masses * 1.3)
    scenarios = {
        "nominal": dict(t_end=10.0),
        "feedback": dict(t_end=26.0, true_system=true, feedback="integral", ki=0.2),
    }
    simulate(ref, t_end=0.5)  # warm-up (imports, caches)
    results = {}
    for name, kw in scenarios.items():
        rtf, rtf_loop, walls, summ = [], [], [], None
        for _ in range(args.runs):
            t0 = time.perf_counter()
            r = simulate(ref, **kw)
            wall = time.perf_counter() - t0
            sim_t = float(r.t[-1])
            rtf.append(sim_t / wall)
            rtf_loop.append(sim_t / r.timing["loop_s"])
            walls.append(wall)
            summ = r.summary
        results[name] = {
            "simulated_s": sim_t,
            "dt_s": 1e-3,
            "steps": int(round(sim_t / 1e-3)),
            "runs": args.runs,
            "real_time_factor_median": statistics.median(rtf),
            "real_time_factor_runs": rtf,
            "loop_only_real_time_factor_median": statistics.median(rtf_loop),
            "wall_s_median": statistics.median(walls),
            "us_per_step_median": 1e6 * statistics.median(walls) / (sim_t / 1e-3),
            "timing_s_last_run": r.timing,
            "output_rms_m": summ["output_rms_m"],
            "diverged": summ["diverged"],
            "settings": {k: (v if not hasattr(v, "masses") else "mismatched cable")
                         for k, v in kw.items()},
        }
    meta = {"python": platform.python_version(), "machine": platform.machine(),
            "processor": platform.processor(), "pinned_to_one_core": pinned,
            "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "target_real_time_factor": 20.0}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sim_benchmark.json").write_text(json.dumps({"meta": meta, "results": results},
                                                       indent=2) + "\n")
    lines = ["# Closed-loop simulator benchmark (c1, Table I cable, n = 6, two Crazyflies)", "",
             "dt = 1 ms (Lee control + RKMK4 step), median of "
             f"{args.runs} runs on one core{' (pinned)' if pinned else ''}; load average at "
             f"the end {meta['load_average']}.", "",
             "| scenario | simulated s | real-time factor (all) | loop only | wall s | "
             "us/step | output RMS mm |", "|---|---|---|---|---|---|---|"]
    for name, v in results.items():
        lines.append(f"| {name} | {v['simulated_s']:.0f} | {v['real_time_factor_median']:.1f}x"
                     f" | {v['loop_only_real_time_factor_median']:.1f}x | "
                     f"{v['wall_s_median']:.2f} | {v['us_per_step_median']:.1f} | "
                     f"{1e3 * v['output_rms_m']:.3f} |")
    lines += ["", "Target: >= 20x real time. `nominal`: Lee control on the planned cable, 6 s "
              "move + 4 s hover. `feedback`: integral output feedback (K_I = 0.2, 100 Hz) on a "
              "cable 28 % softer and 30 % heavier, 6 s move + 20 s hover.", ""]
    (out / "sim_benchmark.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
