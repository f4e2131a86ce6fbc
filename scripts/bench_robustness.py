"""Robustness benchmark: the planner on seeded, provably feasible generated problems.

For each family and seed, ``cableplan.generator.generate_problem`` draws a problem with a
certificate (a witness motion that passes the dense check), then
``cableplan.planner.Planner(problem).solve()`` runs in a fresh subprocess under a wall-clock
timeout, so a hung solve is a recorded failure, not a hung benchmark.  Every problem is
feasible, so anything but ``solved`` is a planner failure; an ``infeasible`` verdict on one of
them is wrong.

Writes OUT.md and OUT.json (default results/robustness): per family the solved fraction,
verdict and status counts, median and p90 solve time and iterations; a per-problem table.

Run: python scripts/bench_robustness.py [--families a,b,c,a_obstacle,b_obstacle,c_obstacle]
     [--seeds 8] [--seed-start 0] [--timeout 120] [--compare-init] [--compile]
     [--out results/robustness]

``solver.compile`` is false unless ``--compile`` (no background gcc on a shared machine);
``--compare-init`` also solves every problem with ``solver.init: straight``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
CHECK_KEYS = ("thrust", "tilt", "tension", "collision", "separation", "floor", "body_rate")
UNITS = {"thrust": "N", "tilt": "rad", "tension": "N", "collision": "m", "separation": "m",
         "floor": "m", "body_rate": "rad/s"}
ALL_FAMILIES = ("a", "b", "c", "a_obstacle", "b_obstacle", "c_obstacle")


# -- the child: one solve -----------------------------------------------------------------------
def run_one(problem_path: str, out_path: str) -> int:
    """Solve one problem file and write the result as JSON (run in a fresh process)."""
    t0 = time.perf_counter()
    res = {"status": "error", "verdict": "error"}
    try:
        from cableplan.errors import InfeasibleError
        from cableplan.planner import Planner
        from cableplan.problem import load_problem
        prob = load_problem(problem_path)
        res["import_and_load_s"] = time.perf_counter() - t0
        try:
            planner = Planner(prob, progress=True)  # per-iteration lines on stderr: the
            res["build_s"] = planner.build_time_s    # parent reads the last one on a timeout
            res["instant_source"] = planner.instant_source  # built, or loaded from the cache
            plan = planner.solve()
        except InfeasibleError as exc:
            res.update(status=f"infeasible: {exc}", verdict="infeasible", iterations=0,
                       solve_time_s=None, check=None)
        else:
            info = plan.info
            status = str(info.get("status", "unknown"))
            verdict = info.get("verdict") or ("solved" if plan.success else
                                              "infeasible" if status.startswith("infeasible")
                                              else "not_found")
            chk = info.get("check") or {}
            res.update(status=status, verdict=verdict, success=bool(plan.success),
                       iterations=int(info.get("iterations", -1)),
                       solve_time_s=float(info.get("solve_time_s", float("nan"))),
                       method=info.get("method"), samples=info.get("samples"),
                       check={k: float(chk[k]) for k in CHECK_KEYS if k in chk},
                       binding=chk.get("binding"), attempts=info.get("attempts"),
                       refinements=info.get("refinements"),
                       objective=info.get("objective"), snap=info.get("snap"),
                       compiled_derivatives=info.get("compiled_derivatives"))
    except Exception as exc:  # recorded, never raised: the benchmark goes on
        res.update(status=f"error: {type(exc).__name__}: {exc}", verdict="error")
    res["child_wall_s"] = time.perf_counter() - t0
    Path(out_path).write_text(json.dumps(res, default=str))
    return 0


# -- the parent -----------------------------------------------------------------------------------
def bytecode_env(work: Path) -> dict:
    """The children read cableplan's compiled bytecode as an installed package's processes do:
    compiled once here into ``work/pycache`` (PYTHONPYCACHEPREFIX; the repository stays
    clean).  Without it, on a machine that sets PYTHONDONTWRITEBYTECODE (the benchmark
    machine does), each child compiled the modules it imports lazily inside the timed
    solve again (measured: 0.03-0.05 s per solve)."""
    import compileall
    prefix = Path(work) / "pycache"
    if not (prefix / ".done").exists():
        saved = sys.pycache_prefix
        sys.pycache_prefix = str(prefix)
        try:
            compileall.compile_dir(str(ROOT / "cableplan"), quiet=1)
        finally:
            sys.pycache_prefix = saved
        prefix.mkdir(parents=True, exist_ok=True)
        (prefix / ".done").touch()
    return {"PYTHONPYCACHEPREFIX": str(prefix)}


def solve_in_subprocess(problem: dict, timeout: float, work: Path, tag: str) -> dict:
    """Write ``problem``, solve it in a fresh Python process, kill it after ``timeout`` s."""
    pfile, rfile = work / f"{tag}.yaml", work / f"{tag}.result.json"
    pfile.write_text(yaml.safe_dump(problem, sort_keys=False))
    env = dict(os.environ)
    env.update(bytecode_env(work))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in
                                                        env.get("PYTHONPATH", "").split(os.pathsep)
                                                        if p])
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--run-one",
                             str(pfile), str(rfile)], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _, err = proc.communicate(timeout=timeout)
        timed_out = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the child's whole process group (gcc included)
        _, err = proc.communicate()
        timed_out = True
    wall = time.perf_counter() - t0
    if timed_out:
        last = _last_iteration((err or b"").decode(errors="replace"))
        where = "" if last is None else (f" (at iteration {last[0]}, infeasibility "
                                         f"{last[1]:.3g})")
        return {"status": f"timeout after {timeout:g} s{where}", "verdict": "timeout",
                "wall_s": wall, "iterations": None if last is None else last[0],
                "last_infeasibility": None if last is None else last[1],
                "solve_time_s": None, "check": None}
    try:
        res = json.loads(rfile.read_text())
    except (OSError, ValueError):
        tail = (err or b"").decode(errors="replace").strip().splitlines()[-1:] or [""]
        res = {"status": f"crash (exit {proc.returncode}): {tail[0][:200]}",
               "verdict": "error", "iterations": None, "solve_time_s": None, "check": None}
    res["wall_s"] = wall
    return res


def solve_wall(res: dict):
    """The wall time of a solve_in_subprocess result without the interpreter start and the
    imports (the child's own clock); a killed child: the whole subprocess time."""
    if res.get("child_wall_s") is not None and res.get("import_and_load_s") is not None:
        return res["child_wall_s"] - res["import_and_load_s"]
    return res.get("wall_s")


def _last_iteration(text: str):
    """(iterations, infeasibility) of the last progress line ``iter N objective F
    infeasibility V`` in a child's stderr, or None.  N counts IPOPT iterations of the current
    solve attempt (a refinement or retry restarts it)."""
    for line in reversed(text.splitlines()):
        parts = line.split()
        if len(parts) >= 6 and parts[0] == "iter" and parts[4] == "infeasibility":
            try:
                return int(parts[1]) + 1, float(parts[5])
            except ValueError:
                return None
    return None


def _pct(values, q):
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.percentile(v, q)) if v else None


