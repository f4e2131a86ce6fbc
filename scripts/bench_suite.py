"""Benchmark suite: the planner on seeded generated problems and on every shipped problem.

The generated problems come from ``cableplan.generator.generate_problem(seed, "suite")``: per
seed a class (a, b or c), 0 to 3 obstacles on the straight path, class c with n up to 12 and
two to four robots, a duration drawn between 1.05x and 2x the witness's shortest passing
duration (from comfortable to near the limit).  Each is feasible by construction (a witness
motion passes the dense check with margins), so every verdict but ``solved`` with a clean
dense check is a planner failure, and ``infeasible`` is a wrong verdict.  The shipped
problems (``problems/*.yaml``, the issue variants a7_sideways, c1_sphere_low and
c3_thin_cylinder among them) are solved as written.

Each problem is solved by ``Planner(problem).solve()`` in a fresh Python process (see
scripts/bench_robustness.py, whose runner this reuses), with ``solver.time_limit`` LIMIT and
killed after LIMIT + 30 s.  The wall time includes building the NLP and the guide (statics,
front end), not the interpreter start and the imports (a killed solve: the whole process).

With ``--compile`` the constraint derivatives are compiled to C (``solver.compile: true``) and
each problem is solved twice: first untimed, which compiles and caches every library its solve
needs (one per topology and spline layout; gcc takes 5-60 s each), then timed, with the cache
warm (the targets are for cached compiled derivatives, a user's second run of a problem; the
exact Hessian's library, which a run compiles in the background, is waited for).  A
timed run whose library is still not cached (its first run took another path through the
recovery ladder, or gcc took longer than the first run) runs with ``compile: auto``,
interpreted, and is flagged ``interpreted (library not cached)``; the background compiler it
starts is stopped.  ``--warm-only`` runs the first pass alone, ``--no-warm`` the second alone
(on a cache a ``--warm-only`` run filled).  The per-instant constraint Function
(cableplan.planner.instant, one per structure) is cached too; with ``--no-warm`` the missing
ones are built before the timed runs, and their build times are reported apart (what the
first run of a new structure adds).

Writes OUT.md and OUT.json (default results/suite_benchmark).

Run: python scripts/bench_suite.py [--seeds 100] [--seed-start 0] [--limit 60]
     [--no-shipped] [--compile] [--out results/suite_benchmark]
"""
from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import platform
import tempfile
from datetime import datetime
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_robustness",
                                               ROOT / "scripts" / "bench_robustness.py")
rob = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rob)
VARIANTS = ("a7_sideways", "c1_sphere_low", "c3_thin_cylinder")


