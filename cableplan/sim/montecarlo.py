"""Monte-Carlo robustness of a plan: closed-loop simulations over sampled true cables.

A sample i is a true cable whose every stiffness, mass, rest length and damping is the base
cable's (the planned one, or ``--cable``) times an independent factor drawn uniformly in its
range (``[1 - REL, 1 + REL]`` or ``[LO, HI]``, per segment / per point; docs/cli.md), flown
with the same simulation options.  Everything a sample draws comes from
``SeedSequence([seed, i])``: its factors from one child, its simulation seed (noise, gusts)
from the other.  A sample is a pure
function of (plan, options, seed, i), so the numbers do not depend on the engine, the number
of workers or the order in which samples finish.

Engines: :func:`run_local` (``workers`` local processes, or this process with one worker) and
:func:`run_dask` (an existing Dask ``distributed`` scheduler; the plan's files are sent to the
workers, so they need no shared disk).  Each worker loads the plan once and reuses the
compiled loop (:mod:`cableplan.sim.codegen`: the true cable's numbers are inputs of the code)
and the sampled reference.
"""
from __future__ import annotations

import hashlib
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["SPREAD_KEYS", "DEFAULT_SPREAD", "MonteCarloSpec", "sample_factors", "sample_cable",
           "plan_payload", "run_local", "run_dask", "summarize_samples", "CSV_TAIL"]

SPREAD_KEYS = ("stiffness", "mass", "rest_length", "damping")
#: the default relative half-widths of the factors (``--spread``)
DEFAULT_SPREAD = {"stiffness": 0.3, "mass": 0.3, "rest_length": 0.05, "damping": 0.5}
#: the per-sample result columns of samples.csv (after the factors)
CSV_TAIL = ("output_rms_m", "output_max_m", "min_tension_N", "diverged", "slack_total_s",
            "t_diverged_s")


@dataclass(frozen=True)
class MonteCarloSpec:
    """What every sample shares.

    ranges : {key: (lo, hi)} factor ranges for ``SPREAD_KEYS`` (missing: factor 1).
    seed : the run's seed.
    sim : keyword arguments of :func:`~cableplan.sim.simulate.simulate` (no ``true_system``,
        ``seed`` or ``setpoints``).
    setpoints : None / ``'plan'``, or ``{"mode": 'fullstate'|'poly', "accel", "latency"}``.
    base_cable : None (the planned cable) or the ``cable:`` file's text of the base cable.
    """

    ranges: dict
    seed: int = 0
    sim: dict = field(default_factory=dict)
    setpoints: object = None
    base_cable: str | None = None


def _segments(system) -> int:
    return system.n - 1 + (1 if system.anchor is not None else 0)


def sample_factors(system, ranges: dict, seed: int, index: int) -> tuple:
    """(simulation seed, {key: factors}) of sample ``index``: stiffness and rest_length per
    segment (the anchor's first when anchored), mass and damping per point."""
    kids = np.random.SeedSequence([int(seed), int(index)]).spawn(2)
    rng = np.random.default_rng(kids[0])
    sizes = {"stiffness": _segments(system), "rest_length": _segments(system),
             "mass": system.n, "damping": system.n}
    out = {}
    for k in SPREAD_KEYS:      # always drawn, in this order, so ranges never shift streams
        lo, hi = ranges.get(k, (1.0, 1.0))
        out[k] = lo + (hi - lo) * rng.random(sizes[k])
    return int(kids[1].generate_state(1, np.uint32)[0]), out


def sample_cable(base, factors: dict):
    """The base CableSystem with its numbers multiplied by ``factors``."""
    from dataclasses import replace
    a = 1 if base.anchor is not None else 0
    anchor = base.anchor
    if anchor is not None:
        anchor = replace(anchor, stiffness=anchor.stiffness * factors["stiffness"][0],
                         rest_length=anchor.rest_length * factors["rest_length"][0])
    return base.with_cable(masses=base.masses * factors["mass"],
                           rest_lengths=base.rest_lengths * factors["rest_length"][a:],
                           stiffness=base.stiffness * factors["stiffness"][a:],
                           damping=base.damping * factors["damping"], anchor=anchor)


# -- the plan as files, for workers that share no disk -------------------------------------
def plan_payload(plan_dir, with_robot_files: bool) -> dict:
    """{relative path: bytes} of what a worker needs to load the plan (and its setpoints)."""
    d = Path(plan_dir)
    names = ["problem.yaml", "plan.npz"]
    if with_robot_files and (d / "robots").is_dir():
        names += sorted(str(p.relative_to(d)) for p in (d / "robots").glob("*.csv"))
    return {nm: (d / nm).read_bytes() for nm in names}


