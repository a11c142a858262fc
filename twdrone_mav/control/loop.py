"""The companion's control loop (docs/design.md 1): telemetry -> mode selector + MPPI -> setpoints.

One cycle every planner.dt on a drift-free schedule (next deadline = previous + dt). MAVLink is
read by the link's own thread and logging runs on the logger's thread, so a cycle only computes.

- Lockstep (bundled SITL): each cycle waits for the telemetry of the previous setpoint, so the run
  is deterministic and as fast as the planner allows.
- Real time: the cycle plans on the latest telemetry. A planning step that ends after the next
  deadline is an overrun: the command sent is the previous plan, shifted by the cycles that went
  by (what the vehicle was already flying); the late solution still becomes the warm start.
- Safe action: telemetry older than link.telemetry_timeout, a state that is not finite, or an
  estimator the vehicle reports unhealthy (SYS_STATUS AHRS; `estimator_bad` when it lasts
  TELEMETRY_LOST_S) stops planning: the vehicle is held level (at the last known heading) with
  thrust 0.85 m g (a gentle descent). Telemetry missing for decisions.TELEMETRY_LOST_S ends the run with land and disarm,
  and so do bad cycles over more than link.bad_fraction of the last link.bad_window_s (a link
  that flaps) and planner.max_consecutive_overruns overruns in a row (each logged as an `event`).
  In lockstep these spans are counted in vehicle time (a cycle is planner.dt).
- Yield: once the companion has engaged the vehicle (its mode, armed), a HEARTBEAT that says
  another mode, disarmed or flight termination (PX4's RC kill switch: still armed, motors off;
  the pilot, a GCS, an RC switch, the autopilot's failsafe) makes it
  stop sending setpoints from that cycle on, never switch the mode back and never land or disarm
  it (a `takeover` event; stopped_by says who). link.on_takeover = "wait": it stays connected
  and streams a standby setpoint (the safe action's, which the autopilot ignores outside the
  companion's mode; PX4 refuses a switch to Offboard without a live stream) until the pilot
  switches back to that mode while armed; it then plans afresh (warm start reset, the reference
  re-timed from where the vehicle is to the goal: a `resume` event, replayed).
- Battery (battery_levels.py): a charge at or below safety.battery_return for a short while
  turns the vehicle back: the run's start (its first telemetry position) becomes the goal, its
  reference built as a run-time goal's is, and GCS goals are refused from then on; back there
  the run ends. At safety.battery_land (or with no path back) the run ends where the vehicle is,
  landed and disarmed as at any end. Events `battery_return` / `battery_land`, and a STATUSTEXT.
- A stop() (Ctrl-C) before the vehicle is armed returns without arming it.
- Preflight (`twdrone run`, preflight.py): before the parameters are set and the vehicle armed,
  the checks of `twdrone check`; any FAIL refuses (VehicleRefused), nothing is armed.
- output = "torque": the companion closes the attitude loop: at link.torque_rate_hz in its own
  thread in real time, or per SITL step in lockstep.
- Goals at run time (goals.py): each planned cycle first takes the goal requests the link queued;
  a refused one is answered with a STATUSTEXT, an accepted one's reference (from the planned-from
  position) is built off the control thread and handed to the planner at the first planned cycle
  after it is ready. Both are logged (``goals``, ``reference_change``), and replay re-applies them.
  A goal whose guide finds no path is refused when its build ends (STATUSTEXT, a second goal
  decision, accepted false); the scenario's own goal with no path: run() raises GuideRefused
  before anything is sent (session.py writes summary.json's `guide` first).
- The identified vehicle ([model], `twdrone identify`): thrust goes out as f / model.thrust_scale,
  so the vehicle makes the f the planner chose; model.delay_s adds to the latency compensation
  (also in lockstep), predicting through the commands already sent (`predict_through`).

- Real time on the machine at hand (budget.py, priority.py): the warm-up times full steps (the
  calibration, said on stderr); scoring stops a measured reserve before the next deadline, and
  with planner.auto_k at most at a ceiling that starts at the calibration's fit and backs off
  on overruns; the companion's threads run at planner.realtime_nice with a 0.5 ms GIL switch
  interval; the log's writer encodes while this thread sleeps (McapLogger.pace); each planned
  cycle logs where its time went (`timing`).

- Disturbance (disturbance.enabled, disturbance.py): before each plan the telemetry updates the
  estimate of the unmodelled acceleration, which the planner's model adds; a safe-action cycle
  invalidates its interval. Logged per cycle (``disturbance``), recomputed by replay.

Each rule above is a pure function in decisions.py; this module wires them to the link, the
planner and the clock. Every cycle makes one CycleRecord (evidence/record.py): the logger gets
its dict, the per-cycle hook the record (summary.RunTally builds the run's summary from them).
"""
from __future__ import annotations

