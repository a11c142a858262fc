"""Each thread's CPU while a twdrone command runs: who takes the machine (issue 22).

    python benchmarks/thread_cpu.py [--wait 9] [--span 5] -- twdrone sim --realtime --seed 0 ...

Starts the command, waits --wait s (start-up and warm-up), then reads every thread of every
Python process on the machine from /proc (utime + stime) twice, --span s apart, and prints each
busy thread's share of a core, with its thread id and /proc name (Python 3.11 leaves every
thread's OS name "python": `py-spy dump --pid PID` says which thread id is the control loop
(MainThread), the log's writer (twdrone-mcap-writer) and the link's reader (mavlink-link); the
SITL is its own process). Linux only.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import time


def snapshot() -> dict:
    ticks = os.sysconf("SC_CLK_TCK")
    out = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode()
            if "python" not in cmd or "thread_cpu" in cmd:
                continue
            for tid in os.listdir(f"/proc/{pid}/task"):
                stat = open(f"/proc/{pid}/task/{tid}/stat").read().rsplit(")", 1)[1].split()
                name = open(f"/proc/{pid}/task/{tid}/comm").read().strip()
                out[(pid, tid)] = (cmd[:70], name, (int(stat[11]) + int(stat[12])) / ticks)
        except OSError:   # a process or thread that has gone
            continue
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--wait", type=float, default=9.0)
    p.add_argument("--span", type=float, default=5.0)
    p.add_argument("command", nargs=argparse.REMAINDER)
    args = p.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        raise SystemExit("give the command to run after --")
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(args.wait)
        a, t0 = snapshot(), time.monotonic()
        time.sleep(args.span)
        b, t1 = snapshot(), time.monotonic()
    finally:
        proc.wait()
    rows = sorted(((v[2] - a[k][2]) / (t1 - t0), k, v[1], v[0]) for k, v in b.items() if k in a)
    for share, (pid, tid), name, cmd in reversed(rows):
        if share > 0:
            print(f"{share:6.3f} of a core  pid {pid} thread {tid} ({name})  {cmd}")


if __name__ == "__main__":
    main()
