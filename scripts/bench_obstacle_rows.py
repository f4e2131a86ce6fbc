"""The ladder's first attempt on the generated obstacle problems: obstacle rows as the plain
soft maximum against the soft maximum shifted by its largest term (the planner's).

Both forms have the same value wherever the plain one is finite; the plain one overflows
(exp(BETA d) for a point d > 2.36 m outside a box's or cylinder's half-space), its Jacobian
turns NaN and IPOPT stops with Invalid_Number_Detected.  For each generated suite problem
with an obstacle, the planner's own first attempt (the quasi-static guess or the front end's
detour, objective Hessian, at most 100 iterations, stopped when it diverges or stalls) runs in
a fresh process with each form, from the same initial point (checked: the same guess digest).
Interpreted derivatives (solver.compile false) for both, so no gcc runs.

Writes OUT.md and OUT.json (default results/obstacle_rows).
Run: python scripts/bench_obstacle_rows.py [--seeds 100] [--out results/obstacle_rows]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import platform
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))


def _plain_soft_max(v):
    """The unshifted soft maximum (the planner's form before the shift)."""
    import casadi as ca

    from cableplan.planner.constraints import obstacles as O
    return ca.log(ca.sum1(ca.exp(O.BETA * v))) / O.BETA - np.log(v.numel()) / O.BETA


def obstacle_seeds(n: int):
    """The seeds below ``n`` whose generated suite problem has an obstacle."""
    from cableplan.generator import GenerationError, generate_problem
    for seed in range(n):
        try:
            g = generate_problem(seed, "suite")
        except GenerationError:
            continue
        if g.certificate.obstacles:
            yield seed


def child(seed: int, form: str) -> dict:
    from cableplan.generator import generate_problem
    from cableplan.planner import Planner
    from cableplan.planner.ladder import first_point
    from cableplan.planner.constraints import obstacles as O
    from cableplan.problem import parse_problem
    if form == "plain":
        O._soft_max = _plain_soft_max
    d = generate_problem(seed, "suite").problem
    d.setdefault("solver", {})["compile"] = False
    pl = Planner(parse_problem(d))
    start, goal, hover, T, x0, how = first_point(pl)
    t = time.perf_counter()
    plan = pl.run(x0, start, goal, hover, T, "objective", max_iter=100, stall=True,
                  diverge=True)
    return dict(seed=seed, form=form, status=plan.info["status"],
                ok=bool(plan.info["ipopt_success"]), iterations=plan.info["iterations"],
                time_s=time.perf_counter() - t, guess=how,
                x0=hashlib.sha1(np.round(x0, 12).tobytes()).hexdigest()[:12])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--out", default=str(ROOT / "results" / "obstacle_rows"))
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print("RESULT" + json.dumps(child(int(a.child[0]), a.child[1])), flush=True)
        return 0
    from bench_robustness import _commit
    rows = []
    for seed in obstacle_seeds(a.seeds):
        pair = {}
        for form in ("plain", "shifted"):
            r = subprocess.run([sys.executable, __file__, "--child", str(seed), form],
                               capture_output=True, text=True, timeout=900, cwd=ROOT)
            line = [s for s in r.stdout.splitlines() if s.startswith("RESULT")]
            pair[form] = json.loads(line[0][6:]) if line else dict(
                seed=seed, form=form, status="error: " + r.stderr.strip()[-200:], ok=False,
                iterations=None, time_s=None, x0=None)
        pair["same_guess"] = pair["plain"]["x0"] == pair["shifted"]["x0"]
        rows.append(pair)
        print(f"s{seed}: plain {pair['plain']['status'][:30]} | shifted "
              f"{pair['shifted']['status'][:30]}", flush=True)

    same = [r for r in rows if r["same_guess"]]

    def count(form, pred):  # over the pairs that started from the same point
        return sum(bool(pred(r[form])) for r in same)

    summ = {f: dict(problems=len(same), converged=count(f, lambda x: x["ok"]),
                    invalid_number=count(f, lambda x: "Invalid_Number" in x["status"]),
                    diverged=count(f, lambda x: x["status"].startswith("diverged")),
                    max_iter=count(f, lambda x: "Maximum_Iterations" in x["status"]))
            for f in ("plain", "shifted")}
    meta = dict(date=datetime.now().strftime("%Y-%m-%d %H:%M"), commit=_commit(),
                machine=f"{platform.machine()}, 2 cores (shared)",
                command="python scripts/bench_obstacle_rows.py"
                + (f" --seeds {a.seeds}" if a.seeds != 100 else ""),
                same_guess=sum(r["same_guess"] for r in rows))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(dict(meta=meta, summary=summ, rows=rows),
                                                   indent=1))
    L = ["# Obstacle rows: the first attempt with the plain and the shifted soft maximum", "",
         f"{meta['date']}, {meta['machine']}, commit `{meta['commit']}`.  The ladder's first "
         "attempt (objective Hessian, at most 100 iterations) on every generated suite problem "
         "with an obstacle, each form in a fresh process.  The summary counts the pairs that "
         f"started from the same initial point ({meta['same_guess']} of {len(rows)}; the "
         "others got another front-end path in the second process: the front end's searches "
         f"are time-limited).  Reproduce: `{meta['command']}`.", "",
         "| form | problems | converged | Invalid_Number_Detected | diverged | 100 iterations |",
         "|---|---|---|---|---|---|"]
    for f in ("plain", "shifted"):
        s = summ[f]
        L.append(f"| {f} | {s['problems']} | {s['converged']} | {s['invalid_number']} | "
                 f"{s['diverged']} | {s['max_iter']} |")
    L += ["", "## Every problem", "",
          "| problem | plain | iterations | shifted | iterations |", "|---|---|---|---|---|"]
    L[-2] = "| problem | same initial point | plain | iterations | shifted | iterations |"
    L[-1] = "|---|---|---|---|---|---|"

    def cell(x):
        return " ".join(str(x["status"]).split())[:50]
    for r in rows:
        p, s = r["plain"], r["shifted"]
        L.append(f"| suite s{p['seed']} | {'yes' if r['same_guess'] else 'no'} | {cell(p)} | "
                 f"{p['iterations']} | {cell(s)} | {s['iterations']} |")
    out.with_suffix(".md").write_text("\n".join(L) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
