"""The companion yields (loop.py, decisions.takeover / handed_back) and escalates (bad telemetry
over a window, overruns in a row).

In process on a fake clock against a scripted link (tests/helpers/inprocess.py), then end to end:
`twdrone sitl` with two links, the companion loop on one and a GCS on the other that switches the
vehicle to Hold or disarms it mid-run, as a pilot or a safety officer would."""
from __future__ import annotations

import concurrent.futures
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from helpers.inprocess import DrivingVehicle, realtime_loop, small_config, tally
from helpers.clocks import FakeClock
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
    loop._builder = InlineBuilder()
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