def _status_class(status: str) -> str:
    s = str(status)
    for sep in (":", " ("):
        s = s.split(sep)[0]
    return s.strip()


def _worst(check):
    if not check:
        return None
    k = max(CHECK_KEYS, key=lambda f: check.get(f, 0.0) / {"thrust": 0.01, "tilt": 0.01,
                                                          "tension": 1e-3,
                                                          "body_rate": 0.1}.get(f, 0.005))
    return None if check.get(k, 0.0) == 0 else (k, check[k])


def summarize(rows: list, init: str) -> dict:
    rs = [r for r in rows if r["init"] == init]
    out = {}
    for fam in sorted({r["family"] for r in rs}, key=lambda f: ALL_FAMILIES.index(f)
                      if f in ALL_FAMILIES else 99):
        fr = [r for r in rs if r["family"] == fam]
        solved = [r for r in fr if r["verdict"] == "solved"]
        verdicts, statuses = {}, {}
        for r in fr:
            verdicts[r["verdict"]] = verdicts.get(r["verdict"], 0) + 1
            c = _status_class(r["status"])
            statuses[c] = statuses.get(c, 0) + 1
        done = [r for r in fr if r["verdict"] != "timeout"]  # iterations known
        out[fam] = {
            "problems": len(fr), "solved": len(solved),
            "solved_fraction": len(solved) / len(fr) if fr else None,
            "verdicts": verdicts, "statuses": statuses,
            "solve_time_s_median": _pct([r["solve_time_s"] for r in solved], 50),
            "solve_time_s_p90": _pct([r["solve_time_s"] for r in solved], 90),
            "wall_s_median_all": _pct([r["wall_s"] for r in fr], 50),
            "wall_s_p90_all": _pct([r["wall_s"] for r in fr], 90),
            "iterations_median": _pct([r["iterations"] for r in done], 50),
            "iterations_p90": _pct([r["iterations"] for r in done], 90),
            "iterations_median_solved": _pct([r["iterations"] for r in solved], 50),
            "wrong_infeasible": sum(r["verdict"] == "infeasible" for r in fr),
        }
    return out


