"""The feasible SQP first (``solver.feasible_sqp: true``, the default) against IPOPT's ladder
alone (``false``), on the generated suite and the shipped problems.

Each problem is solved by ``Planner(problem).solve()`` in a fresh Python process per mode
(scripts/bench_robustness.py's runner), the two modes alternating problem by problem so both
see the same load, with ``solver.time_limit`` LIMIT and ``solver.compile: auto`` (the cached
compiled derivatives of earlier runs; whether a run had them is recorded in OUT.json,
``compiled``).  Recorded per run: the
verdict, a clean dense check, whether an attempt converged (*optimal*), wall time (building the
NLP and the guide plus the solve), iterations, the objective (each problem's own
normalization: the snap term divided by its first guess's, the same guess in both modes) and
the first attempt's strategy.

Writes OUT.md, OUT.json (default results/feasible_sqp) and OUT.partial.jsonl as problems
finish (``--resume`` goes on from it, ``--report`` only writes the tables).
Run: python scripts/bench_feasible_sqp.py [--seeds 100] [--limit 60] [--no-shipped]
     [--resume | --report]
"""
from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import platform
import statistics
import tempfile
from datetime import datetime
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_robustness",
                                               ROOT / "scripts" / "bench_robustness.py")
rob = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rob)
MODES = ("feasible SQP first", "IPOPT only")


def _jobs(seeds: int, shipped: bool):
    from cableplan.generator import GenerationError, generate_problem
    out = []
    for seed in range(seeds):
        try:
            g = generate_problem(seed, "suite")
        except GenerationError:
            continue
        c = g.certificate
        out.append((f"s{seed}", g.problem, f"{c.system_class}, n {c.n}, {len(c.robots)} "
                    f"robot(s), {len(c.obstacles)} obstacle(s)"))
    if shipped:
        for path in sorted((ROOT / "problems").glob("*.yaml")):
            d = yaml.safe_load(path.read_text())
            if "task" in d:
                out.append((path.stem, d, "shipped"))
    return out


def _one(data, mode, limit, tmp, tag) -> dict:
    d = copy.deepcopy(data)
    s = d.setdefault("solver", {})
    s.update(time_limit=limit, compile="auto", feasible_sqp=mode == MODES[0])
    res = rob.solve_in_subprocess(d, limit + 30.0, Path(tmp), tag)
    chk = res.get("check") or {}
    wall = rob.solve_wall(res)
    att = res.get("attempts") or [{}]
    clean = res.get("verdict") == "solved" and bool(chk) and max(chk.values()) <= 0.0
    return dict(verdict=res.get("verdict"), clean=clean,
                optimal=clean and str(res.get("status", "")) == "solved", wall_s=wall,
                iterations=res.get("iterations"), objective=res.get("objective"),
                first=att[0].get("strategy"), first_status=att[0].get("status"),
                attempts=len(att), compiled=res.get("compiled_derivatives"),
                status=str(res.get("status", ""))[:200])


def _summary(rows, mode):
    r = [x[mode] for x in rows]
    wall = [x["wall_s"] for x in r if x["wall_s"] is not None]
    return dict(problems=len(r), solved=sum(x["clean"] for x in r),
                optimal=sum(x["optimal"] for x in r),
                wall_median_s=statistics.median(wall), wall_p90_s=rob._pct(wall, 90),
                wall_max_s=max(wall), over_60_s=sum(w > 60 for w in wall),
                total_s=sum(wall))


