"""Flatness-map benchmark: numeric instants per second (one core) and the time to build the
per-instant CasADi Function, for the paper's c1 system (n=6, outputs p3, p4, order 8) and an
anchored n=7 system (robots on 4 and 7, order 12).

Writes results/flatness_benchmark.json and .md.  Run: python scripts/bench_flatness.py
"""
from __future__ import annotations

import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from cableplan import Anchor, CableSystem, FlatMap, Robot

ROOT = Path(__file__).resolve().parents[1]


def systems():
    c1 = CableSystem(masses=[1.16e-3] * 6, rest_lengths=[0.1950, 0.1942, 0.1827, 0.1943, 0.1977],
                     stiffness=[11.312, 5.411, 15.519, 7.008, 14.477], damping=[0.002] * 6,
                     robots=[Robot("cf1", 1, 0.032), Robot("cf2", 6, 0.032)])
    a7 = CableSystem(masses=[0.002] * 7, rest_lengths=[0.2] * 6, stiffness=[10.0] * 6,
                     damping=[0.002] * 7, robots=[Robot("cf1", 4, 0.032), Robot("cf2", 7, 0.032)],
                     anchor=Anchor((0, 0, 0), 0.2, 10.0))
    return {"c1_n6": c1, "a_n7_robots_4_7": a7}


def outputs(fm: FlatMap, N: int):
    rest = {q: np.array([0.0, 0.2 * i, 1.0]) for i, q in enumerate(fm.outputs)}
    if fm.scheme.kind == "pair":
        rest = {fm.outputs[0]: np.array([0, -0.0915, 0.5]), fm.outputs[1]: np.array([0, 0.0915, 0.5])}
    t = np.linspace(0, 6, N)
    w, K = 0.5, fm.order
    D = {}
    for q, p0 in rest.items():
        d = np.zeros((K + 1, N, 3))
        for k in range(K + 1):
            d[k, :, 0] = 0.2 * w ** k * np.sin(w * t + k * np.pi / 2)
        d[0] += p0
        D[q] = d
    return D


def main():
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = {}
    for name, s in systems().items():
        fm = FlatMap(s)
        N = 100_000
        D = outputs(fm, N)
        rates = []
        for _ in range(5):
            t0 = time.perf_counter()
            fm.evaluate(D)
            rates.append(N / (time.perf_counter() - t0))
        builds = []
        for _ in range(5):
            t0 = time.perf_counter()
            f = fm.casadi_function()
            builds.append(time.perf_counter() - t0)
        out[name] = {"order": fm.order, "outputs": list(fm.outputs),
                     "numeric_instants_per_s_median": statistics.median(rates),
                     "symbolic_build_s_median": statistics.median(builds),
                     "symbolic_instructions": f.n_instructions()}
        print(name, json.dumps(out[name]))
    res = ROOT / "results"
    res.mkdir(exist_ok=True)
    (res / "flatness_benchmark.json").write_text(json.dumps(out, indent=2) + "\n")
    lines = ["# Flatness map benchmark", "", "Median of 5; numeric: 100,000 instants per call "
             "(numpy, one process).", "",
             "| system | order | outputs | numeric instants/s | CasADi Function build s | instructions |",
             "|---|---|---|---|---|---|"]
    for k, r in out.items():
        lines.append(f"| {k} | {r['order']} | {r['outputs']} | {r['numeric_instants_per_s_median']:,.0f} | "
                     f"{r['symbolic_build_s_median']:.3f} | {r['symbolic_instructions']} |")
    (res / "flatness_benchmark.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
