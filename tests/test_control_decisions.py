"""The loop's decisions as pure functions (control/decisions.py), each on its own: no loop, no
link, no clock."""
from __future__ import annotations

import math

import numpy as np
import pytest

from twdrone_mav.control import decisions as d
from twdrone_mav.control.goals import GoalRequest
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import load_config

TIMEOUT = 0.25


def _x():
    x = np.zeros(12)
    x[0:3] = [1.0, 2.0, 0.5]
    return x


# -- safety ----------------------------------------------------------------------------------
def test_safety_problem_nan_before_stale_and_lockstep_never_stale():
    x = _x()
    assert d.safety_problem(True, x, 0.01, TIMEOUT) is None
    assert d.safety_problem(False, x, 0.01, TIMEOUT) == d.NAN_STATE            # flagged invalid
    bad = x.copy()
    bad[7] = np.inf
    assert d.safety_problem(True, bad, 0.01, TIMEOUT) == d.NAN_STATE
    assert d.safety_problem(True, x, TIMEOUT, TIMEOUT) is None                 # at the timeout: not yet
    assert d.safety_problem(True, x, TIMEOUT + 1e-9, TIMEOUT) == d.STALE_TELEMETRY
    assert d.safety_problem(False, x, 10.0, TIMEOUT) == d.NAN_STATE            # both: the NaN wins
    assert d.safety_problem(True, x, None, TIMEOUT) is None                    # lockstep: sim time
    assert (d.NAN_STATE, d.STALE_TELEMETRY) == ("nan state", "stale telemetry")  # logged strings


def test_safe_command_is_level_at_the_last_heading_below_hover():
    f, eta_d = d.safe_command(0.7, 10.0)
    assert f == d.SAFE_THRUST_FRACTION * 10.0 == 8.5
    assert np.array_equal(eta_d, [0.7, 0.0, 0.0])


def test_telemetry_lost_after_more_than_telemetry_lost_s():
    assert d.TELEMETRY_LOST_S == 1.0
    assert not d.telemetry_lost(100.0, 101.0)
    assert d.telemetry_lost(100.0, 101.0 + 1e-9)


# -- overrun ---------------------------------------------------------------------------------
def test_overrun_sends_the_previous_plan_shifted_by_the_cycles_gone_by():
    dt, deadline = 0.02, 50.0
    prev = np.arange(5 * 4, dtype=float).reshape(5, 4)
    assert d.overrun_shift(False, deadline + 0.5 * dt, deadline, dt, prev) == (False, None)
    assert d.overrun_shift(False, deadline + dt, deadline, dt, prev) == (False, None)  # on time
    assert d.overrun_shift(False, deadline + 1.5 * dt, deadline, dt, prev) == (True, 1)
    assert d.overrun_shift(False, deadline + 2.6 * dt, deadline, dt, prev) == (True, 2)
    assert d.overrun_shift(False, deadline + 30 * dt, deadline, dt, prev) == (True, 4)  # its horizon
    assert d.overrun_shift(False, deadline + 1.5 * dt, deadline, dt, None) == (True, None)  # first plan
    assert d.overrun_shift(True, deadline + 9 * dt, deadline, dt, prev) == (False, None)  # lockstep


def test_sent_input_is_the_plan_or_the_shifted_row():
    u = np.array([9.0, 0.1, 0.2, 0.3])
    prev = np.arange(3 * 4, dtype=float).reshape(3, 4)
    assert d.sent_input(u, prev, None) is u
    assert d.sent_input(u, None, None) is u
    assert np.array_equal(d.sent_input(u, prev, 1), prev[1])
    assert np.array_equal(d.sent_input(u, prev, 7), prev[2])   # a logged late past the horizon


