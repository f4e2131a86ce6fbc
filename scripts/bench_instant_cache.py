"""A/B of the per-instant function's cache (cableplan.planner.instant) on the suite's problems.

Each generated problem of the benchmark suite (``generate_problem(seed, "suite")``) is solved
in a fresh process twice in a row, once with the cache (filled beforehand, as by a first run
of that structure) and once with ``CABLEPLAN_INSTANT_CACHE=0`` (the function built again),
in alternating order; everything else as scripts/bench_suite.py's timed runs (``compile:
auto`` on the compile cache, no background compiles, ``time_limit`` LIMIT).  The machine is
shared and noisy: the two arms of a problem run back to back, so their ratio is the
measurement.  Problems whose suite-benchmark wall was over SLOW seconds are left out (their
walls are far above the median either way; listed in the report).

Writes OUT.md and OUT.json (default results/instant_cache).

Run: python scripts/bench_instant_cache.py [--seeds 100] [--limit 60] [--slow 3]
     [--suite results/suite_benchmark.json] [--out results/instant_cache]
"""
from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import os
import platform
import tempfile
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_robustness",
                                               ROOT / "scripts" / "bench_robustness.py")
rob = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rob)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--limit", type=float, default=60.0)
    ap.add_argument("--slow", type=float, default=3.0)
    ap.add_argument("--suite", default=str(ROOT / "results" / "suite_benchmark.json"))
    ap.add_argument("--out", default=str(ROOT / "results" / "instant_cache"))
    a = ap.parse_args(argv)
    from cableplan.generator import GenerationError, generate_problem
    from cableplan.planner import instant
    from cableplan.planner.constraints import FAMILIES
    from cableplan.problem import parse_problem

    before = {r["name"]: r["wall_s"] for r in json.loads(Path(a.suite).read_text())["rows"]}
    jobs, slow = [], []
    for seed in range(a.seeds):
        name = f"suite s{seed}"
        if before.get(name) is None or before[name] > a.slow:
            slow.append(name)
            continue
        try:
            g = generate_problem(seed, "suite")
        except GenerationError:
            continue
        jobs.append((name, g.problem))
    rows = []
    # no background gcc in the children (a timed run whose library is missing would start one
    # and it would run into the next runs)
    os.environ["CABLEPLAN_BACKGROUND_COMPILE"] = "0"
    env0 = os.environ.get("CABLEPLAN_INSTANT_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, data) in enumerate(jobs):
            data = copy.deepcopy(data)
            s = data.setdefault("solver", {})
            s["time_limit"] = a.limit
            s["compile"] = "auto"
            p = parse_problem(copy.deepcopy(data))
            os.environ.pop("CABLEPLAN_INSTANT_CACHE", None)
            instant.instant_function(p, [c for c in (k(p) for k in FAMILIES) if c.active])
            res = {}
            order = ("cached", "built") if i % 2 == 0 else ("built", "cached")
            for arm in order:
                if arm == "built":
                    os.environ["CABLEPLAN_INSTANT_CACHE"] = "0"
                else:
                    os.environ.pop("CABLEPLAN_INSTANT_CACHE", None)
                res[arm] = rob.solve_in_subprocess(data, a.limit + 30.0, Path(tmp),
                                                   f"{arm}{i}")
            r = dict(name=name, cached_s=rob.solve_wall(res["cached"]),
                     built_s=rob.solve_wall(res["built"]),
                     cached_source=res["cached"].get("instant_source"),
                     built_source=res["built"].get("instant_source"),
                     iterations=(res["cached"].get("iterations"), res["built"].get("iterations")),
                     same_verdict=res["cached"].get("verdict") == res["built"].get("verdict"))
            rows.append(r)
            print(f"[{i + 1}/{len(jobs)}] {name}: cached {r['cached_s']:.2f} s, built "
                  f"{r['built_s']:.2f} s ({r['cached_source']}/{r['built_source']})", flush=True)
    if env0 is None:
        os.environ.pop("CABLEPLAN_INSTANT_CACHE", None)
    else:
        os.environ["CABLEPLAN_INSTANT_CACHE"] = env0
    ok = [r for r in rows if r["cached_s"] and r["built_s"]]
    ratio = [r["cached_s"] / r["built_s"] for r in ok]
    saved = [r["built_s"] - r["cached_s"] for r in ok]

    def suite_median(key):
        # the slow problems are above the median in both arms: counted as +inf
        w = sorted([r[key] for r in ok] + [np.inf] * len(slow))
        return float(np.median(w))

    meta = dict(date=datetime.now().strftime("%Y-%m-%d %H:%M"), commit=rob._commit(),
                machine=f"{platform.machine()}, 2 cores (shared)", limit=a.limit,
                problems=len(ok), left_out=slow,
                median_cached_s=float(np.median([r["cached_s"] for r in ok])),
                median_built_s=float(np.median([r["built_s"] for r in ok])),
                suite_median_cached_s=suite_median("cached_s"),
                suite_median_built_s=suite_median("built_s"),
                ratio_median=float(np.median(ratio)), saved_median_s=float(np.median(saved)),
                same_iterations=sum(r["iterations"][0] == r["iterations"][1] for r in ok),
                same_verdict=sum(r["same_verdict"] for r in ok))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(dict(meta=meta, rows=rows), indent=1))
    L = ["# The per-instant function's cache: A/B on the suite's generated problems", "",
         f"{meta['date']}, {meta['machine']}, commit `{meta['commit']}`; each problem solved in "
         "a fresh process with the cached per-instant function and, back to back, with "
         "`CABLEPLAN_INSTANT_CACHE=0` (built again), alternating which runs first; "
         "`compile: auto` on the compile cache, time_limit "
         f"{a.limit:g} s.  Wall: building the NLP and the guide plus the solve.", "",
         "Reproduce: `python scripts/bench_instant_cache.py`.", "",
         "| | problems | wall median s (these) | suite median s (the 100) | cached / built "
         "median | saved median s |", "|---|---|---|---|---|---|",
         f"| cached | {len(ok)} | {meta['median_cached_s']:.3f} | "
         f"{meta['suite_median_cached_s']:.3f} | {meta['ratio_median']:.2f} | "
         f"{meta['saved_median_s']:.3f} |",
         f"| built | {len(ok)} | {meta['median_built_s']:.3f} | "
         f"{meta['suite_median_built_s']:.3f} | 1 | 0 |", "",
         f"Same iteration count in both arms: {meta['same_iterations']} of {len(ok)}; same "
         f"verdict: {meta['same_verdict']} of {len(ok)}.  Left out (suite wall over "
         f"{a.slow:g} s, above the median in both arms, counted so in the suite median): "
         f"{len(slow)}: {', '.join(slow)}.", "",
         "| problem | cached s | built s | ratio | iterations |", "|---|---|---|---|---|"]
    for r in ok:
        L.append(f"| {r['name']} | {r['cached_s']:.3f} | {r['built_s']:.3f} | "
                 f"{r['cached_s'] / r['built_s']:.2f} | {r['iterations'][0]} / "
                 f"{r['iterations'][1]} |")
    out.with_suffix(".md").write_text("\n".join(L) + "\n")
    print(f"wrote {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
