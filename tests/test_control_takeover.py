"""The companion yields (loop.py, decisions.takeover / handed_back) and escalates (bad telemetry
over a window, overruns in a row).

In process on a fake clock against a scripted link (tests/helpers/inprocess.py), then end to end:
`twdrone sitl` with two links, the companion loop on one and a GCS on the other that switches the
vehicle to Hold or disarms it mid-run, as a pilot or a safety officer would."""
from __future__ import annotations

import concurrent.futures
import json
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from helpers.clocks import FakeClock
from helpers.inprocess import DrivingVehicle, realtime_loop, small_config, tally
from helpers.mavlink_peers import CUSTOM, Client, Waits, mavlink, udpout
from twdrone_mav.control.loop import CompanionLoop
from twdrone_mav.link.connection import Link
from twdrone_mav.settings import load_config
from twdrone_mav.sitl.modes import Mode
from twdrone_mav.sitl.vehicle_io import FORCE_DISARM_MAGIC as FORCE, Result
from twdrone_mav.control.decisions import YIELDED
from twdrone_mav.link.connection import VehicleStatus
from twdrone_mav.link.encoding import MAIN_AUTO, MAIN_OFFBOARD, SUB_AUTO_LOITER, px4_custom_mode
from twdrone_mav.planner.planner import Planner
from twdrone_mav.tools.replay import replay_cycles

OFFBOARD = px4_custom_mode(MAIN_OFFBOARD)
HOLD = px4_custom_mode(MAIN_AUTO, SUB_AUTO_LOITER)


def heartbeat(n, mode=OFFBOARD, armed=True):
    return VehicleStatus(heartbeats=n, t_heartbeat=0.0, armed=armed, base_mode=0, custom_mode=mode,
                         system_status=4, offboard=mode == OFFBOARD, landed_state=0)


class Heartbeats:
    """The vehicle's status as the link would hold it: [(from t s since the start, status)]."""

    def __init__(self, clock, script):
        self.clock, self.t0, self.script = clock, clock.t, script

    def __call__(self):
        t = self.clock.t - self.t0
        current = [(t0, st) for t0, st in self.script if t >= t0][-1]
        return current[1]


class InlineBuilder:
    """The loop's reference builder run at once (on the fake clock a cycle takes no real time,
    so a worker thread's build would never be seen done)."""

    def submit(self, fn, *args):
        future = concurrent.futures.Future()
        future.set_result(fn(*args))
        return future

    def shutdown(self, **kw):
        pass


# -- in process, on a fake clock ---------------------------------------------------------------
def test_a_takeover_stops_the_setpoints_at_once_and_the_vehicle_is_never_landed(monkeypatch):
    cfg = small_config()
    clock = FakeClock()
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, DrivingVehicle(clock), duration=5.0)
    # engaged at 3 heartbeats (the status the link assumed after the commands: still 3); at 0.3 s
    # an old HEARTBEAT-count status that says Hold must not count, at 1.0 s a new one does (times half a cycle early: the
    # deadlines add up dt)
    link.status = Heartbeats(clock, [(0.0, heartbeat(3)), (0.3, heartbeat(3, HOLD)),
                                     (0.5, heartbeat(3)), (0.99, heartbeat(4, HOLD))])
    res = loop.run()
    records = rec.records
    assert res.stopped_by == "pilot took control: mode AUTO.LOITER"
    last = records[-1]
    assert last["event"]["kind"] == "takeover" and last["event"]["mode"] == "AUTO.LOITER"
    assert last["command"] is None and last["safety"] == YIELDED
    assert all(r["planner"] is not None for r in records[:-1])   # planned up to then
    assert len(records) == 51                                    # the first cycle at t >= 1.0 s
    assert len(link.attitude) == 1 + 50                          # the idle one + one per planned cycle
    assert link.landed == 0 and res.stop_report is None and res.yielded
    assert [e.kind for e in res.events] == ["takeover"]
    assert tally(cfg, records).yielded_cycles == 1


