"""The real-time companion loop over MAVLink (docs/design.md 4): `twdrone sim` / `twdrone run` end to
end, and CompanionLoop's safety paths (stale telemetry, NaN state, refusing to arm, Ctrl-C,
setpoint loss).

Every subprocess and every wait has a bound, and every SITL / controller started here is killed
in a finally (also one paused with SIGSTOP), so a hang fails fast and leaves nothing behind.
`twdrone sim` runs as `python -m twdrone_mav.cli` so the test uses this checkout's code.
"""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import twdrone_mav.sitl.server  # noqa: F401  (MAVLink 2 before pymavlink is imported)
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from helpers.childenv import LOCKSTEP_ARGS, untraced_env
from helpers.clocks import FakeClock, run_loop_on
from helpers.inprocess import (SCRIPTED_END, TELEMETRY_AGE, DrivingVehicle, Recorder, ScriptedLink,
                               realtime_loop, small_config, state, tally)
from helpers.polling import wait_until
from twdrone_mav.control import loop as loop_module
from twdrone_mav.errors import LinkError, LinkTimeout, LogError
from twdrone_mav.link.connection import Link, StateSample
from twdrone_mav.evidence.reader import read_cycles
from twdrone_mav.evidence.stats import percentiles
from twdrone_mav.control.decisions import SAFE_THRUST_FRACTION, TELEMETRY_LOST_S
from twdrone_mav.control.loop import CompanionLoop
from twdrone_mav.settings import load_config
from twdrone_mav.tools.sim import stop_process

REPO = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "twdrone_mav.cli"]
SUMMARY_KEYS = ("reached_goal", "final_distance_m", "collided", "collisions", "min_clearance_m",
                "max_altitude_m", "flight_time_s", "ground_time_s", "duration_s", "cycles",
                "plan_ms", "overruns", "seed", "config", "ess", "roughness", "saturated_fraction",
                "energy_vs_hover", "ground_fraction")
# outcome numbers that must not depend on the wall clock in lockstep
DETERMINISTIC_KEYS = ("reached_goal", "final_distance_m", "final_speed_m_s", "collided",
                      "collisions", "min_clearance_m", "max_altitude_m", "flight_time_s",
                      "ground_time_s", "duration_s", "cycles", "planned_cycles",
                      "safe_action_cycles", "overruns", "seed", "ess", "roughness",
                      "saturated_fraction", "energy_vs_hover", "ground_fraction")
CYLINDER_TOP_M = 0.41   # flying over the lying cylinder (z 0.14 + r 0.05 + the inflation) clears this
STATE_STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY")


# -- helpers ---------------------------------------------------------------------------------
def sim(out: Path, *extra, timeout=150, traced=False):
    """`twdrone sim --out OUT --quiet --no-plots EXTRA...`; returns (completed process, summary).
    Measured by coverage only when traced (and never in real time: tests/helpers/childenv.py)."""
    t0 = time.monotonic()
    realtime = "--realtime" in extra
    env = {**os.environ} if traced and not realtime else untraced_env()
    if not realtime:
        extra = (*extra, *LOCKSTEP_ARGS)
    proc = subprocess.run([*CLI, "sim", "--out", str(out), "--quiet", "--no-plots", *extra],
                          cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env)
    print(f"twdrone sim {' '.join(extra)}: {time.monotonic() - t0:.1f} s wall, rc {proc.returncode}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc, json.loads((out / "summary.json").read_text())


def check_flight(summary, out: Path, duration: float, dt: float = 0.02):
    """The paper scenario was flown: every summary key, goal reached, no collision, flew over
    the lying cylinder, one cycle per dt, one log record per cycle. Returns the records."""
    missing = [k for k in SUMMARY_KEYS if k not in summary]
    assert not missing, f"summary.json lacks {missing}"
    assert summary["source"] == "sitl ground truth"
    assert summary["stopped_by"] == "duration"
    assert summary["cycles"] == round(duration / dt)
    assert summary["reached_goal"] is True, summary["final_distance_m"]
    assert summary["final_distance_m"] <= 0.1
    assert summary["collided"] is False and summary["collisions"] == 0
    assert all(c > 0 for c in summary["min_clearance_m"]), summary["min_clearance_m"]
    assert summary["max_altitude_m"] > CYLINDER_TOP_M, summary["max_altitude_m"]
    assert summary["flight_time_s"] > 0 and summary["ground_time_s"] > 0
    assert set(summary["plan_ms"]) == {"p50", "p99", "max"}
    assert summary["log"]["cycles_dropped"] == 0
    records = read_cycles(out / "log.mcap")
    assert len(records) == summary["cycles"]
    assert [r["cycle"] for r in records] == list(range(summary["cycles"]))
    assert all(r["safety"] is None and r["planner"] is not None for r in records)
    t_sim = np.array([r["t_sim"] for r in records])
    assert np.allclose(np.diff(t_sim), dt, atol=1e-6)  # lockstep: one dt per cycle
    check_control_quality(summary, records)
    return records


def check_control_quality(summary, records):
    """The summary's control-quality figures are those of the logged commands, and they meet the
    bounds of a flyable command stream (issue 'a real MPPI': ESS >= 1 % of K, RMS change of
    theta_d <= 0.1 rad and of thrust <= 1.5 N per cycle, <= 5 % at an angle limit, rotor energy
    <= 0.4 of hovering)."""
    cfg = summary["config"]
    f = np.array([r["command"]["f"] for r in records])
    eta = np.array([r["command"]["eta_d"] for r in records])
    hover = cfg["vehicle"]["m"] * cfg["vehicle"]["g"]
    assert summary["energy_vs_hover"] == pytest.approx(np.mean((f / hover) ** 1.5), rel=1e-9)
    rough = summary["roughness"]
    assert rough["rms_df_N"] == pytest.approx(np.sqrt(np.mean(np.diff(f) ** 2)), rel=1e-9)
    assert rough["rms_dtheta_rad"] == pytest.approx(np.sqrt(np.mean(np.diff(eta[:, 1]) ** 2)),
                                                    rel=1e-9)
    ess = [r["planner"]["ess"] for r in records]
    assert summary["ess"] == {"p50": pytest.approx(np.median(ess)), "min": pytest.approx(min(ess))}
    z = np.array([r["state"]["xi"][2] for r in records])
    assert summary["ground_fraction"] == pytest.approx(np.mean(z <= 1e-3))
    assert summary["ess"]["p50"] >= 0.01 * cfg["planner"]["K"]
    assert rough["rms_dtheta_rad"] <= 0.1 and rough["rms_df_N"] <= 1.5
    assert summary["saturated_fraction"] <= 0.05 and summary["energy_vs_hover"] <= 0.4


def commands(records):
    return [(r["command"]["f"], r["command"]["eta_d"], r["command"]["tau"]) for r in records]


def logged_cycles(path) -> int:
    """Cycle records already flushed to a log that is still being written (0 before any). It
    parses the whole log: poll it slowly (wait_until(..., period=0.25)), or the test itself takes
    a core from the real-time run it watches."""
    try:
        return len(read_cycles(path))
    except LogError:
        return 0


class SitlProcess:
    """`twdrone sitl --listen udpin:127.0.0.1:0 --truth F` as a child; stop() always ends it
    (resuming it first if a test paused it with SIGSTOP)."""

    def __init__(self, tmp: Path, *args):
        self.truth_path = tmp / "truth.json"
        self.err = open(tmp / "sitl.stderr", "w")
        # at the companion's nice (as `twdrone sim --realtime` with sitl.sim_nice): the in-process
        # companion at -10 must not starve the vehicle it flies (docs/sitl.md, Priority)
        nice = str(load_config().planner.realtime_nice)
        self.proc = subprocess.Popen([*CLI, "sitl", "--listen", "udpin:127.0.0.1:0", "--truth",
                                      str(self.truth_path), "--nice", nice, *args],
                                     cwd=REPO, stdout=subprocess.PIPE, stderr=self.err, text=True,
                                     env=untraced_env())
        line = []
        reader = threading.Thread(target=lambda: line.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(30.0)
        m = re.search(r"listening on udpin:127\.0\.0\.1:(\d+)", line[0] if line else "")
        if not m:
            self.stop()
            raise AssertionError(f"the SITL did not start: {line} {(tmp / 'sitl.stderr').read_text()[-800:]}")
        self.port = int(m.group(1))
        self.first_line = line[0]   # every link it listens on (--listen twice: two ports)
        self.url = f"udpout:127.0.0.1:{self.port}"

    def truth(self):
        try:
            return json.loads(self.truth_path.read_text())
        except (OSError, ValueError):
            return None

    def fresh_truth(self, timeout=3.0):
        """The next truth write (the file is rewritten once a second)."""
        before = self.truth_path.stat().st_mtime_ns if self.truth_path.exists() else 0
        assert wait_until(lambda: self.truth_path.exists() and self.truth_path.stat().st_mtime_ns != before,
                          timeout), "the SITL stopped writing its truth file"
        return wait_until(self.truth, 1.0, period=0.05)

    def stop(self):
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGCONT)  # a test may have paused it with SIGSTOP
        stop_process(self.proc)
        self.proc.stdout.close()
        self.err.close()


@pytest.fixture
def start_sitl(tmp_path):
    made = []

    def _start(*args):
        s = SitlProcess(tmp_path, *args)
        made.append(s)
        return s

    yield _start
    for s in made:
        s.stop()


@pytest.fixture
def procs():
    """Controller subprocesses, killed at the end whatever happened."""
    started = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)


