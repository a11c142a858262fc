"""Boxes and spheres (model/obstacles.py): the signed distance at points whose distance is known
by hand (inside, on a face, beyond a face, an edge, a corner), turned boxes, and the kernels'
square-root-free inside test against clearance < 0 on random points."""
import math

import numpy as np
import pytest

from twdrone_mav.model.obstacles import (KIND_BOX, KIND_CYLINDER, KIND_SPHERE, OB_KIND, box_axes,
                                         clearance, in_collision, inside, pack_obstacles)
from twdrone_mav.settings import Obstacle

PAD = 0.1


def _box(center=(0.0, 0.0, 0.0), size=(2.0, 4.0, 6.0), **turn):
    # d = l = 0: the pad is the margin alone
    return pack_obstacles([Obstacle(type="box", center=center, size=size, **turn)], 0.0, 0.0,
                          PAD)[0]


@pytest.mark.parametrize("p, want", [
    ((0.0, 0.0, 0.0), -1.0 - PAD),                # the centre: 1 m from the nearest face (x)
    ((0.2, 1.5, 0.0), -0.5 - PAD),                # inside, nearest the y face
    ((1.0, 0.3, -2.0), -PAD),                     # on a face
    ((1.5, 0.5, 0.0), 0.5 - PAD),                 # beyond the x face
    ((1.3, -2.4, 0.0), 0.5 - PAD),                # beyond an edge: hypot(0.3, 0.4)
    ((-2.0, 3.0, 4.0), math.sqrt(3.0) - PAD),     # beyond a corner: (1, 1, 1) from it
])
def test_box_clearance_at_known_points(p, want):
    assert clearance(*p, _box()) == pytest.approx(want, abs=1e-12)


def test_a_box_turned_by_yaw_and_by_pitch():
    # yaw 90 degrees: the local x (half size 1) lies along world y
    yawed = _box(yaw=math.pi / 2)
    assert clearance(0.0, 1.5, 0.0, yawed) == pytest.approx(0.5 - PAD, abs=1e-12)
    assert clearance(1.5, 0.0, 0.0, yawed) == pytest.approx(-0.5 - PAD, abs=1e-12)
    # pitch 90 degrees: the local z (half size 3) lies along world x
    pitched = _box(pitch=math.pi / 2)
    assert clearance(2.5, 0.0, 0.0, pitched) == pytest.approx(-0.5 - PAD, abs=1e-12)
    assert clearance(0.0, 0.0, 1.4, pitched) == pytest.approx(0.4 - PAD, abs=1e-12)
    # the axes are a right-handed orthonormal frame whatever the turn
    z, x = map(np.array, box_axes(0.7, -0.4, 1.1))
    assert np.dot(z, x) == pytest.approx(0.0, abs=1e-15)
    assert np.linalg.norm(z) == pytest.approx(1.0) and np.linalg.norm(x) == pytest.approx(1.0)


def test_sphere_clearance():
    row = pack_obstacles([Obstacle(type="sphere", center=(1.0, 1.0, 1.0), radius=0.5)], 0.0, 0.0,
                         PAD)[0]
    assert row[OB_KIND] == KIND_SPHERE
    assert clearance(1.0, 1.0, 2.0, row) == pytest.approx(0.5 - PAD, abs=1e-12)
    assert clearance(1.0, 1.0, 1.0, row) == pytest.approx(-0.5 - PAD, abs=1e-12)
    assert clearance(1.3, 1.4, 1.0, row) == pytest.approx(-PAD, abs=1e-12)


def test_a_cylinder_row_is_what_it_was():
    """The first 9 columns of a cylinder's row as before the other kinds; its kind column 0."""
    row = pack_obstacles([Obstacle(center=(2.0, 0.0, 0.14), axis=(0.0, 2.0, 0.0), radius=0.05,
                                   length=1.0)], 0.28, 0.35, 0.02)[0]
    assert row[OB_KIND] == KIND_CYLINDER
    pad = 0.5 * math.hypot(0.28, 0.35) + 0.02
    np.testing.assert_array_equal(row[:9], [2.0, 0.0, 0.14, 0.0, 1.0, 0.0, 0.05, 0.5, pad])
    assert not row[9:].any()


