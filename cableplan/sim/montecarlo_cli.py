"""The ``cableplan montecarlo`` subcommand (options and files documented in docs/cli.md).

``cableplan montecarlo DIR --samples N [--spread KEY=REL,...] [--seed S] [--workers K]
[--scheduler ADDRESS] [simulate's options]`` flies the plan in DIR over N sampled true cables
(:mod:`cableplan.sim.montecarlo`) and writes DIR/montecarlo/: summary.json, samples.csv and
montecarlo.png.  Wire it in with ``register(subparsers)``.
"""
from __future__ import annotations

import argparse
import io
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from ..errors import ProblemError
from .montecarlo import CSV_TAIL, DEFAULT_SPREAD, SPREAD_KEYS

__all__ = ["register", "cmd_montecarlo", "parse_spread", "write_montecarlo"]


def parse_spread(text: str | None) -> tuple:
    """(spread {key: REL or [lo, hi]}, ranges {key: (lo, hi)}) from ``KEY=REL,...``.

    REL in [0, 1) gives the factor range [1 - REL, 1 + REL]; ``KEY=LO:HI`` (0 < LO <= HI)
    gives [LO, HI].  Keys not given keep the defaults (:data:`DEFAULT_SPREAD`:
    stiffness 0.3, mass 0.3, rest_length 0.05, damping 0.5); ``KEY=0`` fixes one.
    """
    spread = dict(DEFAULT_SPREAD)
    if text:
        for item in text.replace(" ", "").split(","):
            if not item:
                continue
            key, _, val = item.partition("=")
            if key not in SPREAD_KEYS:
                raise ProblemError("--spread", f"KEY=REL with KEY one of {', '.join(SPREAD_KEYS)}",
                                   item)
            try:
                if ":" in val:
                    lo, hi = (float(v) for v in val.split(":"))
                    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                        raise ValueError
                    spread[key] = [lo, hi]
                else:
                    rel = float(val)
                    if not (math.isfinite(rel) and 0 <= rel < 1):
                        raise ValueError
                    spread[key] = rel
            except ValueError:
                raise ProblemError("--spread", f"{key}=REL with 0 <= REL < 1 (or {key}=LO:HI "
                                   "with 0 < LO <= HI)", item) from None
    ranges = {k: (tuple(v) if isinstance(v, list) else (1.0 - v, 1.0 + v))
              for k, v in spread.items()}
    return spread, ranges


def _factor_columns(rows) -> list:
    f = rows[0]["factors"]
    cols = []
    for k in SPREAD_KEYS:
        cols += [f"{k}_{i + 1}" for i in range(len(f[k]))]
    return cols


def samples_csv(rows: list) -> str:
    """samples.csv: ``sample,seed``, the factors, then :data:`CSV_TAIL` (diverged as 0/1)."""
    head = ["sample", "seed"] + _factor_columns(rows) + list(CSV_TAIL)
    out = io.StringIO()
    out.write(",".join(head) + "\n")

    def num(v, fmt):
        return "" if v is None else (fmt % v)

    for r in rows:
        vals = [str(r["sample"]), str(r["seed"])]
        for k in SPREAD_KEYS:
            vals += ["%.9f" % v for v in r["factors"][k]]
        vals += [num(r["output_rms_m"], "%.9f"), num(r["output_max_m"], "%.9f"),
                 num(r["min_tension_N"], "%.9f"), "1" if r["diverged"] else "0",
                 num(r.get("slack_total_s"), "%.6f"), num(r.get("t_diverged_s"), "%.6f")]
        out.write(",".join(vals) + "\n")
    return out.getvalue()


