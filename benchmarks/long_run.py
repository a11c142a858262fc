"""An hour of flight (issue 35): does the companion stay flat over a long real-time run?

As a user would: `twdrone sitl` with a link for the companion and one for the GCS, `twdrone run
--duration 0` (a mission: until stopped), and a GCS that sends a goal every --goal-every s with
`twdrone goal`, alternating the paper's goal and its start. At the end the companion is
stopped with SIGINT, as systemd stops the service. Measured:

- the companion's RSS (/proc/PID/status VmRSS) every 10 s; growth after the first minute;
- overruns, records dropped, goals accepted (its summary.json);
- how long after the SIGINT the summary was written (summary.json's mtime) and the process ended;
- the log's segments: each a complete MCAP file, and `twdrone replay FOLDER --check` over all
  (its time and its own peak RSS: the records are streamed, twice);
- the SITL's truth after the end (where the vehicle is, armed or not, collisions).

    .venv/bin/python benchmarks/long_run.py [--minutes 60] [--goal-every 15] [--out DIR]
        [--no-replay] [--set KEY=VALUE ...]   (companion config overrides)

The SITL's pack is made large (sitl.battery.capacity_ah) so that an hour does not end on the
battery. Both processes run at nice -10 where allowed (the companion's planner.realtime_nice;
the SITL's --nice), as the service unit runs the companion.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from benchmarks.provenance import stamp  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
CLI = [sys.executable, "-m", "twdrone_mav.cli"]
GOALS = [(3.0, 0.5, 0.0), (0.0, 0.0, 0.0)]   # the paper's goal and its start, in turn
RSS_EVERY_S = 10.0


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def last_t_wall(log) -> float:
    """The wall-clock stamp of a log file's last cycle record."""
    from twdrone_mav.evidence.reader import iter_cycle_records
    last = None
    for last in iter_cycle_records(log):
        pass
    return float(last.t_wall)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=60.0)
    p.add_argument("--goal-every", type=float, default=15.0, metavar="S")
    p.add_argument("--out", default=os.path.join(HERE, "results", "long_run"))
    p.add_argument("--no-replay", action="store_true", help="skip `twdrone replay --check` (long)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    run_dir, truth_path = os.path.join(args.out, "run"), os.path.join(args.out, "truth.json")
    if os.path.exists(run_dir):
        sys.exit(f"{run_dir} exists: move it away first (a run's log is not overwritten)")
    sets = [a for o in args.overrides for a in ("--set", o)]
    sitl = subprocess.Popen([*CLI, "sitl", *(["--listen", "udpin:127.0.0.1:0"] * 3), "--truth", truth_path,
                             "--nice", "-10", "--set", "sitl.battery.capacity_ah=200"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    run = None
    rows = {"rss": [], "goals": []}
    try:
        ports = [int(x) for x in re.findall(r"udpin:127\.0\.0\.1:(\d+)", sitl.stdout.readline())]
        assert len(ports) == 3, ports
        err = open(os.path.join(args.out, "companion.stderr"), "w")
        run = subprocess.Popen([*CLI, "run", "--connect", f"udpout:127.0.0.1:{ports[0]}", "--duration", "0",
                                "--out", run_dir, "--quiet", *sets],
                               stdout=subprocess.PIPE, stderr=err, text=True)
        t0 = time.monotonic()
        end = t0 + 60.0 * args.minutes
        next_goal, next_rss, i = t0 + args.goal_every, t0, 0
        while time.monotonic() < end and run.poll() is None:
            now = time.monotonic()
            if now >= next_rss:
                rows["rss"].append([round(now - t0, 1), rss_mb(run.pid)])
                next_rss += RSS_EVERY_S
            if now >= next_goal:
                goal = GOALS[i % 2]
                sent = subprocess.run([*CLI, "goal", *map(str, goal), "--connect",
                                       f"udpout:127.0.0.1:{ports[2]}"], capture_output=True, text=True,
                                      timeout=60)
                rows["goals"].append([round(now - t0, 1), list(goal), sent.stdout.strip()[-80:]])
                i += 1
                next_goal += args.goal_every
            time.sleep(0.5)
        ran_s = time.monotonic() - t0
        t_int = time.time()
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=300)
        t_exit = time.time()
        err.close()
    finally:
        for proc in (run, sitl):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
    summary_path = os.path.join(run_dir, "summary.json")
    summary = json.load(open(summary_path))
    truth = json.load(open(truth_path))
    after_minute = [mb for t, mb in rows["rss"] if t >= 60.0 and mb is not None]
    from twdrone_mav.evidence.reader import log_is_complete
    from twdrone_mav.evidence.run_folders import segments
    files = segments(run_dir)
    result = {
        "minutes": round(ran_s / 60.0, 2), "goal_every_s": args.goal_every, "overrides": args.overrides,
        "rss_mb_first_minute_end": after_minute[0] if after_minute else None,
        "rss_mb_end": after_minute[-1] if after_minute else None,
        "rss_growth_after_first_minute_mb": (max(after_minute) - after_minute[0]) if after_minute else None,
        "cycles": summary["cycles"], "overruns": summary["overruns"],
        "gc": (summary.get("realtime") or {}).get("gc"), "loop_jitter_ms": summary.get("loop_jitter_ms"),
        "overrun_fraction": summary["overruns"] / max(summary["cycles"], 1),
        "log": summary["log"], "goals_sent": len(rows["goals"]), "goal_changes": summary.get("goal_changes"),
        "goals_refused": summary.get("goals_refused"), "stopped_by": summary["stopped_by"],
        "summary_after_sigint_s": round(os.path.getmtime(summary_path) - t_int, 2),
        # the run's end: its last cycle (the set-down's last, once the vehicle is still)
        "summary_after_last_cycle_s": round(os.path.getmtime(summary_path) - last_t_wall(files[-1]), 2),
        "exit_after_sigint_s": round(t_exit - t_int, 2), "returncode": run.returncode,
        "segments": [{"file": os.path.basename(f), "bytes": os.path.getsize(f), "complete": log_is_complete(f)}
                     for f in files],
        "truth": {k: truth.get(k) for k in ("state", "on_ground", "armed", "collisions", "crashed",
                                            "flight_time", "touchdowns")},
        "rss_samples": rows["rss"], "goals": rows["goals"],
    }
    if not args.no_replay:
        t = time.monotonic()
        check = subprocess.Popen([*CLI, "replay", run_dir, "--check"], stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True)
        out = check.stdout.read()
        _, status, usage = os.wait4(check.pid, 0)   # this child's own peak RSS (Linux: kB)
        result["replay"] = {"ok": os.waitstatus_to_exitcode(status) == 0 and "check: OK" in out,
                            "s": round(time.monotonic() - t, 1), "max_rss_mb": round(usage.ru_maxrss / 1024, 1),
                            "tail": out[-600:]}
    result = stamp(result)
    with open(os.path.join(args.out, "result.json"), "w") as f:
        json.dump(result, f, indent=1)
    print(json.dumps({k: v for k, v in result.items() if k not in ("rss_samples", "goals", "segments")},
                     indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