def test_inside_agrees_with_clearance_on_random_points():
    """The planner's indicator (no square root) is clearance < 0, on turned boxes, spheres and
    cylinders, at points spread over and around each (a point within 1e-9 of the surface is
    either)."""
    rng = np.random.default_rng(7)
    obstacles = []
    for _ in range(12):
        obstacles.append(Obstacle(type="box", center=tuple(rng.uniform(-1, 1, 3)),
                                  size=tuple(rng.uniform(0.05, 1.5, 3)),
                                  yaw=rng.uniform(-3, 3), pitch=rng.uniform(-1.5, 1.5),
                                  roll=rng.uniform(-3, 3)))
    obstacles.append(Obstacle(type="sphere", center=(0.3, -0.2, 0.5), radius=0.4))
    obstacles.append(Obstacle(center=(0.0, 0.5, 0.0), axis=(1.0, 1.0, 0.3), radius=0.2, length=1.0))
    rows = pack_obstacles(obstacles, 0.28, 0.35, 0.02)
    assert (rows[:12, OB_KIND] == KIND_BOX).all()
    checked = {True: 0, False: 0}
    for row in rows:
        pts = row[:3] + rng.uniform(-1.4, 1.4, (3000, 3))
        for p in pts:
            c = clearance(p[0], p[1], p[2], row)
            if abs(c) < 1e-9:
                continue
            assert inside(p[0], p[1], p[2], row) == (c < 0.0), (row, p, c)
            checked[c < 0.0] += 1
    assert min(checked.values()) > 2000   # both sides of every surface were sampled
    assert in_collision(*rows[0, :3], rows) and not in_collision(50.0, 0.0, 0.0, rows)


def test_plan_bounds_hold_every_inflated_obstacle_seen_from_above():
    """Outside an obstacle's plan bounds by more than m, the clearance exceeds m at every height
    (the guide's searches skip it there); a vertical post's bounds are tight, a lying bar of
    infinite length is unbounded along its axis."""
    from twdrone_mav.model.obstacles import near_in_plan, plan_bounds
    rng = np.random.default_rng(11)
    obstacles = [Obstacle(type="box", center=tuple(rng.uniform(-1, 1, 3)),
                          size=tuple(rng.uniform(0.05, 1.5, 3)), yaw=rng.uniform(-3, 3),
                          pitch=rng.uniform(-1.5, 1.5), roll=rng.uniform(-3, 3)) for _ in range(8)]
    obstacles += [Obstacle(type="sphere", center=(0.3, -0.2, 0.5), radius=0.4),
                  Obstacle(center=(0.0, 0.5, 0.0), axis=(1.0, 1.0, 0.3), radius=0.2, length=1.0),
                  Obstacle(center=(0.5, 0.0, 0.0), axis=(0.0, 0.0, 1.0), radius=0.1),
                  Obstacle(center=(0.0, 0.0, 0.3), axis=(0.0, 1.0, 0.0), radius=0.05)]
    rows = pack_obstacles(obstacles, 0.28, 0.35, 0.02)
    bounds = plan_bounds(rows)
    margin = 0.1
    skipped = 0
    for row, b in zip(rows, bounds):
        for p in row[:2] + rng.uniform(-3.0, 3.0, (400, 2)):
            if near_in_plan(p[0], p[1], b, margin):
                continue
            skipped += 1
            heights = np.linspace(-3.0, 3.0, 121)
            assert min(clearance(p[0], p[1], z, row) for z in heights) > margin
    assert skipped > 2000
    post = bounds[-2]
    reach = 0.1 + 0.5 * math.hypot(0.28, 0.35) + 0.02
    assert post[0] == pytest.approx(0.5 - reach, abs=2e-3) and post[1] == pytest.approx(0.5 + reach, abs=2e-3)
    bar = bounds[-1]
    assert bar[2] == -math.inf and bar[3] == math.inf and bar[1] < 1.0