_CTX: dict = {}


def _context(payload: dict, spec: MonteCarloSpec):
    """(plan, base cable, setpoint source) of this process, built once per payload."""
    h = hashlib.sha1()
    for k in sorted(payload):
        h.update(k.encode() + b"\0" + payload[k])
    h.update(repr((spec.setpoints, spec.base_cable)).encode())
    key = h.hexdigest()
    hit = _CTX.get("key") == key
    if not hit:
        from ..plan import load_plan
        d = Path(tempfile.gettempdir()) / f"cableplan-mc-{os.getpid()}-{key[:12]}"
        for rel, data in payload.items():
            f = d / rel
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_bytes(data)
        plan = load_plan(d)
        base = plan.system
        if spec.base_cable is not None:
            from .cli import load_true_system
            cab = d / "base_cable.yaml"
            cab.write_text(spec.base_cable)
            base = load_true_system(cab, plan.system)
        source = None
        if spec.setpoints not in (None, "plan"):
            from .setpoints import setpoint_source
            sp = dict(spec.setpoints)
            source = setpoint_source(sp["mode"], d, [r.name for r in plan.system.robots],
                                     accel=sp.get("accel") or "cmd",
                                     latency=sp.get("latency") or 0.0)
        _CTX.clear()
        _CTX.update(key=key, plan=plan, base=base, source=source)
    return _CTX["plan"], _CTX["base"], _CTX["source"]


def _run_one(plan, base, source, spec: MonteCarloSpec, i: int) -> dict:
    from ..errors import ProblemError
    from .simulate import simulate
    sim_seed, factors = sample_factors(base, spec.ranges, spec.seed, i)
    true = sample_cable(base, factors)
    row = {"sample": i, "seed": sim_seed, "factors": {k: v.tolist() for k, v in factors.items()}}
    try:
        res = simulate(plan, true_system=true, seed=sim_seed, setpoints=source, progress=False,
                       **spec.sim)
    except ProblemError as exc:     # e.g. no rest shape of this cable under the robots
        row.update(output_rms_m=None, output_max_m=None, min_tension_N=None, diverged=True,
                   slack_total_s=None, t_diverged_s=0.0, reason=str(exc))
        return row
    s = res.summary
    row.update({k: s.get(k) for k in ("output_rms_m", "output_max_m", "min_tension_N",
                                      "diverged", "slack_total_s", "t_diverged_s",
                                      "reason", "robot_rms_m", "max_thrust_N",
                                      "min_robot_separation_m", "wall_time_s")})
    return row


def _run_batch(payload, spec: MonteCarloSpec, indices) -> list:
    """Worker entry point: the rows of samples ``indices``."""
    plan, base, source = _context(payload, spec)
    return [_run_one(plan, base, source, spec, i) for i in indices]


def _batches(samples: int, workers: int) -> list:
    size = max(1, min(8, math.ceil(samples / (4 * max(1, workers)))))
    return [list(range(a, min(samples, a + size))) for a in range(0, samples, size)]


class _Bar:
    """Progress bar on stderr: samples done, diverged, elapsed, ETA."""

    def __init__(self, total: int, enabled: bool, width: int = 30):
        self.total, self.enabled, self.width = total, enabled, width
        self.t0 = time.perf_counter()
        self.done = self.bad = 0

    def add(self, rows):
        self.done += len(rows)
        self.bad += sum(1 for r in rows if r["diverged"])
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        frac = self.done / self.total if self.total else 1.0
        eta = el / frac - el if frac > 0 else float("nan")
        fill = int(round(frac * self.width))
        sys.stderr.write(f"\rmontecarlo [{'#' * fill}{'.' * (self.width - fill)}] "
                         f"{self.done}/{self.total} samples, {self.bad} diverged, "
                         f"{el:6.1f} s, ETA {eta:5.1f} s")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _warm_up(payload, spec):
    """Build (compile once, cached) the loop in this process before workers start."""
    plan, base, source = _context(payload, spec)
    from .simulate import simulate
    kw = dict(spec.sim)
    kw["t_end"] = min(0.05, plan.duration)
    fb = kw.get("feedback")
    if fb not in (None, "none"):
        kw["feedback"] = _no_settle(fb, kw.get("ki", 0.2), kw.get("feedback_rate", 100.0))
    simulate(plan, true_system=base, setpoints=source, progress=False, **kw)


