"""OBSTACLE_DISTANCE (MAVLink 330) -> world NWU rays (model/frames.py obstacle_distance_points):
analytic cases in both frames, every special value, the conventions of frames.py's rotations,
a message through pymavlink and into the occupancy map."""
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twdrone_mav.model import frames
from twdrone_mav.model.dynamics import rotation
from twdrone_mav.model.frames import (MAV_FRAME_BODY_FRD, MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED,
                                      OBSTACLE_UNKNOWN, obstacle_distance_points)

U = OBSTACLE_UNKNOWN
MIN_CM, MAX_CM = 20, 1000


def ring(sectors: dict, n=72):
    """72 sectors, unknown but for {index: cm}."""
    d = [U] * n
    for j, cm in sectors.items():
        d[j] = cm
    return d


def rays(d, frame=MAV_FRAME_BODY_FRD, psi=0.0, position=(0.0, 0.0, 0.0), increment=5,
         increment_f=0.0, angle_offset=0.0, **kw):
    return obstacle_distance_points(d, increment, increment_f, angle_offset, MIN_CM, MAX_CM,
                                    frame, psi, position, **kw)


def test_the_frame_constants_are_mavlinks():
    assert (MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD) == \
        (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD)
    assert OBSTACLE_UNKNOWN == np.iinfo(np.uint16).max


def test_dead_ahead_at_2_m_lies_along_the_heading():
    o, ends, hit = rays(ring({0: 200}))
    np.testing.assert_allclose(o, 0.0)
    np.testing.assert_allclose(ends, [[2.0, 0.0, 0.0]], atol=1e-12)
    assert hit.tolist() == [True]
    _, ends, _ = rays(ring({0: 200}), psi=math.pi / 2)            # facing West: +y in NWU
    np.testing.assert_allclose(ends, [[0.0, 2.0, 0.0]], atol=1e-12)
    _, ends, _ = rays(ring({0: 200}), position=(1.0, -2.0, 0.5))
    np.testing.assert_allclose(ends, [[3.0, -2.0, 0.5]], atol=1e-12)


def test_body_frd_sectors_turn_clockwise_from_the_front():
    _, ends, _ = rays(ring({18: 300}))                            # 90 deg clockwise: the right
    np.testing.assert_allclose(ends, [[0.0, -3.0, 0.0]], atol=1e-12)
    _, ends, _ = rays(ring({54: 300}))                            # 270 deg: the left, +y
    np.testing.assert_allclose(ends, [[0.0, 3.0, 0.0]], atol=1e-12)
    _, ends, _ = rays(ring({18: 300}), psi=math.pi / 2)           # facing West, right is North
    np.testing.assert_allclose(ends, [[3.0, 0.0, 0.0]], atol=1e-12)
    _, ends, _ = rays(ring({36: 100}), psi=math.radians(30))      # behind
    np.testing.assert_allclose(ends, [[-math.cos(math.radians(30)), -0.5, 0.0]], atol=1e-12)


def test_local_ned_and_global_sectors_are_compass_bearings_whatever_the_yaw():
    for frame in (MAV_FRAME_LOCAL_NED, MAV_FRAME_GLOBAL):
        for psi in (0.0, 1.0, -2.5):
            _, ends, _ = rays(ring({0: 200, 18: 200, 36: 200}), frame=frame, psi=psi)
            # North = +x, East = -y, South = -x in NWU
            np.testing.assert_allclose(ends, [[2, 0, 0], [0, -2, 0], [-2, 0, 0]], atol=1e-12)


def test_increment_f_angle_offset_and_counter_clockwise_rings():
    # a forward 87 deg camera's ring: 1.5 deg sectors from 43.5 deg left; sector 29 is ahead
    _, ends, _ = rays(ring({29: 150, 0: 150}), increment=0, increment_f=1.5, angle_offset=-43.5)
    a = math.radians(43.5)
    np.testing.assert_allclose(ends, [[1.5 * math.cos(a), 1.5 * math.sin(a), 0], [1.5, 0, 0]],
                               atol=1e-12)
    _, ends, _ = rays(ring({18: 100}), increment=5, increment_f=-5.0)   # increment_f wins: CCW
    np.testing.assert_allclose(ends, [[0.0, 1.0, 0.0]], atol=1e-12)
    _, ends, _ = rays(ring({1: 100}), increment=10)                     # the uint8 increment
    np.testing.assert_allclose(ends, [[math.cos(math.radians(10)), -math.sin(math.radians(10)),
                                       0.0]], atol=1e-12)


def test_unknown_nothing_in_range_and_too_near():
    d = ring({0: U, 1: MAX_CM + 1, 2: MAX_CM, 3: MIN_CM, 4: MIN_CM - 1, 5: 0, 6: 40000})
    _, ends, hit = rays(d)
    r = np.linalg.norm(ends, axis=1)
    # sector 1 (max + 1) and 6 (beyond max): free rays to max range; 2, 3 hits; 0, 4, 5 dropped
    np.testing.assert_allclose(r, [10.0, 10.0, 0.2, 10.0], atol=1e-12)
    assert hit.tolist() == [False, True, True, False]
    np.testing.assert_allclose(np.degrees(np.arctan2(-ends[:, 1], ends[:, 0])), [5, 10, 15, 30],
                               atol=1e-9)
    _, ends, hit = rays(ring({}))
    assert ends.shape == (0, 3) and hit.shape == (0,)


def test_the_mount_turns_with_the_yaw_only():
    o, ends, _ = rays(ring({0: 100}), psi=math.pi / 2, position=(1.0, 1.0, 0.3),
                      mount=(0.1, 0.0, 0.2))
    np.testing.assert_allclose(o, [1.0, 1.1, 0.5], atol=1e-12)
    np.testing.assert_allclose(ends, [[1.0, 2.1, 0.5]], atol=1e-12)