def report(meta, rows) -> tuple[str, dict]:
    gen = [x for x in rows if x["name"].startswith("s") and x["name"][1:].isdigit()]
    summ = {g: {m: _summary(sel, m) for m in MODES}
            for g, sel in (("generated", gen), ("shipped", [x for x in rows if x not in gen]))
            if sel}
    both = [x for x in rows if x[MODES[0]]["optimal"] and x[MODES[1]]["optimal"]
            and x[MODES[0]]["objective"] and x[MODES[1]]["objective"]]
    ratio = sorted(x[MODES[0]]["objective"] / x[MODES[1]]["objective"] for x in both)
    tr = sorted(x[MODES[0]]["wall_s"] / x[MODES[1]]["wall_s"] for x in rows
                if x[MODES[0]]["wall_s"] and x[MODES[1]]["wall_s"])
    objective = dict(both_optimal=len(both),
                     ratio_median=statistics.median(ratio) if ratio else None,
                     ratio_p10=rob._pct(ratio, 10) if ratio else None,
                     ratio_p90=rob._pct(ratio, 90) if ratio else None,
                     worse_5pct=sum(v > 1.05 for v in ratio),
                     better_5pct=sum(v < 0.95 for v in ratio),
                     wall_ratio_median=statistics.median(tr) if tr else None)
    L = [f"# Feasible SQP first against IPOPT's ladder alone",
         "",
         f"{meta['date']}, {meta['machine']}, planner of commit `{meta['commit']}`; "
         f"solver.time_limit {meta['limit']:g} s, compile auto (cached compiled derivatives), "
         "each problem in a fresh process per mode, the modes alternating problem by problem.",
         "",
         "*solved*: verdict `solved` and a clean dense check; *optimal*: an attempt converged; "
         "*wall*: building the NLP and the guide plus the solve; *objective*: the problem's own "
         "(the snap term divided by the first guess's snap, the same guess in both modes).",
         "",
         f"Reproduce: `{meta['command']}`",
         "", "## Summary", "",
         "| problems | mode | count | solved | optimal | wall median s | p90 | max | over 60 s "
         "| total s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for g, per in summ.items():
        for m, s in per.items():
            L.append(f"| {g} | {m} | {s['problems']} | {s['solved']} | {s['optimal']} | "
                     f"{rob._fmt(s['wall_median_s'])} | {rob._fmt(s['wall_p90_s'])} | "
                     f"{rob._fmt(s['wall_max_s'], 1)} | {s['over_60_s']} | "
                     f"{rob._fmt(s['total_s'], 0)} |")
    o = objective
    L += ["", f"Per problem, wall time {MODES[0]} / {MODES[1]}: median "
          f"{rob._fmt(o['wall_ratio_median'])}.", "",
          f"Objective where both modes converged ({o['both_optimal']} problems), "
          f"{MODES[0]} / {MODES[1]}: median {rob._fmt(o['ratio_median'], 3)}, "
          f"p10 {rob._fmt(o['ratio_p10'], 3)}, p90 {rob._fmt(o['ratio_p90'], 3)}; "
          f"more than 5 % worse: {o['worse_5pct']}, more than 5 % better: {o['better_5pct']} "
          "(local optima: the feasible SQP stays in the guess's basin, IPOPT's iterates leave "
          "it).", "", "## Every problem", "",
          "| problem | kind | mode | verdict | solved | optimal | wall s | iterations | "
          "objective | first attempt | status |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for x in rows:
        for m in MODES:
            r = x[m]
            L.append(f"| {x['name']} | {x['kind']} | {m} | {r['verdict']} | "
                     f"{'yes' if r['clean'] else 'no'} | {'yes' if r['optimal'] else 'no'} | "
                     f"{rob._fmt(r['wall_s'], 1)} | {r['iterations']} | "
                     f"{rob._fmt(r['objective'], 4)} | {(r['first'] or '')[-40:]}: "
                     f"{(r['first_status'] or '')[:30]} | "
                     f"{'' if r['optimal'] else r['status'][:90]} |")
    return "\n".join(L) + "\n", dict(summary=summ, objective=objective)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--limit", type=float, default=60.0)
    ap.add_argument("--no-shipped", action="store_true")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "results" / "feasible_sqp"))
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_suffix(".partial.jsonl")
    rows = ([json.loads(x) for x in partial.read_text().splitlines() if x.strip()]
            if (a.resume or a.report) and partial.exists() else [])
    if not (a.resume or a.report) and partial.exists():
        partial.unlink()
    done = {r["name"] for r in rows}
    if not a.report:
        with tempfile.TemporaryDirectory() as tmp:
            for i, (name, data, kind) in enumerate(_jobs(a.seeds, not a.no_shipped)):
                if name in done:
                    continue
                row = dict(name=name, kind=kind)
                for j, m in enumerate(MODES if i % 2 == 0 else MODES[::-1]):
                    row[m] = _one(data, m, a.limit, tmp, f"{i}_{j}")
                rows.append(row)
                with partial.open("a") as fh:
                    fh.write(json.dumps(row, default=str) + "\n")
                print(f"{name}: " + " | ".join(
                    f"{m}: {row[m]['verdict']} {rob._fmt(row[m]['wall_s'], 1)} s "
                    f"obj {rob._fmt(row[m]['objective'], 4)}" for m in MODES), flush=True)
    cmd = "python scripts/bench_feasible_sqp.py" + (
        f" --seeds {a.seeds}" if a.seeds != 100 else "") + (
        f" --limit {a.limit:g}" if a.limit != 60 else "") + (
        " --no-shipped" if a.no_shipped else "")
    meta = dict(date=datetime.now().strftime("%Y-%m-%d %H:%M"), commit=rob._commit(),
                machine=f"{platform.machine()}, 2 cores (shared)", limit=a.limit, command=cmd)
    md, summ = report(meta, rows)
    out.with_suffix(".md").write_text(md)
    out.with_suffix(".json").write_text(json.dumps(dict(meta=meta, **summ, rows=rows),
                                                   indent=1, default=str))
    print(f"wrote {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
