"""Where a planning step's time goes, on the states of a real closed-loop run.

    python benchmarks/kernel_parts.py [--threads 1 2] [--K 1500 10000] [--precision float64 float32]
                                      [--json FILE]

Flies the paper scenario in process (the harness, defaults, 8 s) once to collect its 400 planner
states, then replans every one of them with a fresh planner (T = 100; K = 1500 unless --K, k_aux = K / 5)
per sample count, precision (planner.precision) and thread count,
timing the whole step and its parts: the rollouts (score_samples), the weighted update
(weighted_update, which draws the inputs again), the temperature search and the rest (reference,
aux rollout, smoothing, statistics, Python). Medians over the 400 steps. Unlike `twdrone bench`
(two fixed states) the weights here are those of real cycles: about a thousand samples with a
weight above zero.
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
import twdrone_mav.planner.planner as mppi  # noqa: E402
from twdrone_mav.tools.harness import run_closed_loop  # noqa: E402
from twdrone_mav.settings import load_config  # noqa: E402
from provenance import stamp  # noqa: E402
from report import print_table, write_json  # noqa: E402

PARTS = ("score_samples", "weighted_update", "choose_temperature")


def run_states(overrides=()):
    """(x, t, step, planner memory) of each cycle of a closed-loop run of the paper scenario
    (the harness, defaults plus overrides, 8 s: 400 cycles)."""
    cfg = load_config(None, list(overrides))
    planner = mppi.Planner(cfg)
    plan, states = planner.plan, []

    def recording(x, t, step, **kw):
        states.append((np.array(x, dtype=float), t, step, planner._memory()))
        return plan(x, t, step, **kw)
    planner.plan = recording
    run_closed_loop(cfg, planner=planner, duration=8.0)
    return states


def time_parts(states, threads, K=1500, overrides=()):
    spent = {name: [] for name in PARTS}
    originals = {name: getattr(mppi, name) for name in PARTS}

    def timed(name):
        fn = originals[name]

        def wrapper(*a):
            t0 = time.perf_counter()
            out = fn(*a)
            spent[name][-1] += time.perf_counter() - t0
            return out
        return wrapper
    config = [f"planner.K={K}", f"planner.k_aux={K // 5}", "planner.horizon=100",
              f"planner.threads={threads}", *overrides]
    p = mppi.Planner(load_config(None, config))
    p.warmup()
    total = []
    try:
        for name in PARTS:
            setattr(mppi, name, timed(name))
        for i, (x, t, _, _) in enumerate(states):
            for name in PARTS:
                spent[name].append(0.0)
            t0 = time.perf_counter()
            p.plan(x, t, i)
            total.append(time.perf_counter() - t0)
    finally:
        for name, fn in originals.items():
            setattr(mppi, name, fn)
    row = {"K": K, "threads": p.threads, "precision": p.cfg.planner.precision, "steps": len(total), "plan_ms": 1e3 * float(np.median(total))}
    for name in PARTS:
        row[f"{name}_ms"] = 1e3 * float(np.median(spent[name]))
    rest = np.asarray(total) - sum(np.asarray(spent[n]) for n in PARTS)
    row["rest_ms"] = 1e3 * float(np.median(rest))
    return stamp(row, None, config)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[2, 1])
    ap.add_argument("--K", type=int, nargs="+", default=[1500], help="sample counts (k_aux = K / 5)")
    ap.add_argument("--precision", nargs="+", default=["float64"], choices=["float64", "float32"],
                    help="planner.precision values")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    states = run_states()
    rows = [time_parts(states, th, K, [f'planner.precision="{pr}"']) for K in args.K
            for pr in args.precision for th in args.threads]
    print_table(["K", "precision", "threads", "plan ms", "rollouts ms", "update ms",
                 "temperature ms", "rest ms"],
                [(r["K"], r["precision"], r["threads"], *(f"{r[k]:.2f}" for k in (
                    "plan_ms", "score_samples_ms", "weighted_update_ms", "choose_temperature_ms",
                    "rest_ms"))) for r in rows])
    write_json(args.json, rows)

if __name__ == "__main__":
    main()
