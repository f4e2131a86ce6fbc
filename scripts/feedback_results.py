#!/usr/bin/env python
"""Output feedback against a true cable that differs from the model (issue 11).

Three experiments, each open loop against the feedback modes of ``cableplan simulate``
(``integral``: the well-posed default, hover start; ``integral`` switched on at t = 0;
``integral-literal``: the paper's equation; ``integral-outputs``: each output on its own):

1. *The paper's closed-loop test in simulation* (Experimental Results, Cable Manipulation
   Control): the Table I model plans the Test B narrow reference (figure eight of the two
   middle outputs p3, p4: (Ax sin 2wt, Ay sin wt, Az sin wt), Ay = 0.75 m, Az = 0.010 m,
   w = 0.125 rad/s, one period of 50.3 s; Ax = Ay / 2 = 0.375 m is our reading of the
   paper's x formula; robots start 0.3 m apart at z = 1.2 m); the true cable is 1.55 m long
   and weighs 3.6 g, discretized (our choice) into the model's n = 6 points with the two
   outputs 0.22 m apart in the middle as in the paper: rest lengths 0.3325, 0.3325, 0.22,
   0.3325, 0.3325 m, point masses from half of each adjacent segment (3.6 g / 1.55 m per
   metre), stiffness EA / l with EA the mean k_i l_i of Table I (2.063 N), damping
   0.002 N s/m per point.  Metric: the paper's average output error, the mean over the run
   of ||p_i - p_i^d|| for i = 3, 4, beside its numbers (0.373 -> 0.108 m and 0.347 ->
   0.100 m).
2. *The issue's mismatch*: a 20 s c1 plan (Table I cable, 1.5 m along x, no obstacle) on a
   true cable with rest lengths x1.05, stiffness x0.7, masses x1.3.
3. *The sweep*: N true cables with independent per-segment / per-point factors, stiffness
   x0.5-1.5, mass x0.7-1.5, rest length x0.95-1.05, damping x0.5-1.5 (the montecarlo
   sampler; the same N cables for every mode), on the plan of 2.

Experiments 1 and 2 are also flown through the firmware's controller on the cmdFullState
stream of robots/NAME.csv (100 Hz, int16 packets, 20 ms latency), open loop and with the
feedback correcting the stream.  Writes results/feedback_closed_loop.md and .json.

    python scripts/feedback_results.py [--samples 60] [--workers 2] [--out results]
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

TABLE1 = """cable:
  points: 6
  mass: 1.16e-3
  rest_length: [0.1950, 0.1942, 0.1827, 0.1943, 0.1977]
  stiffness: [11.312, 5.411, 15.519, 7.008, 14.477]
  damping: 0.002
robots:
  - {name: cf1, point: 1, mass: 0.032, inertia: [1.66e-5, 1.66e-5, 2.93e-5], thrust_max: 0.60, thrust_min: 0.05, tilt_max_deg: 35}
  - {name: cf2, point: 6, mass: 0.032, inertia: [1.66e-5, 1.66e-5, 2.93e-5], thrust_max: 0.60, thrust_min: 0.05, tilt_max_deg: 35}
"""
TEST_B = "name: c1_test_b_narrow\n" + TABLE1 + """task:
  duration: 50.26548245743669
  start:
    robots: {cf1: [0.0, -0.15, 1.2], cf2: [0.0, 0.15, 1.2]}
  path: {type: figure8, amplitude: [0.375, 0.75, 0.010], omega: 0.125}
constraints: {tension_min: 0.001, floor: 0.0, robot_separation_min: 0.2}
objective: {snap: 1.0}
"""
C1_20 = "name: c1_20s\n" + TABLE1 + """task:
  duration: 20.0
  start:
    robots: {cf1: [0.0, -0.2, 1.0], cf2: [0.0, 0.2, 1.0]}
  goal:
    robots: {cf1: [1.5, -0.2, 1.0], cf2: [1.5, 0.2, 1.0]}