def twdrone_run(url, out: Path, *extra):
    return subprocess.Popen([*CLI, "run", "--connect", url, "--out", str(out), "--quiet", *extra],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=untraced_env())


def run_in_thread(loop):
    box = {}

    def target():
        try:
            box["result"] = loop.run()
        except BaseException as exc:  # noqa: BLE001 - re-raised by the test
            box["error"] = exc

    thread = threading.Thread(target=target, name="companion-loop", daemon=True)
    thread.start()
    return thread, box


# -- 1, 2: lockstep sims, the full paper scenario --------------------------------------------
def test_sim_lockstep_flies_the_paper_scenario_deterministically(tmp_path):
    _, a = sim(tmp_path / "a")
    rec_a = check_flight(a, tmp_path / "a", duration=10.0)
    assert a["planned_cycles"] == a["cycles"] and a["safe_action_cycles"] == 0 and a["overruns"] == 0
    assert a["stop"] is None  # lockstep sims stop with the SITL, no landing
    print(f"reached in {a['cycles']} cycles, final distance {a['final_distance_m']:.4f} m, "
          f"max altitude {a['max_altitude_m']:.3f} m, plan ms p50 {a['plan_ms']['p50']:.1f}")
    _, b = sim(tmp_path / "b")
    rec_b = check_flight(b, tmp_path / "b", duration=10.0)
    assert {k: a[k] for k in DETERMINISTIC_KEYS} == {k: b[k] for k in DETERMINISTIC_KEYS}
    assert commands(rec_a) == commands(rec_b)  # every command, bit for bit
    assert [r["state"] for r in rec_a] == [r["state"] for r in rec_b]


def test_sim_lockstep_torque_output(tmp_path):
    _, s = sim(tmp_path, "--set", 'link.output="torque"')
    records = check_flight(s, tmp_path, duration=10.0)
    assert all(r["command"]["tau"] is not None and len(r["command"]["tau"]) == 3 for r in records)
    truth = json.loads((tmp_path / "sitl_truth.json").read_text())
    # one SET_ACTUATOR_CONTROL_TARGET per torque period (4 ms): 5 per 20 ms cycle, and no
    # attitude setpoint at all
    assert truth["counters"]["setpoints"] >= 5 * s["cycles"]
    assert truth["counters"]["nan"] == 0 and truth["counters"]["handler_errors"] == 0


# -- 3: real time ----------------------------------------------------------------------------
# The loop's timing, not the planner's speed, is under test: a third of the samples, on one
# numba thread, keeps planning well inside the 20 ms period even with this 2-core machine shared.
# (Measured here with another job using 1.2 cores: the default K = 1500 on 2 threads planned in
# ~20 ms p50 and overran 50-75 % of the cycles; K = 500 on 2 threads 3-50 %, with p99 ~25-45 ms
# as a parallel kernel waits for its descheduled thread; K = 500 on 1 thread 0 %, p99 ~10 ms.
# benchmarks/sim_sweep.py --realtime measures the default config.)
REALTIME_PLANNER = ("--set", "planner.K=500", "--set", "planner.k_aux=100", "--set", "planner.threads=1")


