"""The end of a run (issue 31), its pure parts: when a vehicle is still, where it is set down,
which ends the companion flies itself, and what the run's phases do (control/phases.py)."""
from __future__ import annotations

import numpy as np
import pytest

from twdrone_mav.control import ending, phases
from twdrone_mav.control.phases import Action, Phase
from twdrone_mav.model.obstacles import clearances, inflation, pack_obstacles
from twdrone_mav.model.settle import SETTLE_DWELL_S, SETTLE_RATE, SETTLE_SPEED, Settle, still
from twdrone_mav.settings import load_config


def _state(z=0.0, v=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)):
    x = np.zeros(12)
    x[2], x[6:9], x[9:12] = z, v, rates
    return x


def test_still_means_wheels_down_slow_and_not_rocking():
    assert still(_state(), None) and still(_state(), True)
    assert not still(_state(), False)                       # the autopilot says not landed
    assert not still(_state(z=0.2), None)                   # in the air
    assert not still(_state(v=(SETTLE_SPEED * 1.01, 0, 0)), None)   # rolling
    assert still(_state(v=(SETTLE_SPEED * 0.99, 0, 0)), None)
    assert not still(_state(rates=(0, SETTLE_RATE * 1.5, 0)), None)  # pitching
    assert not still(np.full(12, np.nan), None)


def test_settle_needs_the_dwell_at_a_stretch():
    s, dt = Settle(), 0.02
    n = int(round(SETTLE_DWELL_S / dt))
    assert not any(s.update(True, k * dt) for k in range(n))
    assert s.update(True, n * dt)
    assert not s.update(False, (n + 1) * dt)   # one moving sample starts the dwell again
    assert not s.update(True, (n + 2) * dt)


def _paper_obstacles():
    cfg = load_config(None)
    v = cfg.vehicle
    return cfg, pack_obstacles(cfg.scenario.obstacles, v.d, v.l, 0.0)


def _clearance(p, rows):
    out = np.empty(rows.shape[0])
    clearances(float(p[0]), float(p[1]), 0.0, rows, out)
    return out.min()


def test_the_spot_below_a_vehicle_over_the_lying_bar_is_not_on_it():
    """Over the paper's lying bar (x = 2.0) the point below is inside its inflated surface; the
    spot chosen clears every obstacle by SPOT_CLEARANCE, and is the nearest such point."""
    cfg, rows = _paper_obstacles()
    x = _state(z=0.5)
    x[0:2] = [2.0, 0.0]
    assert _clearance(x[0:2], rows) < 0          # below it: on the bar
    spot = ending.set_down_spot(x, rows)
    assert spot[2] == 0.0 and _clearance(spot, rows) >= ending.SPOT_CLEARANCE
    # the bar's inflated half-width along x is radius + the vehicle's inflation (design 3)
    half = 0.05 + inflation(cfg.vehicle.d, cfg.vehicle.l)
    assert abs(spot[0] - 2.0) == pytest.approx(half + ending.SPOT_CLEARANCE, abs=ending.SPOT_RING_STEP)


def test_a_clear_spot_is_below_the_vehicle_and_a_path_point_wins_when_nearer():
    _, rows = _paper_obstacles()
    x = _state(z=0.3)
    x[0:2] = [1.0, -0.5]
    np.testing.assert_array_equal(ending.set_down_spot(x, rows), [1.0, -0.5, 0.0])
    x[0:2] = [2.0, 0.0]
    path = [np.array([2.42, 0.0, 0.3])]
    spot = ending.set_down_spot(x, rows, path)
    assert _clearance(spot, rows) >= ending.SPOT_CLEARANCE
    assert np.linalg.norm(spot[0:2] - x[0:2]) <= 0.45


def test_no_spot_when_everything_near_is_an_obstacle():
    from twdrone_mav.settings import Obstacle
    cfg = load_config(None)
    wide = Obstacle(type="cylinder", center=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0), radius=4.0)
    rows = pack_obstacles([wide], cfg.vehicle.d, cfg.vehicle.l, 0.0)
    assert ending.set_down_spot(_state(z=5.0), rows) is None


