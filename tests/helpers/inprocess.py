"""In-process stand-ins for the real-time loop's surroundings: a clock the test controls and a
scripted vehicle link. With them a CompanionLoop runs in real-time mode deterministically:
time passes only when the loop sleeps (or when a test says a planning step took so long), so
what the loop does at a deadline does not depend on how fast this machine is.
"""
from __future__ import annotations

import math

import numpy as np

from twdrone_mav.control import loop as loop_module
from twdrone_mav.control.summary import RunTally
from twdrone_mav.evidence.record import (CommandRecord, CycleRecord, PlannerStats, ReplayKey,
                                         StateRecord)
from twdrone_mav.link.connection import StateSample, StopReport
from twdrone_mav.model.settle import at_rest
from twdrone_mav.settings import load_config

from helpers.clocks import FakeClock, run_loop_on

# a planner small enough to plan in a few ms (the loop, not the planner, is under test)
SMALL_PLANNER = ("planner.K=64", "planner.k_aux=16", "planner.horizon=25", "planner.threads=1")
TELEMETRY_AGE = 0.004   # s: how old each scripted telemetry sample is when the loop reads it


# a scripted vehicle does not fly what it is sent, so the companion's own set-down at the end of
# a run (control/set_down.py) would never see it still: off here, on (the default) against the
# SITL (tests/test_control_set_down.py)
SCRIPTED_END = ("safety.set_down=false", "safety.end_watch=0")


def small_config(*overrides):
    return load_config(None, [*SMALL_PLANNER, *SCRIPTED_END, *overrides])


def state(x=0.0, yaw=0.3, vx=0.0, z=0.0):
    s = np.zeros(12)
    s[0], s[2], s[3], s[6] = x, z, yaw, vx
    return s


class ScriptedLink:
    """Stands in for Link: `first` is the state the loop starts from, `latest()` what it reads
    every cycle. Records every setpoint it is asked to send."""

    def __init__(self, first, latest):
        self.first, self.latest = first, latest
        self.attitude = []       # (f, eta_d, t_ms) sent
        self.torque = []         # (tau, f, t_ms) sent
        self.offboard = 0
        self.landed = 0
        self.status = None       # a callable -> VehicleStatus (the HEARTBEATs a test scripts)
        self.texts = []          # STATUSTEXTs sent
        self.params = {}         # parameter name -> value read_param answers (default 0.0)

    def wait_heartbeat(self, timeout=None):
        return None

    def request_rates(self, hz=None, **kw):
        return {}

    def request_state(self, **kw):
        return {}

    def wait_state_after(self, t, timeout=None):
        return self.first

    def latest_state(self):
        return self.latest()

    def vehicle_status(self):
        """The vehicle's status (link.VehicleStatus) from `status()`, None (unknown) by default."""
        return self.status() if self.status is not None else None

    def battery(self):          # no battery reported (summary battery: null)
        return None

    def refresh_battery(self, timeout=0.5):
        return None

    def send_statustext(self, text, warning=False):
        self.texts.append(text)

    def read_param(self, name, **kw):   # PX4's defaults: the geofence parameters 0 (off)
        return self.params.get(name, 0.0)

    def prepare_autopilot(self):
        return []

    def watch_kill_switches(self, found=None):   # PX4's: its kill switch shows in HEARTBEAT
        return None

    def crash_report(self):
        return None

    def restore_autopilot(self):
        self.restored = getattr(self, "restored", 0) + 1
        return []

    def set_reported_goal(self, goal):   # goals at run time: none here
        pass

    def take_goal_requests(self):
        return []

    def take_range_frames(self):   # no range sensor
        return []

    def start_offboard(self, send_setpoint, *, count=10, period=0.05, keepalive=True):
        send_setpoint()
        self.offboard += 1

    def send_attitude(self, f, eta_d, t_ms):
        self.attitude.append((float(f), np.array(eta_d, dtype=float), t_ms))

    def send_torque(self, tau, f, t_ms):
        self.torque.append((np.array(tau, dtype=float), float(f), t_ms))

    def watch_until_at_rest(self, timeout):   # judged at once on the last state: no clock here
        x = np.asarray(self.latest().x, dtype=float)
        return {"at_rest": bool(at_rest(x)), "waited_s": 0.0, "speed": float(np.linalg.norm(x[6:9]))}

    def land_and_disarm(self, timeout=10.0):
        self.landed += 1
        return StopReport(True, True, ())