@pytest.mark.parametrize("output", ["attitude", "torque"])
def test_sim_realtime_keeps_the_cycle_rate(tmp_path, output):
    """Real time, both outputs (with "torque" the companion's attitude thread must already stream
    when offboard is asked for, or the vehicle refuses it)."""
    duration, dt = 4.0, 0.02
    # the SITL at the companion's nice (sitl.sim_nice): it must keep up, the loop is under test
    _, s = sim(tmp_path, "--realtime", "--set", f"scenario.duration={duration}", *REALTIME_PLANNER,
               "--set", f'link.output="{output}"', "--set", "sitl.sim_nice=true")
    n = round(duration / dt)
    overrun_pct = 100.0 * s["overruns"] / max(s["cycles"], 1)
    print(f"real time: {s['cycles']} cycles, {s['overruns']} overruns ({overrun_pct:.1f} %), "
          f"duration {s['duration_s']:.3f} s, jitter ms {s['loop_jitter_ms']}, "
          f"plan ms {s['plan_ms']}")
    truth = json.loads((tmp_path / "sitl_truth.json").read_text())
    records = read_cycles(tmp_path / "log.mcap")
    wall = records[-1]["t_wall"] - records[0]["t_wall"]
    print(f"  loop wall span {wall:.3f} s; SITL lag resyncs {truth['counters']['lag_resyncs']} "
          f"(the SITL's own sim time falls behind under load: duration_s is vehicle time)")
    # How fast this machine plans (overruns, jitter, safe-action cycles from a stalled SITL) is
    # measured in benchmarks/, never asserted here; what the loop must do whatever the speed:
    assert s["stopped_by"] == "duration", s["stopped_by"]
    # then the companion sets it down itself (control/set_down.py): those cycles follow, same rate
    assert s["set_down"]["settled"], s["set_down"]
    n += s["set_down"]["cycles"]
    assert s["cycles"] == n and len(records) == n
    assert [r["cycle"] for r in records] == list(range(n))
    # drift-free deadlines k dt after the first: a cycle never starts before its deadline, and
    # skipped deadlines (a planning step longer than 2 dt) make the run longer, never shorter
    t_wall = np.array([r["t_wall"] for r in records])
    assert np.all(np.diff(t_wall) > 0)
    assert np.all(t_wall - t_wall[0] >= dt * np.arange(n) - 0.05), "a cycle ran ahead of its deadline"
    assert wall >= duration - dt - 0.05, wall
    assert set(s["loop_jitter_ms"]) == {"p50", "p99", "max"} and s["loop_jitter_ms"]["p50"] >= 0
    planned = [r for r in records if r["planner"] is not None]
    # summary "overruns" counts every overrun; each sent the previous plan shifted ("late"),
    # except one on the first planned cycle, which has no previous plan (it sends its own, late)
    first_late = int(planned[0]["planner"]["overrun"])
    assert sum(r["planner"]["late"] is not None for r in planned) + first_late == s["overruns"]
    assert all((r["planner"]["late"] is not None) == r["planner"]["overrun"] for r in planned[1:])
    assert planned[0]["planner"]["late"] is None
    # each planned cycle's timing (where its time went) adds up inside the cycle: from waking
    # to the command sent, the thread's CPU no more than that wall time
    for r in planned:
        t = r["timing"]
        parts = t["pre"] + t["prep"] + t["score"] + t["after"] + t["send"]
        # (rounded to the microsecond each; the CPU clock is read a moment after the wall clock)
        assert parts <= t["busy"] + 0.01 and t["cpu"] <= 1.02 * t["busy"] + 0.1, t
        assert t["reserve"] >= 1e3 * load_config().planner.anytime_reserve - 1e-9
    rt = s["realtime"]
    assert rt["calibration"]["K"] == 500 and 0 < rt["calibration"]["samples_fit"] <= 500
    assert rt["priority"]["switch_interval_ms"] <= 0.5
    fifo = load_config().planner.realtime_fifo   # granted, or its refusal said (CAP_SYS_NICE)
    assert rt["priority"]["fifo"] == (fifo or None) or "refused" in rt["priority"]["fifo_refused"]
    # the SITL (the autopilot's stand-in) at the companion's nice, or both refused it
    assert truth["nice"] == rt["priority"]["nice"], (truth["nice"], rt["priority"])
    assert rt["overrun_fraction"] == pytest.approx(s["overruns"] / s["planned_cycles"], abs=1e-5)
    print(f"  safe-action cycles {s['safe_action_cycles']}")
    safe = [r for r in records if r["planner"] is None and r["safety"] != "set down: at rest"]
    assert len(planned) == s["planned_cycles"] and len(safe) == s["safe_action_cycles"]
    assert all(r["safety"] == "stale telemetry" for r in safe)   # a stall, never a NaN state
    if output == "torque":
        assert all(r["command"]["tau"] is None for r in records)  # the attitude thread sends it
        assert truth["counters"]["setpoints"] > 0
        age = rt["torque_state_age_ms"]   # how old the states the torque acted on were
        print(f"  torque thread's state age ms {age}")
        assert age["predicted"] is True and 0 <= age["p50"] <= age["p99"] <= age["max"]
    else:
        assert "torque_state_age_ms" not in rt
    assert s["stop"] == {"landed": True, "disarmed": True, "problems": []}, s["stop"]
    assert truth["on_ground"] and not truth["armed"], truth
    assert truth["counters"]["failsafes"] == 0, truth["counters"]


