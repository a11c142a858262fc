"""The SITL's range sensors (sitl/sensors.py, issue 32): rays against its world, by hand, and the
range ring as OBSTACLE_DISTANCE over MAVLink."""
from __future__ import annotations

import math

import numpy as np
import pytest

from helpers.mavlink_peers import PATIENT, peers
from helpers.polling import wait_until
from twdrone_mav.model.obstacles import pack_obstacles
from twdrone_mav.settings import Obstacle, load_config
from twdrone_mav.sitl.mav2 import mavlink
from twdrone_mav.sitl.sensors import RangeRing, cast, ring_directions

SPHERE = Obstacle(type="sphere", center=(3.0, 0.0, 0.0), radius=0.5)
POST = Obstacle(type="cylinder", center=(2.0, 1.0, 0.0), axis=(0.0, 0.0, 1.0), radius=0.25)
WALL = Obstacle(type="box", center=(2.0, 0.0, 0.5), size=(0.2, 4.0, 3.0))


def _cast(obstacles, origin, dirs, floor_z=-10.0, max_range=10.0):
    rows = pack_obstacles(obstacles, 0.0, 0.0)
    dirs = np.asarray(dirs, dtype=float)
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    out = np.empty(len(dirs))
    cast(np.asarray(origin, dtype=float), dirs, rows, floor_z, max_range, out)
    return out


def test_rays_end_on_the_surfaces_by_hand():
    r = _cast([SPHERE, POST, WALL], (0.0, 0.0, 0.0),
              [(1, 0, 0), (0, 1, 0), (2.0, 1.0, 0.0), (-1, 0, 0)])
    assert r[0] == pytest.approx(1.9, abs=2e-3)                       # the wall's face, before the sphere
    assert math.isinf(r[1])                                           # nothing to the left within 10 m
    assert r[2] == pytest.approx(math.hypot(2.0, 1.0) - 0.25, abs=2e-3)   # straight at the post's axis
    assert math.isinf(r[3])
    # the sphere alone, and a ray that passes 2 cm beside it
    r = _cast([SPHERE], (0.0, 0.0, 0.0), [(1, 0, 0), (3.0, 0.52, 0.0)])
    assert r[0] == pytest.approx(2.5, abs=2e-3) and math.isinf(r[1])


def test_the_floor_and_the_range_limit():
    r = _cast([], (0.0, 0.0, 0.0), [(1, 0, -1), (1, 0, 0), (1, 0, -0.01)], floor_z=-0.1, max_range=5.0)
    assert r[0] == pytest.approx(0.1 * math.sqrt(2.0), abs=1e-9)
    assert math.isinf(r[1])
    assert math.isinf(r[2])   # it meets the floor 10 m out, beyond max_range


def test_the_ring_goes_clockwise_from_forward_and_tilts_with_the_body():
    d = ring_directions(72, (0.0, 0.0, 0.0))
    assert d[0] == pytest.approx([1, 0, 0]) and d[18] == pytest.approx([0, -1, 0], abs=1e-12)   # right: -y
    d = ring_directions(72, (math.pi / 2, 0.0, 0.0))    # facing +y (west, NWU)
    assert d[0] == pytest.approx([0, 1, 0], abs=1e-12) and d[18] == pytest.approx([1, 0, 0], abs=1e-12)
    d = ring_directions(4, (0.0, 0.3, 0.0))             # pitched nose down (theta > 0 about y)
    assert d[0][2] == pytest.approx(-math.sin(0.3)) and d[1][2] == pytest.approx(0.0, abs=1e-12)


def test_a_sector_sends_the_nearest_of_its_rays():
    # a thin post (r 5 cm) 2 m off, 2 degrees right of forward: sector 0's centre ray passes it
    # 7 cm off its axis; the sector's five rays (every degree, as a lidar's scan) find it
    a = math.radians(-2.0)
    post = Obstacle(type="cylinder", center=(2.0 * math.cos(a), 2.0 * math.sin(a), 0.0),
                    axis=(0.0, 0.0, 1.0), radius=0.05)
    rows = pack_obstacles([post], 0.0, 0.0)
    one, _ = _ring(enabled="true", rays_per_sector=1)
    five, _ = _ring(enabled="true")   # the default
    assert one.frame(np.zeros(12), rows, 0.0)["distances"][0] == 1201   # missed: max_range + 1
    d = five.frame(np.zeros(12), rows, 0.0)["distances"]
    # the nearest ray, at -2 degrees, meets the post's face 2 m - r from the ring's axis
    assert d[0] == round(100 * (2.0 - 0.05)) and d[71] == 1201
    assert d[0] < d[1] < 1201   # sector 1's ray at 3 degrees grazes it, 1 degree off its axis
    # sector k's rays span its 5 degrees about k * 5, clockwise
    dirs = ring_directions(72, (0.0, 0.0, 0.0), 5)
    az = -np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0]))
    assert az[0:5] == pytest.approx([-2.0, -1.0, 0.0, 1.0, 2.0])
    assert az[5:10] == pytest.approx([3.0, 4.0, 5.0, 6.0, 7.0])


def _ring(**kw):
    cfg = load_config(None, [f"sitl.range_ring.{k}={v}" for k, v in kw.items()])
    return RangeRing(cfg.sitl.range_ring, cfg.vehicle, seed=3), cfg


