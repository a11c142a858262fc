"""Where a real-time cycle's time goes, on this machine and on an emulated slow one (issue 22).

    python benchmarks/loop_profile.py --machine this|onecore|slow|stolen [--load] [--seeds 0-9]
                                      [--quota 0.3 | --target-bench 10] [--slice 100] [--load-outside]
                                      [--out benchmarks/results/loop_profile]
                                      [--set KEY=VALUE ...] [--ab KEY=VALUE]

Each seed is one `twdrone sim --realtime` of the paper scenario (defaults), one run at a time.
--machine slow emulates a companion computer about 4x slower than this one: the whole run (the
companion, the SITL it starts, and with --load the competing process) in a cgroup whose CPU quota
is QUOTA of one core in total, over this VM's cores (Linux CFS bandwidth, cgroup v1 `cpu` or v2:
1 ms of CPU per 1/QUOTA ms, the kernel's least quota being 1 ms; the CFS bandwidth slice set to
100 us while it runs, see SlowMachine). At 0.5 on this 2-core VM the
run has the total CPU of a 2-core machine 4x slower (2 x 1/4), and a single thread runs 3-5x
slower (`twdrone bench --threads 1` says by how much, in the same setting: see below). One core
with `taskset` plus the quota was tried first and rejected: on one throttled run queue a thread
woke 3 ms late at p50 even alone with a competing process, an artefact no real machine shows.
--machine onecore: the whole run on one core of this VM (`taskset -c 0`), no quota.
--machine stolen: each core of this VM taken 1 - QUOTA of every millisecond by a spinner pinned
to it at SCHED_FIFO (StolenCores): a VM whose host runs other guests on its vCPUs, which is how
a VM of the same kind comes to be several times slower; the run keeps two cores, its nice and
its scheduling, and no vCPU halts in a throttle (a quota's cost of its own: see StolenCores).
--load: one CPU-bound process (`while True: pass`) in the same cgroup, so it takes its share
of the same emulated machine: a quota is shared across cores whatever the nice, so this is the
worst case, a competitor that priority cannot hold back. --load-outside: the competitor outside
the quota, the cgroup weighted as one task at the companion's nice (-10), so it takes what the
companion and the SITL leave, as at nice 0 beside them on a real machine.
With --machine stolen, --load is a nice-0 process on the VM's cores beside the run, as on a real
machine.
--target-bench MS (slow, stolen): the quota (stolen: the speed left) is stepped until `twdrone
bench --threads 1` gives MS in that setting (the emulated machine's speed follows the host's
load; find_quota), and again before every seed (--no-retune: once): the host's speed moved 2x
within ten minutes (2026-12-17 22:10-22:19 UTC).

Also measured in the same setting: `twdrone bench --threads 1`'s figure (K = 1500, T = 100, p50),
before and after the runs, so that the emulation is stated as the bench figure it gives; the
planning steps of every run re-planned right after it, beside the same neighbours (back to back
and sleeping as the loop does, interleaved: replan); and, from the first run's log,
the link's parse cost per MAVLink message type (pymavlink, the bytes the run received) and the
logger's encoding cost per cycle record (the cycle JSON and its Foxglove messages).

--ab KEY=VALUE: every seed run twice, back to back on the same retuned machine, without and
with the override (its rows and aggregate in OUT/<label>_ab): a change measured against the
host's drift, which a series after a series does not escape.

Writes OUT/<machine>[_load]/runs.jsonl (one row per seed), aggregate.json, costs.json and
table.md; every row, aggregate and costs file with its provenance (benchmarks/provenance.py: the
machine's own bench figure taken before the emulation starts; the aggregate's older commit,
machine and date keys name the checkout's short commit, the setting and the time as before).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from provenance import BENCH_SNIPPET, provenance  # noqa: E402
from twdrone_mav.tools.sweep import parse_seeds  # noqa: E402

QUOTA_US = 1000   # the kernel's least CFS quota: the period is QUOTA_US / quota (2 ms at 0.5)
SLICE_FILE = Path("/proc/sys/kernel/sched_cfs_bandwidth_slice_us")
SLICE_US = 100    # --slice: how much of the quota a core draws at a time (the kernel's default: 5000)
HOG = [sys.executable, "-c", "while True: pass"]
BENCH = BENCH_SNIPPET   # `twdrone bench --threads 1`'s K 1500 T 100 row, alone (provenance.py's too)
TIMING_KEYS = ("wake_late", "pre", "prep", "score", "after", "send", "busy", "cpu", "reserve",
               "prev_log")


# ---------------------------------------------------------------------------- the emulation
class SlowMachine:
    """A cgroup with a CPU quota; `prefix` runs a command inside it.

    slice_us: the CFS bandwidth slice while it runs (restored after; 0 leaves it). A core draws
    its runtime from the cgroup's quota a slice at a time; at the kernel's 5 ms, more than the
    1 ms quota of a period, the first core to run takes the whole period's quota, and a thread on
    the other core is throttled while quota lies unused on the first: two real cores share
    nothing of the kind. 100 us lets both cores draw in small pieces."""

    def __init__(self, quota: float, slice_us: int = SLICE_US):
        self.quota = quota
        self.path = None
        self._slice_before = None
        self.slice_us = None
        for root, files in (("/sys/fs/cgroup/cpu", ("cpu.cfs_period_us", "cpu.cfs_quota_us")),
                            ("/sys/fs/cgroup", ("cpu.max",))):
            path = Path(root) / f"twdrone_slow_{os.getpid()}"
            try:
                path.mkdir(exist_ok=True)
                self.path, self._files = path, files
                self.set_quota(quota)
                break
            except OSError:
                with contextlib.suppress(OSError):
                    path.rmdir()
                self.path = None
        if self.path is None:
            raise SystemExit("no cgroup with a CPU quota can be made here (needs a writable cgroup "
                             "cpu controller, e.g. root in a VM): the slow machine cannot be emulated")
        try:
            before = int(SLICE_FILE.read_text())
            if slice_us:
                SLICE_FILE.write_text(str(int(slice_us)))
                self._slice_before = before
            self.slice_us = int(SLICE_FILE.read_text())
        except OSError as exc:
            print(f"the CFS bandwidth slice cannot be set here ({exc}): the kernel's is used",
                  file=sys.stderr)

    def set_quota(self, quota: float) -> None:
        """QUOTA_US of CPU per QUOTA_US / quota of time (raises OSError where it cannot)."""
        period = int(round(QUOTA_US / quota))
        if self._files[0] == "cpu.max":
            (self.path / "cpu.max").write_text(f"{QUOTA_US} {period}")
        else:
            (self.path / self._files[0]).write_text(str(period))
            (self.path / self._files[1]).write_text(str(QUOTA_US))
        self.quota = quota

    def weigh_as_nice(self, nice: int) -> int | None:
        """The cgroup's CPU weight as one task's at `nice` (CFS's table: -10 -> 9548, 0 -> 1024):
        a competing process outside it then gets what a process at nice 0 gets beside the
        companion on a real machine, where its threads run at that nice. Returns the weight set."""
        weight = round(1024 / 1.25 ** nice)   # CFS: 1.25x per nice level (9548 at -10 is 9537 here)
        try:
            if self._files[0] == "cpu.max":
                (self.path / "cpu.weight").write_text(str(max(1, min(10000, round(weight * 100 / 1024)))))
            else:
                (self.path / "cpu.shares").write_text(str(weight))
            return weight
        except OSError as exc:
            raise SystemExit(f"cannot weigh the cgroup ({exc})") from None

    def prefix(self) -> list[str]:
        # the shell joins the cgroup, then becomes the command: its children inherit it
        return ["sh", "-c", f'echo $$ > {self.path}/cgroup.procs && exec "$@"', "sh"]

    def close(self):
        with contextlib.suppress(OSError):
            self.path.rmdir()
        if self._slice_before is not None:
            with contextlib.suppress(OSError):
                SLICE_FILE.write_text(str(self._slice_before))


class StolenCores:
    """Every core of this VM taken 1 - SPEED of each millisecond by a spinner pinned to it at
    SCHED_FIFO: what a host that runs other guests on the VM's vCPUs does to it (steal time),
    which is how a VM of the same kind comes to be several times slower. The run's threads keep
    both cores and their scheduling (nice, migration), and no vCPU halts in a throttle: a CPU
    quota at a whole core (1000 us per 1000 us) already gave 9.0 ms for a bench of 3.8 (21:58
    UTC), the cost of a throttled vCPU's every wake-up, not of a slower machine (a cgroup per
    thread, each with one core's quota under one of two cores', gave 7.1 ms at a whole core:
    the same cost, so it was dropped). The spinners' priority (50) is above any the companion
    takes (planner.realtime_fifo), so its control thread is stolen from as the rest. Needs root
    (SCHED_FIFO); `quota` is the speed left to the run, as for SlowMachine."""

    PERIOD_S = 0.001
    SPINNER = ("import os, sys, time\n"
               "cpu, busy, period = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])\n"
               "os.sched_setaffinity(0, {cpu})\n"
               "os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))\n"
               "clk = time.perf_counter\n"
               "t = clk()\n"
               "while True:\n"
               "    end = t + busy * period\n"
               "    while clk() < end:\n"
               "        pass\n"
               "    t += period\n"
               "    now = clk()\n"
               "    if t > now:\n"
               "        time.sleep(t - now)\n"
               "    else:\n"
               "        t = now\n")

    def __init__(self, speed: float):
        self.quota, self._spinners = speed, []
        self.cpus = sorted(os.sched_getaffinity(0))
        self.set_quota(speed)

    def set_quota(self, speed: float) -> None:
        self._stop_spinners()
        self.quota = speed
        self._spinners = [subprocess.Popen([sys.executable, "-c", self.SPINNER, str(cpu),
                                            str(1.0 - speed), str(self.PERIOD_S)])
                          for cpu in self.cpus]
        time.sleep(0.3)
        if any(p.poll() is not None for p in self._spinners):   # no SCHED_FIFO: said, not run
            self._stop_spinners()
            raise SystemExit("the spinners cannot run at SCHED_FIFO here (needs root or "
                             "CAP_SYS_NICE): stolen cores cannot be emulated")

    def _stop_spinners(self) -> None:
        for p in self._spinners:
            p.kill()
            p.wait()
        self._spinners = []

    def prefix(self) -> list[str]:
        return []

    def close(self):
        self._stop_spinners()


class OneCore:
    """The whole run (and the competing process) on one core of this VM: `taskset -c 0`."""

    def prefix(self) -> list[str]:
        return ["taskset", "-c", "0"]

    def close(self):
        pass


class ThisMachine:
    def prefix(self) -> list[str]:
        return []

    def close(self):
        pass


# ---------------------------------------------------------------------------- one setting
def bench_figure(machine) -> dict:
    out = subprocess.run([*machine.prefix(), sys.executable, "-c", BENCH], capture_output=True,
                         text=True, check=True, cwd=REPO)
    return json.loads(out.stdout.strip().splitlines()[-1])


def find_quota(machine, target_ms: float) -> list:
    """Step the quota (0.05 at a time, from the one given) until `twdrone bench --threads 1`
    gives target_ms (-5 % .. +10 %) in that setting: the emulated machine's speed follows the
    host's load (a throttled vCPU halts, and the host takes its time to run it again: 10 ms at
    0.45 of a core at one hour, 16-17 ms at the next), so the quota is chosen for the figure,
    not the figure taken for the quota. Returns the steps [(quota, bench ms)]."""
    steps = []
    for _ in range(12):
        ms = bench_figure(machine)["p50_ms"]
        steps.append((round(machine.quota, 3), ms))
        if ms > 1.10 * target_ms and machine.quota < 1.0:
            machine.set_quota(min(1.0, machine.quota + 0.05))
        elif ms < 0.95 * target_ms and machine.quota > 0.15:
            machine.set_quota(machine.quota - 0.05)
        else:
            break
        if any(abs(q - machine.quota) < 1e-9 for q, _ in steps):
            break   # back to a quota tried: the nearest of those tried is kept (below)
    best_q, best_ms = min(steps, key=lambda qm: abs(math.log(qm[1] / target_ms)))
    machine.set_quota(best_q)
    if not 0.95 * target_ms <= best_ms <= 1.10 * target_ms:   # said, and in the aggregate's steps
        print(f"warning: no quota gave a bench of {target_ms:g} ms (nearest: {best_ms:.2f} ms at "
              f"{best_q:.2f}); the machine emulated is that one", file=sys.stderr, flush=True)
    return steps


def run_seed(machine, seed: int, out: Path, overrides) -> dict:
    run_dir = out / "runs" / f"seed{seed}"
    sets = [a for kv in overrides for a in ("--set", kv)]
    cmd = [*machine.prefix(), sys.executable, "-m", "twdrone_mav.cli", "sim", "--realtime",
           "--seed", str(seed), "--out", str(run_dir), "--quiet", "--no-plots", *sets]
    t0 = time.time()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    summary = json.loads((run_dir / "summary.json").read_text())
    rt = summary.get("realtime", {})
    timing = rt.get("timing_ms", {})
    return {
        "seed": seed, "exit": proc.returncode, "wall_s": round(time.time() - t0, 1),
        "reached_goal": summary["reached_goal"], "collided": summary["collided"],
        "final_distance_m": summary["final_distance_m"],
        "cycles": summary["cycles"], "overruns": summary["overruns"],
        "deadlines_skipped": rt.get("deadlines_skipped"), "stopped_by": summary.get("stopped_by"),
        "crashed": summary.get("crashed"),
        "safe_action_cycles": summary["safe_action_cycles"],
        "samples_used_p50": summary.get("samples_used", {}).get("p50"),
        "ess_p50": summary.get("ess", {}).get("p50"),
        "roughness": summary.get("roughness"), "energy_vs_hover": summary.get("energy_vs_hover"),
        "loop_jitter_ms": summary.get("loop_jitter_ms"),
        "plan_ms_p50": summary["plan_ms"]["p50"],
        "timing_ms": timing, "calibration": rt.get("calibration"), "priority": rt.get("priority"),
        "sitl_cpu_per_sim_s": summary.get("sitl_cpu_per_sim_s"),
        "log_catch_ups": summary.get("log", {}).get("catch_ups"),
        "contact_cooled_cycles": summary.get("contact_cooled_cycles"),
        "log": str(run_dir / "log.mcap"), "stderr_tail": proc.stderr[-400:],
        "wake_late_ms_cycles": _wake_late(run_dir / "log.mcap"),
    }


def _wake_late(log: Path) -> list:
    """Every timed cycle's wake-up lateness (ms), from the log: the p99 over all runs' cycles."""
    from twdrone_mav.evidence.reader import read_cycles
    try:
        return [round(c["timing"]["wake_late"], 3) for c in read_cycles(log) if c.get("timing")]
    except (OSError, ValueError, KeyError):
        return []


def replan(log: Path, sleep_s: float = 0.014) -> dict:
    """The run's own planning steps again in one process, as replay rebuilds the run (config,
    seed), without the disturbance estimate, which changes no work per sample: every other step
    right after the last one (back to back, what `twdrone bench` does) and every other one after
    sleeping sleep_s (the loop's sleep, without the loop), interleaved so that the host's load,
    which moves by tens of percent within a minute here, weighs on both alike. Scoring ms per
    1000 samples, p50 of each, and the run's own in the loop."""
    from twdrone_mav.evidence.record import state_from_dict
    from twdrone_mav.planner.planner import Planner
    from twdrone_mav.tools.replay import load_log, logged_seed, rebuild_config
    run = load_log(log)
    cfg = rebuild_config(run)
    recs = [r.to_dict() for r in run.records if r.timing is not None and r.planner is not None
            and not r.planner.overrun]
    planner = Planner(cfg, seed=logged_seed(run, cfg), threads=1)
    planner.warmup()
    offline = {0.0: [], sleep_s: []}
    loop = [1e3 * r["timing"]["score"] / r["planner"]["samples_used"] for r in recs]
    for i, r in enumerate(recs):
        pause = sleep_s if i % 2 else 0.0
        if pause:
            time.sleep(pause)
        stats = planner.plan(state_from_dict(r["state"]), r["t_plan"], r["replay"]["step"],
                             blocks=r["planner"]["blocks_used"]).stats
        offline[pause].append(1e3 * stats["score_ms"] / stats["samples_used"])
    on = float(np.median(loop))

    def figure(pause):
        off = float(np.median(offline[pause]))
        return {"offline_ms_per_1000": round(off, 3), "loop_ms_per_1000": round(on, 3),
                "ratio": round(on / off, 3), "steps": len(offline[pause]), "sleep_s": pause}
    return {"back_to_back": figure(0.0), "sleeping_between": figure(sleep_s), "interleaved": True}


def replan_figure(machine, log: Path) -> dict:
    out = subprocess.run([*machine.prefix(), sys.executable, __file__, "--replan", str(log)],
                         capture_output=True, text=True, check=True, cwd=REPO)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _replanned_or_error(machine, log: Path) -> dict:
    try:
        return replan_figure(machine, log)
    except (subprocess.CalledProcessError, ValueError, KeyError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}


def merge_replanned(figures: list) -> dict:
    """The runs' re-plans in one: per condition the medians of the runs' figures and of their
    ratios (each run against its own re-plan)."""
    ok = [f for f in figures if "error" not in f]
    if not ok:
        return figures[0] if figures else {"error": "no run"}
    merged = {"runs": len(ok), "interleaved": True}
    for cond in ("back_to_back", "sleeping_between"):
        merged[cond] = {k: round(float(np.median([f[cond][k] for f in ok])), 3)
                        for k in ("offline_ms_per_1000", "loop_ms_per_1000", "ratio")}
        merged[cond]["ratio_range"] = [min(f[cond]["ratio"] for f in ok), max(f[cond]["ratio"] for f in ok)]
        merged[cond]["sleep_s"] = ok[0][cond]["sleep_s"]
    return merged


def parse_costs(log: Path, repeats: int = 20) -> dict:
    """µs per message of pymavlink parsing the bytes the run received, per message type."""
    from pymavlink.dialects.v20 import common as mavlink
    from twdrone_mav.evidence.reader import read_log
    _, messages = read_log(log)
    raws = [m["raw"] for topic, _, m in messages if topic == "/mavlink/rx"]
    per_type: dict[str, list[float]] = {}
    for _ in range(repeats):
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        for raw in raws:
            t0 = time.perf_counter()
            msgs = mav.parse_buffer(raw) or ()
            dt = time.perf_counter() - t0
            for m in msgs:
                per_type.setdefault(m.get_type(), []).append(dt / len(msgs))
    n_s = max(1e-9, _log_seconds(log))
    return {t: {"us_p50": round(1e6 * float(np.median(v)), 2),
                "per_s": round(len(v) / repeats / n_s, 1)} for t, v in sorted(per_type.items())}


def encode_costs(log: Path) -> dict:
    """µs per cycle record of what the log's writer does with it (the cycle JSON and its
    Foxglove messages), and of the control thread's to_dict (rebuilt from the record)."""
    from twdrone_mav.evidence import foxglove as fg
    from twdrone_mav.evidence.encoding import encode_json
    from twdrone_mav.evidence.reader import read_cycles
    from twdrone_mav.evidence.record import CycleRecord
    recs = read_cycles(log)
    cycle, foxglove, to_dict = [], [], []
    for rec in recs:
        t0 = time.perf_counter()
        encode_json(rec)
        t1 = time.perf_counter()
        for _, msg in fg.from_cycle(rec, 0):
            encode_json(msg)
        t2 = time.perf_counter()
        record = CycleRecord.from_dict(rec)
        t3 = time.perf_counter()
        record.to_dict()
        to_dict.append(time.perf_counter() - t3)
        cycle.append(t1 - t0)
        foxglove.append(t2 - t1)
    med = lambda v: round(1e6 * float(np.median(v)), 1)   # noqa: E731
    return {"cycle_json_us": med(cycle), "foxglove_us": med(foxglove), "to_dict_us": med(to_dict),
            "records": len(recs)}


def _log_seconds(log: Path) -> float:
    from twdrone_mav.evidence.reader import read_cycles
    recs = read_cycles(log)
    return recs[-1]["t_wall"] - recs[0]["t_wall"] if len(recs) > 1 else 0.0


# ---------------------------------------------------------------------------- the table
def aggregate(rows, bench) -> dict:
    cycles = sum(r["cycles"] for r in rows)
    over = sum(r["overruns"] for r in rows)
    timed = [r for r in rows if r["timing_ms"]]   # a run of code before issue 22 logs none

    def med(key):
        return float(np.median([r["timing_ms"][key]["p50"] for r in timed])) if timed else np.nan
    wait = float(np.median([r["timing_ms"]["busy"]["p50"] - r["timing_ms"]["cpu"]["p50"]
                            for r in timed])) if timed else np.nan
    return {
        "bench_ms_p50": bench["p50_ms"], "runs": len(rows),
        "bench_ms_per_seed": [r["bench_ms_p50"] for r in rows if "bench_ms_p50" in r] or None,
        "quota_per_seed": [r["quota"] for r in rows if "quota" in r] or None,
        "reached": sum(bool(r["reached_goal"]) and not r["collided"] for r in rows),
        "cycles": cycles, "overruns": over, "overrun_pct": round(100 * over / max(cycles, 1), 2),
        "worst_run_overruns": max(r["overruns"] for r in rows),
        # deadlines gone by while a late cycle ran (planner.resume_on_grid); None: not counted then
        "deadlines_skipped": sum(r.get("deadlines_skipped") or 0 for r in rows)
        if any(r.get("deadlines_skipped") is not None for r in rows) else None,
        "wake_late_ms_p50": round(float(np.median([r["loop_jitter_ms"]["p50"] for r in rows])), 3),
        "wake_late_ms_p99": round(float(np.median([r["loop_jitter_ms"]["p99"] for r in rows])), 3),
        "wake_late_ms_p99_worst": round(max(r["loop_jitter_ms"]["p99"] for r in rows), 3),
        "wake_late_ms_p99_all_cycles": _pooled_p99(rows),
        "calibration_step_ms": _calibration_steps(rows),
        **{f"{k}_ms_p50": round(med(k), 3) for k in TIMING_KEYS if k != "wake_late"},  # that one: above
        "wait_ms_p50": round(wait, 3),
        "samples_used_p50": float(np.median([r["samples_used_p50"] for r in rows])),
        "ess_p50": float(np.median([r["ess_p50"] for r in rows])),
        "rms_dtheta": float(np.median([r["roughness"]["rms_dtheta_rad"] for r in rows])),
        "rms_df": float(np.median([r["roughness"]["rms_df_N"] for r in rows])),
        "sitl_cpu_per_sim_s": float(np.median([r["sitl_cpu_per_sim_s"] for r in rows
                                               if r["sitl_cpu_per_sim_s"] is not None] or [np.nan])),
        "samples_fit": rows[0]["calibration"]["samples_fit"] if rows[0]["calibration"] else None,
        "nice": rows[0]["priority"]["nice"] if rows[0]["priority"] else None,
        "plan_ms_p50": float(np.median([r["plan_ms_p50"] for r in rows])),
        "log_catch_ups": sum(r.get("log_catch_ups") or 0 for r in rows),
    }


def _calibration_steps(rows) -> list | None:
    """[least, median, most] of the runs' own calibrations (a full K = 1500 step, timed by the
    companion at its start): the machine each run met, where the bench came a minute before."""
    steps = [r["calibration"]["step_ms_p50"] for r in rows if r.get("calibration")]
    return [min(steps), round(float(np.median(steps)), 3), max(steps)] if steps else None


def _pooled_p99(rows) -> float | None:
    cycles = [w for r in rows for w in r.get("wake_late_ms_cycles") or ()]
    return round(float(np.percentile(cycles, 99)), 3) if cycles else None


def table(agg: dict, label: str) -> str:
    a = agg
    return "\n".join([
        f"| {label} | value |", "|---|---|",
        f"| `twdrone bench --threads 1` K 1500 T 100, p50 (same setting), before / after the runs | "
        f"{a['bench_ms_p50']:.2f} / {a.get('bench_after_ms_p50', float('nan')):.2f} ms |",
        f"| the same before each seed (retuned: quota per seed) | {_per_seed(a)} |",
        f"| runs reaching the goal (no collision) | {a['reached']}/{a['runs']} |",
        f"| overruns | {a['overruns']}/{a['cycles']} ({a['overrun_pct']:.2f} %), worst run {a['worst_run_overruns']} |",
        f"| deadlines skipped after late cycles | {a.get('deadlines_skipped', '-')} |",
        f"| wake-up lateness p50 / p99 (median run), worst run's p99 | {a['wake_late_ms_p50']:.3f} / "
        f"{a['wake_late_ms_p99']:.3f}, {a['wake_late_ms_p99_worst']:.3f} ms |",
        f"| wake-up lateness p99 over every run's cycles | {a['wake_late_ms_p99_all_cycles']} ms |",
        f"| waking to the plan (telemetry, checks, estimate, latency prediction) | {a['pre_ms_p50']:.3f} ms |",
        f"| planner: before scoring / scoring / after (update, smoothing, prediction) | "
        f"{a['prep_ms_p50']:.3f} / {a['score_ms_p50']:.3f} / {a['after_ms_p50']:.3f} ms |",
        f"| plan to command sent | {a['send_ms_p50']:.3f} ms |",
        f"| cycle busy / control thread CPU / waiting (GIL, core) | {a['busy_ms_p50']:.3f} / "
        f"{a['cpu_ms_p50']:.3f} / {a['wait_ms_p50']:.3f} ms |",
        f"| record building and hand-off to the log | {a['prev_log_ms_p50']:.3f} ms |",
        f"| reserve after scoring (measured) | {a['reserve_ms_p50']:.3f} ms |",
        f"| planning step p50 | {a['plan_ms_p50']:.3f} ms |",
        _replan_row(a.get("replanned") or {}),
        f"| samples scored p50 (calibration: fit {a['samples_fit']}) | {a['samples_used_p50']:.0f} |",
        f"| ESS p50 / RMS d theta / RMS d f | {a['ess_p50']:.0f} / {a['rms_dtheta']:.4f} rad / {a['rms_df']:.3f} N |",
        f"| SITL CPU per simulated second | {a['sitl_cpu_per_sim_s']:.3f} s |",
        f"| log writer catch-ups (all runs: it wrote while the control thread ran) | {a['log_catch_ups']} |",
        f"| control thread nice | {a['nice']} |",
    ])


def _replan_row(r: dict) -> str:
    b, z = r.get("back_to_back"), r.get("sleeping_between")
    if not b or not z:
        return f"| scoring per 1000 samples, loop vs the same steps re-planned | {r.get('error', '-')} |"
    return (f"| scoring ms per 1000 samples: in the loop / the run's steps re-planned back to back "
            f"(ratio) / sleeping 14 ms between (ratio){_runs(r)} | {b['loop_ms_per_1000']:.3f} / "
            f"{b['offline_ms_per_1000']:.3f} ({b['ratio']:.2f}x) / {z['offline_ms_per_1000']:.3f} "
            f"({z['ratio']:.2f}x) |")


def bench_span(b, digits: int = 2) -> str:
    """The per-seed bench figures (ms) as min-max and median (also docs/results.md's tables)."""
    return f"{min(b):.{digits}f}-{max(b):.{digits}f} ms (median {float(np.median(b)):.{digits}f})"


def _per_seed(a: dict) -> str:
    b, q = a.get("bench_ms_per_seed"), a.get("quota_per_seed")
    if not b:
        return "-"
    return f"{bench_span(b)}, quota {min(q):.2f}-{max(q):.2f}"


def _runs(r: dict) -> str:
    return f", medians of {r['runs']} runs, each re-planned right after it" if "runs" in r else ""


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--machine", choices=("this", "onecore", "slow", "stolen"), default="this")
    p.add_argument("--load", action="store_true", help="one competing CPU-bound process")
    p.add_argument("--load-outside", action="store_true",
                   help="slow: the competing process outside the quota, the cgroup weighted as "
                        "the companion's nice (what priority does on a real machine)")
    p.add_argument("--seeds", default="0-9")
    p.add_argument("--quota", type=float, default=0.5, help="slow: the share of one core")
    p.add_argument("--target-bench", type=float, default=None, metavar="MS",
                   help="slow: choose the quota for this `twdrone bench --threads 1` figure")
    p.add_argument("--retune", action=argparse.BooleanOptionalAction, default=True,
                   help="with --target-bench: choose the quota again before every seed")
    p.add_argument("--slice", type=int, default=SLICE_US,
                   help="slow: the CFS bandwidth slice in us while it runs (0: the kernel's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--ab", default=None, metavar="KEY=VALUE",
                   help="every seed run twice, back to back, without and with this override "
                        "(the second's rows in OUT/LABEL_ab): a change against the host's drift")
    p.add_argument("--replan-runs", action=argparse.BooleanOptionalAction, default=True,
                   help="re-plan every run's steps right after it (the in-loop ratio)")
    p.add_argument("--label", default=None, help="the folder's name (default: machine[_load])")
    p.add_argument("--out", default=str(REPO / "benchmarks/results/loop_profile"))
    p.add_argument("--replan", default=None, help=argparse.SUPPRESS)   # replan_figure's child
    args = p.parse_args()
    if args.replan:
        print(json.dumps(replan(Path(args.replan))))
        return
    label = args.label or (args.machine + ("_load" if args.load else ""))
    out = Path(args.out) / label
    out.mkdir(parents=True, exist_ok=True)
    ab_out = Path(args.out) / f"{label}_ab" if args.ab else None
    if ab_out is not None:
        ab_out.mkdir(parents=True, exist_ok=True)
    provenance(None, args.set)   # the machine and its bench figure, before any emulation or load
    # killed (SIGTERM), still give the slice back and remove the cgroup (the finally below)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    machine = {"slow": lambda: SlowMachine(args.quota, args.slice), "onecore": OneCore,
               "stolen": lambda: StolenCores(args.quota),
               "this": ThisMachine}[args.machine]()
    hog = None
    quota_search = None
    try:
        if args.target_bench and args.machine in ("slow", "stolen"):
            quota_search = find_quota(machine, args.target_bench)
            print(f"{label}: quota {machine.quota:.2f} for bench {args.target_bench} ms "
                  f"(steps {quota_search})", flush=True)
        weight = None
        if args.load and args.load_outside and args.machine == "slow":
            weight = machine.weigh_as_nice(-10)
            hog = subprocess.Popen(HOG)
        elif args.load:
            hog = subprocess.Popen([*machine.prefix(), *HOG])
        bench = bench_figure(machine)
        print(f"{label}: bench --threads 1 K 1500 T 100 p50 {bench['p50_ms']:.2f} ms", flush=True)
        retune = bool(args.target_bench and args.machine in ("slow", "stolen") and args.retune)
        variants = [(out, args.set)] + ([(ab_out, [*args.set, args.ab])] if args.ab else [])
        rows = {v: [] for v, _ in variants}
        files = {v: (v / "runs.jsonl").open("w") for v, _ in variants}
        for seed in parse_seeds(args.seeds):
            tuned = None
            if retune:   # the host's speed moves (2x within ten minutes): hold the bench
                tuned = find_quota(machine, args.target_bench)
                print(f"  seed {seed}: quota {machine.quota:.2f} (steps {tuned})", flush=True)
            for v, sets in variants:   # with --ab: each seed with and without, back to back
                row = run_seed(machine, seed, v, sets)
                if tuned is not None:
                    row["quota"] = machine.quota
                    row["bench_ms_p50"] = next(ms for q, ms in reversed(tuned)
                                               if abs(q - machine.quota) < 1e-9)
                # its planning steps again at once, beside the same neighbours: the host's
                # load moves within minutes, so the loop is compared with what came right after
                if args.replan_runs:
                    row["replanned"] = _replanned_or_error(machine, Path(row["log"]))
                row["provenance"] = provenance(None, sets)
                rows[v].append(row)
                files[v].write(json.dumps(row) + "\n")
                files[v].flush()
                print(f"  seed {seed}{' ' + ' '.join(sets) if sets else ''}: overruns "
                      f"{row['overruns']}/{row['cycles']} (skipped {row['deadlines_skipped']}), "
                      f"reached {row['reached_goal']}, samples "
                      f"p50 {row['samples_used_p50']}, wake p99 {row['loop_jitter_ms']['p99']:.2f} ms",
                      flush=True)
        for fh in files.values():
            fh.close()
        bench_after = bench_figure(machine)   # the host's load moves: the figure after, too
        print(f"{label}: bench after the runs {bench_after['p50_ms']:.2f} ms", flush=True)
        log = Path(rows[out][0]["log"])
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
        machine.close()
    costs = {"parse_us_per_message": parse_costs(log), "encode_per_record": encode_costs(log),
             "measured_on": "this machine, quiet (the costs are per message: scale by the bench ratio)",
             "provenance": provenance(None, args.set)}
    (out / "costs.json").write_text(json.dumps(costs, indent=1) + "\n")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=REPO).stdout.strip()
    for v, sets in variants:
        agg = aggregate(rows[v], bench)
        agg["replanned"] = (merge_replanned([r["replanned"] for r in rows[v]])
                            if args.replan_runs else {"error": "not re-planned (--no-replan-runs)"})
        agg["bench_after_ms_p50"] = bench_after["p50_ms"]
        agg.update({"commit": commit, "machine": args.machine, "load": args.load,
                    "quota": machine.quota if args.machine in ("slow", "stolen") else None,
                    "quota_search": quota_search, "target_bench_ms": args.target_bench,
                    "load_outside": bool(args.load_outside), "cgroup_weight": weight,
                    "cfs_slice_us": getattr(machine, "slice_us", None), "seeds": args.seeds,
                    "overrides": sets, "ab_of": str(out.name) if v != out else None,
                    "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                    "provenance": provenance(None, sets)})
        (v / "aggregate.json").write_text(json.dumps(agg, indent=1) + "\n")
        text = table(agg, v.name) + "\n"
        (v / "table.md").write_text(text)
        print(text)
    print(json.dumps(costs, indent=1))


if __name__ == "__main__":
    main()