def test_a_disarm_by_anyone_else_is_a_takeover(monkeypatch):
    cfg = small_config()
    clock = FakeClock()
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, DrivingVehicle(clock), duration=3.0)
    link.status = Heartbeats(clock, [(0.0, heartbeat(1)), (0.4, heartbeat(2, armed=False))])
    res = loop.run()
    assert res.stopped_by == "vehicle disarmed by the pilot or the autopilot"
    assert link.landed == 0 and len(link.attitude) == 1 + len(rec.records) - 1


def test_wait_streams_standby_then_resumes_from_a_fresh_plan_and_replays(monkeypatch):
    cfg = small_config('link.on_takeover="wait"')
    clock = FakeClock()
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, DrivingVehicle(clock), duration=3.0)
    loop.goals.builder = InlineBuilder()
    link.status = Heartbeats(clock, [(0.0, heartbeat(1)), (0.49, heartbeat(2, HOLD)),
                                     (1.2, heartbeat(3, HOLD)), (1.49, heartbeat(4))])
    res = loop.run()
    records = rec.records
    kinds = [(r["cycle"], r["event"]["kind"]) for r in records if "event" in r]
    assert [k for _, k in kinds] == ["takeover", "resume"]
    taken, resumed = kinds[0][0], kinds[1][0]
    assert taken == 25 and resumed == 75   # the first cycles at 0.5 s and 1.5 s
    standby = records[taken:resumed]
    assert all(r["safety"] == YIELDED and r["planner"] is None for r in standby)
    assert all(r["command"]["eta_d"][1:] == [0.0, 0.0] for r in standby)   # level
    assert len(link.attitude) == 1 + len(records)     # the stream went on (standby)
    back = records[resumed]
    assert back["planner"] is not None and back["reference_change"]["t0"] == back["t_plan"]
    assert back["reference_change"]["start"] == back["measured"]["xi"]
    assert back["replay"]["u_prev_crc"] == Planner(cfg).warm_start_crc()   # a fresh plan
    assert res.stopped_by == "duration" and link.landed == 1 and not res.yielded
    report = replay_cycles(records, cfg, seed=cfg.planner.seed)
    assert report.ok, report.diagnosis()
    assert tally(cfg, records).yielded_cycles == resumed - taken


def test_a_flapping_link_ends_the_run(monkeypatch):
    """One good telemetry sample a second: never a bad spell of TELEMETRY_LOST_S, so only the
    window ends the run (it went on for its whole duration before)."""
    cfg = small_config()
    clock = FakeClock()
    vehicle = DrivingVehicle(clock, dropouts=[(k + 0.02, k + 1.0) for k in range(20)])
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, vehicle, duration=8.0)
    res = loop.run()
    assert res.stopped_by == ("telemetry bad over more than 0.34 of the last 3 s "
                              "(stale telemetry)"), res.stopped_by
    assert rec.records[-1]["event"]["kind"] == "bad_telemetry"
    assert len(rec.records) < 150 and link.landed == 1
    assert res.bad_fraction_max > 0.34


def test_overruns_in_a_row_end_the_run_and_alternating_ones_do_not(monkeypatch):
    cfg = small_config("planner.anytime=false")
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, duration=2.0, plan_time=lambda s: 0.045)
    res = loop.run()
    assert res.stopped_by == "planner overran 25 cycles in a row"
    assert rec.records[-1]["event"]["kind"] == "overruns" and link.landed == 1
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, duration=2.0,
                                           plan_time=lambda s: 0.045 if s % 2 else 0.0)
    res = loop.run()
    assert res.stopped_by == "duration" and res.overruns_in_a_row_max == 1


