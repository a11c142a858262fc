"""A rangefinder's DISTANCE_SENSOR into the companion's map (issue 32): the orientation's beam
(model/frames.py), the link's inbox (link/ranges.py), the SITL's rangefinder (sitl/rangefinder.py),
the reading placed in the map (control/sensing.py) and replayed from the log."""
from __future__ import annotations

import json
import math
import types

import numpy as np
import pytest

from helpers.fake_transport import FakeTransport, message
from helpers.childenv import lockstep_sim
from twdrone_mav.control.sensing import Sensing, distance_row
from twdrone_mav.errors import ConfigError
from twdrone_mav.link.ranges import DISTANCE_INBOX, DistanceReading, RangeSensors
from twdrone_mav.model import frames
from twdrone_mav.model.dynamics import rotation
from twdrone_mav.model.obstacles import pack_obstacles
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import Obstacle, load_config
from twdrone_mav.sitl.rangefinder import NO_RETURN_ADD_CM, Rangefinder
from twdrone_mav.tools.replay import replay_log

WALL = Obstacle(type="box", center=(2.0, 0.0, 0.5), size=(0.2, 4.0, 3.0))     # face at x = 1.9
SIDE = Obstacle(type="box", center=(0.0, -1.6, 0.5), size=(4.0, 0.2, 3.0))    # face at y = -1.5
SENSED = ["sensing.enabled=true", "scenario.obstacles=[]"]
H = math.sqrt(0.5)


def _sitl(world, x, t=0.1, **kw):
    """The SITL's rangefinder on a vehicle at state x: its DISTANCE_SENSOR fields (send order)."""
    cfg = load_config(None, ["sitl.rangefinder.enabled=true",
                             *(f"sitl.rangefinder.{k}={v}" for k, v in kw.items())])
    r = Rangefinder(cfg.sitl.rangefinder, cfg.vehicle, 0)
    return r.reading(np.asarray(x, dtype=float), pack_obstacles(world, 0.0, 0.0), t)


def _reading(current, orientation=0, t=0.1, min_cm=5, max_cm=800, quality=0, q=(0.0,) * 4):
    return DistanceReading(0.0, int(round(t * 1e6)), 0, orientation, min_cm, max_cm, current,
                           quality, q)


def _state(x=0.0, y=0.0, psi=0.0, theta=0.0):
    s = np.zeros(12)
    s[0], s[1], s[3], s[4] = x, y, psi, theta
    return s


def _occupied(m) -> set:
    return {tuple(int(v) for v in c) for c in np.argwhere(m.occupied)}


def _cell(m, p) -> tuple:
    return tuple(int(v) for v in np.floor((np.asarray(p) - m.origin) / m.resolution))


# -- the beam of each orientation -----------------------------------------------------------
@pytest.mark.parametrize("orientation, flu", [
    (0, (1, 0, 0)),            # ROTATION_NONE: forward
    (1, (H, -H, 0)),           # YAW_45: clockwise seen from above, to the front right
    (2, (0, -1, 0)),           # YAW_90: right (FRD +y)
    (4, (-1, 0, 0)),           # YAW_180: back
    (6, (0, 1, 0)),            # YAW_270: left
    (24, (0, 0, 1)),           # PITCH_90: up (ArduPilot's rotate: (1,0,0) -> (0,0,-1) FRD)
    (25, (0, 0, -1)),          # PITCH_270: down, the usual altitude rangefinder
    (39, (H, 0, -H)),          # PITCH_315: 45 deg down ahead
    (8, (1, 0, 0)),            # ROLL_180: a beam does not turn with the sensor's roll
    (28, (0, 0, 1)),           # ROLL_90_PITCH_90: roll first, then pitch: up
    (26, (0, 1, 0)),           # PITCH_180_YAW_90: back, then turned right: left
])
def test_each_orientation_is_the_beam_the_autopilots_mean(orientation, flu):
    assert np.allclose(frames.distance_sensor_ray(orientation), flu, atol=1e-15)


