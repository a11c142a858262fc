"""The reference's heading and the goal test (reference.py), from their definitions."""
import math

import numpy as np
import pytest

from twdrone_mav.planner.reference import (GOAL_DISTANCE_M, GOAL_SPEED_M_S, TrapezoidReference,
                                           goal_reached)


def _x(p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0)):
    x = np.zeros(12)
    x[0:3], x[6:9] = p, v
    return x


def test_goal_reached_at_the_goal_and_at_rest():
    reached, dist, speed = goal_reached(_x((3.0, 0.5, 0.0)), (3.0, 0.5, 0.0))
    assert reached and dist == 0.0 and speed == 0.0


def test_goal_reached_needs_both_distance_and_speed():
    goal = (1.0, 2.0, 0.0)
    # 3-4-5 triangles: distance and speed exactly as built
    near = _x((1.0 + 0.6 * GOAL_DISTANCE_M, 2.0 + 0.8 * GOAL_DISTANCE_M * 0.999, 0.0))
    assert goal_reached(near, goal)[0]
    far = _x((1.0, 2.0 + 1.01 * GOAL_DISTANCE_M, 0.0))
    reached, dist, _ = goal_reached(far, goal)
    assert not reached and dist == pytest.approx(1.01 * GOAL_DISTANCE_M)
    slow = _x(goal, (0.6 * 0.99 * GOAL_SPEED_M_S, 0.0, 0.8 * 0.99 * GOAL_SPEED_M_S))
    assert goal_reached(slow, goal)[0]
    fast = _x(goal, (0.0, 0.0, GOAL_SPEED_M_S))            # the speed bound is strict
    reached, _, speed = goal_reached(fast, goal)
    assert not reached and speed == pytest.approx(GOAL_SPEED_M_S)
    up = _x((1.0, 2.0, 0.5))                                # height counts: a hover above it is not there
    assert not goal_reached(up, goal)[0] and goal_reached(up, goal)[1] == pytest.approx(0.5)


def test_goal_reached_with_an_unknown_state_is_not_reached():
    reached, dist, speed = goal_reached(np.full(12, np.nan), (0.0, 0.0, 0.0))
    assert not reached and math.isnan(dist) and math.isnan(speed)


@pytest.mark.parametrize("goal, heading", [
    ((3.0, 0.5, 0.0), math.atan2(0.5, 3.0)), ((0.0, 2.0, 0.0), math.pi / 2),
    ((-1.0, 0.0, 0.0), math.pi), ((1.0, -1.0, 0.0), -math.pi / 4), ((0.0, 0.0, 2.0), 0.0),
])
def test_reference_heading_is_the_yaw_of_the_line(goal, heading):
    ref = TrapezoidReference((0.0, 0.0, 0.0), goal, 0.5, 0.5)
    assert ref.heading() == pytest.approx(heading)
    # the reference velocity points along that heading (when the line has a horizontal part)
    v = ref.sample([1.0])[0, 3:6]
    if np.hypot(v[0], v[1]) > 0:
        assert math.atan2(v[1], v[0]) == pytest.approx(heading)


def test_a_zero_length_reference_stays_at_the_start():
    ref = TrapezoidReference((1.0, 2.0, 0.0), (1.0, 2.0, 0.0), 0.5, 0.5)
    assert ref.length == 0.0 and ref.t_end == 0.0 and ref.heading() == 0.0
    np.testing.assert_array_equal(ref.sample([0.0, 5.0]), [[1.0, 2.0, 0.0, 0, 0, 0]] * 2)
