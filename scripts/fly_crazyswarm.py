"""Fly a solved plan directory on a Crazyflie swarm with Crazyswarm2 (crazyflie_py).

    python scripts/fly_crazyswarm.py out/c1 [--height 1.0] [--dry-run]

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
import csv
import json
import sys
from pathlib import Path

MAX_PIECES = 31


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
    args = ap.parse_args(argv)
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
    for name, (p, pieces) in robots.items():
        x0, y0, z0 = pieces[0][1], pieces[0][9], pieces[0][17]
        total = sum(r[0] for r in pieces)
        print(f"{name}: {len(pieces)} pieces, {total:.3f} s, start ({x0:.3f}, {y0:.3f}, {z0:.3f})")
    if args.dry_run:
        print(f"dry run: would upload {len(robots)} trajectories and fly {duration:.2f} s")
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
    swarm.allcfs.startTrajectory(0, timescale=1.0, relative=False)
    th.sleep(duration + 1.0)
    swarm.allcfs.land(targetHeight=0.03, duration=3.0)
    th.sleep(3.5)
    return 0


if __name__ == "__main__":
    sys.exit(main())
