"""Command line of the identification: ``cableplan identify`` and ``cableplan synth-data``.

``register(subparsers)`` adds both subcommands to the ``cableplan`` parser (cableplan/cli.py),
as :mod:`cableplan.sim.cli` adds ``simulate``; docs/cli.md documents every option.
Bad input raises :class:`cableplan.errors.ProblemError` (exit 2, one line on stderr); an
identification that does not converge writes ``RESULT.failed.yaml`` instead of ``RESULT.yaml``
(an earlier good result is kept) and exits 3.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ..errors import ProblemError

__all__ = ["register", "cmd_identify", "cmd_synth_data"]

EXIT_OK, EXIT_INPUT, EXIT_FAILED = 0, 2, 3


def _number(value: str, flag: str, lo: float | None = None, lo_open: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ProblemError(flag, "a number", value) from None
    if not math.isfinite(v) or (lo is not None and (v < lo or (lo_open and v <= lo))):
        raise ProblemError(flag, f"a finite number {'>' if lo_open else '>='} {lo:g}"
                           if lo is not None else "a finite number", value)
    return v


def _window(value: str):
    if value.lower() in ("none", "off"):
        return None
    return _number(value, "--window", lo=0.0, lo_open=True)


def _cutoff(value: str):
    if value.lower() == "auto":
        return "auto"
    if value.lower() in ("none", "off"):
        return None
    return _number(value, "--input-cutoff", lo=0.0, lo_open=True)


def _lambdas(value: str):
    parts = [p for p in value.replace(" ", "").split(",") if p]
    out = [_number(p, "--lambdas") for p in parts]
    if not out or any(not 0 < v < 1 for v in out):
        raise ProblemError("--lambdas", "comma-separated values in (0, 1), e.g. 0.9,0.5,0.1,0.01",
                           value)
    return out


def cmd_identify(args) -> int:
    from . import (identify, load_cable_config, plot_result, read_data, result_dict,
                   write_result)

    cfg = load_cable_config(args.config, require_all=False)
    if cfg.n < 3:
        raise ProblemError("cable.points", "at least 3 points (two ends and an inner point)",
                           cfg.n)
    out = Path(args.out)
    if out.exists() and out.is_dir():
        raise ProblemError("--out", "a file name for RESULT.yaml (not a directory)", str(out))
    data = read_data(args.data, cfg.n)
    init = None
    if args.init == "config":
        if cfg.stiffness is None:
            raise ProblemError("cable.stiffness", "a value (needed by --init config)")
        init = (cfg.stiffness, cfg.damping if cfg.damping is not None else 0.001)
    kw = dict(window=args.window, substeps=args.substeps, damping=args.damping,
              hessian=args.hessian, input_cutoff=args.input_cutoff, threads=args.threads,
              max_iter=args.max_iter)
    if args.lambdas is not None:
        kw["lambdas"] = args.lambdas
    if args.rate is not None:
        kw["rate"] = args.rate
    if args.no_fit_initial_states:
        kw["fit_initial_states"] = False
    res = identify(data, cfg.masses, cfg.rest_lengths, gravity=cfg.gravity, init=init, **kw)
    target = out if res.success else out.with_name(out.stem + ".failed" + (out.suffix or ".yaml"))
    write_result(target, res, cfg)
    png = None
    if not args.no_plot:
        png = target.with_suffix(".png")
        plot_result(png, res)
    d = result_dict(res, cfg)
    c = d["cable"]
    fit = d["fit"]
    if not args.quiet:
        print(f"identify         {args.data}: {res.options['samples']} samples at "
              f"{res.options['rate']:g} Hz, {res.options['duration_s']:.1f} s "
              f"(rest lengths: {res.rest_length_source})")
        print(f"stiffness N/m    {c['stiffness']}")
        print(f"damping N s/m    {c['damping']}")
        print("mean error m     " + ", ".join(f"{k}={v:.4g}"
                                              for k, v in fit["mean_position_error_m"].items()))
        print(f"solver           {res.status}, {sum(s['iterations'] for s in res.stages)} "
              f"iterations, {res.solve_time_s:.1f} s")
        print(f"wrote            {target}" + (f", {png}" if png else ""))
    if not res.success:
        print(f"cableplan: identification did not converge ({res.status}); wrote {target}",
              file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def cmd_synth_data(args) -> int:
    from . import load_cable_config, synthesize, write_data

    cfg = load_cable_config(args.config, require_all=True)
    if cfg.anchor is not None:
        raise ProblemError("cable.anchor", "no anchor: synth-data moves points 1 and n by hand")
    if cfg.n < 3:
        raise ProblemError("cable.points", "at least 3 points (two ends and an inner point)",
                           cfg.n)
    duration = _number(args.duration, "--duration", lo=0.0, lo_open=True)
    rate = _number(args.rate, "--rate", lo=0.0, lo_open=True)
    noise = _number(args.noise, "--noise", lo=0.0)
    if duration * rate < 50:
        raise ProblemError("--duration", f"at least 50 samples (duration x rate); got "
                           f"{duration * rate:g}")
    amp = None if args.amplitude is None else _number(args.amplitude, "--amplitude", lo=0.0)
    sep = None if args.separation is None else _number(args.separation, "--separation", lo=0.0,
                                                       lo_open=True)
    jitter = _number(args.jitter, "--jitter", lo=0.0)
    dropout = _number(args.dropout, "--dropout", lo=0.0)
    rec = synthesize(cfg.system(), duration=duration, rate=rate, noise=noise, seed=args.seed,
                     amplitude=amp, separation=sep, jitter=jitter, dropout=dropout)
    write_data(args.out, rec.t, rec.positions)
    if not args.quiet:
        sep_t = np.linalg.norm(rec.true_positions[:, -1] - rec.true_positions[:, 0], axis=1)
        print(f"synth-data       {len(rec.t)} samples at {rate:g} Hz over {rec.t[-1]:g} s, "
              f"noise {noise:g} m, seed {args.seed}; end separation "
              f"{sep_t.min():.3f}-{sep_t.max():.3f} m")
        print(f"wrote            {args.out}")
    return EXIT_OK


def register(subparsers) -> None:
    """Add ``identify`` and ``synth-data`` to the ``cableplan`` subparsers."""
    from .defaults import DEFAULTS as D

    p = subparsers.add_parser(
        "identify", help="estimate stiffness and damping from recorded point positions",
        description="Estimate each segment's stiffness and the damping from recorded positions "
        "of every cable point (DATA.csv: t,p1_x,p1_y,p1_z,...,pn_z).  Writes RESULT.yaml (a "
        "cable: block ready to paste into a problem file, and the fit's error per point) and "
        "RESULT.png (measured vs fitted motion).")
    p.add_argument("data", metavar="DATA.csv")
    p.add_argument("--config", required=True, metavar="CABLE.yaml",
                   help="a problem file or a file with a cable: block (points, mass; "
                   "rest_length optional: default the mean measured segment lengths)")
    p.add_argument("--out", required=True, metavar="RESULT.yaml")
    p.add_argument("--window", type=_window, default=D["window"], metavar="S",
                   help=f"s between restarts of the free-running estimate (default "
                   f"{D['window']:g}; 'none': one run over the whole record)")
    p.add_argument("--substeps", type=int, default=D["substeps"],
                   help=f"RK4 steps per sample (default {D['substeps']})")
    p.add_argument("--damping", choices=("common", "per_point"), default=D["damping"])
    p.add_argument("--hessian", choices=("exact", "mixed", "limited-memory", "ad"),
                   default=D["hessian"])
    p.add_argument("--input-cutoff", type=_cutoff, default="auto", metavar="HZ",
                   help="low-pass filter of the end positions: Hz, 'auto' (default) or 'none'")
    p.add_argument("--lambdas", type=_lambdas, default=None, metavar="L1,L2,...",
                   help="homotopy schedule (default 0.9,0.5,0.1,0.01)")
    p.add_argument("--rate", type=lambda v: _number(v, "--rate", 0.0, True), default=None,
                   metavar="HZ", help="uniform grid (default: the data's median rate)")
    p.add_argument("--init", choices=("auto", "config"), default="auto",
                   help="initial guess: equation-error fit (auto) or the config's values")
    p.add_argument("--no-fit-initial-states", action="store_true",
                   help="start each window from the measured state instead of estimating it")
    p.add_argument("--threads", type=int, default=D["threads"])
    p.add_argument("--max-iter", type=int, default=D["max_iter"],
                   help=f"IPOPT iterations per solve (default {D['max_iter']})")
    p.add_argument("--no-plot", action="store_true", help="do not write RESULT.png")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_identify)

    s = subparsers.add_parser(
        "synth-data", help="write recorded-like identification data of a known cable",
        description="Simulate the cable of CABLE.yaml (its stiffness and damping are the truth) "
        "with both ends moved by hand-like smooth random motions, sample it and add Gaussian "
        "noise; writes DATA.csv in the layout of `cableplan identify`.")
    s.add_argument("--config", required=True, metavar="CABLE.yaml")
    s.add_argument("--out", required=True, metavar="DATA.csv")
    s.add_argument("--duration", default="60", metavar="S", help="s (default 60)")
    s.add_argument("--rate", default="100", metavar="HZ", help="Hz (default 100)")
    s.add_argument("--noise", default="0.001", metavar="M",
                   help="standard deviation of the position noise in m (default 0.001)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--amplitude", default=None, metavar="M",
                   help="RMS of each end's motion per axis (default 0.08 x the cable length)")
    s.add_argument("--separation", default=None, metavar="M",
                   help="mean distance of the ends (default 0.6 x the cable length)")
    s.add_argument("--jitter", default="0", metavar="S",
                   help="uniform jitter of the time stamps in s (default 0)")
    s.add_argument("--dropout", default="0", metavar="FRACTION",
                   help="fraction of lost samples (NaN, in bursts; default 0)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_synth_data)
