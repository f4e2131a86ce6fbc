"""A/B of the free-duration NLP's exact Hessian: per instant and compiled, or CasADi's AD.

c1_min_time (and any free-duration problem given) is solved in fresh processes, alternately
with the compiled per-instant Hessian in (y, s) (cableplan.planner.hessian_free; its library
compiled first if missing) and with it turned off (CasADi's Hessian of the whole free NLP,
what the planner did before).  Back to back, REPEATS
times: the machine is shared, so the ratio in one run is the measurement.  Reports the wall
(planner build + solve), the duration found (it must be the same) and the iterations.

Writes OUT.md and OUT.json (default results/free_hessian).

Run: python scripts/bench_free_hessian.py [--repeats 3] [--problem problems/c1_min_time.yaml]
     [--out results/free_hessian]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
from cableplan.planner import Planner, hessian_free
from cableplan.problem import load_problem
if sys.argv[2] == "off":
    hessian_free.FreeDurationHessian.function = lambda self: None
p = load_problem(sys.argv[1])
p.solver["compile"] = True if sys.argv[3] == "true" else "auto"
t0 = time.perf_counter()
plan = Planner(p).solve()
wall = time.perf_counter() - t0
ex = [a for a in plan.info["attempts"] if "exact Hessian" in a.get("strategy", "")]
print(json.dumps({"wall_s": wall, "duration_s": plan.duration, "success": bool(plan.success),
                  "iterations": plan.info.get("iterations"),
                  "exact_s": sum(a["time_s"] for a in ex),
                  "exact_iterations": sum(a["iterations"] for a in ex)}))
"""


def _run(problem: str, arm: str, compile_: str = "auto") -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", CHILD, problem, arm, compile_], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--problem", default=str(ROOT / "problems" / "c1_min_time.yaml"))
    ap.add_argument("--out", default=str(ROOT / "results" / "free_hessian"))
    a = ap.parse_args(argv)
    # an untimed run that compiles (and caches) every library the solve needs, then waits
    # for the background builds (the free Hessian's starts in the background)
    _run(a.problem, "on", "true")
    from cableplan.compiled import cache_dir
    import time
    while any(cache_dir().glob("*.building")):
        time.sleep(2.0)
    _run(a.problem, "on", "true")
    rows = []
    for k in range(a.repeats):
        for arm in (("on", "off") if k % 2 == 0 else ("off", "on")):
            r = dict(_run(a.problem, arm), arm=arm, repeat=k)
            rows.append(r)
            print(f"repeat {k} {arm}: wall {r['wall_s']:.2f} s, T {r['duration_s']:.10f} s, "
                  f"exact-Hessian solves {r['exact_s']:.2f} s / {r['exact_iterations']} it",
                  flush=True)

    def med(arm, key):
        return float(np.median([r[key] for r in rows if r["arm"] == arm]))

    meta = dict(date=datetime.now().strftime("%Y-%m-%d %H:%M"),
                machine=f"{platform.machine()}, 2 cores (shared)",
                problem=(str(Path(a.problem).resolve().relative_to(ROOT))
                         if Path(a.problem).resolve().is_relative_to(ROOT) else Path(a.problem).name),
                repeats=a.repeats,
                wall_on_s=med("on", "wall_s"), wall_off_s=med("off", "wall_s"),
                exact_on_s=med("on", "exact_s"), exact_off_s=med("off", "exact_s"),
                durations=sorted({f"{r['duration_s']:.10f}" for r in rows}),
                iterations=sorted({r["iterations"] for r in rows}))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(dict(meta=meta, rows=rows), indent=1))
    name = Path(a.problem).stem
    L = [f"# The free-duration NLP's exact Hessian on {name}: compiled per instant or CasADi's",
         "", f"{meta['date']}, {meta['machine']}; fresh processes, `compile: auto` on a warm "
         f"cache, the two arms back to back, {a.repeats} times (alternating which runs first)."
         "  *on*: the per-instant Hessian in (y, s), compiled (cableplan.planner.hessian_free); "
         "*off*: CasADi's Hessian of the whole free-duration NLP (the planner before).", "",
         "Reproduce: `python scripts/bench_free_hessian.py`.", "",
         "| arm | wall median s | exact-Hessian solves median s |", "|---|---|---|",
         f"| on | {meta['wall_on_s']:.2f} | {meta['exact_on_s']:.2f} |",
         f"| off | {meta['wall_off_s']:.2f} | {meta['exact_off_s']:.2f} |", "",
         f"Ratio on / off: wall {meta['wall_on_s'] / meta['wall_off_s']:.2f}, exact-Hessian "
         f"solves {meta['exact_on_s'] / meta['exact_off_s']:.2f}.  Durations found (10 "
         f"digits): {', '.join(meta['durations'])}; total iterations: "
         f"{', '.join(str(i) for i in meta['iterations'])}.", "",
         "| repeat | arm | wall s | duration s | exact-Hessian solves s | their iterations |",
         "|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['repeat']} | {r['arm']} | {r['wall_s']:.2f} | {r['duration_s']:.10f} "
                 f"| {r['exact_s']:.2f} | {r['exact_iterations']} |")
    out.with_suffix(".md").write_text("\n".join(L) + "\n")
    print(f"wrote {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