# -- 4: stale telemetry ----------------------------------------------------------------------
def test_stale_telemetry_holds_level_then_ends_the_run(start_sitl):
    sitl = start_sitl()
    cfg = load_config(None, [f'link.connection="{sitl.url}"', "scenario.duration=30"])
    dt, timeout = cfg.planner.dt, cfg.link.telemetry_timeout
    rec = Recorder()
    link = Link(cfg.link, cfg.vehicle).open()
    loop = CompanionLoop(cfg, link, lockstep=False, logger=rec)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.port}", source_system=255,
                                     source_component=190)
    thread, box = run_in_thread(loop)
    try:
        assert wait_until(lambda: len(rec.records) >= 50 or not thread.is_alive(), 60.0), "no cycles"
        assert "error" not in box, box.get("error")
        # a second client turns the state telemetry off; ODOMETRY (what the link uses) last
        for name in STATE_STREAMS:
            t_send = time.time()
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                      getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), -1, 0, 0, 0, 0, 0)
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
            t_ack = time.time()
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        thread.join(30.0)
        assert not thread.is_alive(), "the loop did not end after the telemetry stopped"
    finally:
        loop.stop()
        thread.join(15.0)
        link.close()
        gcs.close()
    assert "error" not in box, box.get("error")
    res = box["result"]
    assert res.stopped_by.startswith("telemetry lost"), res.stopped_by
    assert "stale telemetry" in res.stopped_by
    records = rec.records
    first = next(i for i, r in enumerate(records) if r["safety"] is not None)
    safe = records[first:]
    assert all(r["safety"] == "stale telemetry" for r in safe)
    assert all(r["planner"] is None and r["replay"] is None for r in safe)  # no planning
    counted = tally(cfg, records)
    assert counted.safe_cycles == len(safe) and counted.planned == first and counted.cycles == len(records)
    # the last ODOMETRY arrived between sending its SET_MESSAGE_INTERVAL(-1) and the ACK (+ one
    # 10 ms telemetry period); the safe action must start within the timeout + one cycle
    t_stale = safe[0]["t_wall"]
    reaction = t_stale - t_ack
    print(f"safe action {reaction * 1e3:.0f} ms after the telemetry was cut "
          f"(timeout {timeout * 1e3:.0f} ms, ACK took {1e3 * (t_ack - t_send):.1f} ms), run ended "
          f"{safe[-1]['t_wall'] - t_stale:.2f} s later, {len(safe)} safe cycles")
    # not before its timeouts (how soon after them is timed on a fake clock in the unit tests)
    assert t_stale - t_send > timeout - dt, "the safe action came before the telemetry was stale"
    assert safe[-1]["t_wall"] - t_stale > TELEMETRY_LOST_S - dt, "the run ended before the loss"
    # level, at the last heading seen, 0.85 m g
    last = records[first - 1]  # the heading measured last (state is the latency-compensated input)
    yaw = (last.get("measured") or last["state"])["eta"][0]
    for r in safe:
        assert r["command"]["f"] == pytest.approx(SAFE_THRUST_FRACTION * cfg.vehicle.m * cfg.vehicle.g)
        assert r["command"]["eta_d"] == pytest.approx([yaw, 0.0, 0.0], abs=0.02)
    assert len({tuple(r["command"]["eta_d"]) for r in safe}) == 1  # one heading, held
    # and the end of the run landed and disarmed the vehicle (its heartbeat and landed state
    # still came)
    assert res.stop_report.landed and res.stop_report.disarmed, res.stop_report


# -- 5: the loop's safety paths at unit level: no sockets, a clock the test controls ----------
def _no_plan(*a, **k):
    raise AssertionError("planned on a bad state")


def test_nan_state_is_the_safe_action_without_planning(monkeypatch):
    cfg = load_config(None, list(SCRIPTED_END))   # a scripted vehicle: no set-down at the end
    clock = FakeClock()
    run_loop_on(monkeypatch, clock)
    first = StateSample(1.0, state(yaw=0.7), clock.t, True)

    def nan_state():
        x = state(yaw=0.7)
        x[0:3] = np.nan           # position lost; attitude (and the heading) NaN too
        x[3] = np.nan
        return StateSample(1.5, x, clock.t, False)

    link = ScriptedLink(first, nan_state)
    loop = CompanionLoop(cfg, link, lockstep=False, logger=(rec := Recorder()), duration=3.0)
    loop.planner.warmup = lambda *steps: None
    loop.planner.plan = _no_plan
    t0 = clock.t
    res = loop.run()
    elapsed = clock.t - t0    # the loop's own time: it slept from deadline to deadline
    dt = cfg.planner.dt
    counted = tally(cfg, rec.records)
    assert counted.planned == 0 and counted.safe_cycles == counted.cycles == len(rec.records)
    assert counted.last_state is None  # nothing finite to report
    assert res.stopped_by == "telemetry lost (nan state)"
    # ended at the first deadline more than TELEMETRY_LOST_S after the first bad one, not before
    assert TELEMETRY_LOST_S - 1e-9 < elapsed <= TELEMETRY_LOST_S + dt + 1e-9
    assert counted.cycles == round(elapsed / dt) + 1
    assert all(r["safety"] == "nan state" and r["planner"] is None for r in rec.records)
    assert all(r["state"]["xi"] == [None, None, None] for r in rec.records)
    assert [r["t_wall"] for r in rec.records] == pytest.approx(
        [clock.time() - elapsed + k * dt for k in range(counted.cycles)], rel=0, abs=1e-5)  # one per deadline
    safe = link.attitude[1:]  # [0] is the idle setpoint of entering offboard (zero thrust)
    assert link.attitude[0][0] == 0.0 and len(safe) == counted.cycles
    hover = cfg.vehicle.m * cfg.vehicle.g
    for f, eta_d, _ in safe:
        assert f == pytest.approx(0.85 * hover)
        assert np.array_equal(eta_d, [0.7, 0.0, 0.0])  # level, heading of the last finite state
    assert link.landed == 1


def test_stale_telemetry_starts_the_safe_action_after_the_timeout_and_ends_the_run(monkeypatch):
    cfg = small_config()
    dt, timeout = cfg.planner.dt, cfg.link.telemetry_timeout
    cut = 0.305   # s: the last telemetry sample; nothing after it
    clock = FakeClock()
    vehicle = DrivingVehicle(clock, dropouts=[(cut, 1e9)])
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, vehicle, duration=5.0)
    res = loop.run()
    counted = tally(cfg, rec.records)
    t_cycle = [k * dt for k in range(counted.cycles)]  # deadlines since the start
    # a cycle is safe once the newest sample (received at `cut`) is older than the timeout
    expect_safe = [t - cut > timeout for t in t_cycle]
    assert [r["safety"] == "stale telemetry" for r in rec.records] == expect_safe
    first_safe = expect_safe.index(True)
    assert rec.records[first_safe - 1]["planner"] is not None
    # the run ends at the first deadline TELEMETRY_LOST_S after the first safe cycle
    lost_for = rec.records[-1]["t_wall"] - rec.records[first_safe]["t_wall"]
    assert TELEMETRY_LOST_S - 1e-5 < lost_for <= TELEMETRY_LOST_S + dt + 1e-5
    assert res.stopped_by == "telemetry lost (stale telemetry)"
    assert counted.planned == first_safe and counted.safe_cycles == counted.cycles - first_safe
    yaw = vehicle.yaw
    for r in rec.records[first_safe:]:
        assert r["planner"] is None and r["replay"] is None and r["mode"] is None
        assert r["command"]["eta_d"] == [yaw, 0.0, 0.0]   # level at the last heading
        assert r["command"]["f"] == pytest.approx(SAFE_THRUST_FRACTION * cfg.vehicle.m * cfg.vehicle.g)
    assert link.landed == 1