def test_a_custom_orientation_is_its_body_frd_quaternion_and_the_rest_are_refused():
    right = frames.euler_to_quaternion(math.pi / 2, 0.0, 0.0)   # FRD: yaw +90 deg, to the right
    assert np.allclose(frames.distance_sensor_ray(100, right), (0, -1, 0), atol=1e-12)
    down = frames.euler_to_quaternion(0.0, -math.pi / 2, 0.0)   # FRD: pitch -90 deg, nose down
    assert np.allclose(frames.distance_sensor_ray(100, down), (0, 0, -1), atol=1e-12)
    for bad in [(0, (0.0,) * 4), (0, (2.0, 0, 0, 0)), (0, (math.nan, 0, 0, 1)), (38, None),
                (41, None), (99, None)]:
        orientation = 100 if bad[1] is not None else bad[0]
        with pytest.raises(ValueError):
            frames.distance_sensor_ray(orientation, bad[1])


# -- the link -------------------------------------------------------------------------------
_FIELDS = dict(time_boot_ms=7, min_distance=5, max_distance=800, current_distance=150, type=0,
               id=1, orientation=0, covariance=0, quaternion=[0.0] * 4, signal_quality=0)


def _msg(**kw):
    return message(_FIELDS, **kw)


def test_readings_are_kept_after_the_rings_frames_and_bad_ones_counted_not_raised():
    t = FakeTransport()
    ranges = RangeSensors(t)
    on = t.handlers["DISTANCE_SENSOR"]
    on(_msg(), 1.0)
    on(_msg(min_distance=800, max_distance=800), 1.1)              # min >= max
    on(_msg(orientation=38), 1.2)                                  # not one it knows
    on(_msg(orientation=100), 1.3)                                 # CUSTOM, quaternion all zeros
    on(_msg(orientation=100, quaternion=[math.inf, 0, 0, 0]), 1.4)
    on(_msg(orientation=100, quaternion=[1.0, 0, 0, 0], time_boot_ms=9), 1.5)
    m1 = _msg(orientation=25)
    del m1.quaternion, m1.signal_quality                           # a MAVLink 1 sender
    on(m1, 1.6)
    t.handlers["OBSTACLE_DISTANCE"](types.SimpleNamespace(
        time_usec=5, distances=[100] * 72, increment=5, increment_f=0.0, angle_offset=0.0,
        min_distance=20, max_distance=1200, frame=12), 1.7)
    got = ranges.take()
    assert [type(f).__name__ for f in got] == ["RangeFrame"] + ["DistanceReading"] * 3
    assert [f.t_received for f in got[1:]] == [1.0, 1.5, 1.6] and ranges.take() == []
    assert got[1].time_usec == 7000 and got[2].time_usec == 9000   # ms -> us
    assert got[1].current_cm == 150 and got[1].sensor_id == 1 and got[3].orientation == 25
    assert got[3].quaternion == (0.0,) * 4 and got[3].quality == 0
    assert t.counts["distance_readings_invalid"] == 4 and t.counts["distance_readings"] == 3
    for k in range(DISTANCE_INBOX + 3):
        on(_msg(time_boot_ms=k), 2.0 + k)
    got = ranges.take()
    assert len(got) == DISTANCE_INBOX and got[-1].time_usec == (DISTANCE_INBOX + 2) * 1000
    assert t.counts["distance_readings_dropped"] == 3


