"""The guide's lift query on a sensed map (planner/guide_map.py, MapSnapshot.lifts): its time with
the opt-in sensing.unseen_lift_cost off and on.

The map is occupancy_bench.py's: a D435-like camera (32 x 24 rays, the default) on a vehicle
driving a loop through a 10 x 8 m room with boxes and posts, --frames frames at 15 Hz; two boxes
are lower than most of their sides the camera saw (0.45 m and 0.8 m high, the camera at 0.25 m),
so the opt-in's case, a top never seen, is there. The query is the guide's first grid: every
0.05 m over the room (what grid_path asks of a 10 x 8 m box), margin 0.1 m, up to 2 m. Timed:
the median over --repeats queries, for unseen_cost 0 (off) and 1 (cap 1 m); the ratio on/off.
Run it at two commits (PYTHONPATH=<a checkout>) to compare the code, on the same machine.

Run: .venv/bin/python benchmarks/map_lift_bench.py [--frames 300] [--repeats 15] [--json]
"""
import argparse
import dataclasses
import json
import platform
import time

import numpy as np

from occupancy_bench import camera_rays, frame
from provenance import stamp   # benchmarks/provenance.py: the row says where it was measured
from twdrone_mav.model.occupancy import OccupancyConfig, OccupancyMap
from twdrone_mav.planner.guide_map import MapSnapshot
from twdrone_mav.planner.guide_search import BLOCKED


def sensed_room(n_frames, rng):
    m = OccupancyMap(OccupancyConfig(), 0.3, center=(0.0, 0.0, 0.0))
    dirs = camera_rays(32, 24)
    for k in range(n_frames):
        o, p, h, _, t = frame(k, dirs, rng)
        m.insert(o, p, h, t)
    return MapSnapshot.of(m)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    snap = sensed_room(args.frames, np.random.default_rng(0))
    xs, ys = np.arange(-5.0, 5.0, 0.05), np.arange(-4.0, 4.0, 0.05)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    row = {"points": len(pts), "frames": args.frames, "repeats": args.repeats, "ms": {},
           "machine": platform.node(), "cpus": __import__("os").cpu_count()}
    lifts = {}
    for name, cost in (("off", 0.0), ("unseen_cost_1", 1.0)):
        s = dataclasses.replace(snap, unseen_cost=cost, unseen_top=1.0)
        lifts[name] = s.lifts(pts, 0.1, 2.0)[0]                 # compile / load the cache
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            s.lifts(pts, 0.1, 2.0)
            times.append((time.perf_counter() - t0) * 1e3)
        row["ms"][name] = float(np.median(times))
        row[f"{name}_blocked"] = int((lifts[name] == BLOCKED).sum())
    row["through_unseen"] = int((lifts["off"] != lifts["unseen_cost_1"]).sum())
    row["ratio_on_off"] = row["ms"]["unseen_cost_1"] / row["ms"]["off"]
    if args.json:
        print(json.dumps(stamp(row), indent=1))
        return
    for k, v in row["ms"].items():
        print(f"{k:>14}: {v:7.3f} ms")
    print(f"on / off {row['ratio_on_off']:.2f}; {len(pts)} points; blocked off "
          f"{row['off_blocked']}, on {row['unseen_cost_1_blocked']}; "
          f"{row['through_unseen']} lifted through unseen space")


if __name__ == "__main__":
    main()