@pytest.mark.parametrize("on_grid", [True, False])
def test_a_late_cycle_is_followed_at_the_next_deadline_ahead(monkeypatch, on_grid):
    """One 30 ms step, then 17 ms ones (each fits a 20 ms period). Begun at once after the late
    one, each next step starts late and overruns in turn until the lateness is worked off (10,
    7, 4 ms late: four overruns in a row); resumed on the grid, only the long one overruns."""
    cfg = small_config("planner.anytime=false", f"planner.resume_on_grid={str(on_grid).lower()}")
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, duration=0.4,
                                           plan_time=lambda s: 0.030 if s == 0 else 0.017)
    res = loop.run()
    overran = [r["planner"]["overrun"] for r in rec.records]
    assert res.stopped_by == "duration" and len(rec.records) == 20
    starts = np.array([r["t_wall"] for r in rec.records])
    if on_grid:
        assert overran == [True] + [False] * 19 and res.deadlines_skipped == 1
        # the second cycle waits for the deadline at 40 ms; from there every 20 ms, on time
        np.testing.assert_allclose(np.diff(starts), [0.04] + [0.02] * 18, atol=1e-6)
    else:
        assert overran == [True] * 4 + [False] * 16 and res.deadlines_skipped == 0
    assert res.realtime["deadlines_skipped"] == res.deadlines_skipped


# -- end to end: `twdrone sitl` with two links, the companion on one, a GCS on the other ---------
CLI = [sys.executable, "-m", "twdrone_mav.cli"]
QUICK = ["planner.K=256", "planner.k_aux=64", "planner.threads=1", "scenario.goal=[1.0, 0.0, 0.0]",
         "scenario.duration=14"]
GCS_WAITS = Waits(recv=3.0, command=3.0, heartbeat=3.0, step=3.0)