# -- the SITL's rangefinder -------------------------------------------------------------------
def test_the_sitl_rangefinder_returns_the_analytic_distance():
    # forward, at (0.5, 0.3) yawed 0.3 rad: from the mount (0, 0, 0.1) to the face x = 1.9
    x = _state(0.5, 0.3, psi=0.3)
    f = _sitl([WALL], x)
    assert f[0] == 100 and f[1:4] == (5, 800, round(100 * 1.4 / math.cos(0.3)))
    assert f[6] == 0 and f[11] == 0
    # right (YAW_90) from (0.2, 0): to the side wall's face y = -1.5; the wall ahead unseen
    assert _sitl([WALL, SIDE], _state(0.2), orientation=2)[3] == 150
    # yawed +90 deg (facing +y), the right-facing beam looks along +x, at the wall; yawed -90
    # deg, along -x: nothing within 8 m
    assert _sitl([WALL], _state(psi=math.pi / 2), orientation=2)[3] == 190
    assert _sitl([WALL], _state(psi=-math.pi / 2), orientation=2)[3] == 800 + NO_RETURN_ADD_CM
    # down (PITCH_270) at rest: the floor d/2 = 0.14 m below the CoG, the mount 0.1 m above
    assert _sitl([], _state(), orientation=25)[3] == 24
    # a mount 0.2 m ahead, the wall nearer than min_range: 0 ("cannot measure")
    assert _sitl([WALL], _state(1.7), min_range=0.1, mount="[0.15, 0.0, 0.1]")[3] == 0
    # a dropout: signal_quality 1 ("invalid"), nothing measured
    f = _sitl([WALL], _state(), dropout=1.0)
    assert f[3] == 0 and f[11] == 1


def test_bad_rangefinder_settings_are_refused_naming_the_key():
    for key, value in [("orientation", "100"), ("orientation", "38"), ("max_range", "0.01"),
                       ("min_range", "-1.0"), ("rate_hz", "0"), ("noise", "-0.1"),
                       ("dropout", "1.5"), ("mount", "[0.0, 3.0, 0.0]")]:
        with pytest.raises(ConfigError, match=f"sitl.rangefinder.{key}"):
            load_config(None, [f"sitl.rangefinder.{key}={value}"])
    with pytest.raises(ConfigError, match="sitl.rangefinder.max_range .* above min_range"):
        load_config(None, ["sitl.rangefinder.min_range=9.0"])
    with pytest.raises(ConfigError, match="sensing.rangefinder_mount"):
        load_config(None, ["sensing.rangefinder_mount=[0.0, 0.0, 5.0]"])


# -- into the map -----------------------------------------------------------------------------
def test_a_hit_goes_in_the_cell_the_geometry_says_and_only_there():
    cfg = load_config(None, SENSED)
    theta, d = 0.2, 0.5
    cases = [  # (state, orientation, current cm, the beam's end from first principles)
        (_state(), 0, 190, (1.9, 0.0, 0.1)),
        (_state(psi=math.pi / 2), 0, 190, (0.0, 1.9, 0.1)),                # yawed: along +y
        (_state(), 2, 150, (0.0, -1.5, 0.1)),                              # right: along -y
        (_state(0.3, psi=math.pi / 2), 2, 120, (1.5, 0.0, 0.1)),           # right of +y is +x
        # nose down theta: the mount at (0.1 sin, 0, 0.1 cos), the beam along (cos, 0, -sin)
        (_state(theta=theta), 0, 50, (0.1 * math.sin(theta) + d * math.cos(theta), 0.0,
                                      0.1 * math.cos(theta) - d * math.sin(theta))),
        (_state(), 24, 120, (0.0, 0.0, 1.3)),                              # up
    ]
    for x, orientation, current, end in cases:
        s = Sensing(cfg, Planner(cfg))
        rec = s.update([_reading(current, orientation)], x, t=0.1)
        assert _occupied(s.map) == {_cell(s.map, end)}, (orientation, x[:6])
        assert rec.points == 1 and rec.frames == [] and len(rec.distances) == 1
        origin = x[0:3] + rotation(x[3:6]) @ np.array([0.0, 0.0, 0.1])
        assert s.map.logodds_at(*(origin + end) / 2) < 0                     # seen free before it
    assert s.summary()["distance_readings"] == 1 and s.summary()["distance_hits"] == 1


