"""The fence in the loop (control/fence.py, loop.py): a breach holds or lands; end to end over
MAVLink against the bundled SITL in lockstep: a course whose straight line leaves the fence is
flown inside it, a goal outside it is refused, a planner that ignores it drives out and is held,
and the autopilot's geofence (PX4's GF_MAX_HOR_DIST / GF_MAX_VER_DIST, ArduCopter's FENCE_*)
is read and tightened."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

from helpers.clocks import FakeClock
from helpers.inprocess import DrivingVehicle, realtime_loop, small_config
from test_control_goals import fly_with_goals
from test_model_fence import L_ROOM_TOML
from twdrone_mav.control.loop import CompanionLoop
from twdrone_mav.link.connection import Link
from twdrone_mav.model.fence import Fence
from twdrone_mav.planner.reference import goal_reached
from twdrone_mav.settings import load_config
from twdrone_mav.tools.replay import replay_cycles, replay_log
from twdrone_mav.tools.sim import SitlProcess

BOX = "safety.fence=[[-1.0, -1.0], [0.5, -1.0], [0.5, 1.0], [-1.0, 1.0]]"   # x <= 0.5
NEAR_GOAL = "scenario.goal=[0.3, 0.0, 0.0]"
L_COURSE = [f"safety.fence={L_ROOM_TOML}", "scenario.goal=[3.0, 2.5, 0.0]", "scenario.obstacles=[]",
            "planner.K=512", "planner.k_aux=128"]


# -- in process, on a fake clock: the vehicle drives along x at 0.2 m/s, past the fence at 0.5 m
def test_a_breach_lands_when_fence_breach_is_land(monkeypatch):
    cfg = small_config(BOX, NEAR_GOAL, 'safety.fence_breach="land"')
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, DrivingVehicle(FakeClock()),
                                           duration=5.0)
    res = loop.run()
    last = rec.records[-1]
    assert last["event"]["kind"] == "fence_breach" and last["safety"] == "fence breach"
    assert res.stopped_by.startswith("fence breach: ") and res.stopped_by.endswith(
        "m outside the fence: land")
    assert 0.55 < last["state"]["xi"][0] < 0.56   # the first sample past the tolerance (0.05 m)
    assert link.landed == 1 and [e.kind for e in res.events] == ["fence_breach"]
    assert any(t.startswith("fence breach: ") for t in link.texts)
    assert res.fence["polygon"][1] == [0.5, -1.0] and res.fence["sources"]
    assert rec.records[0]["fence"] == res.fence and "fence" not in rec.records[1]   # logged once


def test_a_breach_holds_by_default_planning_on_to_the_ground_below(monkeypatch):
    cfg = small_config(BOX, NEAR_GOAL)
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, DrivingVehicle(FakeClock()),
                                           duration=4.0)
    res = loop.run()
    records = rec.records
    breach = [r for r in records if "event" in r]
    assert len(breach) == 1 and breach[0]["event"]["kind"] == "fence_breach"   # acted on once
    r = breach[0]
    measured = r.get("measured") or r["state"]   # the telemetry (the plan's state is predicted)
    assert r["planner"] is not None and r["reference_change"]["start"] == measured["xi"]
    x, y, _ = measured["xi"]
    assert r["reference_change"]["goal"] == [x, y, 0.0] and r["reference_change"]["t0"] == r["t_plan"]
    assert len(records) == 200 and records[-1]["reference"]["xi_d"][0] == x   # the run goes on, held
    assert res.stopped_by.endswith(": hold") and link.landed == 1   # landed at the end, as always


def test_the_autopilots_circle_is_planned_in_logged_and_replayed(monkeypatch):
    """GF_MAX_HOR_DIST = 0.6 m (read at run time): the fence in force is the circle around
    home, logged on the first planned cycle; replay sets it from the log and re-plans every
    command bit for bit (without it, the plans differ)."""
    cfg = small_config(NEAR_GOAL, "planner.w_obs=1e4")
    loop, link, clock, rec = realtime_loop(monkeypatch, cfg, DrivingVehicle(FakeClock()),
                                           duration=4.0)
    link.params = {"GF_MAX_HOR_DIST": 0.6}
    res = loop.run()
    assert res.fence["circle"] == [0.0, 0.0, 0.6] and res.fence["polygon"] is None
    assert rec.records[0]["fence"]["sources"] == ["GF_MAX_HOR_DIST = 0.6 m around home"]
    assert res.stopped_by == "fence breach: 0.05 m outside the fence: hold"
    report = replay_cycles(rec.records, cfg, loop.planner.seed)
    assert report.ok, report.diagnosis()
    unfenced = [{k: v for k, v in r.items() if k != "fence"} for r in rec.records]
    assert not replay_cycles(unfenced, cfg, loop.planner.seed).ok


def test_no_fence_means_no_fence_record_and_no_summary_fence(monkeypatch):
    loop, link, clock, rec = realtime_loop(monkeypatch, small_config(), duration=0.2)
    res = loop.run()
    assert res.fence is None and not any("fence" in r for r in rec.records)


# -- end to end over MAVLink, lockstep -------------------------------------------------------
def test_a_course_whose_line_leaves_the_fence_is_flown_inside_it_and_a_goal_outside_refused(tmp_path):
    """The L-shaped room: the straight line from the start to the goal cuts the notch; every
    state of the run stays inside the fence, the goal is reached; a goal in the notch sent at
    run time is refused (STATUSTEXT, logged) and the run flies on; the log replays bit for bit."""
    result, counted, records, sent, truth = fly_with_goals(
        tmp_path, True, [*L_COURSE, "scenario.duration=16"], [(50, (1.5, 1.5, 0.0))])
    fence = Fence.from_description(result.fence)
    xi = np.array([r["state"]["xi"] for r in records if r["state"]["xi"][0] is not None])
    assert fence.clearance(xi).min() > 0.0, fence.clearance(xi).min()
    assert fence.clearance(np.asarray(truth["state"])[None, 0:3]).min() > 0.0
    assert goal_reached(np.asarray(truth["state"]), (3.0, 2.5, 0.0))[0], truth["state"][0:3]
    refused = [g for r in records for g in (r.get("goals") or [])]
    assert [(g["accepted"], g["reason"]) for g in refused] == [(False, "outside the fence")]
    assert counted.goals_refused == 1
    assert "goal refused: outside the fence" in [m.text for m in sent if m.get_type() == "STATUSTEXT"]
    assert result.stopped_by == "duration" and not result.events
    _, _, report = replay_log(tmp_path / "log.mcap")
    assert report.ok, report.diagnosis()


def test_a_planner_that_ignores_the_fence_drives_out_and_is_held(tmp_path):
    """w_obs = 0 and the guide off: the plan follows the straight line out of the L; the breach
    (telemetry outside by more than the tolerance) is logged, said and held: the vehicle stops
    on the ground where it is, and the log (with the hold's reference) replays bit for bit."""
    result, counted, records, sent, truth = fly_with_goals(
        tmp_path, True, [*L_COURSE, "planner.w_obs=0", "planner.guide=false",
                         "scenario.duration=9"], [(10 ** 9, (0.0, 0.0, 0.0))])   # sent after the run
    events = [r for r in records if "event" in r]
    assert [r["event"]["kind"] for r in events] == ["fence_breach"]
    assert result.stopped_by.startswith("fence breach: ") and result.stopped_by.endswith(": hold")
    held = events[0]["reference_change"]["goal"]
    assert any(m.get_type() == "STATUSTEXT" and m.text.startswith("fence breach")
               for m in sent)
    x = np.asarray(truth["state"])
    assert np.linalg.norm(x[0:2] - held[0:2]) < 0.3 and np.linalg.norm(x[6:9]) < 0.05, x
    _, _, report = replay_log(tmp_path / "log.mcap")
    assert report.ok, report.diagnosis()


# each autopilot's names for a 1 m circle around home and a 0.5 m ceiling, and the source named
GEOFENCES = {
    "px4": ((), {"GF_MAX_HOR_DIST": 1.0, "GF_MAX_VER_DIST": 0.5}, "GF_MAX_HOR_DIST = 1 m around home"),
    "ardupilot": (('sitl.autopilot="ardupilot"', 'link.autopilot="ardupilot"'),
                  {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 3.0, "FENCE_RADIUS": 1.0, "FENCE_ALT_MAX": 0.5},
                  "FENCE_RADIUS = 1 m around home")}


@pytest.mark.parametrize("autopilot", GEOFENCES)
def test_the_autopilots_geofence_is_read_and_a_goal_beyond_it_refused(tmp_path, autopilot):
    """A 1 m circle and a 0.5 m ceiling set in the SITL (PARAM_SET over MAVLink: PX4's
    GF_MAX_HOR_DIST / GF_MAX_VER_DIST, ArduCopter's FENCE_ENABLE, FENCE_TYPE circle + maximum
    altitude, FENCE_RADIUS, FENCE_ALT_MAX): the companion reads them, the fence in force is the
    circle around home and the 0.5 m ceiling, and the paper's goal 3 m away is refused before
    arming, naming the limit."""
    personality, params, named = GEOFENCES[autopilot]
    overrides = ["planner.K=64", "planner.k_aux=16", "scenario.duration=1", *personality]
    args = argparse.Namespace(config=None, overrides=overrides)
    with SitlProcess(args, tmp_path, lockstep=True) as sitl:
        cfg = load_config(None, [*overrides, f'link.connection="{sitl.url}"'])
        link = Link(cfg.link, cfg.vehicle)
        link.open()
        try:
            assert not link.read_param(next(iter(params)))   # the defaults: off
            for name, value in params.items():
                link.set_param(name, value)
            res = CompanionLoop(cfg, link, lockstep=True).run()
        finally:
            link.close()
        sitl.stop()
        truth = sitl.truth()
    assert res.stopped_by.startswith("refused to arm: scenario.goal [3.0, 0.5, 0.0] lies outside")
    assert named in res.stopped_by
    assert res.fence["circle"] == [0.0, 0.0, 1.0] and res.fence["ceiling_m"] == 0.5
    assert truth["counters"]["arms"] == 0


def test_the_geofence_the_preflight_read_is_the_one_put_in_force(tmp_path):
    """`twdrone run`: the preflight has read GF_MAX_HOR_DIST / GF_MAX_VER_DIST; the loop puts
    what it read in force and does not ask the vehicle again (the SITL's own stay 0, off: asked
    again, there would be no fence and the goal would not be refused)."""
    from types import SimpleNamespace
    overrides = ["planner.K=64", "planner.k_aux=16", "scenario.duration=1"]
    args = argparse.Namespace(config=None, overrides=overrides)
    seen = SimpleNamespace(geofence={"GF_MAX_HOR_DIST": 1.0, "GF_MAX_VER_DIST": 0.5})
    with SitlProcess(args, tmp_path, lockstep=True) as sitl:
        cfg = load_config(None, [*overrides, f'link.connection="{sitl.url}"'])
        link = Link(cfg.link, cfg.vehicle)
        link.open()
        try:
            res = CompanionLoop(cfg, link, lockstep=True, preflight=lambda link: seen).run()
        finally:
            link.close()
        sitl.stop()
        truth = sitl.truth()
    assert res.fence["circle"] == [0.0, 0.0, 1.0] and res.fence["ceiling_m"] == 0.5
    assert res.stopped_by.startswith("refused to arm: scenario.goal [3.0, 0.5, 0.0] lies outside")
    assert truth["counters"]["arms"] == 0
