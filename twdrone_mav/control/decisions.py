"""The control loop's decisions as pure functions (loop.py wires them; replay.py and the in-process
harness use the same ones, so a rule is written once and tested beside itself).

- safety: is this state fit to plan on (`safety_problem`), what the vehicle is told when it is
  not (`safe_command`), when bad telemetry ends the run (`telemetry_lost`);
- overrun: a real-time planning step that ends after the next deadline sends the previous
  plan shifted by the cycles that went by (`overrun_shift`, `sent_input`);
- latency: how far ahead of the measured state the command acts (`latency_delay`) and the state
  there under the commands already sent (`predict_through`);
- goals at run time: ignore, accept or refuse a requested goal (`judge_goal`);
- yield: the pilot (or anyone else) took the vehicle (`takeover`: another mode, the autopilot's
  own failsafe, disarmed, PX4's RC kill switch, or ArduCopter's in RC_CHANNELS) or handed it back
  (`handed_back`);
- fence: the vehicle outside the fence in force (`fence_breach`);
- escalation: bad telemetry over a sliding window (`bad_window_exceeded`) and overruns in a row
  (`overruns_exceeded`) end the run as lost telemetry does.
"""
from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..model.dynamics import INSTANT_ATTITUDE, predict_step
from ..planner.planner import attitude_transition
from . import goals as run_goals

NAN_STATE, STALE_TELEMETRY = "nan state", "stale telemetry"
BLIND = (NAN_STATE, STALE_TELEMETRY)   # telemetry gone: the state is not known at all
ESTIMATOR_BAD = "estimator bad"   # the autopilot says its estimate is unhealthy (SYS_STATUS AHRS)
YIELDED = "pilot in control"
AT_REST = "set down: at rest"   # a cycle's `safety` once the set-down has arrived (set_down.py)
KILLED = "RC kill switch engaged: motors off (HEARTBEAT: flight termination)"  # a cycle's `safety` while the companion has yielded the vehicle
SAFE_THRUST_FRACTION = 0.85   # of m g: level and descend slowly while telemetry is bad
TELEMETRY_LOST_S = 1.0        # bad telemetry this long ends the run (land, disarm)
# telemetry gone off the ground: the last plan's inputs flown open loop this many cycles (1 s
# at 50 Hz: the plan saw the obstacles ahead; a level descent begun 0.05 m up, taking off for
# the paper's bar, flew on by its momentum into it, 2026-12-24) before the level descent
# (loop.safe_cycle, cycle.blind_input)
BLIND_PLAN_CYCLES = 50
OFF_GROUND_M = 0.03   # m: the last planned state this high is off the ground (model.settle's)
HISTORY = 16                  # commands kept for the latency prediction (0.32 s at 50 Hz)


# ---------------------------------------------------------------------------------- safety
def safety_problem(valid: bool, x, age_s: float | None, telemetry_timeout: float,
                   estimator_ok: bool | None = None) -> str | None:
    """Why the state cannot be planned on, or None. age_s: how old the telemetry is (s), None in
    lockstep (sim time: the vehicle waits, so it is never stale). estimator_ok: the vehicle's
    own word on its estimate (False: unhealthy, so the finite state it sends is not to be
    trusted either; None: not reported)."""
    if not valid or not np.all(np.isfinite(x)):
        return NAN_STATE
    if age_s is not None and age_s > telemetry_timeout:
        return STALE_TELEMETRY
    if estimator_ok is False:
        return ESTIMATOR_BAD
    return None


def safe_command(last_yaw: float, hover: float) -> tuple[float, np.ndarray]:
    """(f, eta_d) of the safe action: level at the last known heading, SAFE_THRUST_FRACTION of
    hover (m g): a gentle descent."""
    return SAFE_THRUST_FRACTION * hover, np.array([last_yaw, 0.0, 0.0])


def telemetry_lost(bad_since: float, now: float) -> bool:
    """Bad telemetry since bad_since (monotonic s) ends the run at now."""
    return now - bad_since > TELEMETRY_LOST_S


def bad_window_exceeded(bad: deque, now: float, window_s: float, fraction: float,
                        dt: float) -> bool:
    """Whether more than `fraction` of the last window_s seconds were bad. bad: the monotonic
    times of the bad cycles, oldest first (those older than the window are dropped from it);
    each counts for one cycle period dt. One good sample now and then (a flapping link) resets
    nothing here, unlike telemetry_lost's spell."""
    while bad and bad[0] <= now - window_s:
        bad.popleft()
    return len(bad) * dt > fraction * window_s


def overruns_exceeded(in_a_row: int, limit: int) -> bool:
    """planner.max_consecutive_overruns overruns in a row: the planner cannot keep up."""
    return in_a_row >= limit


BREACH_TOLERANCE_M = 0.05     # outside the fence by more than this is a breach (control/fence.py)


def fence_breach(x, fence) -> str | None:
    """Why the vehicle at state x has breached the fence (model.fence.Fence: outside it by more
    than BREACH_TOLERANCE_M, or above its ceiling by more), or None."""
    return fence.problem(x[0:3], BREACH_TOLERANCE_M) if fence.active else None


