"""Cost of one IPOPT iteration with MUMPS's automatic ordering and with QAMD (the planner's).

For each generated suite problem: the planner is built (compiled derivatives when cached), its
initial guess made as the ladder makes it, and IPOPT run from that guess for ``--iterations``
iterations with the objective's Hessian and with the exact one, three times each; the figure
is the median time per iteration.  The two orderings alternate problem by problem, each
solver built before it is timed (so gcc or solver construction never counts).  Writes
``results/linear_solver.md`` and ``.json``.

    python scripts/bench_linear_solver.py [--seeds 1 5 8 ...] [--iterations 15]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SEEDS = (1, 5, 6, 8, 24, 33, 40, 37, 27, 21, 91, 7, 65, 30)
ORDERINGS = {"automatic": {}, "QAMD": {"mumps_pivot_order": 6}}


def per_iteration(path: str, hessian: str, options: dict, iterations: int):
    """(median s per iteration over 3 runs, iterations of a run) for one problem file."""
    import cableplan.planner.nlp as nlp
    from cableplan.planner.ladder import first_point
    from cableplan.problem import load_problem
    nlp.LINEAR_SOLVER = dict(options)
    prob = load_problem(path)
    prob.solver["compile"] = "auto"
    pl = nlp.Planner(prob)
    start, goal, hover, T, x0, _ = first_point(pl)
    pl.solver(hessian, max_iter=iterations)
    ts, its = [], 0
    for _ in range(3):
        t0 = time.perf_counter()
        plan = pl.run(x0, start, goal, hover, T, hessian, max_iter=iterations)
        its = max(int(plan.info["iterations"]), 1)
        ts.append((time.perf_counter() - t0) / its)
    return float(np.median(ts)), its, dict(variables=pl.nx, rows=pl.ng)


def _child(args):
    path, hessian, ordering, iterations, out = args
    t, its, size = per_iteration(path, hessian, ORDERINGS[ordering], int(iterations))
    Path(out).write_text(json.dumps(dict(s_per_iteration=t, iterations=its, **size)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--out", default=str(ROOT / "results" / "linear_solver"))
    ap.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child(a.child)
        return 0
    work = Path(tempfile.mkdtemp(prefix="cp_linsol_"))
    rows = []
    for seed in a.seeds:
        pfile = work / f"s{seed}.yaml"
        subprocess.run([sys.executable, "-m", "cableplan", "generate", "--family", "suite",
                        "--seed", str(seed), "--out", str(pfile)], check=True,
                       stdout=subprocess.DEVNULL, cwd=ROOT)
        row = {"seed": seed}
        for hessian in ("objective", "exact"):
            for ordering in ORDERINGS:  # alternating, each in a fresh process
                res = work / f"s{seed}_{hessian}_{ordering}.json"
                env = dict(os.environ, PYTHONPATH=str(ROOT))
                p = subprocess.run([sys.executable, __file__, "--child", str(pfile), hessian,
                                    ordering, str(a.iterations), str(res)], env=env,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                   text=True, timeout=1800)
                if p.returncode != 0 or not res.exists():
                    row[f"{hessian}_{ordering}"] = None
                    row[f"{hessian}_{ordering}_error"] = p.stderr.strip().splitlines()[-1:]
                    continue
                r = json.loads(res.read_text())
                row[f"{hessian}_{ordering}"] = r["s_per_iteration"]
                row["variables"], row["rows"] = r["variables"], r["rows"]
            print(seed, hessian, {k: row.get(f"{hessian}_{k}") for k in ORDERINGS}, flush=True)
        rows.append(row)
    _write(a, rows)
    return 0


def _ms(v):
    return "-" if v is None else f"{1e3 * v:.0f}"


def _write(a, rows):
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip()
    meta = {"date": datetime.now().strftime("%Y-%m-%d %H:%M"), "commit": commit,
            "machine": f"{platform.machine()}, {os.cpu_count()} cores (shared)",
            "iterations": a.iterations,
            "command": "python scripts/bench_linear_solver.py " + " ".join(sys.argv[1:])}
    ratios = {h: [r[f"{h}_QAMD"] / r[f"{h}_automatic"] for r in rows
                  if r.get(f"{h}_QAMD") and r.get(f"{h}_automatic")]
              for h in ("objective", "exact")}
    lines = ["# IPOPT iteration cost: MUMPS's automatic ordering against QAMD", "",
             f"{meta['date']}, {meta['machine']}, commit `{commit}`.  Each figure: the median "
             f"over three runs of {a.iterations} iterations from the ladder's initial guess "
             "of the time per iteration (ms), each ordering in its own process, the solver "
             "built before it is timed.  Reproduce: `" + meta["command"].strip() + "`.", "",
             "| Hessian | problems | QAMD / automatic, median | best | worst |",
             "|---|---|---|---|---|"]
    for h, v in ratios.items():
        if v:
            lines.append(f"| {h} | {len(v)} | {np.median(v):.2f} | {min(v):.2f} | "
                         f"{max(v):.2f} |")
    lines += ["", "| seed | variables | rows | objective: automatic | QAMD | exact: automatic "
              "| QAMD |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| s{r['seed']} | {r.get('variables', '-')} | {r.get('rows', '-')} | "
                     f"{_ms(r.get('objective_automatic'))} | {_ms(r.get('objective_QAMD'))} | "
                     f"{_ms(r.get('exact_automatic'))} | {_ms(r.get('exact_QAMD'))} |")
    out = Path(a.out)
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows,
                                                    "ratios": ratios}, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
