"""A command run on a host that stalls now and then (how CI's machine behaved in two of its runs).

    python benchmarks/stalled_host.py [--stall-ms 300] [--every-s 4] [--seed 0] [--cores 0,1]
                                      -- COMMAND ...

Every core of this VM is taken whole for STALL ms at random times, EVERY s apart on average
(exponential gaps, at least twice the stall), by one spinner per core pinned to it at SCHED_FIFO:
nothing else on the machine runs meanwhile, as when a VM's host deschedules its vCPUs
(--cores: only those stall; the rest of the machine runs on, as when one vCPU is stolen). The
fresh-clone CI runs of 3da99e8 and 736ef0e (2026-12-18) failed real-time tests in such moments:
telemetry late by more than link.telemetry_timeout (0.2 s), the SITL's offboard signal lapsed
(0.5 s) between two setpoints. Used to find the tests that fail on such a host (docs/testing.md,
"Known flaky"); not a benchmark. Needs root (SCHED_FIFO); the kernel's RT throttling
(sched_rt_runtime_us, 0.95 s of every 1 s) bounds a stall below one second.

Prints how many stalls were made and their total; exits with the command's exit code.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

SPINNER = ("import os, random, sys, time\n"
           "cpu, stall, every, seed = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])\n"
           "os.sched_setaffinity(0, {cpu})\n"
           "rng = random.Random(seed)   # the same seed on every core: they stall together\n"
           "clk = time.monotonic\n"
           "t = clk()\n"
           "while True:\n"
           "    t += max(2 * stall, rng.expovariate(1.0 / every))\n"
           "    time.sleep(max(0.0, t - clk()))\n"
           "    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))\n"
           "    end = clk() + stall\n"
           "    while clk() < end:\n"
           "        pass\n"
           "    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\n"
           "    print(f'{stall:.3f}', flush=True)\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stall-ms", type=float, default=300.0)
    ap.add_argument("--every-s", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cores", default=None, help="comma-separated cores that stall (default: all)")
    ap.add_argument("command", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        ap.error("no command given (after --)")
    stall = args.stall_ms * 1e-3
    cores = ([int(c) for c in args.cores.split(",")] if args.cores
             else sorted(os.sched_getaffinity(0)))
    spinners = [subprocess.Popen([sys.executable, "-c", SPINNER, str(cpu), str(stall),
                                  str(args.every_s), str(args.seed)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                for cpu in cores]
    t0 = time.monotonic()
    try:
        rc = subprocess.call(command)
    finally:
        for p in spinners:
            p.kill()
        outs = [p.communicate() for p in spinners]
    failed = [err.strip().splitlines()[-1] for p, (_, err) in zip(spinners, outs) if err.strip()]
    if failed:
        print(f"stalled_host: a spinner failed (no SCHED_FIFO here?): {failed[0]}", file=sys.stderr)
        return 2
    n = min(len(out.split()) for out, _ in outs)
    print(f"stalled_host: {n} stalls of {args.stall_ms:g} ms on {len(spinners)} cores over "
          f"{time.monotonic() - t0:.0f} s (every {args.every_s:g} s on average); command exit {rc}",
          file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
