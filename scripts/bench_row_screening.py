"""Row screening (``solver.screen_rows``) on the ladder's first attempt: the generated suite's
obstacle problems solved with every row, and with the obstacle and floor rows far from their
bounds left out (put back when the solution comes near them, see planner/nlp.py SCREEN_*).

For each generated suite problem with an obstacle, the planner's own first attempt (the
quasi-static guess or the front end's detour, objective Hessian, at most 100 iterations per
solve, stopped when it diverges or stalls) runs in a fresh process per mode, from the same
initial point (checked: the same guess digest); each mode solves twice and the second solve
is timed (the first builds the IPOPT solver).  Derivatives as the planner's default
(``compile: auto``: the cached compiled library when there is one, recorded per run).

Writes OUT.md and OUT.json (default results/row_screening), and OUT.partial.jsonl as the
problems finish (``--resume`` goes on from it, ``--report`` writes the tables from it).
Run: python scripts/bench_row_screening.py [--seeds 100] [--resume | --report]
     [--out results/row_screening]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import platform
import statistics
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
MODES = ("all rows", "screened")


def child(seed: int, mode: str) -> dict:
    from cableplan.generator import generate_problem
    from cableplan.plan import dense_check
    from cableplan.planner import Planner
    from cableplan.planner.ladder import first_point
    from cableplan.problem import parse_problem
    pl = Planner(parse_problem(generate_problem(seed, "suite").problem))
    start, goal, hover, T, x0, how = first_point(pl)
    for _ in range(2):
        t = time.perf_counter()
        plan = pl.run(x0, start, goal, hover, T, "objective", max_iter=100, stall=True,
                      diverge=True, screen=mode == "screened",
                      deadline=time.perf_counter() + 120.0)
        dt = time.perf_counter() - t
    chk = dense_check(plan)
    it = int(plan.info["iterations"])
    return dict(seed=seed, mode=mode, rows=int(pl.ng), status=plan.info["status"],
                converged=bool(plan.info["ipopt_success"]), iterations=it, time_s=dt,
                ms_per_iteration=1e3 * dt / max(it, 1), objective=plan.info["objective"],
                clean=not chk.get("binding"), binding=chk.get("binding"),
                screening=plan.info.get("screening"), compiled=bool(pl.derivs.compiled),
                x0=hashlib.sha1(np.round(x0, 12).tobytes()).hexdigest()[:12])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--out", default=str(ROOT / "results" / "row_screening"))
    ap.add_argument("--resume", action="store_true",
                    help="keep the problems OUT.partial.jsonl already holds")
    ap.add_argument("--report", action="store_true",
                    help="write OUT.md and OUT.json from OUT.partial.jsonl and stop")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print("RESULT" + json.dumps(child(int(a.child[0]), a.child[1])), flush=True)
        return 0
    from bench_obstacle_rows import obstacle_seeds
    from bench_robustness import _commit
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_suffix(".partial.jsonl")  # one line per problem, as they finish
    rows = []
    if a.resume or a.report:
        rows = [json.loads(x) for x in partial.read_text().splitlines() if x.strip()] \
            if partial.exists() else []
    elif partial.exists():
        partial.unlink()
    done = {r[MODES[0]]["seed"] for r in rows}
    for seed in ([] if a.report else obstacle_seeds(a.seeds)):
        if seed in done:
            continue
        pair = {}
        for mode in MODES:  # alternating per problem: both see the same load
            r = subprocess.run([sys.executable, __file__, "--child", str(seed), mode],
                               capture_output=True, text=True, timeout=900, cwd=ROOT)
            line = [s for s in r.stdout.splitlines() if s.startswith("RESULT")]
            pair[mode] = json.loads(line[0][6:]) if line else dict(
                seed=seed, mode=mode, status="error: " + r.stderr.strip()[-200:],
                converged=False, clean=False, iterations=None, time_s=None,
                ms_per_iteration=None, objective=None, x0=None, screening=None)
        pair["same_guess"] = pair[MODES[0]]["x0"] == pair[MODES[1]]["x0"]
        rows.append(pair)
        with partial.open("a") as fh:
            fh.write(json.dumps(pair) + "\n")
        print(f"s{seed}: " + " | ".join(f"{m} {pair[m]['status'][:28]} "
                                         f"{pair[m]['iterations']} it" for m in MODES),
              flush=True)

    same = [r for r in rows if r["same_guess"] and all(r[m]["time_s"] for m in MODES)]

    def ratio(key):
        v = [r[MODES[1]][key] / r[MODES[0]][key] for r in same
             if r[MODES[0]][key] and r[MODES[1]][key]]
        return statistics.median(v) if v else None

    summ = {m: dict(problems=len(same),
                    converged=sum(r[m]["converged"] for r in same),
                    converged_clean=sum(r[m]["converged"] and r[m]["clean"] for r in same),
                    diverged=sum(str(r[m]["status"]).startswith("diverged") for r in same),
                    max_iter=sum("Maximum_Iterations" in str(r[m]["status"]) for r in same),
                    total_time_s=sum(r[m]["time_s"] for r in same),
                    median_time_s=statistics.median(r[m]["time_s"] for r in same))
            for m in MODES}
    both = [r for r in same if all(r[m]["converged"] for m in MODES)]
    fr = [r[MODES[1]]["objective"] / r[MODES[0]]["objective"] for r in both]
    meta = dict(date=datetime.now().strftime("%Y-%m-%d %H:%M"), commit=_commit(),
                machine=f"{platform.machine()}, 2 cores (shared)",
                command="python scripts/bench_row_screening.py"
                + (f" --seeds {a.seeds}" if a.seeds != 100 else ""),
                same_guess=len(same), problems=len(rows),
                median_ratio_per_iteration=ratio("ms_per_iteration"),
                median_ratio_time=ratio("time_s"),
                both_converged=len(both),
                objective_ratio_median=statistics.median(fr) if fr else None,
                objective_worse_5pct=sum(f > 1.05 for f in fr),
                objective_better_5pct=sum(f < 0.95 for f in fr),
                seeds_run=sorted(r[MODES[0]]["seed"] for r in rows))
    out.with_suffix(".json").write_text(json.dumps(dict(meta=meta, summary=summ, rows=rows),
                                                   indent=1))

    def f3(x):
        return "-" if x is None else f"{x:.3g}"
    L = ["# Row screening on the ladder's first attempt", "",
         f"{meta['date']}, {meta['machine']}, commit `{meta['commit']}`.  The ladder's first "
         "attempt (objective Hessian, at most 100 iterations per solve) on every generated "
         "suite problem with an obstacle, with every row and screened (`solver.screen_rows`: "
         "obstacle and floor rows farther than 0.15 m from their bound at the initial point "
         "left out, put back within 0.02 m), each in a fresh process, the second of two solves "
         f"timed.  Problems run: {meta['problems']} (seeds "
         f"{meta['seeds_run'][0] if rows else '-'}-{meta['seeds_run'][-1] if rows else '-'} "
         f"of the first {a.seeds}); pairs from the same initial point: {meta['same_guess']}.  "
         f"Reproduce: `{meta['command']}`.", "",
         "| mode | problems | converged | converged, dense check clean | diverged | "
         "100 iterations | total s | median s |", "|---|---|---|---|---|---|---|---|"]
    for m in MODES:
        s = summ[m]
        L.append(f"| {m} | {s['problems']} | {s['converged']} | {s['converged_clean']} | "
                 f"{s['diverged']} | {s['max_iter']} | {s['total_time_s']:.1f} | "
                 f"{s['median_time_s']:.2f} |")
    L += ["", f"Per problem, screened / all rows (medians): time per iteration "
          f"{f3(meta['median_ratio_per_iteration'])}, time of the attempt "
          f"{f3(meta['median_ratio_time'])}.  Where both converged ({len(both)}): objective "
          f"ratio median {f3(meta['objective_ratio_median'])}, more than 5 % worse screened "
          f"on {meta['objective_worse_5pct']}, more than 5 % better on "
          f"{meta['objective_better_5pct']}.", "",
          "## Every problem", "",
          "| problem | rows | kept | all rows: status | it | ms/it | objective | "
          "screened: status | it | ms/it | objective | solves |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def cell(x):
        return " ".join(str(x["status"]).split())[:34] + ("" if x.get("clean") else " (check fails)")
    for r in rows:
        p, s = r[MODES[0]], r[MODES[1]]
        kept = s["screening"][0]["rows"] if s.get("screening") else "-"
        L.append(f"| suite s{p['seed']} | {p.get('rows', '-')} | {kept} | {cell(p)} | "
                 f"{p['iterations']} | {f3(p['ms_per_iteration'])} | {f3(p['objective'])} | "
                 f"{cell(s)} | {s['iterations']} | {f3(s['ms_per_iteration'])} | "
                 f"{f3(s['objective'])} | {len(s.get('screening') or [])} |")
    out.with_suffix(".md").write_text("\n".join(L) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