def fly_and_take_over(tmp_path, overrides, pilot, sitl_sets=()):
    """The SITL (real time, with --set sitl_sets) on two links; the companion loop in process on
    the first; a GCS Client on the second, whose pilot(gcs, records) acts mid-run. Returns (loop
    result, cycle records, [(time.time(), message)] the companion sent, the SITL's truth, what
    pilot returned, time.time() when the loop returned, the GCS's last autopilot HEARTBEAT,
    [(time.time(), HEARTBEAT)] the companion's link took in from the autopilot)."""
    truth_path = tmp_path / "truth.json"
    sitl = subprocess.Popen([*CLI, "sitl", "--listen", "udpin:127.0.0.1:0", "--listen",
                             "udpin:127.0.0.1:0", "--truth", str(truth_path),
                             *(a for kv in sitl_sets for a in ("--set", kv))],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    gcs = link = None
    box, records, sent, heard = {}, [], [], []
    try:
        ports = [int(p) for p in re.findall(r"udpin:127\.0\.0\.1:(\d+)", sitl.stdout.readline())]
        assert len(ports) == 2
        cfg = load_config(None, [*overrides, f'link.connection="udpout:127.0.0.1:{ports[0]}"'])
        parser, rx_parser = mavlink.MAVLink(None), mavlink.MAVLink(None)

        def tap(direction, t_wall, raw):
            if direction == "tx":
                sent.extend((time.time(), m) for m in parser.parse_buffer(raw) or [])
            elif raw[:1] == b"\xfd" and raw[7:10] == b"\x00\x00\x00":   # a HEARTBEAT (MAVLink 2)
                # the link's I/O thread taps under its lock, before it takes the status in: a
                # cycle begun after this time reads that status
                heard.extend((time.time(), m) for m in rx_parser.parse_buffer(raw) or []
                             if m.get_srcComponent() == 1)

        link = Link(cfg.link, cfg.vehicle, on_raw=tap).open()
        loop = CompanionLoop(cfg, link, lockstep=False, status=lambda r: records.append(r.to_dict()))

        def fly():
            try:
                box["result"] = loop.run()
            except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
                box["error"] = exc
            box["ended"] = time.time()

        flying = threading.Thread(target=fly, daemon=True)
        flying.start()
        gcs = Client(udpout(ports[1]), waits=GCS_WAITS, sysid=255, compid=190)
        box["pilot"] = pilot(gcs, records, flying)
        flying.join(timeout=120)
        assert not flying.is_alive(), "the loop did not end"
        box["last_heartbeat"] = gcs.heartbeat(lambda m: m.get_srcComponent() == 1)
    finally:
        if link is not None:
            link.close()
        if gcs is not None:
            gcs.close()
        sitl.terminate()   # it writes its ground truth on SIGTERM
        sitl.wait(timeout=30)
    assert "result" in box, f"the loop failed: {box.get('error')!r}"
    truth = json.loads(truth_path.read_text())
    return (box["result"], records, sent, truth, box["pilot"], box["ended"], box["last_heartbeat"],
            heard)


def wait_for_cycles(records, flying, n, timeout=90.0):
    deadline = time.monotonic() + timeout
    while len(records) < n and flying.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(records) >= n, "the companion did not fly"


def check_yielded(result, records, sent, t_ack, ended, why):
    """Nothing sent after the takeover's cycle, no Land/Disarm/mode switch after engaging, the
    parameters put back within 1 s of the GCS's command (then the vehicle is only watched)."""
    taken = [r for r in records if (r.get("event") or {}).get("kind") == "takeover"]
    assert len(taken) == 1 and result.stopped_by == why and taken[0]["event"]["text"] == why
    t_taken = taken[0]["t_wall"]
    setpoints = [t for t, m in sent if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert setpoints and not [t for t in setpoints if t > t_taken], "a setpoint after the takeover"
    commands = [m.command for _, m in sent if m.get_type() == "COMMAND_LONG"]
    assert mavlink.MAV_CMD_NAV_LAND not in commands
    assert commands.count(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 1        # the arm, only
    assert commands.count(mavlink.MAV_CMD_DO_SET_MODE) == 1                 # into Offboard, only
    assert result.stop_report is None and result.yielded
    restores = [t for t, m in sent if m.get_type() == "PARAM_SET" and t > t_taken]
    print(f"takeover seen {1e3 * (t_taken - t_ack):.0f} ms after the GCS's ACK, the parameters "
          f"put back {1e3 * (max(restores) - t_ack):.0f} ms after it, the run over "
          f"{1e3 * (ended - t_ack):.0f} ms after it (watched {result.at_rest})")
    assert max(restores) - t_ack < 1.0   # handed over as the pilot knows it, at once
    # then only watched until at rest (safety.end_watch), sending nothing
    assert ended - t_ack < 1.0 + result.at_rest["waited_s"]


AP_SITL = ('sitl.autopilot="ardupilot"',)
AP_LINK = ('link.autopilot="ardupilot"', "link.configure_autopilot=true")
ARDUCOPTER_LOITER = 5
# per personality: (the SITL's --set, the companion's, the GCS's switch to a hold, the custom
# mode HEARTBEAT then shows, the companion's name of it, the SITL's name of it)
PERSONALITIES = {
    "px4": ((), (), lambda gcs: gcs.set_mode(Mode.AUTO_LOITER), Mode.AUTO_LOITER.custom_mode,
            "AUTO.LOITER", "Hold"),
    "ardupilot": (AP_SITL, AP_LINK, lambda gcs: gcs.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM,
                                                            ARDUCOPTER_LOITER),
                  ARDUCOPTER_LOITER, "LOITER", "LOITER")}


def yielded_at_the_next_cycle(records, t_seen, t_ack):
    """t_seen: when the companion's link took in the HEARTBEAT that ended its control; every cycle
    begun after it sent nothing (the first one yielded). Returns ms from the GCS's ACK to it."""
    late = [r["cycle"] for r in records if r["t_wall"] > t_seen and r["command"] is not None]
    assert not late, f"cycles {late} planned after the HEARTBEAT that ended the companion's control"
    return 1e3 * (t_seen - t_ack)


def first_disarmed(heard):
    """When the first HEARTBEAT without SAFETY_ARMED after an armed one came in."""
    armed = [m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED != 0 for _, m in heard]
    return next(heard[i][0] for i in range(1, len(heard)) if armed[i - 1] and not armed[i])


@pytest.mark.parametrize("autopilot", PERSONALITIES)
def test_a_gcs_switching_to_hold_takes_the_vehicle_and_the_companion_yields(tmp_path, autopilot):
    """PX4: Hold; ArduCopter: LOITER, out of GUIDED_NOGPS. The companion yields at the first
    cycle begun after the HEARTBEAT in the new mode reached its link."""
    sitl_sets, link_sets, switch, custom_mode, named, truth_name = PERSONALITIES[autopilot]

    def pilot(gcs, records, flying):
        wait_for_cycles(records, flying, 75)
        assert switch(gcs) == Result.ACCEPTED
        return time.time()

    result, records, sent, truth, t_ack, ended, hb, heard = fly_and_take_over(
        tmp_path, [*QUICK, *link_sets], pilot, sitl_sets)
    check_yielded(result, records, sent, t_ack, ended, f"pilot took control: mode {named}")
    t_seen = next(t for t, m in heard if m.custom_mode == custom_mode)
    ms = yielded_at_the_next_cycle(records, t_seen, t_ack)
    print(f"{autopilot}: the HEARTBEAT in {named} reached the companion {ms:.0f} ms after the ACK")
    assert truth["mode"] == "AUTO_LOITER" and truth["armed"]      # still in the pilot's Hold
    assert truth["autopilot_mode"] == truth_name
    assert hb.custom_mode == custom_mode


@pytest.mark.parametrize("autopilot", PERSONALITIES)
def test_a_gcs_disarming_the_vehicle_ends_the_run_without_a_command(tmp_path, autopilot):
    sitl_sets, link_sets = PERSONALITIES[autopilot][:2]

    def pilot(gcs, records, flying):
        wait_for_cycles(records, flying, 75)
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE) == Result.ACCEPTED
        return time.time()

    result, records, sent, truth, t_ack, ended, hb, heard = fly_and_take_over(
        tmp_path, [*QUICK, *link_sets], pilot, sitl_sets)
    check_yielded(result, records, sent, t_ack, ended, "vehicle disarmed by the pilot or the autopilot")
    ms = yielded_at_the_next_cycle(records, first_disarmed(heard), t_ack)
    print(f"{autopilot}: the disarmed HEARTBEAT reached the companion {ms:.0f} ms after the ACK")
    assert not truth["armed"] and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_on_takeover_wait_resumes_when_the_gcs_hands_back_and_reaches_the_goal(tmp_path):
    def pilot(gcs, records, flying):
        wait_for_cycles(records, flying, 75)
        assert gcs.set_mode(Mode.AUTO_LOITER) == Result.ACCEPTED
        held = len(records)
        wait_for_cycles(records, flying, held + 50)          # a second in Hold
        assert gcs.set_mode(Mode.OFFBOARD) == Result.ACCEPTED  # the standby stream keeps it live
        return time.time()

    result, records, sent, truth, t_back, ended, hb, _ = fly_and_take_over(
        tmp_path, [*QUICK, 'link.on_takeover="wait"'], pilot)
    kinds = [r["event"]["kind"] for r in records if r.get("event")]
    assert kinds == ["takeover", "resume"], kinds
    resumed = next(r for r in records if (r.get("event") or {}).get("kind") == "resume")
    print(f"resumed {1e3 * (resumed['t_wall'] - t_back):.0f} ms after the GCS handed back")
    assert resumed["planner"] is not None and resumed["reference_change"] is not None
    commands = [m.command for _, m in sent if m.get_type() == "COMMAND_LONG"]
    assert commands.count(mavlink.MAV_CMD_DO_SET_MODE) == 1   # it never switched back itself
    assert result.stopped_by == "duration" and result.stop_report.landed, result.stop_report
    x = np.asarray(truth["state"])
    assert np.linalg.norm(x[0:3] - [1.0, 0.0, 0.0]) <= 0.15, x[0:3]
    cfg = load_config(None, QUICK)
    report = replay_cycles(records, cfg, seed=cfg.planner.seed)
    assert report.ok, report.diagnosis()
