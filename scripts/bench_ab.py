"""A/B benchmark: the planner of an earlier commit against this tree, on generated problems.

Each generated problem (``cableplan generate --family suite --seed S``) is solved by
``Planner(problem).solve()`` in fresh Python processes, one at a time, alternating the two
planners problem by problem (the machine is shared: interleaving exposes both to the same
load), with ``solver.compile: true`` and ``solver.time_limit`` LIMIT.  Before the timed runs,
an untimed run (of the new planner by default, time limit WARM_LIMIT) fills the compile cache
and waits for the background compiles it started, so the timed runs are a user's second run.  The earlier commit is checked out
into a temporary git worktree.

Writes OUT.md and OUT.json: per problem and planner, the verdict, whether IPOPT converged,
wall time, iterations and every attempt of the recovery ladder; and the medians.

Run: python scripts/bench_ab.py --old COMMIT --seeds 7 21 37 ... [--limit 60]
     [--warm new] [--warm-limit 20] [--out results/ab]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run_one(problem_file: str, result_file: str, limit: float) -> int:
    from cableplan.planner.nlp import Planner
    from cableplan.problem import load_problem
    p = load_problem(problem_file)
    p.solver["compile"] = True
    p.solver["time_limit"] = limit
    t0 = time.perf_counter()
    plan = Planner(p).solve()
    wall = time.perf_counter() - t0
    chk = plan.info.get("check") or plan.check()
    clean = all(v == 0.0 for k, v in chk.items() if isinstance(v, float))
    out = {"wall_s": wall, "verdict": plan.info.get("verdict"),
           "optimal": bool(plan.info.get("optimal")), "clean": clean,
           "iterations": plan.info.get("iterations"),
           "attempts": [{k: a.get(k) for k in ("strategy", "status", "iterations", "time_s")}
                        for a in plan.info.get("attempts", [])]}
    Path(result_file).write_text(json.dumps(out))
    return 0


def _wait_builds(timeout=900.0):
    sys.path.insert(0, str(ROOT))
    from cableplan.compiled import cache_dir
    d = cache_dir()
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if not d.is_dir() or not any(time.time() - p.stat().st_mtime < 900
                                     for p in d.glob("*.building")):
            return
        time.sleep(1.0)


def _solve(tree: Path, pfile: Path, limit: float, work: Path, tag: str) -> dict:
    rfile = work / f"{tag}.json"
    env = dict(os.environ, PYTHONPATH=str(tree))
    t0 = time.perf_counter()
    try:
        subprocess.run([sys.executable, str(Path(__file__).resolve()), "--run-one", str(pfile),
                        str(rfile), str(limit)], env=env, cwd=str(tree), timeout=limit + 120,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        res = json.loads(rfile.read_text())
    except (subprocess.TimeoutExpired, OSError, ValueError) as exc:
        res = {"wall_s": time.perf_counter() - t0, "verdict": f"error ({type(exc).__name__})",
               "optimal": False, "clean": False, "iterations": None, "attempts": []}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--old", required=True, help="the earlier commit")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--limit", type=float, default=60.0)
    ap.add_argument("--warm", nargs="*", default=["new"], choices=["old", "new"],
                    help="planners whose untimed run fills the cache first (default: new)")
    ap.add_argument("--warm-limit", type=float, default=20.0,
                    help="time limit of the untimed runs (s)")
    ap.add_argument("--out", default=str(ROOT / "results" / "ab"))
    a = ap.parse_args(argv)
    old_rev = subprocess.run(["git", "rev-parse", "--short", a.old], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.strip()
    new_rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "cableplan"], cwd=ROOT,
                           capture_output=True, text=True).stdout.strip() != ""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        old_tree = work / "old"
        subprocess.run(["git", "worktree", "add", "--detach", str(old_tree), a.old], cwd=ROOT,
                       check=True, capture_output=True)
        try:
            trees = {"old": old_tree, "new": ROOT}
            for s in a.seeds:
                pfile = work / f"s{s}.yaml"
                subprocess.run([sys.executable, "-m", "cableplan", "generate", "--family",
                                "suite", "--seed", str(s), "--out", str(pfile)], check=True,
                               cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                               capture_output=True)
                # untimed: fill the compile cache (the constraint-Jacobian libraries are
                # keyed by the code, so the old planner shares those the new one compiles)
                for k in a.warm:
                    _solve(trees[k], pfile, a.warm_limit, work, f"w{k}{s}")
                    _wait_builds()
                row = {"seed": s}
                for k, tree in trees.items():
                    row[k] = _solve(tree, pfile, a.limit, work, f"{k}{s}")
                rows.append(row)
                print(f"s{s}: old {row['old']['wall_s']:.1f} s {row['old']['verdict']}, "
                      f"new {row['new']['wall_s']:.1f} s {row['new']['verdict']}", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old_tree)], cwd=ROOT,
                           capture_output=True)
    out = Path(a.out)
    meta = {"date": datetime.now().strftime("%Y-%m-%d %H:%M"), "machine": platform.machine(),
            "cores": os.cpu_count(), "old": old_rev, "new": new_rev + (" + edits" if dirty else ""),
            "limit_s": a.limit, "seeds": a.seeds, "warm": a.warm}
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    out.with_suffix(".md").write_text(_markdown(meta, rows))
    return 0


def _solved(r):
    return r["verdict"] == "solved" and r["clean"]


def _markdown(meta, rows) -> str:
    L = [f"# A/B: planner {meta['old']} (old) against {meta['new']} (new)", "",
         f"{meta['date']}, {meta['machine']}, {meta['cores']} cores (shared); each problem in "
         f"fresh processes, old and new alternating, compile cache warm (an untimed run of "
         f"{' and '.join(meta['warm'])} first), solver.time_limit {meta['limit_s']:g} s.  *solved*: verdict solved "
         "and a clean dense check; *optimal*: an attempt converged (else the plan is a "
         "feasible point returned at the time limit).", "",
         f"Reproduce: `python scripts/bench_ab.py --old {meta['old']} --seeds "
         + " ".join(str(s) for s in meta["seeds"]) + f" --limit {meta['limit_s']:g}`", "",
         "## Summary", "", "| planner | problems | solved | optimal | wall median s | "
         "max | over 60 s |", "|---|---|---|---|---|---|---|"]
    for k in ("old", "new"):
        w = [r[k]["wall_s"] for r in rows]
        L.append(f"| {k} | {len(rows)} | {sum(_solved(r[k]) for r in rows)} | "
                 f"{sum(r[k]['optimal'] for r in rows)} | {statistics.median(w):.2f} | "
                 f"{max(w):.1f} | {sum(v > 60.0 for v in w)} |")
    ratio = [r["new"]["wall_s"] / r["old"]["wall_s"] for r in rows if r["old"]["wall_s"] > 0]
    L += ["", f"Median of the per-problem wall-time ratio new/old: "
              f"{statistics.median(ratio):.2f}.", "", "## Every problem", "",
          "| seed | old s | old | new s | new | new attempts |", "|---|---|---|---|---|---|"]
    for r in rows:
        o, n = r["old"], r["new"]

        def v(x):
            return ("optimal" if x["optimal"] else "feasible") if _solved(x) else x["verdict"]
        att = "; ".join(f"{t['strategy']}: {t['status']} ({t['iterations']} it, "
                        f"{t['time_s']:.1f} s)" for t in n["attempts"])
        L.append(f"| s{r['seed']} | {o['wall_s']:.1f} | {v(o)} | {n['wall_s']:.1f} | {v(n)} "
                 f"| {att} |")
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--run-one":
        sys.exit(_run_one(sys.argv[2], sys.argv[3], float(sys.argv[4])))
    sys.exit(main())
