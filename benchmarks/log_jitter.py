"""Does logging disturb the control loop? A 50 Hz loop with a synthetic 2 ms computation per
cycle, run without logging and then with the MCAP logger taking a cycle record and the raw
MAVLink traffic of a real run (100 Hz ATTITUDE + LOCAL_POSITION_NED in, one SET_ATTITUDE_TARGET
out per cycle, 1 Hz heartbeats both ways).

The two runs alternate in blocks (--blocks), so that load from elsewhere on the machine hits
both alike. Reported per run: wake-up jitter (how late each cycle started against its schedule) p50/p99/max,
deadline misses (a cycle that ended after the next one should have started), the time the log
calls took on the control thread, records dropped, and log bytes per minute.

    .venv/bin/python benchmarks/log_jitter.py [--seconds 20] [--json]

The computation is a pure-Python busy loop: it holds the GIL, as the planner's Python glue
does, so the writer thread competes with it for the interpreter (the worst case).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from twdrone_mav.evidence.writer import McapLogger  # noqa: E402
from twdrone_mav.settings import load_config  # noqa: E402


def packets(n=500):
    """Real MAVLink 2 packets with changing fields, so the log compresses as a real one does."""
    from pymavlink.dialects.v20 import common

    vehicle = common.MAVLink(None, srcSystem=1, srcComponent=1)
    companion = common.MAVLink(None, srcSystem=1, srcComponent=191)
    rng = np.random.default_rng(1)
    rx, tx = [], []
    for k in range(n):
        v = rng.normal(size=6)
        rx.append(vehicle.attitude_encode(10 * k, *v).pack(vehicle))
        rx.append(vehicle.local_position_ned_encode(10 * k, *v).pack(vehicle))
        q = v[:4] / np.linalg.norm(v[:4])
        tx.append(companion.set_attitude_target_encode(20 * k, 1, 1, 7, q, 0, 0, 0, abs(v[4]) % 1).pack(companion))
    hb_rx = vehicle.heartbeat_encode(2, 12, 129, 6 << 16, 4).pack(vehicle)
    hb_tx = companion.heartbeat_encode(18, 8, 0, 0, 4).pack(companion)
    return rx, tx, hb_rx, hb_tx


def record(i, t_wall, rng):
    x = 0.01 * i
    plan = (np.array([x, 0.0, 0.0]) + np.cumsum(rng.normal(0.005, 0.002, (100, 3)), axis=0)).tolist()
    v3 = lambda: rng.normal(size=3).tolist()  # noqa: E731
    return {
        "cycle": i, "t_sim": 0.02 * i, "t_wall": t_wall, "t_plan": 0.02 * i + 0.02,
        "state": {"xi": [x, 0.001 * i, 0.0], "eta": v3(), "xi_dot": v3(), "eta_dot": v3()},
        "reference": {"xi_d": [x + 0.05, 0.0, 0.0], "xi_dot_d": [0.5, 0.0, 0.0]},
        "mode": "O-Ground", "input_space": "ground",
        "command": {"f": float(rng.uniform(0, 18)), "eta_d": v3(), "tau": None, "thrust_norm": 0.4},
        "planner": {"min_cost": float(rng.uniform(1e3, 1e4)), "mean_cost": float(rng.uniform(1e4, 1e5)),
                    "ess": float(rng.uniform(10, 100)), "collide_frac": 0.0,
                    "plan_ms": float(rng.uniform(5, 12)), "overrun": False,
                    "cost_terms": dict(zip(("tracking", "velocity", "input", "control", "collision",
                                            "terminal"), rng.uniform(0, 1e3, 6).tolist()))},
        "plan": {"positions": plan},
        "replay": {"seed": 0, "step": i, "u_prev_crc": int(rng.integers(0, 2**32))},
        "safety": None,
    }


def busy(ms):
    end = time.perf_counter() + ms * 1e-3
    acc = 0.0
    while time.perf_counter() < end:
        for k in range(50):
            acc += math.sin(k)
    return acc


def paced(seconds, rate, compute_ms, publish):
    """A control loop at rate Hz for seconds: wait for the deadline, compute for compute_ms, then
    publish(i, record) (the I/O under test). Returns (lateness of each cycle's start, each
    publish call's duration, deadline misses), in seconds."""
    period = 1.0 / rate
    n = int(seconds * rate)
    rng = np.random.default_rng(0)
    late, calls, misses = [], [], 0
    t0 = time.perf_counter() + 0.1
    for i in range(n):
        due = t0 + i * period
        while (wait := due - time.perf_counter()) > 0:
            time.sleep(wait)
        start = time.perf_counter()
        late.append(start - due)
        busy(compute_ms)
        rec = record(i, time.time(), rng)
        c0 = time.perf_counter()
        publish(i, rec)
        calls.append(time.perf_counter() - c0)
        if time.perf_counter() > due + period:
            misses += 1
    return late, calls, misses


def run(seconds, rate, compute_ms, logger, traffic):
    rx, tx, hb_rx, hb_tx = traffic

    def log(i, rec):
        if logger is None:
            return
        now = time.time()
        for k in range(4):
            logger.log_mavlink("rx", now, rx[(4 * i + k) % len(rx)])
        logger.log_mavlink("tx", now, tx[i % len(tx)])
        if i % rate == 0:
            logger.log_mavlink("rx", now, hb_rx)
            logger.log_mavlink("tx", now, hb_tx)
        logger.log_cycle(rec)
    return paced(seconds, rate, compute_ms, log)


def pct(values, q):
    return float(np.percentile(np.asarray(values) * 1e3, q))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=int, default=50)
    ap.add_argument("--compute-ms", type=float, default=2.0)
    ap.add_argument("--blocks", type=int, default=4, help="alternating blocks per run")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    cfg = load_config()
    traffic = packets()
    runs = {name: {"late": [], "calls": [], "misses": 0, "bytes": 0, "dropped": 0}
            for name in ("no log", "log cycles + raw MAVLink")}
    block = args.seconds / args.blocks
    with tempfile.TemporaryDirectory() as tmp:
        for b in range(args.blocks):  # alternate, so that a noisy neighbour hits both alike
            for name, acc in runs.items():
                logger = None
                if name != "no log":
                    logger = McapLogger.from_config(os.path.join(tmp, f"bench{b}.mcap"), cfg,
                                                    {"benchmark": "log_jitter"})
                    logger.start()
                late, calls, misses = run(block, args.rate, args.compute_ms, logger, traffic)
                acc["late"] += late
                acc["calls"] += calls
                acc["misses"] += misses
                if logger is not None:
                    stats = logger.close()
                    acc["bytes"] += stats["bytes"]
                    acc["dropped"] += stats["dropped"]
    rows = []
    for name, acc in runs.items():
        late, calls = acc["late"], acc["calls"]
        rows.append({
            "run": name, "cycles": len(late),
            "jitter_p50_ms": pct(late, 50), "jitter_p99_ms": pct(late, 99), "jitter_max_ms": pct(late, 100),
            "deadline_misses": acc["misses"],
            "log_call_p50_us": pct(calls, 50) * 1e3, "log_call_p99_us": pct(calls, 99) * 1e3,
            "log_call_max_us": pct(calls, 100) * 1e3,
            "dropped": acc["dropped"],
            "log_mb_per_min": acc["bytes"] / 1e6 / args.seconds * 60.0,
        })
    if args.json:
        from provenance import stamp_doc   # here: live_jitter.py imports this module as benchmarks.log_jitter
        print(json.dumps(stamp_doc(rows), indent=2))
        return 0
    print(f"{args.rate} Hz loop, {args.compute_ms} ms busy compute per cycle, {args.seconds:g} s per run in {args.blocks} alternating blocks "
          f"(python {sys.version.split()[0]}, {os.cpu_count()} CPUs)")
    print(f"{'run':<26} {'jitter p50/p99/max [ms]':>24} {'misses':>7} {'log call p50/p99/max [us]':>27} "
          f"{'dropped':>8} {'MB/min':>7}")
    for r in rows:
        print(f"{r['run']:<26} {r['jitter_p50_ms']:>7.3f}/{r['jitter_p99_ms']:.3f}/{r['jitter_max_ms']:.3f} "
              f"{r['deadline_misses']:>7d} {r['log_call_p50_us']:>9.1f}/{r['log_call_p99_us']:.1f}/"
              f"{r['log_call_max_us']:.1f} {r['dropped']:>8d} {r['log_mb_per_min']:>7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
