"""Planning-step time of the room map (config/maps/room.toml: 14 boxes from a mesh) against the
cylinder-only paper scenario, K = 1500, T = 100, round-robin as `twdrone bench` times (so a slow
phase of a shared machine falls on both alike); medians over the timed steps.

Run: python benchmarks/obstacle_kinds.py [--repeats N] [--threads N] [--configs paper maps/room]
         [--out DIR]   (DIR/rows.json and DIR/tables.md, as docs/results.md quotes them)
The same script on a checkout before the obstacle kinds (--configs paper) times the cylinder-only
step there, for "no slower".
"""
import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from provenance import stamp
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import load_config
from twdrone_mav.tools.bench import STATES, WARMUP_STEPS

# states on the room's way: on the ground short of the door, in flight over the box
ROOM_STATES = (
    (np.array([0.6, 0.3, 0.0, 0.45, 0.0, 0.0, 0.4, 0.2, 0.0, 0.0, 0.0, 0.0]), 3.0),
    (np.array([4.1, 0.0, 0.75, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0]), 20.0),
)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=60)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--configs", nargs="+", default=["paper", "maps/room"])
    ap.add_argument("--out", default=None, help="folder for rows.json and tables.md")
    args = ap.parse_args()
    over = ["planner.K=1500", "planner.k_aux=300", "planner.horizon=100",
            f"planner.threads={args.threads}"]
    planners = []
    for name in args.configs:
        p = Planner(load_config(name, over))
        states = ROOM_STATES if "room" in name else STATES
        p.warmup()
        for i in range(WARMUP_STEPS):
            p.plan(*states[i % 2], i)
        planners.append((name, p, states, []))
    for i in range(args.repeats):
        for name, p, states, times in planners:
            x, t = states[i % 2]
            t0 = time.perf_counter()
            p.plan(x, t, WARMUP_STEPS + i)
            times.append(time.perf_counter() - t0)
    base, rows = None, []
    for name, p, _, times in planners:
        med = 1e3 * float(np.median(times))
        base = base or med
        rows.append(stamp({"config": name, "obstacles": len(p.obstacles), "median_ms": med,
                           "p10_ms": 1e3 * float(np.percentile(times, 10)),
                           "p90_ms": 1e3 * float(np.percentile(times, 90)), "ratio": med / base,
                           "threads": p.threads}, name, over))
        print(f"{name:<12} obstacles {len(p.obstacles):>3}  median {med:8.3f} ms  "
              f"p10 {rows[-1]['p10_ms']:8.3f}  p90 {rows[-1]['p90_ms']:8.3f}"
              f"  ratio {med / base:.3f}  threads {p.threads}")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "rows.json").write_text(json.dumps({"repeats": args.repeats, "rows": rows,
                                                   "python": platform.python_version()}, indent=1) + "\n")
        lines = ["| config | obstacles | step ms p50 | p10 | p90 | vs the first |", "|---|---|---|---|---|---|"]
        lines += [f"| {r['config']} | {r['obstacles']} | {r['median_ms']:.3f} | {r['p10_ms']:.3f} | "
                  f"{r['p90_ms']:.3f} | {r['ratio']:.2f}x |" for r in rows]
        lines.append(f"\nK = 1500, T = 100, {rows[0]['threads']} thread(s), {args.repeats} timed "
                     "steps per config, round-robin; medians.")
        (out / "tables.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