import collections
import math
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import GuideRefused, LinkError, LinkTimeout
from ..evidence.record import (BatteryRecord, CycleRecord, EventRecord, FenceRecord, PlannerStats,
                               PlanRecord,
                               ReferenceChange, TimingRecord, ReferenceRecord, ReplayKey, StateRecord, vec)
from ..link.dialect import dialect_for
from ..model.dynamics import MODE_NAMES
from ..planner.kernels import ANYTIME_CHUNK, LANES, SPACE_NAMES
from ..planner.planner import Planner
from ..planner.reference import goal_reached
from . import decisions, fence as run_fence
from .battery import BatteryMeter
from .battery_levels import LAND, BatteryLevels
from .disturbance import DisturbanceEstimator
from . import goals as run_goals
from .decisions import HISTORY, predict_through
from .escalation import Escalation
from .runtime_goals import RunTimeGoals
from .budget import CALIBRATION_STEPS, CycleBudget, calibration, calibration_text
from .output import LOCKSTEP_STEP_TIMEOUT_S, Output, sleep_until
from .priority import fifo_priority, realtime_priority

FIRST_STATE_TIMEOUT_S = 60.0  # the SITL compiles its kernels on its first step


@dataclass
class LoopResult:
    """How the run ended, and what its cycle records do not hold (the records themselves go to
    the logger and the per-cycle hook)."""
    stopped_by: str = "duration"
    stop_report: object = None
    t_vehicle_start: float = math.nan   # the vehicle stamp the run's time (t_plan) counts from
    jitter_ms: list = field(default_factory=list)   # real time: each cycle's start after its deadline
    deadlines_skipped: int = 0   # real time: deadlines gone by while a late cycle ran (_next_deadline)
    references_failed: int = 0   # accepted goals whose reference could not be built (then refused)
    guide: dict | None = None    # the scenario's guide search (found, reason, build_ms); None: guide off
    events: list = field(default_factory=list)   # the EventRecords logged (takeover, resume, ...)
    overruns_in_a_row_max: int = 0
    bad_fraction_max: float = 0.0   # of link.bad_window_s, the most that was bad at once
    yielded: bool = False           # the run ended with the vehicle in someone else's hands
    battery: dict | None = None     # summary `battery` (control/battery.py); None: none reported
    fence: dict | None = None       # summary `fence`: the fence in force (control/fence.py); None: none
    realtime: dict | None = None    # summary `realtime` (real time only): calibration, priority, reserve