def test_short_dropouts_are_ridden_out_and_planning_resumes(monkeypatch):
    cfg = small_config()
    dt, timeout = cfg.planner.dt, cfg.link.telemetry_timeout
    # two gaps of 0.6 s without telemetry: each longer than the timeout and shorter than
    # TELEMETRY_LOST_S, together longer (the loss is timed from the start of each bad spell)
    gaps = [(0.31, 0.91), (1.21, 1.81)]
    clock = FakeClock()
    vehicle = DrivingVehicle(clock, dropouts=gaps)
    duration = 2.2
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, vehicle, duration=duration)
    res = loop.run()
    n = round(duration / dt)
    counted = tally(cfg, rec.records)
    assert res.stopped_by == "duration" and counted.cycles == n == len(rec.records)
    # stale from `timeout` after a gap opened until the first cycle that reads a sample again
    expect_safe = [any(k * dt - a > timeout and k * dt - TELEMETRY_AGE < b for a, b in gaps)
                   for k in range(n)]
    assert 30 < sum(expect_safe) < n - 30
    assert [r["safety"] == "stale telemetry" for r in rec.records] == expect_safe
    assert counted.safe_cycles == sum(expect_safe) and counted.planned == n - sum(expect_safe)
    for a, b in gaps:
        resumed = [r for k, r in enumerate(rec.records) if b <= k * dt - TELEMETRY_AGE < b + 0.2]
        assert resumed and all(r["planner"] is not None and r["safety"] is None for r in resumed)
        assert [r["replay"]["step"] for r in resumed] == [r["cycle"] for r in resumed]
        # and it plans on the new telemetry: the state moved on with the vehicle
        assert resumed[0]["measured"]["xi"][0] == pytest.approx(vehicle.speed * b, abs=0.01)
    assert link.landed == 1


def test_real_time_plans_on_planner_realtime_threads_and_lockstep_on_planner_threads():
    import numba
    from twdrone_mav.settings import load_config
    assert load_config().planner.threads == 0 and load_config().planner.realtime_threads == 1
    cfg = small_config("planner.threads=0")   # every core in lockstep, one in real time
    every = numba.config.NUMBA_NUM_THREADS
    assert CompanionLoop(cfg, ScriptedLink(None, None), lockstep=True).planner.threads == every
    assert CompanionLoop(cfg, ScriptedLink(None, None), lockstep=False).planner.threads == 1
    off = small_config("planner.realtime_threads=0", "planner.threads=1")   # 0: planner.threads
    assert CompanionLoop(off, ScriptedLink(None, None), lockstep=False).planner.threads == 1
    two = small_config("planner.realtime_threads=2")
    assert CompanionLoop(two, ScriptedLink(None, None), lockstep=False).planner.threads == min(2, every)


def test_latency_compensation_predicts_the_state_with_F_and_clamps_to_one_period(monkeypatch):
    cfg = small_config()
    v, dt = cfg.vehicle, cfg.planner.dt
    clock = FakeClock()
    run_loop_on(monkeypatch, clock)
    loop = CompanionLoop(cfg, ScriptedLink(None, None), lockstep=False)
    x = np.zeros(12)
    x[0:3] = [1.0, 2.0, 1.0]       # in flight
    x[3] = 0.3                     # heading; level
    x[6:9] = [0.5, -0.2, 0.1]
    psi_d = 0.4
    loop.cycle.history.append(np.array([v.m * v.g, psi_d, 0.0, 0.0]))   # the command last sent:
    #                                                                     hover, turning to psi_d
    loop._plan_s.extend([0.003, 0.002, 0.004])                 # median 3 ms
    age = 0.005
    out, delay = loop._compensate_latency(StateSample(5.0, x, clock.t - age, True))
    assert delay == pytest.approx(age + 0.003)
    # level with f = m g: no net force, so the position moves on at constant velocity
    np.testing.assert_allclose(out[0:3], x[0:3] + x[6:9] * delay, atol=1e-12)
    np.testing.assert_allclose(out[6:9], x[6:9], atol=1e-12)
    # the yaw follows the attitude law's closed loop e'' = -k e - kd e' (critically damped:
    # kd^2 = 4 k): e(t) = e0 (1 + w t) exp(-w t), w = kd / 2
    k, kd = cfg.attitude.k_eta[0], cfg.attitude.k_eta_dot[0]
    assert kd ** 2 == pytest.approx(4 * k)
    w, e0 = kd / 2, x[3] - psi_d
    assert out[3] == pytest.approx(psi_d + e0 * (1 + w * delay) * math.exp(-w * delay), abs=1e-9)
    assert out[9] == pytest.approx(-w * w * e0 * delay * math.exp(-w * delay), abs=1e-7)
    assert out[4] == 0.0 and out[5] == 0.0
    # thrust above hover accelerates upwards by (f - m g) / m over the delay
    # the prediction flies the commands sent (predict_through)
    loop.cycle.history.append(np.array([1.2 * v.m * v.g, x[3], 0.0, 0.0]))
    out, delay = loop._compensate_latency(StateSample(5.0, x, clock.t - age, True))
    assert out[8] == pytest.approx(x[8] + 0.2 * v.g * delay, abs=1e-12)
    # old telemetry: the prediction reaches at most one period ahead
    out, delay = loop._compensate_latency(StateSample(5.0, x, clock.t - 0.5, True))
    assert delay == dt
    np.testing.assert_allclose(out[0:2], x[0:2] + x[6:8] * dt, atol=1e-12)
    # a stamp from the future counts as no age; with no planning time yet there is nothing to do
    loop._plan_s.clear()
    same, delay = loop._compensate_latency(StateSample(5.0, x, clock.t + 1.0, True))
    assert delay == 0.0 and same is x
    # off by config, and in lockstep, the measured state is planned on as it is
    off = CompanionLoop(small_config("link.latency_compensation=false"), ScriptedLink(None, None),
                        lockstep=False)
    off._plan_s.append(0.003)
    assert off._compensate_latency(StateSample(5.0, x, clock.t - age, True)) == (x, 0.0)
    lock = CompanionLoop(cfg, ScriptedLink(None, None), lockstep=True)
    lock._plan_s.append(0.003)
    assert lock._compensate_latency(StateSample(5.0, x, clock.t - age, True)) == (x, 0.0)


