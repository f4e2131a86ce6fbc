#!/usr/bin/env python
"""Benchmark of ``cableplan montecarlo``: 200 samples of a 20 s c1 plan on this machine.

The plan: the Table I cable, two Crazyflies, 1.5 m along x in 20 s, no obstacle (solved
here).  Each run is the command line end to end (``python -m cableplan.cli montecarlo ...``
in a subprocess, wall time measured around it: interpreter start, plan loading, worker
start, the samples, the files):

* local engine, 2 worker processes, open loop and with ``--feedback integral`` (its 25 s
  hover per sample included);
* the same open-loop run on a Dask ``LocalCluster`` (2 worker processes, started by this
  script, passed as ``--scheduler ADDRESS``);
* local engine with 1 worker, fewer samples (the per-sample cost on one core).

The local and Dask samples.csv files must be byte-identical (same seed, same numbers).
Writes results/montecarlo_benchmark.md and .json.

    python scripts/bench_montecarlo.py [--samples 200] [--out results]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from feedback_results import C1_20, solve  # noqa: E402


def run(cmd, env):
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {p.stderr[-2000:]}")
    return wall


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--out", default="results")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="cableplan-mc-bench-"))
    plan_dir = tmp / "c1_20s"
    plan_dir.mkdir()
    solve(C1_20, plan_dir)
    env = dict(os.environ)
    base = [sys.executable, "-m", "cableplan.cli", "montecarlo", str(plan_dir), "--quiet",
            "--no-plots", "--seed", "7"]
    N = args.samples
    res = {}

    def keep(name, wall, extra=()):
        s = json.loads((plan_dir / "montecarlo" / "summary.json").read_text())
        csv = (plan_dir / "montecarlo" / "samples.csv").read_text()
        res[name] = {"wall_s": wall, "samples": s["samples"], "engine": s["engine"],
                     "workers": s["workers"], "diverged_fraction": s["diverged_fraction"],
                     "output_rms_m": s["output_rms_m"], "inner_wall_s": s["wall_time_s"]}
        return csv

    # warm the compile cache once (a first run of a new loop compiles it, ~1-2 s)
    run(base + ["--samples", "2", "--workers", "1"], env)
    run(base + ["--samples", "2", "--workers", "1", "--feedback", "integral"], env)
    w = run(base + ["--samples", str(N), "--workers", "2"], env)
    csv_local = keep("local, 2 workers, open loop", w)
    w = run(base + ["--samples", str(N), "--workers", "2", "--feedback", "integral"], env)
    keep("local, 2 workers, --feedback integral", w)
    n1 = max(10, N // 10)
    w = run(base + ["--samples", str(n1), "--workers", "1"], env)
    keep(f"local, 1 worker, open loop ({n1} samples)", w)
    identical = None
    try:
        from distributed import LocalCluster
    except ImportError:
        LocalCluster = None
    if LocalCluster is not None:
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:
            w = run(base + ["--samples", str(N), "--scheduler", cluster.scheduler_address],
                    env)
            csv_dask = keep("dask LocalCluster, 2 workers, open loop", w)
        identical = csv_dask == csv_local
    meta = {"load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "cores": os.cpu_count(), "samples": N, "plan_duration_s": 20.0,
            "local_and_dask_samples_csv_identical": identical, "target_wall_s": 60.0}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "montecarlo_benchmark.json").write_text(
        json.dumps({"meta": meta, "results": res}, indent=2) + "\n")
    L = ["# `cableplan montecarlo` benchmark (20 s c1 plan, Table I cable)", "",
         f"{os.cpu_count()} cores, shared; load average at the end "
         f"{[round(x, 2) for x in meta['load_average']]}.  Wall time of the whole command "
         "(subprocess), default spread (stiffness 0.3, mass 0.3, rest_length 0.05, damping "
         "0.5), seed 7.", "",
         "| run | samples | wall s | per sample s | simulated s per wall s | diverged | "
         "output RMS p50 / p90 / max mm |", "|---|---|---|---|---|---|---|"]
    for name, v in res.items():
        r = v["output_rms_m"]
        L.append(f"| {name} | {v['samples']} | {v['wall_s']:.1f} | "
                 f"{v['wall_s'] / v['samples']:.3f} | {20.0 * v['samples'] / v['wall_s']:.0f} "
                 f"| {100 * v['diverged_fraction']:.1f} % | {1e3 * r['p50']:.1f} / "
                 f"{1e3 * r['p90']:.1f} / {1e3 * r['max']:.1f} |")
    L += ["", f"Target: {N} samples in <= 60 s wall on 2 cores.  Local and Dask samples.csv "
          f"identical: {identical}.", ""]
    (out / "montecarlo_benchmark.md").write_text("\n".join(L))
    print("\n".join(L))


if __name__ == "__main__":
    main()