class CompanionLoop:
    """Runs the controller against one vehicle; `run()` returns a LoopResult.

    logger: an object with log_cycle(record dict) (McapLogger) or None. status: a callable taking
    the CycleRecord every cycle (the live status line, session.per_cycle hooks), or None.
    stop(): ends the run at the next cycle.
    """

    def __init__(self, cfg, link, *, lockstep: bool, seed: int | None = None, logger=None,
                 status=None, duration: float | None = None, land_at_end: bool = True,
                 preflight=None):
        self.cfg = cfg
        self.link = link
        self.lockstep = lockstep
        self.logger = logger
        self.status = status
        self.duration = cfg.scenario.duration if duration is None else duration
        self.land_at_end = land_at_end
        self.preflight = preflight   # preflight(link) -> its facts, before arming; raises VehicleRefused
        self._preflight_facts = None
        # real time on planner.realtime_threads: a parallel step waits for its slowest thread, on
        # a shared machine for a core that another process holds (docs/results.md, "Real time under load")
        realtime_threads = None if lockstep else (cfg.planner.realtime_threads or None)
        self.planner = Planner(cfg, seed=seed, threads=realtime_threads)
        self.dt = cfg.planner.dt
        self.hover = cfg.vehicle.m * cfg.vehicle.g
        self._stop = threading.Event()
        self._prev_seq = None
        self._plan_s = collections.deque(maxlen=25)   # recent planning times (latency estimate)
        self._last_cmd = np.zeros(4)                  # [f, eta_d] the vehicle is flying now
        self._history = collections.deque([self._last_cmd], maxlen=HISTORY)  # sent, newest last
        self._t_last = None                           # vehicle stamp of the last state used
        self._t0 = math.nan                           # the vehicle stamp the run's time counts from
        self._last_yaw = 0.0                          # of the last finite state (safe action)
        self.budget = CycleBudget(cfg.planner)        # real time: the reserve after scoring
        self._wake = (0.0, 0.0, 0.0)                  # real time: (monotonic, thread cpu, late s)
        self._prev_log_ms = 0.0                       # the last record's building and hand-off
        self._fit_blocks = len(self.planner.block_order)   # planner.auto_k: the calibration's fit
        # real time: tell the log's writer (McapLogger.pace) when this thread sleeps
        self._pace = None if lockstep else getattr(logger, "pace", None)
        self.goals = RunTimeGoals(cfg, link, lockstep)
        self.mode_name = dialect_for(cfg.link.autopilot).mode_name
        self._engaged = None       # the heartbeat count when the vehicle became the companion's
        self._yielded_at = None    # the heartbeat count at a takeover while it lasts ("wait")
        self._resuming = None      # (event, start, future) of the reference of a hand-back
        self._silent = threading.Event()   # nothing more may be sent (the pilot has the vehicle)
        self.output = Output(cfg, link, lockstep, self._stop, self._silent)
        self.escalation = Escalation(cfg)
        self.battery = BatteryMeter()
        self.levels = BatteryLevels(cfg.safety)
        self._home = None          # the run's start: where safety.battery_return goes back to
        # disturbance.enabled: the unmodelled acceleration the planner's model adds
        self.disturbance = DisturbanceEstimator(cfg) if cfg.disturbance.enabled else None
        search = getattr(self.planner.reference, "search", None)
        self.guide = search.summary() if search is not None else None
        self._fence_to_log = None   # the fence in force, for the first planned cycle's record
        self._breached = False      # a fence breach was acted on (once)
        self.result: LoopResult | None = None   # the run's, from run() on

    def refusal(self) -> str | None:
        """Why the scenario's own goal must not be flown (its guide found no path), or None."""
        return run_goals.unplannable(self.planner.reference)

    def stop(self):
        self._stop.set()

    # ---------------------------------------------------------------- the run

    def run(self) -> LoopResult:
        # kept where the session finds it when the run ends in an error (its summary says so)
        res = self.result = LoopResult(guide=self.guide)
        if self.refusal():   # never a straight line into the wall: nothing is sent, nothing armed
            raise GuideRefused(f"the scenario's goal is refused: {self.refusal()}")
        if self.lockstep:
            return self._run(res)
        # the control thread first, then anything it starts (numba's workers) at the priority
        with realtime_priority(self.cfg.planner.realtime_nice) as granted:
            if granted["refused"]:
                print(f"twdrone: {granted['refused']}", file=sys.stderr, flush=True)
            res.realtime = {"priority": granted}
            try:
                return self._run(res)
            finally:
                res.realtime.update(self.budget.summary(), deadlines_skipped=res.deadlines_skipped)

    def _run(self, res: LoopResult) -> LoopResult:
        # compile before arming (the vehicle's setpoint timeout is wall time); in real time also
        # time a few steps: how many samples this machine scores in a cycle, said up front
        if self.lockstep:
            self.planner.warmup()
        else:
            self.planner.warmup(CALIBRATION_STEPS)
            res.realtime["calibration"] = measured = calibration(self.planner)
            if measured is not None:
                auto_k = self.cfg.planner.auto_k
                print(f"twdrone: {calibration_text(measured, self.dt, auto_k)}", file=sys.stderr,
                      flush=True)
                if auto_k:   # K is a ceiling: at most what fits a cycle here
                    self.planner.max_blocks = self._fit_blocks = measured["fit_blocks"]
                    measured["auto_k_samples"] = min(self.planner.K, measured["fit_blocks"] * LANES)
        self.link.set_reported_goal(self.goals.goal)
        self.link.wait_heartbeat()
        first = self._first_state()
        self._last_yaw = float(first.x[3])
        self._home = vec(first.x[0:3])
        if self._stop.is_set():  # stopped (Ctrl-C) while connecting: never arm
            res.stopped_by = "stopped"
            return res
        if self.preflight is not None:   # `twdrone run`: the checks of `twdrone check`
            self._preflight_facts = self.preflight(self.link)
        battery = self.link.refresh_battery()
        if battery is not None and self.lockstep:   # a reading per cycle, not per wall second
            self.link.request_battery_rate(1.0 / self.dt)
        if refused := self._battery_refusal(battery):
            print(f"twdrone: {refused}: refusing to arm", file=sys.stderr)
            self.link.send_statustext(f"twdrone: {refused}", warning=True)
            res.stopped_by = f"refused to arm: {refused}"
            return res
        if refused := self._fence_in_force(first, res):
            print(f"twdrone: {refused}: refusing to arm", file=sys.stderr)
            res.stopped_by = f"refused to arm: {refused}"
            return res
        for change in self.link.prepare_autopilot():  # auto-disarm would stop a driving vehicle
            print(f"twdrone: autopilot parameter {change}", file=sys.stderr)
        att_thread = None
        if self.output.torque and not self.lockstep:
            # the torque stream must already run when offboard is asked for (the PX4 rule)
            with self.output.setpoint_lock:
                self.output.setpoint = (0.0, np.array([first.x[3], 0.0, 0.0]))
            att_thread = threading.Thread(target=self.output.torque_loop, name="attitude", daemon=True)
            att_thread.start()
        try:
            self._enter_offboard(first)
            self._engaged = self._heartbeats()
            # the control thread alone, once the threads the run needs are started (priority.py)
            with fifo_priority(0 if self.lockstep else self.cfg.planner.realtime_fifo) as fifo:
                if fifo["fifo_refused"]:
                    print(f"twdrone: {fifo['fifo_refused']}", file=sys.stderr, flush=True)
                if res.realtime is not None:
                    res.realtime["priority"].update(fifo)
                self._cycles(res)
        finally:
            self._stop.set()
            self.goals.close()
            res.references_failed = self.goals.references_failed
            if att_thread is not None:
                att_thread.join(timeout=1.0)
                if res.realtime is not None:   # how late the states the torque acted on were
                    res.realtime["torque_state_age_ms"] = self.output.age_summary()
            res.yielded = self._yielded_at is not None
            self.battery.add(self.link.refresh_battery(), self._t_last)   # the run's end reading
            res.battery = self.battery.summary()
            if res.battery is not None:
                res.battery.update(self.levels.summary())
            if self.land_at_end and not res.yielded:   # never land a vehicle the pilot holds
                res.stop_report = self.link.land_and_disarm()
        return res

    def _battery_refusal(self, sample) -> str | None:
        """Why the battery forbids arming (below safety.min_battery_start), or None."""
        least = self.cfg.safety.min_battery_start
        if sample is None or sample.remaining is None:
            if least > 0:
                print("twdrone: the vehicle reports no battery charge: safety.min_battery_start "
                      "is not checked", file=sys.stderr)
            return None
        if sample.remaining < least:
            return (f"battery at {100 * sample.remaining:.0f} %, below safety.min_battery_start "
                    f"= {100 * least:.0f} %")
        return None

    def _fence_in_force(self, first, res) -> str | None:
        """The fence in force (control/fence.py: the autopilot's geofence read, home where the
        vehicle stands now), set on the planner; why the scenario cannot be flown in it, or None."""
        read = getattr(self._preflight_facts, "geofence", None) or {}
        fence, refused = run_fence.put_in_force(   # what the preflight read is not asked again
            self.planner, self.cfg, lambda name: read[name] if name in read else self.link.read_param(name),
            first.x[0:3])
        search = getattr(self.planner.reference, "search", None)
        self.guide = res.guide = search.summary() if search is not None else None
        if fence.active:
            res.fence = fence.describe()
            self._fence_to_log = FenceRecord(**res.fence)
        return refused

    def _first_state(self):
        if self.lockstep:
            self.link.request_state()
        else:
            self.link.request_rates()
        timeout = FIRST_STATE_TIMEOUT_S if self.lockstep else max(2.0, self.cfg.link.heartbeat_timeout)
        try:
            sample = self.link.wait_state_after(None, timeout=timeout)
        except LinkTimeout:
            raise LinkError(f"no telemetry (ODOMETRY, or LOCAL_POSITION_NED + ATTITUDE) from system "
                            f"{self.cfg.link.system_id} on {self.cfg.link.connection} within "
                            f"{timeout:.0f} s: refusing to arm") from None
        if not sample.valid:
            raise LinkError("the vehicle's telemetry is not finite (NaN/inf): refusing to arm")
        return sample

    def _enter_offboard(self, first):
        level = np.array([first.x[3], 0.0, 0.0])
        self._last_cmd = np.array([0.0, *level])
        self._history.append(self._last_cmd)

        def idle():
            _, self._t_last = self.output.fly(0.0, level, first.x, first.t_vehicle)
            if self.output.torque and not self.lockstep:
                # the torque thread streams, but start_offboard wants a setpoint sent by its
                # caller right before each command (a stalled torque thread may not have had
                # its turn yet): no torque at no thrust, the vehicle not yet armed
                self.link.send_torque(np.zeros(3), 0.0, int(first.t_vehicle * 1e3))

        self.link.start_offboard(idle, keepalive=not self.lockstep)

    def _heartbeats(self) -> int:
        status = self.link.vehicle_status()
        return 0 if status is None else status.heartbeats

    def _cycles(self, res: LoopResult):
        n_cycles = int(round(self.duration / self.dt))
        deadline = time.monotonic()
        sample = self.link.latest_state()
        self._t_last = sample.t_vehicle
        self._t0 = res.t_vehicle_start = sample.t_vehicle
        step = 0
        while step < n_cycles and not self._stop.is_set():
            if self.lockstep:
                if step > 0:
                    sample = self.link.wait_state_after(self._t_last, timeout=LOCKSTEP_STEP_TIMEOUT_S)
                now = step * self.dt   # the escalation's clock: a lockstep cycle is dt of vehicle time
            else:
                now = sleep_until(deadline)
                self._wake = (now, time.thread_time(), now - deadline)
                res.jitter_ms.append(1e3 * (now - deadline))
                sample = self.link.latest_state()
            t_wall = time.time()
            status = self.link.vehicle_status()
            problem = self._check(sample, now, status)
            reading = self.link.battery()
            self.battery.add(reading, sample.t_vehicle)
            lost = False
            if self._yielded_at is not None:    # link.on_takeover = "wait": the pilot has it
                record = self._yielded_cycle(step, sample, problem, status, t_wall, deadline, res)
                self.escalation.good()
            elif why := decisions.takeover(status, self._engaged, self.mode_name):
                event = self._event(res, "takeover", why, t_wall, status)
                res.stopped_by = why
                self._yielded_at = status.heartbeats
                if self.cfg.link.on_takeover == "exit":
                    self._silent.set()   # the torque thread stops too
                    self._log(self._silent_cycle(step, sample, t_wall, event))
                    break
                record = self._standby_cycle(step, sample, t_wall, event)
            elif not (problem or self._breached) and (
                    why := decisions.fence_breach(sample.x, self.planner.fence)):
                record, lost = self._fence_breach(step, sample, why, t_wall, deadline, res)
            elif problem:
                record = self._safe_cycle(step, sample, problem, t_wall)
                ended = self.escalation.bad(now, problem)
                if ended is not None:   # this cycle still counts: it was sent and logged
                    kind, res.stopped_by = ended
                    record.event = self._event(res, kind, res.stopped_by, t_wall)
                    lost = True
            else:
                self.escalation.good()
                record = self._plan_cycle(step, sample, t_wall, deadline, res)
                if why := self.escalation.planned(record.planner.overrun):
                    res.stopped_by = why
                    record.event = self._event(res, "overruns", why, t_wall)
                    lost = True
                else:
                    lost = self._battery_action(sample, reading, record, res, t_wall)
            record.battery = BatteryRecord.of(reading)
            t_log = time.perf_counter()
            self._log(record)
            self._prev_log_ms = 1e3 * (time.perf_counter() - t_log)
            if lost:
                break
            step += 1
            deadline += self.dt
            if not self.lockstep:
                deadline = self._next_deadline(deadline, time.monotonic(), res)
            if self._pace is not None:   # the log's writer encodes while this thread sleeps
                self._pace(deadline - time.monotonic())
        if self._pace is not None:
            self._pace(math.inf)   # the cycles are over: the writer need not wait any more
        res.bad_fraction_max = self.escalation.bad_fraction_max
        res.overruns_in_a_row_max = self.escalation.overruns_in_a_row_max
        if self._stop.is_set() and res.stopped_by == "duration":
            res.stopped_by = "stopped"
        if self.goals.home is not None and res.stopped_by == "duration":
            res.stopped_by = "duration (on the way back to the start: low battery)"

    # ---------------------------------------------------------------- yield and escalation

    def _event(self, res, kind, text, t_wall, status=None) -> EventRecord:
        mode = None if status is None else self.mode_name(status.custom_mode)
        event = EventRecord(kind=kind, text=text, mode=mode, t_wall=t_wall)
        res.events.append(event)
        if kind in ("takeover", "resume", "battery_return", "battery_land"):
            print(f"twdrone: resumed ({text})" if kind == "resume" else f"twdrone: {text}",
                  file=sys.stderr, flush=True)
        return event

    def _battery_action(self, sample, reading, record, res, t_wall) -> bool:
        """safety.battery_return / battery_land on a planned cycle (battery_levels.py); True when
        the run ends here: landing where it is, or back at the start."""
        home = self.goals.home
        if home is not None and np.array_equal(self.goals.goal, home) \
                and goal_reached(sample.x, home)[0]:
            res.stopped_by = "battery return: back at the start"
            return True
        level = self.levels.update(reading, sample.t_vehicle)
        if level is None and self.goals.home_refused is None:
            return False
        charge = ("battery" if reading is None or reading.remaining is None
                  else f"battery {100 * reading.remaining:.0f} %")
        if level is not None and level != LAND:
            text = f"{charge}: returning to the start"
            record.event = self._event(res, "battery_return", text, t_wall)
            self.link.send_statustext(f"twdrone: {text}", warning=True)
            self.goals.go_home(self._home, record.state.vector(), self.planner.obstacles)
            return False
        why = "" if level == LAND else f" (no way back: {self.goals.home_refused})"
        res.stopped_by = f"{charge}: landing where it is{why}"
        record.event = self._event(res, "battery_land", res.stopped_by, t_wall)
        self.link.send_statustext(f"twdrone: {charge}: landing", warning=True)
        return True

    def _silent_cycle(self, step, sample, t_wall, event) -> CycleRecord:
        """The cycle of a takeover with link.on_takeover = "exit": nothing is sent."""
        x = sample.x if np.all(np.isfinite(sample.x)) else None
        return CycleRecord(cycle=step, t_sim=_finite_or_none(sample.t_vehicle), t_wall=t_wall,
                           state=StateRecord.of(x) if x is not None else StateRecord.unknown(),
                           command=None, safety=decisions.YIELDED, event=event)

    def _standby_cycle(self, step, sample, t_wall, event=None) -> CycleRecord:
        """While the pilot has the vehicle ("wait"): the safe action's setpoint, which keeps the
        offboard signal live (PX4 refuses a switch back to Offboard without it) and which the
        autopilot ignores in any other mode."""
        record = self._safe_cycle(step, sample, decisions.YIELDED, t_wall)
        record.event = event
        return record

    def _yielded_cycle(self, step, sample, problem, status, t_wall, deadline, res) -> CycleRecord:
        """A cycle while yielded ("wait"): standby until the pilot hands the vehicle back on
        fresh telemetry; then the reference from here to the goal is built (off this thread in
        real time, standby meanwhile) and the planner starts afresh on it."""
        if self._resuming is None:
            if problem or not decisions.handed_back(status, self._yielded_at):
                return self._standby_cycle(step, sample, t_wall)
            start = vec(sample.x[0:3])
            self._resuming = (start, self.goals.build_to_goal(start, self.planner.obstacles,
                                                              self.planner.fence))
        start, future = self._resuming
        if problem or not (self.lockstep or future.done()):
            return self._standby_cycle(step, sample, t_wall)
        self._resuming = None
        try:
            reference = future.result()
        except Exception as exc:  # noqa: BLE001 - stays yielded, and says so
            self.link.send_statustext(f"resume failed: {type(exc).__name__}", warning=True)
            return self._standby_cycle(step, sample, t_wall)
        event = self._event(res, "resume", f"handed back: mode {self.mode_name(status.custom_mode)}",
                            t_wall, status)
        self.planner.reset_warm_start()   # a fresh plan: nothing of the plan before the takeover
        self._prev_seq = None
        self.escalation.reset()
        self._yielded_at = None
        self._engaged = status.heartbeats
        res.stopped_by = "duration"
        record = self._plan_cycle(step, sample, t_wall, deadline, res, resume=(start, reference))
        record.event = event
        return record

    def _fence_breach(self, step, sample, why, t_wall, deadline, res):
        """(record, ends the run) of a breach: safety.fence_breach "land" ends the run (land and
        disarm); "hold" plans on to the ground below where the vehicle is (a reference change,
        replayed)."""
        self._breached = True
        action = self.cfg.safety.fence_breach
        res.stopped_by = f"fence breach: {why}: {action}"
        self.link.send_statustext(f"fence breach: {why}: {action}", warning=True)
        print(f"twdrone: {res.stopped_by}", file=sys.stderr, flush=True)
        if action == "land":
            record = self._safe_cycle(step, sample, "fence breach", t_wall)
        else:
            start = vec(sample.x[0:3])
            self.goals.goal = self.goals.wanted = np.array([start[0], start[1], 0.0])
            self.link.set_reported_goal(self.goals.goal)
            reference = run_goals.reference_to(list(self.goals.goal), start, 0.0, self.cfg,
                                               self.planner.obstacles, self.planner.fence)
            record = self._plan_cycle(step, sample, t_wall, deadline, res, resume=(start, reference))
        record.event = self._event(res, "fence_breach", res.stopped_by, t_wall)
        return record, action == "land"

    def _check(self, sample, now, status=None) -> str | None:
        age = None if self.lockstep else now - sample.t_received
        return decisions.safety_problem(sample.valid, sample.x, age, self.cfg.link.telemetry_timeout,
                                        None if status is None else status.estimator_ok)

    def _plan_cycle(self, step, sample, t_wall, deadline, res, resume=None) -> CycleRecord:
        """resume: (start, reference) of a hand-back: flown from this cycle's t_plan on (a goal
        whose reference is ready this cycle still wins: it is set after)."""
        self._last_yaw = float(sample.x[3])
        estimate, dist = None, None
        if self.disturbance is not None:   # from the interval the telemetry just closed
            estimate = self.disturbance.update(sample.x, sample.t_vehicle)
            dist = self.disturbance.vector()
        x, delay = self._compensate_latency(sample, dist)
        t_plan = sample.t_vehicle - self._t0 + delay
        resumed = None
        if resume is not None:
            start, reference = resume
            self.planner.set_reference(reference.start_at(t_plan))
            resumed = ReferenceChange(start=start, goal=vec(self.goals.goal), t0=t_plan)
        goals, reference_change = self.goals.take(x, t_plan, self.planner)
        reference_change = reference_change or resumed
        crc = self.planner.warm_start_crc()
        plan_deadline, reserve = None, 0.0
        t_pre = time.monotonic()
        if not self.lockstep and self.cfg.planner.anytime:
            # anytime planning: stop scoring so the command still goes out before the next cycle
            reserve = self.budget.reserve()
            plan_deadline = time.perf_counter() + (deadline + self.dt - reserve - t_pre)
        plan = self.planner.plan(x, t_plan, step, deadline=plan_deadline, disturbance=dist)
        self._plan_s.append(plan.stats["plan_ms"] * 1e-3)
        # an overrun counts also on the first plan, which has no previous plan to send instead
        t_planned = time.monotonic()
        overrun, late = decisions.overrun_shift(self.lockstep, t_planned, deadline, self.dt,
                                                self._prev_seq)
        u = decisions.sent_input(plan.u, self._prev_seq, late)
        self._prev_seq = plan.u_seq
        f, eta_d = float(u[0]), u[1:4].copy()
        tau, self._t_last = self.output.fly(f, eta_d, sample.x, sample.t_vehicle)
        timing = None if self.lockstep else self._timing(plan.stats, t_pre, t_planned, reserve,
                                                         overrun)
        self._last_cmd = np.array([f, *eta_d])
        self._history.append(self._last_cmd)
        if self.disturbance is not None:
            self.disturbance.sent(self._last_cmd)
        ref = self.planner.reference.sample([t_plan])[0]
        s = plan.stats
        return CycleRecord(
            cycle=step, t_sim=sample.t_vehicle, t_wall=t_wall, t_plan=t_plan,
            state=StateRecord.of(x), measured=StateRecord.of(sample.x) if delay else None,
            latency_s=delay, reference=ReferenceRecord(xi_d=vec(ref[0:3]), xi_dot_d=vec(ref[3:6])),
            mode=MODE_NAMES[plan.mode], input_space=SPACE_NAMES[plan.space],
            command=self.output.command_record(f, eta_d, tau),
            planner=PlannerStats(min_cost=s["min_cost"], mean_cost=s["mean_cost"], ess=s["ess"],
                                 lambda_=s["lambda"], collide_frac=s["collide_frac"],
                                 plan_ms=s["plan_ms"], aux_weight=s["aux_weight"],
                                 blocks_used=s["blocks_used"], samples_used=s["samples_used"],
                                 overrun=bool(overrun), late=late, cost_terms=s["cost_terms"],
                                 contact_cooled=s["contact_cooled"]),
            plan=PlanRecord(positions=plan.trajectory.round(4).tolist()),
            replay=ReplayKey(seed=self.planner.seed, step=step, u_prev_crc=crc),
            goals=goals, reference_change=reference_change, fence=self._take_fence_record(),
            disturbance=estimate, timing=timing)

    def _timing(self, stats, t_pre, t_planned, reserve, overrun) -> TimingRecord:
        """A real-time planned cycle's TimingRecord, once its command is sent (the budget is fed
        first: _budget_after)."""
        t_sent = time.monotonic()
        send = t_sent - t_planned
        self._budget_after(1e-3 * stats["after_ms"] + send, overrun, t_sent)
        woke, cpu0, late = self._wake
        r = lambda v: round(v, 3)   # noqa: E731 - ms to the microsecond
        return TimingRecord(wake_late=r(1e3 * late), pre=r(1e3 * (t_pre - woke)),
                            prep=r(stats["prep_ms"]), score=r(stats["score_ms"]),
                            after=r(stats["after_ms"]), send=r(1e3 * send),
                            busy=r(1e3 * (t_sent - woke)), cpu=r(1e3 * (time.thread_time() - cpu0)),
                            reserve=r(1e3 * reserve), prev_log=r(self._prev_log_ms))

    def _next_deadline(self, deadline: float, now: float, res: LoopResult) -> float:
        """The next cycle's deadline, on the grid: `deadline` unless it has gone by. With
        planner.resume_on_grid a cycle that ended after it is followed at the next one ahead: a
        cycle begun late has less of its period and overruns in turn (measured on an emulated
        slow machine: streaks of 25 such cycles, each woken 5-17 ms "late" by the one before,
        ended runs); the vehicle flies the late cycle's shifted plan meanwhile. Without it, the
        next cycle starts at once unless a whole period has gone by too."""
        behind = now - deadline
        if behind <= 0.0 or (not self.cfg.planner.resume_on_grid and behind <= self.dt):
            return deadline
        missed = int(behind // self.dt) + (1 if self.cfg.planner.resume_on_grid else 0)
        res.deadlines_skipped += missed
        return deadline + missed * self.dt

    def _budget_after(self, after_s, overrun, now):
        """The budget learns what the work after scoring took; with planner.auto_k the next
        cycle's ceiling follows the overrun or not; persistent overruns are said."""
        self.budget.after_scoring(after_s)
        if self.cfg.planner.auto_k:   # a saturated machine plans with fewer samples
            p = self.planner
            p.max_blocks = self.budget.adapt_ceiling(overrun, p.max_blocks, p.min_blocks,
                                                     self._fit_blocks, ANYTIME_CHUNK)
        if warning := self.budget.overrun_warning(overrun, now):
            print(f"twdrone: {warning}", file=sys.stderr, flush=True)
            self.link.send_statustext("twdrone: planner overruns persist", warning=True)

    def _take_fence_record(self):
        record, self._fence_to_log = self._fence_to_log, None
        return record

    def _compensate_latency(self, sample, dist=None):
        """Plan from the state the command acts on (decisions.latency_delay after the measured
        one), predicted with the planner's own model F under the commands already sent."""
        delay = decisions.latency_delay(self.cfg, self.lockstep, time.monotonic() - sample.t_received,
                                        self._plan_s)
        if delay == 0.0:
            return sample.x, 0.0
        return predict_through(sample.x, self._history, delay, self.cfg, dist), delay

    def _safe_cycle(self, step, sample, problem, t_wall) -> CycleRecord:
        if self.disturbance is not None:   # kept, not updated: no interval to judge
            self.disturbance.invalidate()
        x = sample.x if np.all(np.isfinite(sample.x)) else None
        if math.isfinite(sample.x[3]):
            self._last_yaw = float(sample.x[3])
        f, eta_d = decisions.safe_command(self._last_yaw, self.hover)
        tau, self._t_last = self.output.fly(f, eta_d, x, sample.t_vehicle)
        self._history.append(np.array([f, *eta_d]))
        if self.disturbance is not None:
            self.disturbance.sent(self._history[-1])
        return CycleRecord(cycle=step, t_sim=_finite_or_none(sample.t_vehicle), t_wall=t_wall,
                           state=StateRecord.of(x) if x is not None else StateRecord.unknown(),
                           command=self.output.command_record(f, eta_d, tau), safety=problem)

    def _log(self, record: CycleRecord):
        if self.logger is not None:
            self.logger.log_cycle(record.to_dict())
        if self.status is not None:
            self.status(record)


def _finite_or_none(v):
    return float(v) if v is not None and math.isfinite(v) else None
