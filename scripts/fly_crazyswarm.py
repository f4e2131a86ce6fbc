"""Fly a solved plan directory on a Crazyflie swarm with Crazyswarm2 (crazyflie_py).

    python scripts/fly_crazyswarm.py out/c1 [--mode fullstate|poly] [--controller mellinger|lee]
                                     [--height 1.0] [--dry-run]

Every drone is switched, before take-off, to the firmware controller ``--controller`` (the ones
``cableplan simulate --setpoints fullstate|poly --firmware-controller mellinger|lee``
reproduces) with its mass parameter set to the robot's mass from the plan's problem.yaml:

* ``mellinger`` (default, recommended): ``stabilizer.controller = 2`` (controller_mellinger.c)
  and ``ctrlMel.mass``; ``--mass-thrust`` also sets ``ctrlMel.massThrust`` (136531 makes its
  thrust exact in the firmware's battery-compensated thrust model; the default 132000 is
  3.3 % short, which its z integral absorbs).  It feeds the packet's body rates forward.
* ``lee``: ``stabilizer.controller = 5`` (controller_lee.c) and ``ctrlLee.mass``.  It ignores
  the packet's roll and pitch rates (no rate feed-forward from cmdFullState).

--mode fullstate (recommended, see the README's "Fly it"): after take-off and goTo, streams
robots/NAME.csv with cmdFullState at 100 Hz: position, velocity, the acceleration setpoint
``ax_cmd, ay_cmd, az_cmd`` (the planned cable pull folded in: the firmware's m (a + g) is the
planned thrust vector), yaw and the body rates ``wx, wy, wz``; ``--lead S`` sends each row S
seconds early (to cancel a known radio latency).

--mode poly: as below, with ``--compensate`` setting the mass parameter to the planned start
thrust / g (the robot plus its share of the cable's weight) and, for Lee,
``ctrlLee.Kpos_I{x,y,z}`` to ``--ki`` (default 2; Mellinger's position integrals are on by
default).

For every robot of the plan (its name must be a Crazyflie name of your crazyflies.yaml), the
script uploads robots/NAME.poly.csv as trajectory 0 (uploadTrajectory(0, 0, traj)), takes all
drones off, flies each to its plan start with goTo, then starts the trajectories together with
one broadcast startTrajectory (absolute coordinates: relative=False), waits the plan's duration
and lands.  The broadcast start is what keeps several drones in time with each other: every
Crazyflie begins its own copy of the plan at the same radio packet.

--dry-run only reads and checks the files (no ROS, no radio) and prints what it would do.
"""
from __future__ import annotations

import argparse
import bisect
import csv
import json
import sys
from pathlib import Path

MAX_PIECES = 31
CONTROLLERS = {"mellinger": (2, "ctrlMel"),   # ControllerTypeMellinger in controller.h
               "lee": (5, "ctrlLee")}         # ControllerTypeLee
GRAVITY = 9.81         # the firmware's GRAVITY_MAGNITUDE


def read_rows(path: Path) -> tuple[list[str], list[list[float]]]:
    with path.open() as f:
        rows = list(csv.reader(f))
    return rows[0], [[float(v) for v in r] for r in rows[1:] if r]


def robot_masses(d: Path) -> dict:
    """{robot name: mass in kg} from the plan's problem.yaml (a plain YAML subset)."""
    import yaml
    data = yaml.safe_load((d / "problem.yaml").read_text())
    return {r["name"]: float(r["mass"]) for r in data["robots"]}


