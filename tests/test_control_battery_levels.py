"""The battery levels that act mid-run (safety.battery_return / battery_land,
control/battery_levels.py): their validation, the filter that keeps one low reading from turning
the vehicle, the loop's actions on a fake clock (the land happens, GCS goals are refused once
it returns), and end to end over MAVLink in lockstep against the SITL's battery (PX4's and
ArduCopter's personality): a return to the start driven on a drive-only course, a landing where
the vehicle is."""
from __future__ import annotations

import numpy as np
import pytest

from helpers.clocks import FakeClock
from helpers.inprocess import DrivingVehicle, Recorder, realtime_loop, small_config, tally
from helpers.mavlink_peers import Sitl, udpout
from twdrone_mav.control.battery_levels import CONFIRM_S, LAND, RETURN, BatteryLevels
from twdrone_mav.control.loop import CompanionLoop
from twdrone_mav.control.summary import RunTally, make_summary
from twdrone_mav.link.connection import Link
from twdrone_mav.link.gcs import GoalRequest
from twdrone_mav.link.telemetry import BatterySample
from twdrone_mav.planner.reference import GOAL_DISTANCE_M
from twdrone_mav.settings import DEFAULT_CONFIG, ConfigError, load_config
from twdrone_mav.tools.replay import replay_cycles

from test_control_takeover import InlineBuilder

POSTS = DEFAULT_CONFIG.parent / "scenarios" / "posts.toml"   # a drive-only course


def reading(remaining, count):
    return BatterySample(11.1, 1.0, remaining, None, 0.0, count)


# -- settings --------------------------------------------------------------------------------
def test_defaults_lie_between_the_start_level_and_px4s_failsafes():
    s = load_config().safety
    assert s.min_battery_start > s.battery_return > s.battery_land > 0.07   # PX4's BAT_CRIT_THR


@pytest.mark.parametrize("sets, key", [
    (["safety.battery_land=0.2"], "safety.battery_land"),                 # not below return
    (["safety.battery_return=0.25"], "safety.battery_return"),            # not below the start
    (["safety.min_battery_start=0", "safety.battery_return=0",
      "safety.battery_land=1.0"], "safety.battery_land"),                 # acts on a full pack
    (["safety.battery_return=-0.1"], "safety.battery_return"),
])
def test_levels_out_of_order_are_config_errors_naming_the_key(sets, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(overrides=sets)


def test_a_level_off_leaves_the_others_ordered():
    s = load_config(overrides=["safety.battery_return=0", "safety.battery_land=0.1"]).safety
    assert (s.battery_return, s.battery_land) == (0.0, 0.1)
    load_config(overrides=["safety.min_battery_start=0", "safety.battery_return=0.5"])


# -- the filter ------------------------------------------------------------------------------
def test_one_low_reading_does_not_act_a_low_spell_does():
    levels = BatteryLevels(load_config().safety)   # return 0.15, land 0.08
    assert levels.update(reading(0.14, 1), 0.0) is None
    assert levels.update(reading(0.30, 2), 0.5) is None      # the sag recovered: start again
    t, n = 1.0, 3
    while t < 1.0 + CONFIRM_S:                                # below, not yet long enough
        assert levels.update(reading(0.14, n), t) is None
        t, n = t + 0.5, n + 1
    assert levels.update(reading(0.14, n), t) == RETURN
    assert levels.update(reading(0.14, n + 1), t + 5) is None   # once
    assert levels.summary() == {"return_at": 0.14, "land_at": None}


def test_a_held_reading_is_not_a_spell():
    """A vehicle that reports rarely: one report held for CONFIRM_S is still one report."""
    levels = BatteryLevels(load_config().safety)
    assert all(levels.update(reading(0.14, 7), t) is None for t in np.arange(0, 3 * CONFIRM_S, 0.1))


def test_land_acts_and_ends_any_return():
    levels = BatteryLevels(load_config().safety)
    acts = [levels.update(reading(0.05, k), 0.5 * k) for k in range(10)]
    assert [a for a in acts if a] == [LAND]
    assert levels.summary() == {"return_at": None, "land_at": 0.05}


def test_no_battery_or_no_charge_never_acts():
    levels = BatteryLevels(load_config().safety)
    for k in range(20):
        assert levels.update(None, k) is None
        assert levels.update(BatterySample(11.0, 1.0, None, None, 0.0, k), k) is None


# -- the loop on a fake clock ----------------------------------------------------------------
def _draining(link, vehicle, start, per_s):
    """The scripted link's battery: `start` remaining, falling per_s a second of the vehicle's
    time, one report a cycle."""
    def battery():
        t = vehicle.clock.t - vehicle.t0
        return BatterySample(11.1, 1.0, start - per_s * t, None, 0.0, int(t * 50))
    link.battery = battery


def test_battery_land_lands_where_it_is_and_says_so(monkeypatch):
    cfg = small_config("safety.battery_return=0")
    clock = FakeClock()
    vehicle = DrivingVehicle(clock)
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, vehicle, duration=10.0)
    _draining(link, vehicle, 0.10, 0.01)   # at 0.08 after 2 s, acts 2 s later
    res = loop.run()
    last = rec.records[-1]
    assert last["event"]["kind"] == "battery_land" and res.stopped_by == last["event"]["text"]
    assert res.stopped_by == "battery 6 %: landing where it is"   # 8 % at 2 s, 2 s below it
    assert 3.9 <= last["t_sim"] <= 4.1 and len(rec.records) < 250   # ended early
    assert link.landed == 1 and link.texts == ["twdrone: battery 6 %: landing"]
    assert last["battery"]["remaining"] <= 0.08


