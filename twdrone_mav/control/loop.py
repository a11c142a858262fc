"""The companion's control loop (docs/design.md 1): telemetry -> mode selector + MPPI -> setpoints.

One cycle every planner.dt on a drift-free schedule (next deadline = previous + dt). MAVLink is
read by the link's own thread and logging runs on the logger's thread, so a cycle only computes.
Lockstep (bundled SITL): each cycle waits for the telemetry of the previous setpoint, so the run
is deterministic and as fast as the planner allows. Real time: the cycle plans on the latest
telemetry; a step that ends after the next deadline is an overrun: the previous plan is sent,
shifted by the cycles that went by, and the late solution still becomes the warm start.

This module only wires; each rule lives beside its tests:

- the run's phases (arming, engaged, yielded, resuming, ending) and what a cycle does in each:
  phases.py; a takeover (another mode, disarmed, PX4's RC kill) is yielded to at once, never
  taken back, never landed (link.on_takeover "exit" or "wait" for a hand-back);
- before the first cycle (compile, calibrate, preflight, battery and fence refusals, parameters,
  mode switch and arm): arming.py; a stop() before arming returns without arming;
- the cycle itself (disturbance estimate, latency prediction through the commands sent,
  plan, the command sent): cycle.py, the same for the in-process harness and replay;
- safety (bad telemetry: the safe action, a level gentle descent; when it lasts, a flapping
  link or overruns in a row end the run): decisions.py and escalation.py;
- goals at run time (taken each planned cycle, built off this thread, refused with a
  STATUSTEXT): goals.py, runtime_goals.py; the scenario's goal with no path raises GuideRefused
  before anything is sent;
- battery return and land: battery_levels.py; the fence and its breach: fence.py;
- real time (budget, anytime scoring, auto_k, where each cycle's time went): pacing.py,
  budget.py, priority.py; output (attitude or torque, thrust as f / model.thrust_scale):
  output.py;
- after the last cycle: the companion's own set-down (set_down.py), then land and disarm unless
  the pilot has it, the autopilot's parameters put back, a crash seen (ending.py).

Each cycle makes one CycleRecord (cycle_records.py), for the logger and the per-cycle hook."""
from __future__ import annotations

import collections
import logging
import math
import threading
import time

import numpy as np

from ..errors import GuideRefused
from ..evidence.record import BatteryRecord, CycleRecord, EventRecord, ReferenceChange, vec
from ..link.dialect import dialect_for
from ..planner.planner import Planner
from . import (arming, cycle_records, decisions, ending, goals as run_goals, phases, safety_actions,
               set_down)
from .battery import BatteryMeter, pack_capacity
from .battery_levels import BatteryLevels
from .cycle import ControlCycle
from .disturbance import DisturbanceEstimator
from .escalation import Escalation
from .handback import HandBack
from .heap import HeapWatch
from .output import LOCKSTEP_STEP_TIMEOUT_S, Output, sleep_until
from .pacing import Pacing, next_deadline
from .phases import Action, Phase
from .priority import fifo_priority, realtime_priority
from .result import LoopResult
from .runtime_goals import RunTimeGoals