def test_body_frd_agrees_with_the_frames_rotations():
    """A sector's FRD direction (cos a, sin a, 0), taken to FLU (vec_ned_to_nwu) and to the world
    by the yaw's rotation, is where the function puts it."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        psi, j = rng.uniform(-math.pi, math.pi), int(rng.integers(0, 72))
        a = math.radians(5 * j)
        expected = rotation(np.array([psi, 0.0, 0.0])) @ frames.vec_ned_to_nwu(
            [math.cos(a), math.sin(a), 0.0]) * 2.5
        _, ends, _ = rays(ring({j: 250}), psi=psi)
        np.testing.assert_allclose(ends[0], expected, atol=1e-12)


def test_refuses_what_it_cannot_place():
    with pytest.raises(ValueError, match="frame 8"):
        rays(ring({0: 100}), frame=mavlink.MAV_FRAME_BODY_NED)
    with pytest.raises(ValueError, match="without an increment"):
        rays(ring({0: 100}), increment=0, increment_f=0.0)
    with pytest.raises(ValueError, match="is above max_distance"):
        obstacle_distance_points(ring({}), 5, 0.0, 0.0, 101, 100, MAV_FRAME_BODY_FRD, 0.0,
                                 (0, 0, 0))


def test_a_message_through_pymavlink_into_the_map():
    from twdrone_mav.model.occupancy import OccupancyConfig, OccupancyMap
    # a wall 2.05 m to the right (FRD) of a vehicle at the origin facing North: sectors 9..27
    d = [U] * 72
    for j in range(9, 28):
        a = math.radians(5 * j - 90)
        d[j] = int(round(205 / math.cos(a)))
    d[0] = 501                                           # nothing ahead within 5 m
    msg = mavlink.MAVLink_obstacle_distance_message(
        time_usec=1, sensor_type=mavlink.MAV_DISTANCE_SENSOR_LASER, distances=d, increment=5,
        min_distance=20, max_distance=500, increment_f=0.0, angle_offset=0.0,
        frame=mavlink.MAV_FRAME_BODY_FRD)
    got = mavlink.MAVLink(None).decode(bytearray(msg.pack(mavlink.MAVLink(None))))
    origin, ends, hit = obstacle_distance_points(
        got.distances, got.increment, got.increment_f, got.angle_offset, got.min_distance,
        got.max_distance, got.frame, 0.0, (0.0, 0.0, 0.4))
    assert len(ends) == 20 and hit.sum() == 19
    np.testing.assert_allclose(ends[hit][:, 1], -2.05, atol=0.006)    # the wall at y = -2.05
    m = OccupancyMap(OccupancyConfig(), 0.0, center=(0.0, 0.0, 0.0))
    m.insert(origin, ends, hit, 0.0)
    assert m.occupied.sum() >= 15
    assert np.allclose(((np.argwhere(m.occupied)[:, 1] + 0.5) * 0.1 + m.origin[1]), -2.05)
    assert m.known_at(4.9, 0.0, 0.4) and not m.blocked_at(4.9, 0.0, 0.4)  # ahead: seen free


def test_a_tilted_rings_hit_that_may_be_the_floor_is_a_free_ray():
    """Pitched 0.4 rad nose down: sector 17 (85 degrees right) hits at 4.89 m. Along its centre
    the ray is then 0.166 m below the ring; its rays span 82.5 to 87.5 degrees, and the one at
    82.5 descends most (elevation -sin(0.4) cos(82.5 deg)): 0.248 m below at that range. With
    the floor 0.2 m below the ring the return may be the floor's: a free ray to 4.89 m along the
    centre; with the floor farther down (0.3 m) a hit there. Dead ahead (3 m, 1.17 m down) the
    centre ray is the sector's lowest: a hit, below the floor or above it (the map takes one
    below as floor); a level ring's side sectors stay level: hits, whatever the floor."""
    eta = (0.0, 0.4, 0.0)
    R = rotation(np.asarray(eta))
    d = ring({17: 489, 0: 300, 30: MAX_CM + 1})

    def direction(deg):
        return R @ [math.cos(math.radians(deg)), -math.sin(math.radians(deg)), 0.0]

    def rays(floor_z, eta=eta):
        return frames.obstacle_distance_rays(d, 5.0, 0.0, MIN_CM, MAX_CM, MAV_FRAME_BODY_FRD,
                                             eta, (0.0, 0.0, 0.0), floor_z=floor_z)

    lowest = 4.89 * -math.sin(0.4) * math.cos(math.radians(82.5))
    assert lowest == pytest.approx(min(4.89 * direction(85 + e)[2] for e in (-2.5, 0, 2.5)))
    assert lowest < -0.2 < 4.89 * direction(85)[2] and -0.3 < lowest
    for floor_z, hits in ((-0.2, [True, False, False]), (-0.3, [True, True, False])):
        _, ends, hit = rays(floor_z)
        assert hit.tolist() == hits
        assert ends[0] == pytest.approx(3.0 * direction(0), abs=1e-9)   # the ends never move
        assert ends[1] == pytest.approx(4.89 * direction(85), abs=1e-9)
        assert ends[2] == pytest.approx(MAX_CM * 0.01 * direction(150), abs=1e-9)
    _, level, hit = rays(-0.05, eta=(0.3, 0.0, 0.0))
    assert level[:, 2] == pytest.approx(0.0, abs=1e-12) and hit.tolist() == [True, True, False]