def test_the_loop_plans_from_the_predicted_state_and_logs_the_measured_one(monkeypatch):
    cfg = small_config()
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, duration=0.2)
    seen = []
    real_plan = loop.planner.plan
    loop.planner.plan = lambda x, t, step, **kw: (seen.append((x.copy(), t)), real_plan(x, t, step, **kw))[1]
    res = loop.run()
    counted = tally(cfg, rec.records)
    assert counted.planned == counted.cycles == 10 and len(seen) >= 10
    for (x, t_plan), r in zip(seen[-10:], rec.records):
        assert r["latency_s"] > TELEMETRY_AGE - 1e-12 and r["latency_s"] <= cfg.planner.dt
        measured = np.array(sum(r["measured"].values(), []))
        planned_on = np.array(sum(r["state"].values(), []))
        np.testing.assert_array_equal(planned_on, x)
        # driving at constant speed on the ground: the prediction is further along x
        assert planned_on[0] == pytest.approx(measured[0] + 0.2 * r["latency_s"], abs=1e-9)
        # the reference is sampled at the time the command acts (run time + the delay)
        assert r["t_plan"] == pytest.approx(r["t_sim"] - rec.records[0]["t_sim"] + r["latency_s"])
        assert t_plan == r["t_plan"]
    latency_ms = [1e3 * r["latency_s"] for r in rec.records]   # the tally keeps their percentiles
    assert len(counted.latency_ms) == len(latency_ms)
    assert percentiles(counted.latency_ms) == pytest.approx(percentiles(latency_ms))


class _StopAfter:
    """send_torque for the torque thread: records (t, tau, f) and stops the loop after n sends."""

    def __init__(self, loop, clock, n):
        self.loop, self.clock, self.n, self.sent = loop, clock, n, []

    def __call__(self, tau, f, t_ms):
        self.sent.append((self.clock.t, np.array(tau, dtype=float), f))
        if len(self.sent) >= self.n:
            self.loop.stop()


def test_torque_thread_sends_zero_torque_on_stale_or_invalid_telemetry(monkeypatch):
    from twdrone_mav.model.attitude import attitude_torque
    # the law on the state as received (its carrying forward: test_model_attitude's sparse stream)
    cfg = small_config('link.output="torque"', "link.latency_compensation=false")
    clock = FakeClock()
    run_loop_on(monkeypatch, clock)
    x = state(yaw=0.2)
    x[4], x[9] = 0.1, 0.05          # pitched, turning: the law has work to do
    # (offsets of a fraction of a period keep every comparison clear of float ties)
    t_fresh_until = clock.t + 0.0205
    stale_rx = clock.t - 0.0013     # after t_fresh_until the newest sample is this old one
    invalid_from = clock.t + 0.4205

    def latest():
        if clock.t < t_fresh_until:
            return StateSample(1.0, x, clock.t - 0.001, True)
        if clock.t < invalid_from:
            return StateSample(1.0, x, stale_rx, True)
        return StateSample(1.0, x, clock.t - 0.001, False)   # fresh but flagged invalid

    link = ScriptedLink(None, latest)
    loop = CompanionLoop(cfg, link, lockstep=False)
    link.send_torque = sender = _StopAfter(loop, clock, 150)
    eta_d = np.array([0.5, 0.0, 0.0])
    loop.output.setpoint = (7.0, eta_d)
    loop.output.torque_loop()
    period = 1.0 / cfg.link.torque_rate_hz
    t = np.array([s[0] for s in sender.sent])
    np.testing.assert_allclose(np.diff(t), period, rtol=1e-9)   # at link.torque_rate_hz
    expected = attitude_torque(x[3:6].copy(), x[9:12].copy(), eta_d, np.zeros(3),
                               np.asarray(cfg.vehicle.J, float), np.asarray(cfg.attitude.k_eta, float),
                               np.asarray(cfg.attitude.k_eta_dot, float))
    assert np.linalg.norm(expected) > 1e-3
    stale_after = stale_rx + cfg.link.telemetry_timeout
    kinds = []
    for ts, tau, f in sender.sent:
        assert f == 7.0                          # the planner's thrust goes through unchanged
        if ts <= stale_after:                    # fresh, then not yet older than the timeout
            np.testing.assert_allclose(tau, expected, rtol=1e-12)
            kinds.append("law")
        else:                                    # stale, then invalid
            np.testing.assert_array_equal(tau, np.zeros(3))
            kinds.append("zero")
    n_law = kinds.count("law")
    assert n_law > 5 and kinds == ["law"] * n_law + ["zero"] * (len(kinds) - n_law)
    assert t[-1] > invalid_from                  # the invalid-state case was reached too


def test_check_flags_non_finite_and_stale_states(cfg):
    loop = CompanionLoop(cfg, ScriptedLink(None, None), lockstep=False)
    now = time.monotonic()
    good = state(yaw=0.7)
    assert loop._check(StateSample(1.0, good, now, True), now) is None
    inf = good.copy()
    inf[7] = np.inf
    assert loop._check(StateSample(1.0, inf, now, True), now) == "nan state"
    assert loop._check(StateSample(1.0, good, now, False), now) == "nan state"  # e.g. quality -1
    old = now - cfg.link.telemetry_timeout - 0.01
    assert loop._check(StateSample(1.0, good, old, True), now) == "stale telemetry"
    assert loop._check(StateSample(math.nan, np.full(12, np.nan), math.nan, False), now) == "nan state"
    lockstep = CompanionLoop(cfg, ScriptedLink(None, None), lockstep=True)
    assert lockstep._check(StateSample(1.0, good, old, True), now) is None  # sim time: never stale


def test_stop_before_arming_never_arms(cfg):
    first = StateSample(1.0, state(yaw=0.7), time.monotonic(), True)
    link = ScriptedLink(first, lambda: first)
    loop = CompanionLoop(cfg, link, lockstep=False, logger=(rec := Recorder()))
    loop.planner.warmup = lambda *steps: None
    loop.stop()  # Ctrl-C while it was still connecting
    res = loop.run()
    assert res.stopped_by == "stopped" and rec.records == []
    assert link.offboard == 0 and link.attitude == [] and link.landed == 0


# -- 6: refusing to arm ----------------------------------------------------------------------
class HeartbeatOnlyVehicle:
    """A vehicle on 127.0.0.1 that answers every command and beats at 10 Hz, but never sends
    telemetry (or, with heartbeat=False, says nothing at all)."""

    def __init__(self, heartbeat=True):
        import socket
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser.robust_parsing = True
        self.heartbeat = heartbeat
        self.received = []
        self.peer = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def _run(self):
        next_hb = 0.0
        while not self._stop.is_set():
            try:
                data, self.peer = self.sock.recvfrom(4096)
                for m in self.parser.parse_buffer(data) or ():
                    self.received.append(m)
                    if m.get_type() == "COMMAND_LONG" and self.heartbeat:
                        self._send(self.mav.command_ack_encode(m.command, mavlink.MAV_RESULT_ACCEPTED,
                                                               0, 0, m.get_srcSystem(), m.get_srcComponent()))
            except (TimeoutError, OSError):
                pass
            if self.heartbeat and self.peer is not None and time.monotonic() >= next_hb:
                self._send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                     mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1 << 16,
                                                     mavlink.MAV_STATE_STANDBY))
                next_hb = time.monotonic() + 0.1

    def of_type(self, name):
        return [m for m in self.received if m.get_type() == name]

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


