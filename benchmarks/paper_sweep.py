"""Success rate of the paper scenario over seeds, in process (planner + attitude law + plant).

    python benchmarks/paper_sweep.py --seeds 10 [--set planner.k_aux=0 ...] [--json]

Each run is the closed loop of twdrone_mav.harness with the full plant at 1 kHz; success means
within 0.1 m of the goal, below 0.05 m/s at the end, and no collision checked at the plant's rate.
"""
import argparse
import json
import platform
import sys
import time

import numpy as np

sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.dirname(__file__)))
from twdrone_mav.harness import run_closed_loop  # noqa: E402
from twdrone_mav.params import load_config  # noqa: E402


def sweep(overrides, seeds, config=None):
    cfg = load_config(config, overrides)
    rows = []
    for seed in range(seeds):
        t0 = time.perf_counter()
        r = run_closed_loop(cfg, seed=seed)
        rows.append({"seed": seed, "success": r.success, "reached_goal": r.reached_goal,
                     "collisions": r.collisions, "final_distance_m": round(r.final_distance, 4),
                     "final_speed": round(r.final_speed, 4), "max_altitude_m": round(r.max_altitude, 3),
                     "flew_over": r.max_altitude > 0.4, "flight_time_s": round(r.flight_time, 2),
                     "min_clearance_m": [round(c, 4) for c in r.min_clearance],
                     "plan_ms_p50": round(float(np.median(r.plan_ms)), 2),
                     "wall_s": round(time.perf_counter() - t0, 1)})
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = sweep(args.overrides, args.seeds, args.config)
    ok = sum(r["success"] for r in rows)
    summary = {"overrides": args.overrides, "seeds": args.seeds, "successes": ok,
               "collided": sum(r["collisions"] > 0 for r in rows),
               "reached": sum(r["reached_goal"] for r in rows),
               "machine": f"{platform.machine()} {platform.processor() or ''} {__import__('os').cpu_count()} cpus",
               "date": time.strftime("%Y-%m-%d"), "runs": rows}
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"{' '.join(args.overrides) or 'defaults'}: {ok}/{args.seeds} successes "
              f"({summary['reached']} reached the goal, {summary['collided']} collided)")


if __name__ == "__main__":
    main()