log = logging.getLogger(__name__)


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
        self.duration = cfg.scenario.duration if duration is None else (duration or math.inf)   # 0: until stopped
        self.land_at_end = land_at_end
        self.preflight = preflight   # preflight(link) -> its facts, before arming; raises VehicleRefused
        # real time on planner.realtime_threads: a parallel step waits for its slowest thread, on
        # a shared machine for a core that another process holds (docs/results.md, "Real time under load")
        with run_goals.said_if_slow(cfg.scenario.goal):   # the guide's search for the scenario's goal
            self.planner = Planner(cfg, seed=seed, threads=None if lockstep else (cfg.planner.realtime_threads or None))
        self.dt, self.hover = cfg.planner.dt, cfg.vehicle.m * cfg.vehicle.g
        self._stop, self._abort = threading.Event(), threading.Event()   # abort: a second stop
        self._escalated = None            # the event kind of bad telemetry or overruns that ended it
        self._step, self._deadline, self._first = 0, 0.0, None   # the cycles' schedule
        self._engaged_at = None   # time.monotonic() when the vehicle became the companion's
        # disturbance.enabled: the unmodelled acceleration the planner's model adds
        self.cycle = ControlCycle(self.planner, cfg, DisturbanceEstimator(cfg) if cfg.disturbance.enabled
                                  else None, background=not lockstep, say=link.send_statustext)
        self._plan_s = collections.deque(maxlen=25)   # recent planning times (latency estimate)
        self.t_last = None                            # vehicle stamp of the last state used
        self._t0 = math.nan                           # the vehicle stamp the run's time counts from
        self._last_yaw, self._airborne = 0.0, False   # of the last planned state (safe action)
        self.pacing = Pacing(cfg.planner, self.planner, link)   # real time: budget, timing
        # real time: tell the log's writer (McapLogger.pace) when this thread sleeps
        self._pace = None if lockstep else getattr(logger, "pace", None)
        self.goals = RunTimeGoals(cfg, link, lockstep, on_leg=getattr(logger, "roll", None)
                                  if cfg.log.segment_on_goal else None)
        self.mode_name = dialect_for(cfg.link.autopilot).mode_name
        self.phase = phases.RunPhase()
        self.next_reference = None   # (start, reference, purpose) for the next planned cycle
        self.handback = HandBack(self.goals, self.planner, link, lockstep)
        self._silent = threading.Event()   # nothing more may be sent (the pilot has the vehicle)
        self.output = Output(cfg, link, lockstep, self._stop, self._silent)
        self.escalation, self.heap = Escalation(cfg), HeapWatch()   # heap: gc in real time
        self.battery, self.levels = BatteryMeter(), BatteryLevels(cfg.safety)
        self.home = None          # the run's start: safety.battery_return's way back
        search = getattr(self.planner.reference, "search", None)
        self.guide = search.summary() if search is not None else None
        self._fence_to_log = None   # the fence in force, for the first planned cycle's record
        self.result: LoopResult | None = None   # the run's, from run() on

    @property
    def disturbance(self):
        return self.cycle.disturbance

    def refusal(self) -> str | None:
        """Why the scenario's own goal must not be flown (its guide found no path), or None."""
        return run_goals.unplannable(self.planner.reference)

    def stop(self):
        if self.phase.phase is Phase.ENDING:   # a second stop: give the landing to the autopilot
            self._abort.set()
        self._stop.set()

    def stopping(self) -> bool:
        return self._stop.is_set()

    def aborted(self) -> bool:   # a second stop, during the set-down
        return self._abort.is_set()

    def first_seen(self, first):
        """Before arming: the safe action's heading, the battery return's home, the pack's capacity."""
        self._last_yaw, self.home = float(first.x[3]), vec(first.x[0:3])
        self.battery.capacity = pack_capacity(self.link, self.cfg.link.autopilot)

    def fence_set(self, record):
        """The fence in force (a FenceRecord or None), logged with the first planned cycle."""
        self._fence_to_log = record

    def _fence_record(self):
        record, self._fence_to_log = self._fence_to_log, None
        return record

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
                log.info("twdrone: %s", granted["refused"])
            res.realtime = {"priority": granted}
            try:
                return self._run(res)
            finally:
                res.realtime.update(self.pacing.summary(), deadlines_skipped=res.deadlines_skipped)

    def _run(self, res: LoopResult) -> LoopResult:
        first = arming.prepare(self, res)
        if first is None:   # stopped while connecting, or refused: nothing was armed
            return res
        att_thread = arming.torque_thread(self.output, first, self.lockstep)
        self.t_last = first.t_vehicle   # the end's battery reading, should arming fail
        try:
            self.t_last = arming.enter_offboard(self.link, self.output, self.cycle, first,
                                                self.lockstep)
            status, self._engaged_at = self.link.vehicle_status(), time.monotonic()
            self.phase = phases.engaged(self.phase, 0 if status is None else status.heartbeats)
            # the control thread alone, once the threads the run needs are started (priority.py)
            with fifo_priority(0 if self.lockstep else self.cfg.planner.realtime_fifo) as fifo:
                if fifo["fifo_refused"]:
                    log.info("twdrone: %s", fifo["fifo_refused"])
                if res.realtime is not None:
                    res.realtime["priority"].update(fifo)
                self._mission(res)
        finally:
            self.phase = phases.ending(self.phase)
            ending.finish(self, res, att_thread)
            self.phase = phases.ended(self.phase)
        return res

    def run_cycles(self, res: LoopResult, n_cycles: int, until=None) -> bool:
        """Run cycles on the drift-free schedule until n_cycles more are done, the run is
        stopped (during the set-down: aborted), a cycle ends it (returns True) or until(sample,
        status) says the cycles are over."""
        ending_now = self.phase.phase is Phase.ENDING
        stop = self._abort if ending_now else self._stop
        for _ in range(n_cycles):
            if stop.is_set():
                return False
            if self.lockstep:
                sample = self.link.wait_state_after(self.t_last, timeout=LOCKSTEP_STEP_TIMEOUT_S) \
                    if self._step > 0 else self._first
                now = self._step * self.dt   # the escalation's clock: a lockstep cycle is dt of vehicle time
            else:
                now = sleep_until(self._deadline)
                res.jitter_ms.add(self.pacing.woke(now, self._deadline))
                sample = self.link.latest_state()
            t_wall = time.time()
            status = self.link.vehicle_status()
            problem = self._check(sample, now, status)
            reading = self.link.battery()
            self.battery.add(reading, sample.t_vehicle)
            record, lost = self._one_cycle(self._step, sample, status, problem, reading, now,
                                           t_wall, self._deadline, res)
            if record is None:   # taken over, link.on_takeover = "exit": its cycle is logged
                return True
            record.battery = BatteryRecord.of(reading)
            t_log = time.perf_counter()
            self._log(record)
            self.pacing.prev_log_ms = 1e3 * (time.perf_counter() - t_log)
            if lost:
                return True
            self._step += 1
            self._deadline += self.dt
            if not self.lockstep:
                self._deadline, missed = next_deadline(self._deadline, time.monotonic(), self.dt,
                                                       self.cfg.planner.resume_on_grid)
                res.deadlines_skipped += missed
            if until is not None and until(sample, status):
                return False
            if self._pace is not None:   # the log's writer encodes while this thread sleeps
                self._pace(self._deadline - time.monotonic())
        return False

    def _mission(self, res: LoopResult):
        """The run's cycles, from its first telemetry for the duration (or until it ends)."""
        self._deadline = time.monotonic()
        sample = self._first = self.link.latest_state()
        self.t_last = sample.t_vehicle
        self._t0 = res.t_vehicle_start = sample.t_vehicle
        self._step = 0
        ended = self.run_cycles(res, ending.cycles_of(self.duration, self.dt))
        dead = self._escalated if ended else None
        res.stopped_by = ending.stop_reason(res.stopped_by, self._stop.is_set(),
                                            self.goals.home is not None)
        if ending.may_set_down(self.land_at_end and self.cfg.safety.set_down, self.phase) and (
                dead is None or dead in set_down.RECOVERABLE and set_down.recovered(self, res)):
            set_down.fly(self, res)
        if self._pace is not None:
            self._pace(math.inf)   # the cycles are over: the writer need not wait any more
        res.bad_fraction_max = self.escalation.bad_fraction_max
        res.overruns_in_a_row_max = self.escalation.overruns_in_a_row_max

    def _one_cycle(self, step, sample, status, problem, reading, now, t_wall, deadline, res):
        """(this cycle's record, whether it ends the run) by the phase's rule (phases.py); the
        record is None when the run ended silently on a takeover (logged here)."""
        action, why = phases.cycle_action(self.phase, lambda: decisions.takeover(
            status, self.phase.engaged_heartbeats, self.mode_name) or arming.intruder(
            self.link, self._engaged_at), problem, lambda: decisions.fence_breach(
            sample.x, self.planner.fence))
        if action is Action.STANDBY:    # link.on_takeover = "wait": the pilot has it
            self.escalation.good()
            return self.handback.cycle(self, step, sample, problem, status, t_wall, deadline, res), False
        if action is Action.TAKEOVER:
            event = self.event(res, "takeover", why, t_wall, status)
            res.stopped_by = why
            ending_now = self.phase.phase is Phase.ENDING   # a takeover then ends the run at once
            self.phase = phases.taken_over(self.phase, status.heartbeats,
                                           "exit" if ending_now else self.cfg.link.on_takeover)
            ending.restore_parameters(self.link, res)   # the pilot's autopilot, as it was
            if self.phase.phase is Phase.ENDING:   # "exit": nothing more is sent
                self._silent.set()   # the torque thread stops too
                self._log(cycle_records.unplanned(step, sample, t_wall, None, decisions.YIELDED,
                                                  event))
                return None, True
            return self.safe_cycle(step, sample, decisions.YIELDED, t_wall, event), False
        if action is Action.BREACH:
            return safety_actions.fence_breach(self, step, sample, why, t_wall, deadline, res)
        if action is Action.REST:   # set down: no thrust, level at its heading
            return self.safe_cycle(step, sample, decisions.AT_REST, t_wall, thrust=0.0), False
        if action is Action.SAFE:
            record = self.safe_cycle(step, sample, problem, t_wall)
            if self.phase.phase is Phase.ENDING:   # the end has its own time limit
                return record, False
            ended = self.escalation.bad(now, problem)
            if ended is None:
                return record, False
            kind, res.stopped_by = ended   # this cycle still counts: it was sent and logged
            record.event = self.event(res, kind, res.stopped_by, t_wall)
            self.link.send_statustext(f"twdrone: {res.stopped_by}", warning=True)
            self._escalated = kind
            return record, True
        self.escalation.good()
        record = self.plan_cycle(step, sample, t_wall, deadline)
        if why := self.escalation.planned(record.planner.overrun):
            res.stopped_by = why
            record.event = self.event(res, "overruns", why, t_wall)
            self._escalated = "overruns"
            return record, True
        if self.phase.phase is Phase.ENDING:   # being set down: the battery has had its say
            return record, False
        return record, safety_actions.battery_action(self, sample, reading, record, res, t_wall)

    def event(self, res, kind, text, t_wall, status=None) -> EventRecord:
        mode = None if status is None else self.mode_name(status.custom_mode)
        event = EventRecord(kind=kind, text=text, mode=mode, t_wall=t_wall)
        res.events.append(event)
        if kind in ("takeover", "resume", "battery_return", "battery_land"):
            log.info("twdrone: resumed (%s)" if kind == "resume" else "twdrone: %s", text)
        return event

    # ---------------------------------------------------------------- the cycles themselves

    def fit_to_plan(self, sample, status) -> bool:
        """Whether this telemetry could be planned on now (no safety problem)."""
        return self._check(sample, time.monotonic(), status) is None

    def _check(self, sample, now, status=None) -> str | None:
        age = None if self.lockstep else now - sample.t_received
        return decisions.safety_problem(sample.valid, sample.x, age, self.cfg.link.telemetry_timeout,
                                        None if status is None else status.estimator_ok)

    def plan_cycle(self, step, sample, t_wall, deadline, resume=None) -> CycleRecord:
        """One planned cycle (cycle.py's sequence). resume: (start, reference) of a hand-back or a
        breach's hold: flown from this cycle's t_plan on (a goal ready this cycle still wins)."""
        self._last_yaw, self._airborne = float(sample.x[3]), bool(sample.x[2] > decisions.OFF_GROUND_M)
        estimate, dist = self.cycle.estimate(sample.x, sample.t_vehicle)
        x, delay = self._compensate_latency(sample, dist)
        t_plan = sample.t_vehicle - self._t0 + delay
        resumed, purpose = None, None
        if resume is None and self.next_reference is not None:   # the set-down's spot
            *resume, purpose = self.next_reference
            self.next_reference = None
        if resume is not None:
            start, reference = resume
            self.planner.set_reference(reference.start_at(t_plan))
            resumed = ReferenceChange(start=start, goal=vec(self.goals.goal), t0=t_plan,
                                      purpose=purpose)
        goals, reference_change = self.goals.take(x, t_plan, self.planner)
        crc = self.planner.warm_start_crc()
        plan_deadline, reserve = None, 0.0
        t_pre = time.monotonic()
        if not self.lockstep and self.cfg.planner.anytime:
            # anytime planning: stop scoring so the command still goes out before the next cycle
            plan_deadline, reserve = self.pacing.plan_deadline(deadline, t_pre)
        sent = {}

        def late_of(prev_seq):
            # an overrun counts also on the first plan, which has no previous plan to send instead
            sent["t_planned"] = t_planned = time.monotonic()
            return decisions.overrun_shift(self.lockstep, t_planned, deadline, self.dt, prev_seq)

        def send(u):
            sent["tau"], self.t_last = self.output.fly(float(u[0]), u[1:4].copy(), sample.x,
                                                       sample.t_vehicle)

        result = self.cycle.plan(x, t_plan, step, dist=dist, deadline=plan_deadline, late_of=late_of, send=send,
                                 frames=self.link.take_range_frames(), measured=sample.x, t_measured=sample.t_vehicle)
        self._plan_s.append(result.plan.stats["plan_ms"] * 1e-3)
        timing = None if self.lockstep else self.pacing.timing(
            result.plan.stats, t_pre, sent["t_planned"], reserve, result.overrun)
        f, eta_d = float(result.u[0]), result.u[1:4].copy()
        return cycle_records.planned(
            step, sample, t_wall, x=x, delay=delay, t_plan=t_plan, result=result,
            reference_at=self.planner.reference.sample([t_plan])[0],
            command=self.output.command_record(f, eta_d, sent["tau"]), seed=self.planner.seed,
            crc=crc, goals=goals, reference_change=reference_change or resumed,
            fence=self._fence_record(), estimate=estimate, timing=timing)

    def _compensate_latency(self, sample, dist=None):
        """Plan from the state the command acts on (decisions.latency_delay after the measured
        one), predicted with the planner's own model F under the commands already sent."""
        delay = decisions.latency_delay(self.cfg, self.lockstep, time.monotonic() - sample.t_received,
                                        self._plan_s)
        return self.cycle.predicted(sample.x, delay, dist), delay

    def safe_cycle(self, step, sample, problem, t_wall, event=None, thrust=None) -> CycleRecord:
        """The safe action (level at the last known heading, a gentle descent), or while the
        pilot has the vehicle (problem YIELDED) the standby setpoint, which is the same; thrust:
        another (at rest: none)."""
        x = sample.x if np.all(np.isfinite(sample.x)) else None
        if math.isfinite(sample.x[3]):
            self._last_yaw = float(sample.x[3])
        f, eta_d = decisions.safe_command(self._last_yaw, self.hover)
        if thrust is None and problem in decisions.BLIND and self._airborne:   # the last plan saw more
            f, eta_d = self.cycle.blind_input(f, eta_d, decisions.BLIND_PLAN_CYCLES)
        f = f if thrust is None else thrust
        tau, self.t_last = self.output.fly(f, eta_d, x, sample.t_vehicle)
        self.cycle.held(np.array([f, *eta_d]))
        return cycle_records.unplanned(step, sample, t_wall,
                                       self.output.command_record(f, eta_d, tau), problem, event)

    def _log(self, record: CycleRecord):
        if self.logger is not None:
            self.logger.log_cycle(record.to_dict())
        if self.status is not None:
            self.status(record)