@pytest.mark.parametrize("heartbeat", [True, False], ids=["no-telemetry", "no-heartbeat"])
def test_refuses_to_arm_without_telemetry_or_heartbeat(heartbeat):
    vehicle = HeartbeatOnlyVehicle(heartbeat=heartbeat)
    url = f"udpout:127.0.0.1:{vehicle.port}"
    cfg = load_config(None, [f'link.connection="{url}"', "link.heartbeat_timeout=1.0"])
    link = Link(cfg.link, cfg.vehicle).open()
    loop = CompanionLoop(cfg, link, lockstep=False)
    loop.planner.warmup = lambda *steps: None
    try:
        t0 = time.monotonic()
        with pytest.raises(LinkError) as info:
            loop.run()
        elapsed = time.monotonic() - t0
    finally:
        link.close()
        vehicle.close()
    msg = str(info.value)
    if heartbeat:
        assert type(info.value) is LinkError
        assert "no telemetry" in msg and "refusing to arm" in msg and url in msg
        assert elapsed >= 2.0  # it waited its telemetry timeout (max(2 s, heartbeat_timeout))
        assert vehicle.of_type("HEARTBEAT"), "the companion's own heartbeat never came"
        asked = {int(m.param1) for m in vehicle.of_type("COMMAND_LONG")
                 if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL}
        assert mavlink.MAVLINK_MSG_ID_ODOMETRY in asked  # it asked for telemetry before giving up
    else:
        assert isinstance(info.value, LinkTimeout)
        assert "HEARTBEAT" in msg and url in msg
        assert elapsed >= 1.0  # not before link.heartbeat_timeout
    arms = [m for m in vehicle.of_type("COMMAND_LONG") if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert arms == [], "armed a vehicle it cannot see"
    assert not vehicle.of_type("SET_ATTITUDE_TARGET") and not vehicle.of_type("SET_ACTUATOR_CONTROL_TARGET")



def test_twdrone_run_that_cannot_see_the_vehicle_says_so_and_leaves_a_summary(tmp_path):
    """`twdrone run` ended by an error (here no telemetry, before arming): the CLI's one line,
    exit 1, and summary.json says the same; the log is closed and readable."""
    vehicle = HeartbeatOnlyVehicle(heartbeat=True)
    url = f"udpout:127.0.0.1:{vehicle.port}"
    try:
        proc = twdrone_run(url, tmp_path, "--set", "link.heartbeat_timeout=1.0")
        _, err = proc.communicate(timeout=240)
    finally:
        vehicle.close()
    assert proc.returncode == 1, err[-3000:]
    line = err.strip().splitlines()[-1]
    assert line.startswith("LinkError: no telemetry") and "refusing to arm" in line, err[-3000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stopped_by"] == line and summary["cycles"] == 0, summary["stopped_by"]
    with pytest.raises(LogError, match="no /twdrone/cycle records"):   # a complete log, no cycle
        read_cycles(tmp_path / "log.mcap")

# -- 7: setpoint loss, end to end --------------------------------------------------------------
def test_controller_killed_in_flight_the_sitl_failsafe_lands(tmp_path, start_sitl, procs):
    sitl = start_sitl()
    ctl = twdrone_run(sitl.url, tmp_path / "run", "--set", "scenario.duration=30")
    procs.append(ctl)
    # a listening GCS sees the altitude live (the truth file is written only once a second)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.port}", source_system=255,
                                     source_component=190)
    try:
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        deadline, z = time.monotonic() + 60.0, 0.0
        while z < 0.15 and time.monotonic() < deadline and ctl.poll() is None:
            m = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0)
            z = -m.z if m is not None else z
    finally:
        gcs.close()
    assert z >= 0.15, f"never airborne: {sitl.truth()} rc={ctl.poll()}"
    ctl.kill()  # SIGKILL: no land, no disarm, the setpoints just stop
    t_kill = time.monotonic()
    ctl.wait(timeout=10)

    def settled():   # down and stopped: the SITL's Land brakes a rolling vehicle, then idles level
        t = sitl.truth()
        return t if t and t["on_ground"] and t["mode"] == "AUTO_LAND" and \
            math.hypot(*t["state"][6:8]) < 0.01 else None

    end = wait_until(settled, 60.0, period=0.05)  # a bound against a hang, not a speed requirement
    took = time.monotonic() - t_kill
    assert end, f"not landed 60 s after the controller died: {sitl.truth()}"
    print(f"killed at z={z:.2f} m; on the ground within {took:.1f} s (truth file: 1 s resolution)")
    assert end["counters"]["failsafes"] == 1
    assert abs(end["state"][4]) < 0.05 and abs(end["state"][5]) < 0.05  # level
    assert end["state"][2] < 0.01
    # The companion turned PX4's auto-disarm off (COM_DISARM_LAND: a wheeled drone drives after
    # landing), so, as on a real PX4, the landed vehicle stays armed at zero thrust until told.
    assert end["armed"] and end["params"]["COM_DISARM_LAND"] == -1.0
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.port}", source_system=255,
                                     source_component=190)
    try:
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10.0)
    finally:
        gcs.close()
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED


# -- 8: Ctrl-C ---------------------------------------------------------------------------------
def test_sigint_stops_lands_disarms_and_exits_0(tmp_path, start_sitl, procs):
    from mcap.reader import make_reader

    sitl = start_sitl()
    out = tmp_path / "run"
    ctl = twdrone_run(sitl.url, out, "--set", "scenario.duration=30")
    procs.append(ctl)
    assert wait_until(lambda: (t := sitl.truth()) and t["armed"], 60.0, period=0.05), "never armed"
    assert wait_until(lambda: logged_cycles(out / "log.mcap") > 50, 60.0, period=0.25), "no cycles logged"
    ctl.send_signal(signal.SIGINT)
    stdout, stderr = ctl.communicate(timeout=30)
    assert ctl.returncode == 0, stderr[-2000:]
    assert "stopped by" in stdout and "stopped" in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"] == "stopped" and summary["source"] == "vehicle telemetry"
    assert summary["stop"] == {"landed": True, "disarmed": True, "problems": []}
    assert summary["cycles"] > 50
    with open(out / "log.mcap", "rb") as f:
        assert make_reader(f).get_summary() is not None, "the log was not closed (no summary section)"
    assert len(read_cycles(out / "log.mcap")) == summary["cycles"]
    truth = sitl.fresh_truth()
    assert truth["on_ground"] and not truth["armed"] and truth["mode"] == "MANUAL"
    assert truth["counters"]["failsafes"] == 0  # landed on command, not by the failsafe