class DrivingVehicle:
    """Telemetry of a vehicle driving along x at `speed`, TELEMETRY_AGE old when read, except in
    the `dropouts` [(t0, t1)] (s since the start), where no new telemetry arrives, and the `nan`
    spans, where it is not finite."""

    def __init__(self, clock, speed=0.2, yaw=0.3, dropouts=(), nan=()):
        self.clock, self.speed, self.yaw = clock, speed, yaw
        self.t0 = clock.t
        self.dropouts, self.nan = list(dropouts), list(nan)
        self.reads = 0

    def sample_at(self, t):
        """The telemetry sample the vehicle sent at t (s since the start)."""
        x = state(x=self.speed * t, yaw=self.yaw, vx=self.speed)
        valid = True
        if any(a <= t < b for a, b in self.nan):
            x[0:6] = np.nan
            valid = False
        return StateSample(t, x, self.t0 + t, valid)

    def __call__(self):
        self.reads += 1
        t = self.clock.t - self.t0 - TELEMETRY_AGE
        for a, b in self.dropouts:
            if a <= t < b:
                t = a   # the last sample that came before the dropout
        return self.sample_at(t)

    def first(self):
        return self.sample_at(0.0)


class Recorder:
    """A logger for an in-process CompanionLoop: keeps the cycle records (and can forward them)."""

    def __init__(self, forward=None):
        self.records = []
        self.forward = forward

    def log_cycle(self, record):
        self.records.append(record)
        return True if self.forward is None else self.forward.log_cycle(record)


def realtime_loop(monkeypatch, cfg, vehicle=None, *, duration=1.0, plan_time=None, logger=None,
                  seed=None, clock=None):
    """A real-time CompanionLoop on a FakeClock against DrivingVehicle telemetry.

    plan_time(step) -> s of (fake) time a planning step takes; default none at all.
    Returns (loop, link, clock, recorder)."""
    clock = clock or (vehicle.clock if vehicle is not None else FakeClock())
    run_loop_on(monkeypatch, clock)
    vehicle = vehicle or DrivingVehicle(clock)
    link = ScriptedLink(vehicle.first(), vehicle)
    rec = Recorder(forward=logger)
    loop = loop_module.CompanionLoop(cfg, link, lockstep=False, logger=rec, duration=duration,
                                     seed=seed)
    if plan_time is not None:
        real_plan = loop.planner.plan

        def slow_plan(x, t, step, **kw):
            result = real_plan(x, t, step, **kw)
            clock.advance(plan_time(step))
            return result
        loop.planner.plan = slow_plan
    return loop, link, clock, rec


def tally(cfg, records) -> RunTally:
    """The summary's one pass (control/summary.py) over logged cycle record dicts."""
    return RunTally.of(cfg, [CycleRecord.from_dict(r) for r in records])


def cycle_record(cycle=0, t_sim=0.0, x=None, *, f=0.0, safety=None, plan_ms=1.0, latency_s=0.0,
                 overrun=False, t_wall=1.7e9):
    """A hand-made CycleRecord: planned ("Flight"), or with `safety` a safe action; x (12,) the
    state, None for one with nothing finite."""
    state = StateRecord.unknown() if x is None else StateRecord.of(x)
    command = CommandRecord(f=f, eta_d=[0.0, 0.0, 0.0], thrust_norm=0.0)
    if safety is not None:
        return CycleRecord(cycle=cycle, t_sim=t_sim, t_wall=t_wall, state=state, command=command,
                           safety=safety)
    stats = PlannerStats(min_cost=1.0, mean_cost=2.0, ess=10.0, lambda_=1.0, collide_frac=0.0,
                         plan_ms=plan_ms, aux_weight=0.0, blocks_used=1, samples_used=64,
                         overrun=overrun, cost_terms={})
    return CycleRecord(cycle=cycle, t_sim=t_sim, t_wall=t_wall, t_plan=t_sim, state=state,
                       latency_s=latency_s, mode="Flight", input_space="flight", command=command,
                       planner=stats, replay=ReplayKey(seed=0, step=cycle, u_prev_crc=0))


def finite(v):
    return v is not None and math.isfinite(v)