# -- latency ---------------------------------------------------------------------------------
def test_latency_delay_age_plus_median_plan_time_clamped_then_the_model_delay():
    cfg = load_config()
    dt = cfg.planner.dt
    assert d.latency_delay(cfg, False, 0.005, [0.003, 0.002, 0.004]) == pytest.approx(0.008)
    assert d.latency_delay(cfg, False, 0.005, []) == pytest.approx(0.005)      # no step planned yet
    assert d.latency_delay(cfg, False, 0.5, [0.003]) == dt                     # at most one period
    assert d.latency_delay(cfg, False, -1.0, [0.003]) == pytest.approx(0.003)  # a stamp from the future
    assert d.latency_delay(cfg, False, -1.0, []) == 0.0
    assert d.latency_delay(cfg, True, 0.5, [0.003]) == 0.0                     # lockstep: it waits
    model = load_config(None, ["model.delay_s=0.03"])
    assert d.latency_delay(model, True) == 0.03
    assert d.latency_delay(model, False, 0.5, [0.003]) == pytest.approx(dt + 0.03)
    off = load_config(None, ["link.latency_compensation=false", "model.delay_s=0.03"])
    assert d.latency_delay(off, False, 0.5, [0.003]) == 0.0
    assert d.latency_delay(off, True) == 0.0


def test_predict_through_hover_keeps_the_velocity():
    cfg = load_config()
    v = cfg.vehicle
    x = _x()
    x[6:9] = [0.5, -0.2, 0.1]
    hover = np.array([v.m * v.g, 0.0, 0.0, 0.0])
    out = d.predict_through(x, [hover] * 3, 0.03, cfg)
    np.testing.assert_allclose(out[0:3], x[0:3] + 0.03 * x[6:9], atol=1e-12)
    np.testing.assert_allclose(out[6:9], x[6:9], atol=1e-12)
    assert np.array_equal(d.predict_through(x, [hover], 0.0, cfg), x)


# -- goals -----------------------------------------------------------------------------------
def test_judge_goal_ignores_the_current_goal_accepts_or_refuses_with_the_reason(cfg):
    obstacles = Planner(cfg).obstacles

    def req(*goal):
        return GoalRequest(goal, (255, 190), 0.0)

    wanted = [1.0, -0.5, 0.0]
    assert d.judge_goal(req(1.0, -0.5, 0.0005), wanted, cfg, obstacles) is None
    assert d.judge_goal(req(1.0, 0.5, 0.0), wanted, cfg, obstacles) == (True, None)
    assert d.judge_goal(req(math.nan, 0.0, 0.0), wanted, cfg, obstacles) == (False, "not finite")
    assert d.judge_goal(req(0.6, 0.15, 0.0), wanted, cfg, obstacles) == (False, "inside obstacle 1")


# -- yield -----------------------------------------------------------------------------------
def _status(heartbeats, armed=True, offboard=True, custom_mode=6 << 16):
    from twdrone_mav.link.connection import VehicleStatus
    return VehicleStatus(heartbeats=heartbeats, t_heartbeat=0.0, armed=armed, base_mode=0,
                         custom_mode=custom_mode, system_status=4, offboard=offboard, landed_state=0)


def test_takeover_needs_a_heartbeat_after_engaging_and_names_what_happened():
    from twdrone_mav.link.dialect import dialect_for
    name = dialect_for("px4").mode_name
    hold = (3 << 24) | (4 << 16)   # PX4 AUTO.LOITER
    assert d.takeover(None, 0, name) is None                                  # nothing known
    assert d.takeover(_status(5, offboard=False, custom_mode=hold), 5, name) is None  # no newer HEARTBEAT
    assert d.takeover(_status(5, armed=False), 5, name) is None
    assert d.takeover(_status(6), 5, name) is None                            # still ours
    assert d.takeover(_status(6, offboard=False, custom_mode=hold), 5, name) == \
        "pilot took control: mode AUTO.LOITER"
    assert d.takeover(_status(6, armed=False, offboard=False, custom_mode=0), 5, name) == \
        "vehicle disarmed by the pilot or the autopilot"
    assert dialect_for("ardupilot").mode_name(5) == "LOITER"
    assert dialect_for("px4").mode_name(6 << 16) == "OFFBOARD"