# ---------------------------------------------------------------------------------- yield
def takeover(status, engaged_heartbeats: int, mode_name) -> str | None:
    """Why the vehicle is no longer the companion's, or None. status: the link's VehicleStatus
    (None: not known); engaged_heartbeats: its heartbeat count when the companion had put the
    vehicle in its mode and armed it. Only a HEARTBEAT received after that counts (right after
    an accepted command the status is the command's, assumed; an older HEARTBEAT must not read as
    a takeover). mode_name(custom_mode) -> the mode in words (the autopilot's dialect)."""
    if status is None:
        return None
    if status.rc_kill:   # ArduCopter's motor e-stop: RC_CHANNELS, no HEARTBEAT needed
        return status.rc_kill
    if status.heartbeats <= engaged_heartbeats:
        return None
    if not status.armed:
        return "vehicle disarmed by the pilot or the autopilot"
    if status.flight_terminated:   # PX4: armed, still in its mode, motors off
        return (KILLED if status.offboard
                else f"flight terminated: mode {mode_name(status.custom_mode)}")
    if not status.offboard:
        mode = mode_name(status.custom_mode)
        # PX4 says MAV_STATE_CRITICAL while its own failsafe flies (e.g. the setpoint-loss
        # Land): the autopilot took the vehicle, not the pilot
        if status.system_status == mavlink.MAV_STATE_CRITICAL:
            return f"autopilot failsafe: mode {mode} (HEARTBEAT system_status CRITICAL)"
        return f"pilot took control: mode {mode}"
    return None


def handed_back(status, since_heartbeats: int) -> bool:
    """The pilot gave the vehicle back (link.on_takeover = "wait"): a HEARTBEAT received after
    the takeover (since_heartbeats: the count then) says armed and in the companion's mode."""
    return (status is not None and status.heartbeats > since_heartbeats and status.armed
            and status.offboard and not status.flight_terminated and not status.rc_kill)


# ---------------------------------------------------------------------------------- overrun
def overrun_shift(lockstep: bool, now: float, deadline: float, dt: float,
                  prev_seq) -> tuple[bool, int | None]:
    """(overrun, late) of a step that finished at `now` (monotonic) for the cycle of `deadline`:
    an overrun ends after the next deadline (never in lockstep); `late` is then the row of the
    previous plan's inputs prev_seq (T, 4) to send instead, one per cycle gone by (None without a
    previous plan: the first plan is sent late)."""
    overrun = not lockstep and now > deadline + dt
    if not overrun or prev_seq is None:
        return overrun, None
    return True, min(int((now - deadline) // dt), len(prev_seq) - 1)


def sent_input(u, prev_seq, late):
    """The input the loop sends: the plan's own u, or on an overrun the previous plan's row late
    (clamped to its horizon)."""
    if late is None:
        return u
    return prev_seq[min(int(late), len(prev_seq) - 1)]


# ---------------------------------------------------------------------------------- latency
def latency_delay(cfg, lockstep: bool, age_s: float = 0.0, recent_plan_s=()) -> float:
    """How long after the measured state the command acts (s; 0: plan on the state as measured):
    in real time the telemetry's age (a stamp from the future counts as none) plus the median of
    the recent planning times, at most one period; in lockstep none (the vehicle waits); plus
    the vehicle's own delay model.delay_s. Off with link.latency_compensation = false."""
    if not cfg.link.latency_compensation:
        return 0.0
    delay = 0.0
    if not lockstep:
        plan_s = float(np.median(recent_plan_s)) if len(recent_plan_s) else 0.0
        delay = min(max(age_s, 0.0) + plan_s, cfg.planner.dt)
    delay += cfg.model.delay_s
    return delay if delay > 0.0 else 0.0


def predict_through(x, history, delay, cfg, dist=None):
    """The state `delay` s after x under the commands sent, `history` ([f, eta_d], oldest first,
    each flown for planner.dt, the newest the most recent): the planner's own one-step model F per
    piece. Older than the history reaches, the oldest command is assumed. dist: the external
    acceleration the planner's model adds (control/disturbance.py), None for none."""
    dt = cfg.planner.dt
    pieces = []  # (command, duration), newest first
    left = delay
    for u in reversed(history):
        if left <= 1e-12:
            break
        pieces.append((u, min(left, dt)))
        left -= dt
    if left > 1e-12:
        pieces.append((history[0], left))
    v = cfg.vehicle
    out = np.asarray(x, dtype=float).copy()
    for u, h in reversed(pieces):
        att = (attitude_transition(cfg.attitude.k_eta, cfg.attitude.k_eta_dot, h)
               if cfg.planner.attitude_model == "second_order" else INSTANT_ATTITUDE)
        nxt = np.empty(12)
        predict_step(out, u, att, v.m, v.g, v.e, h, v.g * dt, nxt, dist)
        out = nxt
    return out


# ---------------------------------------------------------------------------------- goals
class GoalVerdict(NamedTuple):
    accepted: bool
    reason: str | None   # why it was refused (None when accepted)


def judge_goal(request, wanted, cfg, obstacles, fence=None) -> GoalVerdict | None:
    """None for the goal already wanted again (a GCS streaming it: nothing to decide), else
    accepted or refused with its reason (goals.refusal)."""
    if run_goals.is_current(request, wanted):
        return None
    reason = run_goals.refusal(request, cfg, obstacles, fence)
    return GoalVerdict(reason is None, reason)