def _fmt(x, nd=2):
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def markdown(meta: dict, rows: list, summaries: dict) -> str:
    L = ["# Robustness benchmark: the planner on generated feasible problems", "",
         f"{meta['date']}, {meta['cpus']} cores (shared; load average {meta['load_start']} at "
         f"the start, {meta['load_end']} at the end), planner of commit `{meta['commit']}`. "
         f"{meta['seeds']} seeds per family (from {meta['seed_start']}), each problem solved "
         f"by `Planner(problem).solve()` in a fresh process, killed after {meta['timeout_s']:g} "
         f"s; solver.compile {meta['compile']}.", "",
         "Every problem is feasible: `cableplan.generator.generate_problem` returns it with a "
         "witness motion (the planner's own B-spline basis) that passes the dense check with "
         "margins, so every verdict but `solved` is a planner failure and `infeasible` is a "
         "wrong verdict.  Regenerate a problem with `cableplan generate --family F --seed S "
         "--out p.yaml` (the benchmark adds `solver.compile` and, with `straight`, "
         "`solver.init`).", "",
         f"Reproduce: `{meta['command']}`", ""]
    for init, summ in summaries.items():
        L += [f"## Summary (solver.init: {init})", "",
              "| family | problems | solved | verdicts | statuses | solve s median (solved) | "
              "p90 | wall s median (all, timeouts at the limit) | p90 | iterations median | p90 "
              "| wrong `infeasible` |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        tot = {"problems": 0, "solved": 0}
        for fam, s in summ.items():
            tot["problems"] += s["problems"]
            tot["solved"] += s["solved"]
            L.append(f"| {fam} | {s['problems']} | {s['solved']} ({100 * s['solved_fraction']:.0f} %) | "
                     + ", ".join(f"{k} {v}" for k, v in sorted(s["verdicts"].items())) + " | "
                     + ", ".join(f"{k} {v}" for k, v in sorted(s["statuses"].items())) + " | "
                     f"{_fmt(s['solve_time_s_median'])} | {_fmt(s['solve_time_s_p90'])} | "
                     f"{_fmt(s['wall_s_median_all'], 1)} | {_fmt(s['wall_s_p90_all'], 1)} | "
                     f"{_fmt(s['iterations_median'], 0)} | {_fmt(s['iterations_p90'], 0)} | "
                     f"{s['wrong_infeasible']} |")
        if tot["problems"]:
            L.append(f"| **all** | {tot['problems']} | {tot['solved']} "
                     f"({100 * tot['solved'] / tot['problems']:.0f} %) | | | | | | | | | |")
        L.append("")
    L += ["## Problems", "",
          "*witness T*: the problem's duration, at which the certificate's witness passes; "
          "*T pass*: the witness's shortest passing duration.  *dense check*: the plan's worst "
          "violation (0 = clean).  *seg*: `default` basis or `problem` (solver.segments "
          "written by the generator).", "",
          "| family | seed | init | class | n | robots | order | seg | obstacles | detour | "
          "witness T s | T pass s | status | verdict | wall s | solve s | iterations | "
          "dense check | gen s |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        w = _worst(r.get("check"))
        dense = "-" if r.get("check") is None else ("0" if w is None else
                                                   f"{w[0]} {w[1]:.3g} {UNITS[w[0]]}")
        st = str(r["status"]).replace("|", "/")
        if len(st) > 110:
            st = st[:107] + "..."
        L.append(f"| {r['family']} | {r['seed']} | {r['init']} | {r['class']} | {r['n']} | "
                 f"{r['robots']} | {r['order']} | {r['segments_source']} | {r['obstacles']} | "
                 f"{r['detour'] or '-'} | {r['witness_T_s']:g} | {r['T_pass_s']:.2f} | {st} | "
                 f"{r['verdict']} | {_fmt(r['wall_s'], 1)} | {_fmt(r['solve_time_s'])} | "
                 f"{_fmt(r['iterations'])} | {dense} | {_fmt(r['generation_s'], 1)} |")
    gen_fail = meta.get("generation_failures") or []
    if gen_fail:
        L += ["", "Generation failures (no problem for the seed):", ""]
        L += [f"- {g['family']} seed {g['seed']}: {g['error']}" for g in gen_fail]
    return "\n".join(L) + "\n"


def _commit():
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10).stdout.strip() or "?"
    except (OSError, subprocess.SubprocessError):
        return "?"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--families", default=",".join(ALL_FAMILIES))
    ap.add_argument("--seeds", type=int, default=8, help="seeds per family (default 8)")
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=120.0, help="s per solve (default 120)")
    ap.add_argument("--compare-init", action="store_true",
                    help="also solve each problem with solver.init: straight")
    ap.add_argument("--compile", action="store_true",
                    help="allow solver.compile auto (background gcc); default false")
    ap.add_argument("--out", default=str(ROOT / "results" / "robustness"),
                    help="OUT.md and OUT.json are written (default results/robustness)")
    ap.add_argument("--run-one", nargs=2, metavar=("PROBLEM", "RESULT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.run_one:
        return run_one(*args.run_one)
    from cableplan.generator import FAMILIES, GenerationError, generate_problem
    fams = [f.strip() for f in args.families.split(",") if f.strip()]
    bad = [f for f in fams if f not in FAMILIES]
    if bad or args.seeds < 1 or args.timeout <= 0 or args.seed_start < 0:
        ap.error(f"--families: expected a comma list of {', '.join(FAMILIES)} (got {bad}); "
                 "--seeds >= 1, --timeout > 0, --seed-start >= 0")
    inits = ["default", "straight"] if args.compare_init else ["default"]
    meta = {"date": datetime.now().strftime("%Y-%m-%d %H:%M"), "cpus": os.cpu_count(),
            "platform": platform.platform(), "python": platform.python_version(),
            "commit": _commit(), "seeds": args.seeds, "seed_start": args.seed_start,
            "timeout_s": args.timeout, "compile": "auto" if args.compile else "false",
            "families": fams, "inits": inits,
            "load_start": round(os.getloadavg()[0], 2),
            "command": "python scripts/bench_robustness.py " + " ".join(
                a for a in (argv if argv is not None else sys.argv[1:]))}
    rows, gen_fail = [], []
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cableplan_robustness_") as tmp:
        work = Path(tmp)
        for fam in fams:
            for seed in range(args.seed_start, args.seed_start + args.seeds):
                t0 = time.perf_counter()
                try:
                    problem, cert = generate_problem(seed, fam)
                except GenerationError as exc:
                    gen_fail.append({"family": fam, "seed": seed, "error": str(exc)})
                    print(f"{fam} {seed}: generation failed: {exc}", file=sys.stderr)
                    continue
                gen_s = time.perf_counter() - t0
                for init in inits:
                    d = json.loads(json.dumps(problem))
                    d.setdefault("solver", {})["compile"] = "auto" if args.compile else False
                    if init == "straight":
                        d["solver"]["init"] = "straight"
                    res = solve_in_subprocess(d, args.timeout, work, f"{fam}_{seed}_{init}")
                    det = cert.detour
                    row = {"family": fam, "seed": seed, "init": init,
                           "class": cert.system_class, "n": cert.n,
                           "robots": len(cert.robots), "order": cert.derivative_order,
                           "segments": cert.segments, "segments_source": cert.segments_source,
                           "obstacles": len(problem["constraints"].get("obstacles", [])),
                           "detour": None if det is None else
                           f"{det['direction']} {np.linalg.norm(det['offset_m']):.2f} m",
                           "witness_T_s": cert.duration_s,
                           "T_pass_s": cert.shortest_passing_duration_s,
                           "generation_s": gen_s, **res}
                    rows.append(row)
                    print(f"{fam} {seed} {init}: {row['verdict']} ({_status_class(row['status'])}) "
                          f"wall {row['wall_s']:.1f} s, iterations {row.get('iterations')}",
                          file=sys.stderr, flush=True)
                    meta["load_end"] = round(os.getloadavg()[0], 2)
                    summaries = {i: summarize(rows, i) for i in inits}
                    _write(out, meta, rows, summaries, gen_fail)
    meta["load_end"] = round(os.getloadavg()[0], 2)
    _write(out, meta, rows, {i: summarize(rows, i) for i in inits}, gen_fail)
    print(f"wrote {out}.md and {out}.json", file=sys.stderr)
    return 0


def _write(out: Path, meta, rows, summaries, gen_fail):
    """Rewrite OUT.json and OUT.md (after every problem: a stopped run keeps its numbers)."""
    meta = dict(meta, generation_failures=gen_fail)
    meta.setdefault("load_end", meta["load_start"])
    Path(f"{out}.json").write_text(json.dumps({"meta": meta, "summary": summaries,
                                               "problems": rows}, indent=1, default=str) + "\n")
    Path(f"{out}.md").write_text(markdown(meta, rows, summaries))


if __name__ == "__main__":
    sys.exit(main())