def test_a_frame_is_obstacle_distance_in_cm():
    ring, cfg = _ring(enabled="true", max_range=5.0)
    x = np.zeros(12)
    f = ring.frame(x, pack_obstacles([WALL], 0.0, 0.0), 0.0)
    d = f["distances"]
    assert len(d) == 72 and f["increment_f"] == 5.0 and f["increment"] == 5
    assert f["frame"] == mavlink.MAV_FRAME_BODY_FRD and f["max_distance"] == 500
    assert d[0] == 190                    # the wall's face dead ahead, from 0.1 m above the CoG
    assert d[36] == 501                   # behind: nothing within range (max_distance + 1)
    # 45 degrees to the right: the nearest of the sector's rays (43-47 degrees) is its first
    assert d[9] == round(190 / math.cos(math.radians(43)))
    assert not ring.due(0.05) and ring.due(0.1)   # 10 Hz of vehicle time


def test_dropouts_are_unknown_sectors_and_noise_grows_with_range():
    ring, _ = _ring(enabled="true", dropout=0.5, noise=0.05)
    rows = pack_obstacles([WALL], 0.0, 0.0)
    frames = [ring.frame(np.zeros(12), rows, 0.1 * k)["distances"] for k in range(200)]
    unknown = np.mean([[v == 0xFFFF for v in f] for f in frames])
    assert 0.45 < unknown < 0.55
    ahead = np.array([f[0] for f in frames if f[0] != 0xFFFF]) / 100.0
    assert abs(ahead.mean() - 1.9) < 0.03 and 0.06 < ahead.std() < 0.13   # 5 % of 1.9 m


def test_the_sitl_sends_the_ring_over_mavlink():
    """A plain pymavlink client gets OBSTACLE_DISTANCE at 10 Hz of vehicle time: a wall of the
    SITL's world that the companion is not told about, its face 1.9 m ahead."""
    cfg = load_config(None, ["sitl.range_ring.enabled=true", "scenario.obstacles=[]",
                             'sitl.world=[{type="box", center=[2.0, 0.0, 0.5], size=[0.2, 4.0, 3.0]}]'])
    make = peers(PATIENT)
    s, c = next(make)(cfg)
    try:
        got = c.recv("OBSTACLE_DISTANCE", 10.0)
        assert got is not None, "no OBSTACLE_DISTANCE"
        assert got.frame == mavlink.MAV_FRAME_BODY_FRD and got.increment_f == 5.0
        assert got.sensor_type == mavlink.MAV_DISTANCE_SENSOR_LASER
        assert got.distances[0] == 190 and got.distances[36] == got.max_distance + 1, got.distances
        t0 = s.server.vehicle.plant.t
        n0 = s.server.truth()["counters"]["sensor_frames"]
        assert wait_until(lambda: s.server.vehicle.plant.t > t0 + 1.0, 10.0)
        n = s.server.truth()["counters"]["sensor_frames"] - n0
        assert 9 <= n <= 12, n   # 10 Hz of vehicle time
    finally:
        next(make, None)


def test_the_depth_camera_by_hand():
    """A 3 x 3 camera, 60 x 60 deg, 0.1 m forward of the CoG: the centre pixel looks straight
    ahead at the wall's face 1.9 m out (1.8 m from the lens); the top row looks up 20 deg,
    the bottom row down 20 deg at the floor 0.14 m below; the companion places the ends back
    on the surfaces (model.depth_camera.frame_points)."""
    from twdrone_mav.model.depth_camera import frame_points, pixel_rays
    from twdrone_mav.sitl.sensors import DepthCamera
    rays = pixel_rays(3, 3, math.radians(60), math.radians(60), 0.0)
    assert rays[4] == pytest.approx([1, 0, 0]) and rays[1][2] > 0 and rays[7][2] < 0
    assert rays[3][1] > 0 and rays[5][1] < 0          # column 0 looks left (+y FLU)
    cfg = load_config(None, ["sitl.depth_camera.enabled=true", "sitl.depth_camera.width=3",
                             "sitl.depth_camera.height=3", "sitl.depth_camera.hfov_deg=60",
                             "sitl.depth_camera.vfov_deg=60", "sitl.depth_camera.noise=0",
                             "sitl.depth_camera.mount=[0.1, 0.0, 0.0]"])
    cam = DepthCamera(cfg.sitl.depth_camera, cfg.vehicle, 0)
    f = cam.frame(np.zeros(12), pack_obstacles([WALL], 0.0, 0.0), 0.0)
    r = f.ranges.reshape(3, 3)
    assert r[1, 1] == pytest.approx(1.8, abs=2e-3)
    assert r[0, 1] == pytest.approx(1.8 / math.cos(math.radians(20)), abs=3e-3)
    assert r[2, 1] == pytest.approx(0.14 / math.sin(math.radians(20)), abs=2e-3)   # the floor
    origin, ends, hit = frame_points(f, np.zeros(3), np.zeros(3))
    assert ends[4] == pytest.approx([1.9, 0.0, 0.0], abs=2e-3) and ends[7][2] == pytest.approx(-0.14, abs=2e-3)
    # nothing within max_range: no return (0), and so no ray for the map
    f = cam.frame(np.zeros(12), pack_obstacles([], 0.0, 0.0), 0.1)
    assert np.count_nonzero(f.ranges) == 3 and len(frame_points(f, np.zeros(3), np.zeros(3))[1]) == 3