def test_who_sets_down():
    ours = phases.engaged(phases.RunPhase(), heartbeats=3)
    theirs = phases.taken_over(ours, heartbeats=5, on_takeover="exit")
    assert ending.may_set_down(True, ours)
    assert not ending.may_set_down(True, theirs)    # the pilot has it
    assert not ending.may_set_down(False, ours)     # not asked: no land at the end, or set_down off


def test_stop_reason():
    assert ending.stop_reason("duration", True, False) == "stopped"
    assert ending.stop_reason("duration", False, True) == ending.RETURNING
    assert ending.stop_reason("battery 5 %: landing where it is", True, False).startswith("battery")


# -- phases ------------------------------------------------------------------------------------
def _never():
    return None


def test_phases_take_the_run_through_a_takeover_and_a_hand_back():
    p = phases.engaged(phases.RunPhase(), 7)
    assert p.phase is Phase.ENGAGED and p.engaged_heartbeats == 7 and not p.yielded
    assert phases.cycle_action(p, _never, None, _never) == (Action.PLAN, None)
    assert phases.cycle_action(p, lambda: "pilot took control", None, _never) == \
        (Action.TAKEOVER, "pilot took control")
    y = phases.taken_over(p, 9, "wait")
    assert y.phase is Phase.YIELDED and y.yielded and phases.left_yielded(y)
    assert phases.cycle_action(y, lambda: "again", "nan state", _never)[0] is Action.STANDBY
    r = phases.handed_back(y)
    assert r.phase is Phase.RESUMING and r.yielded
    assert phases.resume_failed(r).phase is Phase.YIELDED
    back = phases.resumed(r, 12)
    assert back.phase is Phase.ENGAGED and back.engaged_heartbeats == 12 and not phases.left_yielded(back)
    gone = phases.taken_over(p, 9, "exit")
    assert gone.phase is Phase.ENDING and phases.left_yielded(gone)


def test_the_fence_acts_once_on_good_telemetry_and_not_while_ending():
    p = phases.engaged(phases.RunPhase(), 1)
    breach = lambda: "outside"   # noqa: E731
    assert phases.cycle_action(p, _never, None, breach) == (Action.BREACH, "outside")
    assert phases.cycle_action(p, _never, "stale telemetry", breach) == (Action.SAFE, "stale telemetry")
    assert phases.cycle_action(phases.breach_acted_on(p), _never, None, breach)[0] is Action.PLAN
    assert phases.cycle_action(phases.ending(p), _never, None, breach)[0] is Action.PLAN
    assert phases.ended(phases.ending(p)).phase is Phase.ENDED


def test_telemetry_gone_in_flight_flies_the_last_plan_on_for_a_while():
    """cycle.blind_input: row k of the last plan k cycles after it was planned (row 0 was sent
    then), for at most max_rows cycles; then (or without a plan) the level descent given."""
    from types import SimpleNamespace

    from twdrone_mav.control.cycle import ControlCycle
    cfg = load_config(None)
    cycle = ControlCycle(SimpleNamespace(set_map=lambda *a: None), cfg)
    level = (8.5, np.array([0.3, 0.0, 0.0]))
    assert cycle.blind_input(*level, 50) == level   # no plan yet
    cycle.prev_seq = np.column_stack([np.arange(100.0), np.full(100, 0.1), np.full(100, 0.2),
                                      np.zeros(100)])
    cycle.unplanned = 0
    f, eta = cycle.blind_input(*level, 50)
    assert f == 1.0 and eta.tolist() == [0.1, 0.2, 0.0]   # the first cycle after the plan: row 1
    for k in range(2, 50):
        cycle.held(np.array([f, *eta]))
        f, eta = cycle.blind_input(*level, 50)
        assert f == float(k)
    cycle.held(np.array([f, *eta]))
    assert cycle.blind_input(*level, 50) == level   # 50 cycles on: the level descent