def test_handed_back_needs_a_newer_heartbeat_armed_in_the_companions_mode():
    assert not d.handed_back(None, 3)
    assert not d.handed_back(_status(3), 3)                  # the takeover's own HEARTBEAT
    assert not d.handed_back(_status(4, offboard=False), 3)
    assert not d.handed_back(_status(4, armed=False), 3)
    assert d.handed_back(_status(4), 3)


def test_an_rc_kill_is_a_takeover_never_handed_back_while_it_lasts_and_a_bad_estimator_a_problem():
    """PX4's kill switch: HEARTBEAT still armed and in Offboard, system_status flight termination."""
    import dataclasses
    from twdrone_mav.link.dialect import dialect_for
    name = dialect_for("px4").mode_name
    killed = dataclasses.replace(_status(6), system_status=8)      # MAV_STATE_FLIGHT_TERMINATION
    assert killed.flight_terminated and not _status(6).flight_terminated
    assert d.takeover(killed, 5, name) == d.KILLED
    terminated = dataclasses.replace(killed, offboard=False, custom_mode=1 << 16)
    assert d.takeover(terminated, 5, name) == "flight terminated: mode MANUAL"
    assert d.takeover(dataclasses.replace(killed, armed=False), 5, name).startswith("vehicle disarmed")
    assert not d.handed_back(killed, 3)
    # ArduCopter's motor emergency stop: RC_CHANNELS (link/rc_kill.py), no newer HEARTBEAT needed
    why = "RC kill switch engaged: RC8 HIGH (2000 us; RC8_OPTION 31, motor emergency stop; RC_CHANNELS)"
    estop = dataclasses.replace(_status(5), rc_kill=why)
    assert d.takeover(estop, 5, name) == why and d.takeover(_status(5), 5, name) is None
    assert not d.handed_back(dataclasses.replace(estop, heartbeats=6), 5)
    x = np.zeros(12)
    assert d.safety_problem(True, x, 0.01, TIMEOUT, estimator_ok=False) == d.ESTIMATOR_BAD
    assert d.safety_problem(True, x, 0.01, TIMEOUT, estimator_ok=None) is None   # not reported
    assert d.safety_problem(True, x, TIMEOUT + 1, TIMEOUT, estimator_ok=False) == d.STALE_TELEMETRY
    assert d.ESTIMATOR_BAD == "estimator bad"                                    # a logged string


# -- escalation ------------------------------------------------------------------------------
def test_bad_window_counts_bad_cycles_over_the_window_whatever_lies_between():
    from collections import deque
    dt, window, fraction = 0.02, 3.0, 0.34
    bad = deque()
    # a link that delivers one good cycle in 5: never a spell of TELEMETRY_LOST_S, yet mostly bad
    ended = None
    for k in range(500):
        now = k * dt
        if k % 5 == 0:
            continue
        bad.append(now)
        if d.bad_window_exceeded(bad, now, window, fraction, dt):
            ended = now
            break
    # more than 1.02 s of bad cycles (52 of 4 in 5 cycles): at cycle 64, t = 1.28 s
    assert ended == pytest.approx(64 * dt)
    # one bad spell of just under window * fraction never trips it, nor do bad cycles spread thin
    bad = deque(k * dt for k in range(51))
    assert not d.bad_window_exceeded(bad, 50 * dt, window, fraction, dt)
    bad.append(51 * dt)
    assert d.bad_window_exceeded(bad, 51 * dt, window, fraction, dt)
    thin = deque()
    for k in range(0, 2000, 4):   # one cycle in 4 bad: a quarter
        thin.append(k * dt)
        assert not d.bad_window_exceeded(thin, k * dt, window, fraction, dt)
    assert len(thin) <= window / dt / 4 + 1   # old cycles leave the window


def test_overruns_in_a_row():
    assert not d.overruns_exceeded(24, 25)
    assert d.overruns_exceeded(25, 25)