constraints: {tension_min: 0.001, floor: 0.0, robot_separation_min: 0.25}
objective: {snap: 1.0}
"""
MODES = [("open loop", None), ("integral (hover start)", {"mode": "integral"}),
         ("integral (on at t = 0)", {"mode": "integral", "start": "zero"}),
         ("integral-literal (paper)", {"mode": "integral-literal"}),
         ("integral-outputs", {"mode": "integral-outputs"})]
#: the same through the firmware's controller on the cmdFullState stream (20 ms latency)
STREAM = [("fullstate stream, open loop", None),
          ("fullstate stream, integral (hover start)", {"mode": "integral"})]
SWEEP = {"stiffness": (0.5, 1.5), "mass": (0.7, 1.5), "rest_length": (0.95, 1.05),
         "damping": (0.5, 1.5)}


def solve(text: str, where: Path):
    from cableplan.export.writer import render_exports, write_files
    from cableplan.planner import Planner
    from cableplan.problem import load_problem
    f = where / "problem_in.yaml"
    f.write_text(text)
    plan = Planner(load_problem(f)).solve()
    assert plan.success, plan.status
    plan.save(where)
    files, _ = render_exports(plan, rate=100.0, formats=("csv",))
    write_files(where, files)
    return plan


def paper_true_cable(planning):
    lam = 3.6e-3 / 1.55
    rest = np.array([0.3325, 0.3325, 0.22, 0.3325, 0.3325])
    EA = float(np.mean(planning.stiffness * planning.rest_lengths))
    m = lam * (np.r_[0.0, rest] + np.r_[rest, 0.0]) / 2
    return planning.with_cable(masses=m, rest_lengths=rest, stiffness=EA / rest,
                               damping=planning.damping), EA


def run_modes(plan, true, plan_dir):
    from cableplan.sim import simulate
    from cableplan.sim.setpoints import setpoint_source
    src = setpoint_source("fullstate", plan_dir, [r.name for r in plan.system.robots],
                          latency=0.02)
    out = {}
    for name, fb in MODES + STREAM:
        t0 = time.perf_counter()
        r = simulate(plan, true_system=true, feedback=fb,
                     setpoints=src if name.startswith("fullstate") else None)
        s = r.summary
        e = np.linalg.norm(r.output_error, axis=-1)
        out[name] = {
            "mean_error_m": {f"p{q}": float(e[:, a].mean()) for a, q in enumerate(r.outputs)},
            "output_rms_m": s["output_rms_m"], "output_max_m": s["output_max_m"],
            "output_error_final_m": s["output_error_final_m"], "diverged": s["diverged"],
            "reason": s["reason"], "min_robot_separation_m": s["min_robot_separation_m"],
            "min_tension_N": s["min_tension_N"], "slack_total_s": s["slack_total_s"],
            "max_tilt_deg": s["max_tilt_deg"], "feedback_guard": s["feedback_guard"],
            "wall_s": time.perf_counter() - t0}
    return out


def sweep(plan_dir, samples, workers):
    from cableplan.sim.montecarlo import MonteCarloSpec, plan_payload, run_local
    payload = plan_payload(plan_dir, False)
    out = {}
    for name, fb in MODES:
        spec = MonteCarloSpec(ranges=SWEEP, seed=11, sim={"feedback": fb})
        t0 = time.perf_counter()
        rows = run_local(payload, spec, samples, workers=workers)
        out[name] = {"rows": rows, "wall_s": time.perf_counter() - t0}
    open_rows = out["open loop"]["rows"]
    for name, v in out.items():
        rows = v["rows"]
        rms = np.array([r["output_rms_m"] for r in rows])
        v.update(
            diverged=int(sum(r["diverged"] for r in rows)),
            diverged_where_open_did_not=int(sum(r["diverged"] and not o["diverged"]
                                                for r, o in zip(rows, open_rows))),
            worse_than_open=int(sum((not o["diverged"]) and (r["diverged"] or
                                    r["output_rms_m"] > o["output_rms_m"] + 1e-4)
                                    for r, o in zip(rows, open_rows))),
            slack_samples=int(sum(1 for r in rows if r.get("slack_total_s"))),
            rms_p50_m=float(np.percentile(rms, 50)), rms_p90_m=float(np.percentile(rms, 90)),
            rms_max_m=float(rms.max()))
    return out


def _mm(v):
    return "-" if v is None else f"{1e3 * v:.1f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=60)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="results")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="cableplan-feedback-"))
    (tmp / "b").mkdir()
    (tmp / "c").mkdir()
    plan_b = solve(TEST_B, tmp / "b")
    true_b, EA = paper_true_cable(plan_b.system)
    paper = run_modes(plan_b, true_b, tmp / "b")
    plan_c = solve(C1_20, tmp / "c")
    s = plan_c.system
    true_c = s.with_cable(rest_lengths=s.rest_lengths * 1.05, stiffness=s.stiffness * 0.7,
                          masses=s.masses * 1.3)
    mismatch = run_modes(plan_c, true_c, tmp / "c")
    sw = sweep(tmp / "c", args.samples, args.workers)
    res = {"paper_test_b": paper, "paper_true_cable": {
        "masses": true_b.masses.tolist(), "rest_lengths": true_b.rest_lengths.tolist(),
        "stiffness": true_b.stiffness.tolist(), "EA_N": EA},
        "mismatch": mismatch,
        "sweep": {k: {kk: vv for kk, vv in v.items() if kk != "rows"} for k, v in sw.items()},
        "sweep_ranges": SWEEP, "samples": args.samples,
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "feedback_closed_loop.json").write_text(json.dumps(res, indent=2) + "\n")
    L = ["# Output feedback against a different true cable (issue 11)", "",
         "Produced by `python scripts/feedback_results.py` (see its docstring for every "
         "choice).  K_I = 0.2 1/s, references recomputed through the exact flatness map at "
         "100 Hz, Lee control per robot (plan setpoints), true cable slack when shorter than "
         "its rest length.  `integral (hover start)`: the well-posed feedback after a "
         "simulated 25 s hover at the start with the feedback on (not counted in the "
         "errors); `on at t = 0`: the same switched on at the start of the plan.", "",
         "## 1. The paper's closed-loop test (Test B narrow, 1.55 m / 3.6 g true cable)", "",
         "Average output error (mean of ||p_i - p_i^d|| over the 50.3 s run), m:", "",
         "| | p3 | p4 | reduction (p3, p4) | output RMS mm | diverged | min robot "
         "separation m | slack s |", "|---|---|---|---|---|---|---|---|",
         "| paper, open loop -> feedback | 0.373 -> 0.108 | 0.347 -> 0.100 | 3.45x, 3.47x "
         "| | | | |"]
    for name, v in paper.items():
        e = v["mean_error_m"]
        o = paper["fullstate stream, open loop" if name.startswith("fullstate")
                  else "open loop"]["mean_error_m"]
        red = ("" if "open loop" in name else
               f"{o['p3'] / e['p3']:.1f}x, {o['p4'] / e['p4']:.1f}x")
        L.append(f"| {name} | {e['p3']:.3f} | {e['p4']:.3f} | {red} | "
                 f"{_mm(v['output_rms_m'])} | {'yes: ' + v['reason'] if v['diverged'] else 'no'}"
                 f" | {v['min_robot_separation_m']:.3f} | {v['slack_total_s']:.2f} |")
    L += ["", "True cable (our discretization): rest lengths "
          f"{np.round(true_b.rest_lengths, 4).tolist()} m, masses "
          f"{np.round(1e3 * true_b.masses, 3).tolist()} g, stiffness "
          f"{np.round(true_b.stiffness, 3).tolist()} N/m.  The outputs' true spacing "
          "(0.22 m + stretch) cannot be made the model's (0.183 m) by any robot motion: the "
          "middle segment would have to push; the well-posed feedback leaves that direction "
          "alone, so ~18 mm per output remain by construction.  The literal variant "
          "reaches a similar average error by pulling the robots together (below the "
          "plan's 0.2 m separation minimum) with the cable slack for much of the run; "
          "`integral-outputs` diverges at once (the error is 0.2 m from the start).", "",
          "## 2. The issue's mismatch (20 s c1 plan; rest x1.05, stiffness x0.7, mass x1.3)",
          "", "| | output RMS mm | max mm | final mm | diverged | min robot separation m | "
          "min tension N | slack s |", "|---|---|---|---|---|---|---|---|"]
    for name, v in mismatch.items():
        L.append(f"| {name} | {_mm(v['output_rms_m'])} | {_mm(v['output_max_m'])} | "
                 f"{_mm(v['output_error_final_m'])} | "
                 f"{'yes: ' + v['reason'] if v['diverged'] else 'no'} | "
                 f"{v['min_robot_separation_m']:.3f} | {v['min_tension_N']:.4f} | "
                 f"{v['slack_total_s']:.2f} |")
    ol = mismatch["open loop"]["output_rms_m"]
    L += ["", f"Target: <= 0.3x open loop = {_mm(0.3 * ol)} mm.", "",
          f"## 3. Sweep ({args.samples} true cables on the plan of 2)", "",
          "Per segment / point factors: stiffness x0.5-1.5, mass x0.7-1.5, rest length "
          "x0.95-1.05, damping x0.5-1.5; the same cables for every mode (seed 11).", "",
          "| | diverged | diverged where open loop did not | worse than open loop | "
          "output RMS p50 mm | p90 mm | max mm | samples with slack |",
          "|---|---|---|---|---|---|---|---|"]
    for name, v in sw.items():
        L.append(f"| {name} | {v['diverged']} | {v['diverged_where_open_did_not']} | "
                 f"{v['worse_than_open']} | {_mm(v['rms_p50_m'])} | {_mm(v['rms_p90_m'])} | "
                 f"{_mm(v['rms_max_m'])} | {v['slack_samples']} |")
    L += ["", "`worse than open loop`: samples where the open loop did not diverge and the "
          "mode diverged or had a larger output RMS (by more than 0.1 mm).", ""]
    (out / "feedback_closed_loop.md").write_text("\n".join(L))
    print("\n".join(L))


if __name__ == "__main__":
    main()