def test_down_sees_the_floor_not_an_obstacle_and_what_a_reading_without_a_hit_says():
    cfg = load_config(None, SENSED)
    s = Sensing(cfg, Planner(cfg))
    floor = _sitl([], _state(), orientation=25)[3]
    s.update([_reading(floor, 25)], _state(), t=0.1)
    assert not s.map.occupied.any() and s.map.logodds_at(0.0, 0.0, 0.0) < 0   # cleared above it
    # nothing within range: free to max_distance, nothing occupied
    s.update([_reading(400 + NO_RETURN_ADD_CM, max_cm=400, t=0.2)], _state(), t=0.2)
    assert not s.map.occupied.any()
    assert s.map.logodds_at(3.9, 0.0, 0.1) < 0 and not s.map.known_at(4.3, 0.0, 0.1)
    # below min, 0, and "invalid" (signal_quality 1) within range: nothing goes in
    before = s.map.logodds.copy()
    for r in (_reading(3, t=0.3), _reading(0, t=0.3), _reading(150, quality=1, t=0.3)):
        assert s.update([r], _state(psi=1.0), t=0.3).points == 0
    assert np.array_equal(before, s.map.logodds)
    assert s.summary()["distance_readings"] == 2 and s.summary()["frames"] == 0


def test_a_stale_reading_is_dropped_and_a_replay_of_the_rows_builds_the_same_map():
    cfg = load_config(None, SENSED)
    live, again = Sensing(cfg, Planner(cfg)), Sensing(cfg, Planner(cfg))
    assert live.update([_reading(190, t=1.0)], _state(), t=1.3) is None and live.stale == 1
    rows = []
    for k in range(40):   # driving along x towards the wall, turning; forward and right beams
        x = _state(0.02 * k, 0.0, psi=0.01 * k)
        t = 1.3 + 0.05 * k
        got = [_reading(_sitl([WALL, SIDE], x, t=t, orientation=o)[3], o, t=t) for o in (0, 2)]
        rec = live.update(got, x, t=t)
        assert rec.distances == [distance_row(r, x) for r in got]
        rows.append(json.loads(json.dumps(rec.to_dict()))["distances"])   # as the log holds them
    for r in rows:
        again.insert_distance_rows(r)
    assert live.map.occupied.any()
    assert np.array_equal(live.map.logodds, again.map.logodds)
    assert np.array_equal(live.map.blocked, again.map.blocked)


def test_a_sensed_lockstep_run_with_a_rangefinder_replays_bit_for_bit(tmp_path):
    """Over MAVLink in lockstep: the SITL's ring and a forward rangefinder, every reading logged
    in its cycle after the ring's frames; the replay rebuilds the map and every command. The
    rangefinder sits 0.15 m above the ring, so its hits are cells the ring never sees: a replay
    that left its rows out matched 12 of 150 commands (tried, 2026-12-24)."""
    out = tmp_path / "run"
    mount = "[0.1, 0.0, 0.25]"
    _, summary = lockstep_sim(out, "sitl.hide_scenario_obstacles=true", "sensing.enabled=true",
                              "sitl.range_ring.enabled=true", "sitl.rangefinder.enabled=true",
                              f"sitl.rangefinder.mount={mount}", f"sensing.rangefinder_mount={mount}",
                              duration=3.0)
    link = summary["link"]
    assert link["distance_readings"] >= 50 and link.get("distance_readings_invalid", 0) == 0
    assert summary["sensing"]["distance_readings"] >= 45 and summary["sensing"]["frames"] >= 25
    assert summary["sensing"]["distance_hits"] >= 20   # the paper's posts, seen above the ring
    run, _, report = replay_log(out / "log.mcap")
    rows = [r for c in run.records if c.sensing is not None for r in c.sensing.distances or ()]
    assert len(rows) >= summary["sensing"]["distance_readings"]
    assert all(len(r) == 17 and r[2] == 0 and r[4] == 800 for r in rows)
    assert report.replayed == report.matched > 0 and report.ok, report.diagnosis()