def plot_montecarlo(rows: list, summary: dict, path):
    """Histogram of the output RMS and box plots of RMS and max error (mm); PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rms = np.array([r["output_rms_m"] for r in rows if r["output_rms_m"] is not None]) * 1e3
    mx = np.array([r["output_max_m"] for r in rows if r["output_max_m"] is not None]) * 1e3
    div = np.array([bool(r["diverged"]) for r in rows if r["output_rms_m"] is not None])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), gridspec_kw={"width_ratios": [2, 1]})
    bins = np.histogram_bin_edges(rms, bins=min(30, max(5, len(rms) // 4))) if rms.size else 10
    a.hist([rms[~div], rms[div]], bins=bins, stacked=True, color=["tab:blue", "tab:red"],
           label=["converged", "diverged"])
    a.set_xlabel("output RMS error (mm)")
    a.set_ylabel("samples")
    a.set_title(f"{summary['samples']} samples, {summary['diverged']} diverged "
                f"({100 * summary['diverged_fraction']:.1f} %)")
    a.legend()
    b.boxplot([rms, mx])
    b.set_xticks([1, 2], ["RMS", "max"])
    b.set_ylabel("output error (mm)")
    b.set_title("per sample")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    from ..export.files import atomic_write_bytes
    atomic_write_bytes(path, buf.getvalue())


def write_montecarlo(rows: list, summary: dict, out_dir, plots: bool = True) -> dict:
    """Write ``out_dir/montecarlo/`` (summary.json, samples.csv, montecarlo.png)."""
    from ..export.files import atomic_write_text
    from .output import _json_safe
    d = Path(out_dir) / "montecarlo"
    d.mkdir(parents=True, exist_ok=True)
    files = {"samples": str(d / "samples.csv")}
    atomic_write_text(d / "samples.csv", samples_csv(rows))
    if plots:
        plot_montecarlo(rows, summary, d / "montecarlo.png")
        files["plot"] = str(d / "montecarlo.png")
    summary = dict(summary)
    summary["files"] = {k: Path(v).name for k, v in files.items()}
    atomic_write_text(d / "summary.json", json.dumps(_json_safe(summary), indent=2) + "\n")
    files["summary"] = str(d / "summary.json")
    return files


def cmd_montecarlo(args) -> int:
    from ..plan import load_plan
    from .cli import run_options
    from .montecarlo import (MonteCarloSpec, plan_payload, run_dask, run_local,
                             summarize_samples)
    if args.samples < 1:
        raise ProblemError("--samples", "an integer >= 1", args.samples)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ProblemError("--workers", "an integer >= 1", workers)
    spread, ranges = parse_spread(args.spread)
    if not Path(args.dir).is_dir():
        raise ProblemError("DIR", f"a plan directory written by 'cableplan solve'; no "
                           f"directory {args.dir!r}")
    plan = load_plan(args.dir)
    kw, true, source = run_options(args, plan)   # validates every flag here, once
    setpoints = None
    if source is not None:
        setpoints = {"mode": args.setpoints, "accel": args.accel, "latency": args.latency}
    base = Path(args.cable).read_text() if args.cable else None
    spec = MonteCarloSpec(ranges=ranges, seed=args.seed, sim=kw, setpoints=setpoints,
                          base_cable=base)
    payload = plan_payload(args.dir, with_robot_files=source is not None)
    t0 = time.perf_counter()
    if args.scheduler:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ProblemError("--scheduler", "the optional package 'distributed' (pip install "
                               "'cableplan[cluster]')") from None
        try:
            rows, nw = run_dask(payload, spec, args.samples, args.scheduler,
                                progress=not args.quiet)
        except (OSError, TimeoutError) as exc:
            raise ProblemError("--scheduler", "the address of a running Dask scheduler "
                               f"(e.g. tcp://127.0.0.1:8786) ({exc})", args.scheduler) from None
        engine = "dask"
    else:
        rows = run_local(payload, spec, args.samples, workers, progress=not args.quiet)
        engine, nw = "local", workers
    wall = time.perf_counter() - t0
    settings = {"simulated_s": kw["t_end"], "feedback": (kw["feedback"] or {}).get("mode",
                "none"), "setpoints": args.setpoints, "base_cable": args.cable or "planned",
                "simulate_options": {k: v for k, v in kw.items() if k != "firmware_gains"}}
    summary = summarize_samples(rows, spec, spread, engine, nw, wall, settings)
    files = write_montecarlo(rows, summary, args.dir, plots=not args.no_plots)
    if not args.quiet:
        r = summary["output_rms_m"]
        print(f"{summary['samples']} samples in {wall:.1f} s ({engine}, {nw} workers): "
              f"diverged {100 * summary['diverged_fraction']:.1f} %; output RMS p50 "
              f"{1e3 * (r['p50'] or 0):.2f} mm, p90 {1e3 * (r['p90'] or 0):.2f} mm, max "
              f"{1e3 * (r['max'] or 0):.2f} mm")
        print(f"wrote {Path(files['summary']).parent}")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``montecarlo`` subcommand to ``subparsers`` (of ``argparse``)."""
    from .cli import add_run_options
    p = subparsers.add_parser(
        "montecarlo", help="closed-loop simulations of a plan over sampled true cables; "
        "writes DIR/montecarlo/",
        description="Fly the plan in DIR over N true cables whose every stiffness, mass, "
        "rest length and damping is the planned one times a factor drawn uniformly in "
        "[1-REL, 1+REL]; write DIR/montecarlo/summary.json, samples.csv and montecarlo.png. "
        "The same --seed gives the same numbers whatever the engine and worker count.")
    p.add_argument("dir", metavar="DIR", help="plan directory written by 'cableplan solve'")
    p.add_argument("--samples", type=int, required=True, metavar="N",
                   help="number of sampled true cables")
    p.add_argument("--spread", metavar="KEY=REL,...", default=None,
                   help="relative half-widths of the factors, KEY in stiffness, mass, "
                   "rest_length, damping (default stiffness=0.3,mass=0.3,rest_length=0.05,"
                   "damping=0.5); KEY=LO:HI gives a factor range instead")
    p.add_argument("--workers", type=int, default=None, metavar="K",
                   help="local worker processes (default: the number of cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on an existing Dask distributed cluster (e.g. "
                   "tcp://10.0.0.5:8786); needs 'pip install cableplan[cluster]'")
    add_run_options(p)
    p.add_argument("--no-plots", action="store_true", help="skip montecarlo.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    p.set_defaults(func=cmd_montecarlo)
    return p