def _no_settle(fb, ki, rate):
    from dataclasses import replace

    from .options import Feedback, coerce
    if isinstance(fb, str):
        fb = Feedback(mode=fb, ki=ki, rate=rate)
    fb = coerce(Feedback, fb, "feedback")
    return replace(fb, settle=0.0)


def run_local(payload: dict, spec: MonteCarloSpec, samples: int, workers: int = 1,
              progress: bool = False) -> list:
    """Rows of samples 0..samples-1 on ``workers`` local processes (1: this process)."""
    bar = _Bar(samples, progress)
    batches = _batches(samples, workers)
    rows = []
    _warm_up(payload, spec)
    if workers <= 1:
        for b in batches:
            r = _run_batch(payload, spec, b)
            rows += r
            bar.add(r)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed
        saved = {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
        for v in saved:
            os.environ[v] = "1"          # one thread per worker process
        try:
            with ProcessPoolExecutor(max_workers=workers,
                                     mp_context=mp.get_context("spawn")) as ex:
                futs = [ex.submit(_run_batch, payload, spec, b) for b in batches]
                for f in as_completed(futs):
                    r = f.result()
                    rows += r
                    bar.add(r)
        finally:
            for v, val in saved.items():
                if val is None:
                    os.environ.pop(v, None)
                else:
                    os.environ[v] = val
    bar.close()
    return sorted(rows, key=lambda r: r["sample"])


def run_dask(payload: dict, spec: MonteCarloSpec, samples: int, address,
             progress: bool = False, workers_hint: int | None = None) -> tuple:
    """Rows of samples 0..samples-1 on the Dask cluster at ``address`` (a scheduler address
    or a ``distributed.Client``); returns (rows, number of workers)."""
    from distributed import Client, as_completed
    own = not hasattr(address, "submit")
    client = Client(address, timeout="5s") if own else address
    try:
        nw = workers_hint or max(1, len(client.scheduler_info().get("workers", {})))
        bar = _Bar(samples, progress)
        _warm_up(payload, spec)       # compiles into the shared cache for local workers
        data = client.scatter(payload, broadcast=True)
        futs = [client.submit(_run_batch, data, spec, b, pure=False)
                for b in _batches(samples, nw)]
        rows = []
        for f in as_completed(futs):
            r = f.result()
            rows += r
            bar.add(r)
        bar.close()
    finally:
        if own:
            client.close()
    return sorted(rows, key=lambda r: r["sample"]), nw


def _pct(vals) -> dict:
    v = np.array([x for x in vals if x is not None and np.isfinite(x)], float)
    if v.size == 0:
        return {"p50": None, "p90": None, "max": None}
    return {"p50": float(np.percentile(v, 50)), "p90": float(np.percentile(v, 90)),
            "max": float(v.max())}


def summarize_samples(rows: list, spec: MonteCarloSpec, spread: dict, engine: str,
                      workers: int, wall: float, settings: dict | None = None) -> dict:
    """summary.json of a run (its keys are documented in docs/cli.md)."""
    n = len(rows)
    div = [r for r in rows if r["diverged"]]
    ok = [r for r in rows if not r["diverged"]]
    mins = [r["min_tension_N"] for r in rows if r["min_tension_N"] is not None]
    slack = [r["slack_total_s"] for r in rows if r.get("slack_total_s")]
    return {
        "samples": n, "seed": spec.seed, "spread": spread,
        "diverged_fraction": len(div) / n if n else 0.0,
        "output_rms_m": _pct(r["output_rms_m"] for r in rows),
        "output_max_m": _pct(r["output_max_m"] for r in rows),
        "min_tension_N": float(min(mins)) if mins else None,
        "wall_time_s": wall, "engine": engine, "workers": workers,
        "ranges": {k: list(v) for k, v in spec.ranges.items()},
        "diverged": len(div),
        "output_rms_m_not_diverged": _pct(r["output_rms_m"] for r in ok),
        "slack_fraction_of_samples": len(slack) / n if n else 0.0,
        "slack_total_s_max": float(max(slack)) if slack else 0.0,
        "divergence_reasons": {str(r["sample"]): r.get("reason") for r in div},
        "simulated_s_per_sample": settings.get("simulated_s") if settings else None,
        "settings": settings or {},
    }