def test_battery_return_turns_back_and_refuses_gcs_goals(monkeypatch):
    cfg = small_config("safety.battery_land=0", "scenario.obstacles=[]")
    clock = FakeClock()
    vehicle = DrivingVehicle(clock)
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, vehicle, duration=6.0)
    loop.goals.builder = InlineBuilder()
    _draining(link, vehicle, 0.17, 0.01)
    asked = []
    link.take_goal_requests = lambda: [asked.pop()] if asked else []
    res = loop.run()
    records = rec.records
    event = next(r for r in records if "event" in r)
    assert event["event"]["kind"] == "battery_return" and 3.9 <= event["t_sim"] <= 4.1
    assert link.texts == ["twdrone: battery 13 %: returning to the start"]   # 15 % at 2 s
    change = next(r for r in records if r.get("reference_change"))
    assert change["cycle"] == event["cycle"] + 1 and change["reference_change"]["goal"] == [0, 0, 0]
    assert change["reference_change"]["start"] == event["state"]["xi"]
    assert tally(cfg, records).goal.tolist() == [0.0, 0.0, 0.0]
    # the scripted vehicle drives on along x, so it never gets back: the duration ends the run
    assert res.stopped_by == "duration (on the way back to the start: low battery)"
    assert res.battery["return_at"] == pytest.approx(0.13, abs=0.002)
    assert res.battery["land_at"] is None
    asked.append(GoalRequest((1.0, 0.0, 0.0), (255, 190), 0.0))
    _, _ = loop.goals.take(np.zeros(12), 0.0, loop.planner)
    assert link.texts[-1] == "goal refused: returning: low battery"
    assert replay_cycles(records, cfg, seed=cfg.planner.seed).ok


# -- end to end over MAVLink, in lockstep ----------------------------------------------------
SMALL = ("planner.K=256", "planner.k_aux=64", "safety.min_battery_start=0")
# the SITL's personalities: PX4 (the bundled SITL's default), ArduCopter (its battery: BATT_*)
PERSONALITIES = {"px4": (), "ardupilot": ('sitl.autopilot="ardupilot"', 'link.autopilot="ardupilot"',
                                          "link.configure_autopilot=true")}


def fly(*overrides):
    """The companion loop in process against a lockstep SitlServer (its battery: a tiny pack,
    so a level comes mid-course). Returns (result, records, summary, truth)."""
    cfg = load_config(POSTS, [*SMALL, *overrides])
    sitl = Sitl(cfg, lockstep=True)
    try:
        cfg = load_config(POSTS, [*SMALL, *overrides, f'link.connection="{udpout(sitl.port())}"'])
        link = Link(cfg.link, cfg.vehicle)
        rec, counted = Recorder(), RunTally(cfg)
        loop = CompanionLoop(cfg, link, lockstep=True, logger=rec, status=counted.add,
                             land_at_end=False)
        link.open()
        try:
            res = loop.run()
        finally:
            link.close()
        truth = sitl.server.truth()
    finally:
        sitl.stop()
    return res, rec.records, make_summary(cfg, counted, res, truth, {}, {}), truth, cfg


@pytest.mark.parametrize("autopilot", PERSONALITIES)
def test_a_battery_at_the_return_level_drives_back_to_the_start(autopilot):
    res, records, summary, truth, cfg = fly(
        *PERSONALITIES[autopilot], "sitl.battery.initial_soc=0.16", "sitl.battery.capacity_ah=0.05",
        "scenario.duration=25")
    kinds = [e["kind"] for e in summary["events"]]
    assert kinds == ["battery_return"], summary["events"]
    turned = next(r for r in records if "event" in r)
    assert turned["state"]["xi"][0] > 0.5          # mid-course, on the way to the goal
    assert summary["stopped_by"] == "battery return: back at the start"
    assert summary["goal"] == [0.0, 0.0, 0.0] and summary["reached_goal"]
    assert np.linalg.norm(truth["state"][0:3]) <= GOAL_DISTANCE_M
    assert truth["flight_time"] < 0.5             # driven there and back
    assert summary["battery"]["return_at"] <= 0.15 and summary["battery"]["land_at"] is None
    assert summary["battery"]["used_Wh"] > 0
    assert all(r["battery"]["remaining"] is not None for r in records)
    assert replay_cycles(records, cfg, seed=cfg.planner.seed).ok


@pytest.mark.parametrize("autopilot", PERSONALITIES)
def test_a_battery_at_the_land_level_lands_where_it_is(autopilot):
    res, records, summary, truth, cfg = fly(
        *PERSONALITIES[autopilot], "sitl.battery.initial_soc=0.09", "sitl.battery.capacity_ah=0.05",
        "safety.battery_return=0")
    assert [e["kind"] for e in summary["events"]] == ["battery_land"]
    assert summary["stopped_by"].endswith("landing where it is"), summary["stopped_by"]
    assert summary["battery"]["land_at"] <= 0.08
    x = truth["state"][0]
    assert 0.3 < x < 2.5 and summary["cycles"] < cfg.scenario.duration / cfg.planner.dt