def read_poly(path: Path) -> list[list[float]]:
    with path.open() as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    if header[0] != "duration" or len(header) != 33:
        raise SystemExit(f"{path}: not a Crazyswarm poly CSV (33 columns, 'duration' first)")
    return [[float(v) for v in r] for r in body]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("plan_dir")
    ap.add_argument("--height", type=float, default=None, help="take-off height (default: start z)")
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--mode", choices=("fullstate", "poly"), default="fullstate",
                    help="stream robots/NAME.csv (default) or upload NAME.poly.csv")
    ap.add_argument("--controller", choices=tuple(CONTROLLERS), default="mellinger",
                    help="firmware controller: mellinger (default; stabilizer.controller 2) "
                    "or lee (5)")
    ap.add_argument("--mass-thrust", type=float, default=None,
                    help="mellinger: ctrlMel.massThrust (e.g. 136531; firmware default 132000)")
    ap.add_argument("--lead", type=float, default=0.0, help="fullstate: send rows S early")
    ap.add_argument("--compensate", action="store_true",
                    help="poly: mass parameter = planned start thrust / g (lee: Kpos_I = --ki)")
    ap.add_argument("--ki", type=float, default=None,
                    help="poly --compensate with lee: ctrlLee.Kpos_I (default 2)")
    args = ap.parse_args(argv)
    if args.controller != "lee" and args.ki is not None:
        ap.error("--ki sets ctrlLee.Kpos_I: only with --controller lee")
    if args.controller != "mellinger" and args.mass_thrust is not None:
        ap.error("--mass-thrust sets ctrlMel.massThrust: only with --controller mellinger")
    if args.mass_thrust is not None and not args.mass_thrust > 0:
        ap.error("--mass-thrust: expected a number > 0")
    d = Path(args.plan_dir)
    summary = json.loads((d / "summary.json").read_text())
    if not summary.get("success"):
        raise SystemExit(f"{d}: the plan did not solve ({summary.get('status')}); refusing to fly")
    robots = {}
    for p in sorted((d / "robots").glob("*.poly.csv")):
        name = p.name.split(".")[0]
        if ".part" in p.name:
            raise SystemExit(f"{p}: the plan was split into chained parts (more than "
                             f"{MAX_PIECES} pieces); fly them with one upload per part")
        pieces = read_poly(p)
        if len(pieces) > MAX_PIECES:
            raise SystemExit(f"{p}: {len(pieces)} pieces exceed the firmware's {MAX_PIECES}")
        robots[name] = (p, pieces)
    duration = summary["duration_s"]
    masses = robot_masses(d)
    streams = {}
    for name in robots:
        head, rows = read_rows(d / "robots" / f"{name}.csv")
        if "ax_cmd" not in head:
            raise SystemExit(f"robots/{name}.csv has no ax_cmd column: re-export it with "
                             "'cableplan export DIR --format csv'")
        streams[name] = (head, rows)
    params = {}
    ctl, group = CONTROLLERS[args.controller]
    for name, (head, rows) in streams.items():
        az_cmd = rows[0][head.index("az_cmd")]
        params[name] = {"stabilizer.controller": ctl, f"{group}.mass": masses[name]}
        if args.mass_thrust is not None:
            params[name]["ctrlMel.massThrust"] = args.mass_thrust
        if args.mode == "poly" and args.compensate:
            params[name][f"{group}.mass"] = masses[name] * (az_cmd + GRAVITY) / GRAVITY
            if args.controller == "lee":
                for ax in "xyz":
                    params[name][f"ctrlLee.Kpos_I{ax}"] = 2.0 if args.ki is None else args.ki
        print(f"{name}: params {params[name]}")
    for name, (p, pieces) in robots.items():
        x0, y0, z0 = pieces[0][1], pieces[0][9], pieces[0][17]
        total = sum(r[0] for r in pieces)
        print(f"{name}: {len(pieces)} pieces, {total:.3f} s, start ({x0:.3f}, {y0:.3f}, {z0:.3f})")
    if args.dry_run:
        what = (f"stream {len(streams)} robots/NAME.csv at 100 Hz" if args.mode == "fullstate"
                else f"upload {len(robots)} trajectories")
        print(f"dry run: would {what} and fly {duration:.2f} s")
        return 0
    try:
        from crazyflie_py import Crazyswarm
        from crazyflie_py.uav_trajectory import Trajectory
    except ImportError:
        raise SystemExit("crazyflie_py (Crazyswarm2) is not installed; see its docs, or use "
                         "--dry-run") from None
    swarm = Crazyswarm()
    th = swarm.timeHelper
    by_name = swarm.allcfs.crazyfliesByName
    for name, (p, _) in robots.items():
        if name not in by_name:
            raise SystemExit(f"robot {name} of the plan is not in crazyflies.yaml")
        for key, value in params[name].items():
            by_name[name].setParam(key, value)
        if args.mode == "poly":
            traj = Trajectory()
            traj.loadcsv(str(p))
            by_name[name].uploadTrajectory(0, 0, traj)
    starts = {n: (pc[0][1], pc[0][9], pc[0][17]) for n, (_, pc) in robots.items()}
    h = args.height or max(z for _, _, z in starts.values())
    swarm.allcfs.takeoff(targetHeight=h, duration=2.5)
    th.sleep(3.0)
    for name, pos in starts.items():
        by_name[name].goTo(list(pos), 0.0, 3.0)
    th.sleep(3.5)
    if args.mode == "poly":
        swarm.allcfs.startTrajectory(0, timescale=1.0, relative=False)
        th.sleep(duration + 1.0)
    else:
        stream_fullstate(streams, by_name, th, args.lead)
    swarm.allcfs.land(targetHeight=0.03, duration=3.0)
    th.sleep(3.5)
    return 0


def stream_fullstate(streams: dict, by_name: dict, th, lead: float, rate: float = 100.0):
    """cmdFullState every 1/rate s: each robot's latest row at (time since start + lead)."""
    cols = {n: {c: k for k, c in enumerate(h)} for n, (h, _) in streams.items()}
    times = {n: [r[0] for r in rows] for n, (_, rows) in streams.items()}
    t_end = max(r[-1][0] for _, r in streams.values())
    k = 0
    while k / rate <= t_end + 1.0:
        for name, (_, rows) in streams.items():
            c = cols[name]
            i = max(bisect.bisect_right(times[name], k / rate + lead + 1e-9) - 1, 0)
            r = rows[i]
            by_name[name].cmdFullState(
                [r[c["x"]], r[c["y"]], r[c["z"]]], [r[c["vx"]], r[c["vy"]], r[c["vz"]]],
                [r[c["ax_cmd"]], r[c["ay_cmd"]], r[c["az_cmd"]]], r[c["yaw"]],
                [r[c["wx"]], r[c["wy"]], r[c["wz"]]])
        th.sleepForRate(rate)
        k += 1
    for cf in by_name.values():
        cf.notifySetpointsStop()


if __name__ == "__main__":
    sys.exit(main())