def test_ctrl_c_in_a_terminal_lands_twdrone_sim_against_a_live_sitl(tmp_path):
    """A terminal's Ctrl-C signals the whole foreground process group: the SITL child must not
    die with the controller, or the landing waits 10 s for a vehicle that is gone."""
    out = tmp_path / "sim"
    proc = subprocess.Popen([*CLI, "sim", "--out", str(out), "--quiet", "--no-plots", "--realtime",
                             "--set", "scenario.duration=30",
                             "--set", "sitl.sim_nice=true"],   # the SITL at the companion's priority
                            cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env=untraced_env())
    try:
        truth_path = out / "sitl_truth.json"

        def armed():
            try:
                return json.loads(truth_path.read_text())["armed"]
            except (OSError, ValueError, KeyError):
                return False

        assert wait_until(armed, 60.0, period=0.05), "never armed"
        assert wait_until(lambda: logged_cycles(out / "log.mcap") > 25, 60.0, period=0.25), "no cycles logged"
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)  # what the terminal does
        stdout, stderr = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    print(f"Ctrl-C to exit: {took:.1f} s")
    assert proc.returncode == 0, stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"] == "stopped"
    assert summary["stop"] == {"landed": True, "disarmed": True, "problems": []}, summary["stop"]
    truth = json.loads(truth_path.read_text())
    assert truth["on_ground"] and not truth["armed"] and truth["counters"]["failsafes"] == 0


# -- 9: signing ----------------------------------------------------------------------------------
def test_sim_signed_end_to_end(tmp_path):
    key = tmp_path / "mavlink.key"
    key.write_text(os.urandom(32).hex() + "\n")
    out = tmp_path / "sim"
    _, s = sim(out, "--set", "scenario.duration=2", "--set", f"link.signing_key_file={json.dumps(str(key))}",
               traced=True)
    assert s["cycles"] == 100 and s["stopped_by"] == "duration"
    for k in ("signature_rejected", "bad_signature", "unsigned_rejected"):
        assert s["link"].get(k, 0) == 0, (k, s["link"])
    truth = json.loads((out / "sitl_truth.json").read_text())
    c = truth["counters"]
    assert c["unsigned"] == 0 and c["bad_signature"] == 0 and c["signing_rejects"] == 0
    assert c["setpoints"] >= 100 and c["arms"] == 1


def test_wrong_signing_key_is_named_in_the_heartbeat_timeout(tmp_path, start_sitl):
    vehicle_key, our_key = tmp_path / "vehicle.key", tmp_path / "ours.key"
    vehicle_key.write_text(os.urandom(32).hex())
    our_key.write_text(os.urandom(32).hex())
    sitl = start_sitl("--set", f"link.signing_key_file={json.dumps(str(vehicle_key))}")
    cfg = load_config(None, [f'link.connection="{sitl.url}"', "link.heartbeat_timeout=2.5",
                             f"link.signing_key_file={json.dumps(str(our_key))}"])
    with Link(cfg.link, cfg.vehicle) as link:
        with pytest.raises(LinkTimeout, match="signing") as info:
            link.wait_heartbeat()
    assert "link.signing_key_file" in str(info.value)
    truth = sitl.fresh_truth()
    assert truth["counters"]["bad_signature"] >= 1 and truth["counters"]["arms"] == 0


# -- 10: torque output in lockstep, in process ---------------------------------------------------
class LockstepVehicle(ScriptedLink):
    """A lockstep vehicle in process: each setpoint advances it one step; wait_state_after returns
    the state stamped after the given time (the yaw turning at 1 rad/s, so each is different)."""

    def __init__(self, step_s):
        self.t, self.step_s = 0.0, step_s
        super().__init__(self._sample(), self._sample)

    def _sample(self):
        x = state(yaw=1.0 * self.t)
        x[9] = 1.0
        return StateSample(self.t, x, time.monotonic(), True)

    def wait_state_after(self, t, timeout=None):
        assert t is None or self.t > t, "asked for a state the vehicle has not sent"
        return self._sample()

    def send_torque(self, tau, f, t_ms):
        super().send_torque(tau, f, t_ms)
        self.t = round(self.t + self.step_s, 9)   # the vehicle advances one torque period

    def send_attitude(self, f, eta_d, t_ms):
        raise AssertionError("attitude setpoint sent with output = torque")


def test_lockstep_torque_output_closes_the_attitude_loop_on_every_vehicle_step():
    from twdrone_mav.model.attitude import attitude_torque
    cfg = small_config('link.output="torque"')
    period = 1.0 / cfg.link.torque_rate_hz
    sub_steps = round(cfg.planner.dt / period)
    link = LockstepVehicle(period)
    loop = CompanionLoop(cfg, link, lockstep=True, logger=(rec := Recorder()), duration=0.1,
                         land_at_end=False)
    res = loop.run()
    counted = tally(cfg, rec.records)
    assert counted.cycles == counted.planned == 5 and link.landed == 0
    J, k, kd = (np.asarray(v, float) for v in (cfg.vehicle.J, cfg.attitude.k_eta, cfg.attitude.k_eta_dot))
    idle, planned = link.torque[:sub_steps], link.torque[sub_steps:]   # entering offboard: idle
    assert all(f == 0.0 for _, f, _ in idle)
    assert len(planned) == sub_steps * counted.cycles
    for c, r in enumerate(rec.records):
        eta_d = np.array(r["command"]["eta_d"])
        sent = planned[c * sub_steps:(c + 1) * sub_steps]
        for s, (tau, f, t_ms) in enumerate(sent):
            t = ((c + 1) * sub_steps + s) * period        # the state this torque was computed on
            assert t_ms == int(t * 1e3) and f == r["command"]["f"]
            x = state(yaw=t)
            x[9] = 1.0
            np.testing.assert_allclose(tau, attitude_torque(x[3:6].copy(), x[9:12].copy(), eta_d,
                                                            np.zeros(3), J, k, kd), rtol=1e-12)
        np.testing.assert_array_equal(r["command"]["tau"], sent[-1][0])   # the log keeps the last
