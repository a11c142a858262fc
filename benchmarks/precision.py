"""planner.precision = "float32" against float64, on the states of a real closed-loop run.

    python benchmarks/precision.py [--K 1500] [--json FILE]

Flies the paper scenario in process (the harness, defaults, 8 s) once to collect its 400 planner
states and memories (warm start, last command), then plans each one twice from the same memory:
with float64 lanes (the default) and float32 lanes. Reports how far the float32 plan is from the
float64 one: the sample costs (relative), lambda (relative), the first command u*_0 (thrust as a
fraction of thrust_max, angles in rad), the samples whose collision indicator differs, and the
planning time of each (median, planner.threads = every core).
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
import twdrone_mav.planner.planner as mppi  # noqa: E402
from twdrone_mav.planner.kernels import COLLISION_TERM  # noqa: E402
from twdrone_mav.settings import load_config  # noqa: E402
from kernel_parts import run_states  # noqa: E402
from report import print_table, write_json  # noqa: E402


def compare(states, K):
    planners = {pr: mppi.Planner(load_config(None, [f"planner.K={K}", f"planner.k_aux={K // 5}",
                                                    f'planner.precision="{pr}"']))
                for pr in ("float64", "float32")}
    for p in planners.values():
        p.warmup()
    out = {"cost_rel": [], "lambda_rel": [], "du0": [], "collision_flips": [],
           "ms_float64": [], "ms_float32": []}
    for x, t, step, memory in states:
        res = {}
        for pr, p in planners.items():
            p.u_prev, p.u_last, p.past = (m.copy() for m in memory)
            t0 = time.perf_counter()
            r = p.plan(x, t, step)
            out[f"ms_{pr}"].append(1e3 * (time.perf_counter() - t0))
            res[pr] = (r, p.costs.copy(), p.terms[:, COLLISION_TERM] > 0.0)
        (r64, c64, h64), (r32, c32, h32) = res["float64"], res["float32"]
        scale = np.array([planners["float64"].thrust[1], 1.0, 1.0, 1.0])
        out["cost_rel"].append(float(np.max(np.abs(c32 - c64) / np.abs(c64))))
        out["lambda_rel"].append(abs(r32.stats["lambda"] / r64.stats["lambda"] - 1.0))
        out["du0"].append(float(np.max(np.abs(r32.u - r64.u) / scale)))
        out["collision_flips"].append(int(np.sum(h32 != h64)))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--K", type=int, default=1500)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    d = compare(run_states([f"planner.K={args.K}", f"planner.k_aux={args.K // 5}"]), args.K)
    row = {"K": args.K, "cycles": len(d["du0"])}
    for key in ("cost_rel", "lambda_rel", "du0"):
        v = np.asarray(d[key])
        row[key] = {"p50": float(np.median(v)), "p99": float(np.percentile(v, 99)), "max": float(v.max())}
    flips = np.asarray(d["collision_flips"])
    row["collision_flips"] = {"total": int(flips.sum()), "cycles_with_any": int(np.sum(flips > 0))}
    for pr in ("float64", "float32"):
        row[f"plan_ms_p50_{pr}"] = float(np.median(d[f"ms_{pr}"]))
    print(f"K = {args.K}, {row['cycles']} cycles of a closed-loop run, float32 vs float64 lanes:")
    print_table(["figure", "p50", "p99", "max"],
                [(label, *(f"{row[key][q]:.2g}" for q in ("p50", "p99", "max"))) for key, label in (
                    ("cost_rel", "sample cost, relative (worst sample of a cycle)"),
                    ("lambda_rel", "lambda, relative"),
                    ("du0", "u*_0 (thrust / thrust_max, angles rad)"))])
    print(f"collision indicator differs: {row['collision_flips']['total']} samples in "
          f"{row['collision_flips']['cycles_with_any']} of {row['cycles']} cycles; plan p50 "
          f"{row['plan_ms_p50_float64']:.2f} ms (float64) vs {row['plan_ms_p50_float32']:.2f} ms (float32)")
    write_json(args.json, row, None, [f"planner.K={args.K}", f"planner.k_aux={args.K // 5}"])


if __name__ == "__main__":
    main()
