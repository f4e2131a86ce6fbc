#!/usr/bin/env python
"""Benchmark of ``cableplan identify`` (issue 6): 60 s of 100 Hz data of the paper's Table I
cable (both ends moved by hand, 1 mm noise) identified with the default options; wall time as the
median of a few runs, plus one run of each lever (Hessian, threads, compiled model, window).

Writes results/identify_benchmark.json and results/identify_benchmark.md.

    python scripts/bench_identify.py [--repeats 3] [--duration 60] [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cableplan import identify as I  # noqa: E402
from cableplan.model import CableSystem  # noqa: E402

MASS = 1.16e-3
REST = np.array([0.1950, 0.1942, 0.1827, 0.1943, 0.1977])
STIFF = np.array([11.312, 5.411, 15.519, 7.008, 14.477])
DAMP = 0.002

LEVERS = {
    "hessian=limited-memory": dict(hessian="limited-memory"),
    "hessian=mixed": dict(hessian="mixed"),
    "threads=1": dict(threads=1),
    "window=1.0": dict(window=1.0),
    "fit_initial_states=False": dict(fit_initial_states=False),
    "compile=False (CasADi VM)": dict(compile=False),
}


def run(data, **kw):
    t0 = time.perf_counter()
    res = I.identify(data, MASS, REST, **kw)
    wall = time.perf_counter() - t0
    return {
        "wall_s": round(wall, 3),
        "success": bool(res.success),
        "iterations": [s["iterations"] for s in res.stages],
        "stage_time_s": [s["time_s"] for s in res.stages],
        "stiffness": [round(float(v), 5) for v in res.stiffness],
        "damping": round(float(np.mean(res.damping)), 7),
        "stiffness_error_pct": [round(float(v), 3) for v in 100 * (res.stiffness / STIFF - 1)],
        "damping_error_pct": round(float(100 * (np.mean(res.damping) / DAMP - 1)), 3),
        "mean_position_error_mm": [round(float(v), 4) for v in 1e3 * res.fit_error],
    }


def compile_time():
    """Cold compile of the RK4 step library (fresh cache directory)."""
    old = os.environ.get("CABLEPLAN_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["CABLEPLAN_CACHE"] = tmp
        I._STEPS.clear()
        t0 = time.perf_counter()
        I._step(6, I.DEFAULTS["substeps"], 1, compile=True)
        dt = time.perf_counter() - t0
    if old is None:
        os.environ.pop("CABLEPLAN_CACHE", None)
    else:
        os.environ["CABLEPLAN_CACHE"] = old
    I._STEPS.clear()
    return round(dt, 2)


def write_atomic(path: Path, text: str):
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="default options only (no levers)")
    ap.add_argument("--out", default=str(ROOT / "results" / "identify_benchmark"))
    args = ap.parse_args(argv)

    system = CableSystem(np.full(6, MASS), REST, STIFF, np.full(6, DAMP))
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rec = I.synthesize(system, duration=args.duration, rate=100.0, noise=1e-3, seed=args.seed)
    synth_s = time.perf_counter() - t0
    data = rec.to_data()
    cold = compile_time()
    I._step(6, I.DEFAULTS["substeps"], 1, compile=True)      # warm the cache (not timed)

    runs = [run(data) for _ in range(args.repeats)]
    walls = [r["wall_s"] for r in runs]
    levers = {}
    if not args.quick:
        for name, kw in LEVERS.items():
            print(f"lever {name} ...", flush=True)
            levers[name] = run(data, **kw)
    out = {
        "task": f"{args.duration:g} s at 100 Hz, Table I cable (n=6), 1 mm noise, seed "
                f"{args.seed}, hand-like end motion",
        "defaults": {k: (list(v) if isinstance(v, tuple) else v)
                     for k, v in I.DEFAULTS.items()},
        "median_wall_s": round(statistics.median(walls), 3),
        "wall_s": walls,
        "target_s": 60.0,
        "runs": runs,
        "levers": levers,
        "cold_compile_s": cold,
        "synthesis_s": round(synth_s, 2),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(),
                    "load_average_at_start": [round(v, 2) for v in load0],
                    "load_average_at_end": [round(v, 2) for v in os.getloadavg()]},
    }
    import casadi
    out["machine"]["casadi"] = casadi.__version__
    base = Path(args.out)
    write_atomic(base.with_suffix(".json"), json.dumps(out, indent=2) + "\n")

    r0 = runs[0]
    lines = [
        "# `cableplan identify` benchmark",
        "",
        f"Task: {out['task']}.  Machine: {os.cpu_count()} CPUs, casadi {casadi.__version__}, "
        f"load average at start {out['machine']['load_average_at_start']} (the machine is "
        "shared: other jobs inflate the times).",
        "",
        f"**Median wall time of identify: {out['median_wall_s']:.1f} s** over {len(walls)} runs "
        f"({', '.join(f'{w:.1f}' for w in walls)} s); target <= 60 s.  Cold compile of the RK4 "
        f"step library (first run of a topology only, cached on disk): {cold:.1f} s.  "
        f"Generating the data (not timed): {synth_s:.1f} s.",
        "",
        f"Default run: iterations per stage {r0['iterations']} (lambda "
        f"{list(I.DEFAULTS['lambdas'])}), stage times {r0['stage_time_s']} s.",
        f"Stiffness error % {r0['stiffness_error_pct']}, damping error % "
        f"{r0['damping_error_pct']}, mean position error per inner point mm "
        f"{r0['mean_position_error_mm']}.",
        "",
    ]
    if levers:
        lines += ["| lever (one run) | wall s | iterations per stage | max abs stiffness error % "
                  "| damping error % |",
                  "| --- | ---: | --- | ---: | ---: |",
                  f"| defaults (median) | {out['median_wall_s']:.1f} | {r0['iterations']} | "
                  f"{max(abs(v) for v in r0['stiffness_error_pct']):.2f} | "
                  f"{r0['damping_error_pct']:.2f} |"]
        for name, r in levers.items():
            lines.append(f"| {name} | {r['wall_s']:.1f} | {r['iterations']} | "
                         f"{max(abs(v) for v in r['stiffness_error_pct']):.2f} | "
                         f"{r['damping_error_pct']:.2f} |")
        lines.append("")
    write_atomic(base.with_suffix(".md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