def _stop_background_builds():
    """Kill the background compilers a timed run left (`compile: auto` on a library not
    cached: a detached gcc, see cableplan.compiled) and remove their locks and files."""
    import os
    import shutil
    import signal
    from cableplan.compiled import cache_dir
    d = cache_dir()
    mark = str(d / ".build-")
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            cmd = (proc / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if mark in cmd:
            try:
                os.killpg(int(proc.name), signal.SIGKILL)
            except (OSError, ValueError):
                pass
    if d.is_dir():
        for b in d.glob(".build-*"):
            shutil.rmtree(b, ignore_errors=True)
        for lock in d.glob("*.building"):
            lock.unlink(missing_ok=True)


def _wait_background_builds(timeout: float = 900.0):
    """Wait until no background compile is running in the cache (a warm run's exact-Hessian
    library is compiled in the background, see cableplan.planner.hessian)."""
    import time
    from cableplan.compiled import cache_dir
    d = cache_dir()
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        locks = [p for p in d.glob("*.building") if time.time() - p.stat().st_mtime < 900] \
            if d.is_dir() else []
        if not locks:
            return
        time.sleep(1.0)


def _ok(res) -> bool:
    chk = res.get("check") or {}
    return res.get("verdict") == "solved" and bool(chk) and max(chk.values()) <= 0.0


def _reason(res) -> str:
    if _ok(res):
        st = str(res.get("status", ""))
        return "" if st == "solved" else st[:160]
    chk = res.get("check") or {}
    worst = [f"{k} {v:.3g} {rob.UNITS.get(k, '')}" for k, v in chk.items() if v > 0]
    return (str(res.get("status", ""))[:160] + ("; dense check: " + ", ".join(worst)
                                                if worst else ""))


def _row(name, res, meta):
    wall = rob.solve_wall(res)
    return dict(name=name, **meta, verdict=res.get("verdict"), ok=_ok(res),
                optimal=_ok(res) and str(res.get("status", "")) == "solved",
                wall_s=wall, solve_time_s=res.get("solve_time_s"),
                iterations=res.get("iterations"), reason=_reason(res),
                check=res.get("check"), instant_source=res.get("instant_source"),
                attempts=[{k: a.get(k) for k in ("strategy", "status", "iterations", "time_s")}
                          for a in (res.get("attempts") or [])],
                refinements=res.get("refinements"))


def _fill_instant_cache(jobs) -> list:
    """Build and cache every job's per-instant Function (cableplan.planner.instant), what an
    untimed first run would have stored; returns the seconds of each one built (a first run
    of a new structure pays that on top of the timed wall)."""
    import time

    from cableplan.planner import instant
    from cableplan.planner.constraints import FAMILIES
    from cableplan.problem import parse_problem
    built = []
    for _, data, _ in jobs:
        try:
            p = parse_problem(copy.deepcopy(data))
        except Exception:  # a problem that does not load is reported by its timed run
            continue
        t0 = time.perf_counter()
        f = instant.instant_function(p, [c for c in (k(p) for k in FAMILIES) if c.active])
        if f.source == "built":
            built.append(time.perf_counter() - t0)
    return built


def _summary(rows):
    n = len(rows)
    ok = [r for r in rows if r["ok"]]
    wall = [r["wall_s"] for r in rows]
    return dict(problems=n, solved=len(ok), solved_pct=100.0 * len(ok) / max(n, 1),
                optimal=sum(r["optimal"] for r in rows),
                wrong_infeasible=sum(r["verdict"] == "infeasible" for r in rows),
                wall_median_s=rob._pct(wall, 50), wall_p90_s=rob._pct(wall, 90),
                wall_max_s=max((w for w in wall if w is not None), default=None),
                over_60_s=sum(w is not None and w > 60 for w in wall),
                gcc_in_timed_run=sum(bool(r.get("gcc_in_timed_run")) for r in rows),
                iterations_median=rob._pct([r["iterations"] for r in ok], 50),
                iterations_p90=rob._pct([r["iterations"] for r in ok], 90))


def markdown(meta, rows, groups) -> str:
    L = ["# Benchmark suite: generated feasible problems and the shipped ones", "",
         f"{meta['date']}, {meta['machine']}, planner of commit `{meta['commit']}`; "
         f"solver.time_limit {meta['limit']:g} s, solver.compile {meta['compile']}, one "
         "problem at a time, each in a fresh process"
         + ((" (no untimed first run: `--no-warm`, the compile cache filled by earlier "
             "runs; every timed run uses `compile: auto`, and one whose library was missing "
             "is marked below)" if meta.get("no_warm") else
             " (the timed run is each problem's second: a first, untimed run compiled and "
             "cached its derivative libraries)") if meta["compile"] else "") + ".", "",
         "*solved*: verdict `solved` and a clean dense check (10x the collocation grid); "
         "*optimal*: an attempt converged (the rest are feasible plans returned at the time limit, "
         "`optimal: false`).  *wall*: building the NLP and the guide plus the solve.  Every "
         "generated problem is feasible (a certified witness), so each other verdict is a "
         "planner failure; `infeasible` on one of them would be a wrong verdict.", "",
         f"Reproduce: `{meta['command']}`; one problem: `cableplan generate --family suite "
         "--seed S --out p.yaml && cableplan solve p.yaml --out out/p`.", "",
         "## Summary", "",
         "| group | problems | solved | optimal | wrong `infeasible` | wall median s | p90 | max "
         "| over 60 s | iterations median (solved) | p90 |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for g, s in groups.items():
        L.append(f"| {g} | {s['problems']} | {s['solved']} ({s['solved_pct']:.0f} %) | "
                 f"{s['optimal']} | {s['wrong_infeasible']} | {rob._fmt(s['wall_median_s'])} | "
                 f"{rob._fmt(s['wall_p90_s'])} | {rob._fmt(s['wall_max_s'])} | {s['over_60_s']} | "
                 f"{rob._fmt(s['iterations_median'], 0)} | {rob._fmt(s['iterations_p90'], 0)} |")
    if meta["compile"]:
        n = sum(bool(r.get("gcc_in_timed_run")) for r in rows)
        L += ["", f"Timed runs whose derivative library was not cached (run interpreted, "
              f"marked in the notes): {n} of {len(rows)}."]
        nb = sum(r.get("instant_source") == "built" for r in rows)
        L += ["", f"Timed runs that built their per-instant function (not in the cache, see "
              f"cableplan.planner.instant): {nb} of {len(rows)}."]
        if meta.get("instant_built"):
            L += [f"Before the timed runs, {meta['instant_built']} structures' per-instant "
                  f"functions were built and cached (median {meta['instant_build_median_s']:.2f} s, "
                  f"max {meta['instant_build_max_s']:.2f} s each): what the first run of a "
                  "new structure adds to its wall time."]
    fails = [r for r in rows if not r["ok"]]
    L += ["", f"## Failures ({len(fails)})", ""]
    L += [f"- **{r['name']}** ({r.get('desc', '')}): {r['verdict']}: {r['reason']}"
          for r in fails] or ["None."]
    L += ["", "## Every problem", "",
          "| problem | class | n | robots | order | obstacles | T s | T / shortest witness T "
          "| verdict | solved | optimal | wall s | iterations | note |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['name']} | {r.get('cls', '-')} | {r.get('n', '-')} | "
                 f"{r.get('robots', '-')} | {r.get('order', '-')} | {r.get('obstacles', '-')} "
                 f"| {rob._fmt(r.get('T'), 1)} | {rob._fmt(r.get('slack'))} | {r['verdict']} | "
                 f"{'yes' if r['ok'] else 'no'} | {'yes' if r['optimal'] else 'no'} | "
                 f"{rob._fmt(r['wall_s'], 1)} | {rob._fmt(r['iterations'])} | "
                 f"{r['reason'][:90]} |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--limit", type=float, default=60.0, help="solver.time_limit, s")
    ap.add_argument("--no-shipped", action="store_true")
    ap.add_argument("--compile", action="store_true",
                    help="compiled derivatives, each problem solved once untimed first")
    ap.add_argument("--warm-only", action="store_true",
                    help="with --compile: only the untimed pass (fill the cache)")
    ap.add_argument("--no-warm", action="store_true",
                    help="with --compile: no untimed pass (the cache was filled by --warm-only)")
    ap.add_argument("--out", default=str(ROOT / "results" / "suite_benchmark"))
    a = ap.parse_args(argv)
    from cableplan.generator import GenerationError, generate_problem
    from cableplan.problem import load_problem

    jobs = []
    for seed in range(a.seed_start, a.seed_start + a.seeds):
        try:
            g = generate_problem(seed, "suite")
        except GenerationError as exc:
            print(f"seed {seed}: generation failed: {exc}", flush=True)
            continue
        c = g.certificate
        meta = dict(cls=c.system_class, n=c.n, robots=len(c.robots), order=c.derivative_order,
                    obstacles=len(c.obstacles), T=c.duration_s, slack=c.duration_slack,
                    group="generated", desc=f"class {c.system_class}, n {c.n}, "
                    f"{len(c.robots)} robot(s), {len(c.obstacles)} obstacle(s)")
        jobs.append((f"suite s{seed}", g.problem, meta))
    if not a.no_shipped:
        for path in sorted((ROOT / "problems").glob("*.yaml")):
            d = yaml.safe_load(path.read_text())
            if "task" not in d:
                continue  # a cable file, not a problem
            p = load_problem(path)
            meta = dict(cls=p.system.system_class, n=p.system.n, robots=len(p.system.robots),
                        order=p.flatmap.order, obstacles=len(p.obstacles), T=p.duration,
                        slack=None, desc="shipped",
                        group="issue variants" if path.stem in VARIANTS else "shipped")
            jobs.append((path.stem, d, meta))
    rows = []
    out = Path(a.out)
    instant_built = []
    if a.compile and a.no_warm:
        # the per-instant Functions, as the compiled libraries, come from the cache (an
        # untimed first run stores both); building the ones missing is timed apart
        instant_built = _fill_instant_cache(jobs)
        print(f"instant functions built for {len(instant_built)} structures", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, data, meta) in enumerate(jobs):
            data = copy.deepcopy(data)
            s = data.setdefault("solver", {})
            s["time_limit"] = a.limit
            s["compile"] = bool(a.compile)
            warm = {"wall_s": None}
            if a.compile and not a.no_warm:  # untimed: compiles what this solve needs
                warm = rob.solve_in_subprocess(data, a.limit + 600.0, Path(tmp), f"w{i}")
                _wait_background_builds()
                if a.warm_only:
                    print(f"[{i + 1}/{len(jobs)}] {name}: cache warmed in "
                          f"{warm['wall_s']:.1f} s", flush=True)
                    continue
            if a.compile:
                # the timed run as a user's second run: `auto` uses the cached library; one
                # the first run could not build (gcc over its time) is interpreted
                s["compile"] = "auto"
            res = rob.solve_in_subprocess(data, a.limit + 30.0, Path(tmp), f"p{i}")
            rows.append(_row(name, res, meta))
            r = rows[-1]
            if a.compile:
                _stop_background_builds()  # never let a started gcc run into the next problem
                r["warm_s"] = warm["wall_s"]
                r["compiled"] = res.get("compiled_derivatives")
                r["gcc_in_timed_run"] = r["compiled"] is False
                if r["gcc_in_timed_run"]:
                    r["reason"] = ("interpreted (library not cached); " + r["reason"]).rstrip(
                        "; ")
            print(f"[{i + 1}/{len(jobs)}] {name}: {r['verdict']} ok={r['ok']} "
                  f"{rob._fmt(r['wall_s'], 1)} s {r['reason'][:80]}", flush=True)
    if a.warm_only:
        return 0
    groups = {}
    for g in ("generated", "shipped", "issue variants"):
        sel = [r for r in rows if r["group"] == g]
        if sel:
            groups[g] = _summary(sel)
    for cls in ("a", "b", "c"):
        sel = [r for r in rows if r["group"] == "generated" and r["cls"] == cls]
        if sel:
            groups[f"generated, class {cls}"] = _summary(sel)
    for k in range(4):
        sel = [r for r in rows if r["group"] == "generated" and r["obstacles"] == k]
        if sel:
            groups[f"generated, {k} obstacle(s)"] = _summary(sel)
    cmd = "python scripts/bench_suite.py" + (f" --seeds {a.seeds}" if a.seeds != 100 else "") \
        + (f" --seed-start {a.seed_start}" if a.seed_start else "") \
        + (f" --limit {a.limit:g}" if a.limit != 60 else "") \
        + (" --compile" if a.compile else "") + (" --no-warm" if a.no_warm else "")
    meta = dict(date=datetime.now().strftime("%Y-%m-%d %H:%M"), commit=rob._commit(),
                machine=f"{platform.machine()}, 2 cores (shared)", limit=a.limit,
                compile=bool(a.compile), no_warm=bool(a.no_warm), command=cmd,
                instant_built=len(instant_built),
                instant_build_median_s=rob._pct(instant_built, 50) if instant_built else None,
                instant_build_max_s=max(instant_built, default=None))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(dict(meta=meta, groups=groups, rows=rows),
                                                   indent=1, default=str))
    out.with_suffix(".md").write_text(markdown(meta, rows, groups))
    print(f"wrote {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
