"""The guide in three dimensions (planner/guide_profile.py, issue 18): a goal in the air beyond
a bar, a bar just before the goal, a bar higher than guide_max_height that cannot be gone round,
a bar to drive under on the way to a goal in the air. Checked against the geometry itself: every
point of the reference outside every inflated obstacle, the ends where they must be."""
from __future__ import annotations

import numpy as np
import pytest

from twdrone_mav.model.obstacles import clearance, pack_obstacles
from twdrone_mav.planner.guide import make_reference
from twdrone_mav.planner.guide_profile import MAX_SLOPE, cheapest_profile
from twdrone_mav.settings import Obstacle, load_config

CFG = load_config()


def bar(x, z, r=0.05):
    """A lying bar across the course (infinite along y)."""
    return Obstacle(type="cylinder", center=[x, 0.0, z], axis=[0.0, 1.0, 0.0], radius=r)


def guide_of(goal, obstacles, start=(0.0, 0.0, 0.0)):
    rows = pack_obstacles(obstacles, CFG.vehicle.d, CFG.vehicle.l, CFG.planner.obstacle_margin)
    ref = make_reference(np.array(start, float), np.array(goal, float), CFG.scenario, CFG.planner, rows)
    worst = min(min(clearance(p[0], p[1], p[2], r) for r in rows) for p in ref.path)
    return ref, worst


def test_a_goal_in_the_air_beyond_a_bar_is_reached_over_it():
    ref, worst = guide_of((3.0, 0.0, 0.8), [bar(1.5, 0.14)])
    assert ref.found and worst >= CFG.planner.guide_clearance - 1e-9
    assert ref.path[-1, 2] == pytest.approx(0.8)


def test_a_goal_in_the_air_beyond_a_bar_it_could_pass_under():
    ref, worst = guide_of((4.0, 0.0, 0.6), [bar(2.0, 0.75)])
    assert ref.found and worst > 0.0
    at_bar = np.argmin(np.abs(ref.path[:, 0] - 2.0))
    assert ref.path[at_bar, 2] < 0.75     # under it: the way with less flight


@pytest.mark.parametrize("x_bar", [2.6, 2.65, 2.7])
def test_a_bar_just_before_the_goal_is_passed_and_the_goal_landed_on(x_bar):
    """Before the profile search, the last descent cut 3.7 cm into the bar at 2.7 m."""
    ref, worst = guide_of((3.0, 0.0, 0.0), [bar(x_bar, 0.14)])
    assert ref.found and worst > 0.0
    assert ref.path[-1, 2] == 0.0 and ref.path[:, 2].max() > 0.3
    # the reference runs along the 3-D length: a steep descent takes its time
    steps = np.linalg.norm(np.diff(ref.path, axis=0), axis=1)
    assert ref.s_path[-1] == pytest.approx(steps.sum())


def test_a_bar_higher_than_guide_max_height_is_flown_over_when_it_cannot_be_gone_round():
    # a fence of 2.4 m posts 30 m wide with a bar across its top at 1.2 m: no way round within
    # guide_range; over the bar is the only way
    posts = [Obstacle(type="cylinder", center=[2.0, float(y), 0.0], axis=[0.0, 0.0, 1.0],
                      radius=0.05, length=2.4) for y in np.arange(-16.0, 16.01, 0.3)]
    ref, worst = guide_of((4.0, 0.0, 0.0), [bar(2.0, 1.0, 0.2)] + posts)
    assert ref.found and worst > 0.0
    assert ref.path[:, 2].max() > CFG.planner.guide_max_height
    assert ref.path[:, 2].max() <= CFG.planner.guide_ceiling + 1e-9


def test_a_bar_higher_than_the_ceiling_is_refused():
    posts = [Obstacle(type="cylinder", center=[2.0, float(y), 0.0], axis=[0.0, 0.0, 1.0],
                      radius=0.05, length=5.0) for y in np.arange(-16.0, 16.01, 0.3)]
    ref, _ = guide_of((4.0, 0.0, 0.0), posts)
    assert not ref.found and ref.search.reason


def test_the_profile_drives_where_it_can_and_climbs_only_over_what_blocks():
    n, n_z, dz = 101, 61, 0.01
    free = np.ones((n, n_z), dtype=bool)
    free[45:56, :31] = False            # a block 0.30 m high over 0.2 m of path
    ds = np.full(n - 1, 0.02)
    q = cheapest_profile(free, ds, dz, 0, 0, 3.0, 1.0, MAX_SLOPE)
    z = q * dz
    assert np.all(free[np.arange(n), q])                     # never inside
    assert z[0] == 0.0 and z[-1] == 0.0 and z[:20].max() == 0.0 and z[80:].max() == 0.0
    assert z[45:56].min() >= 0.31 - 1e-12
    assert np.all(np.abs(np.diff(z)) <= MAX_SLOPE * 0.02 + 1e-12)
    # no room to spare before the block: the climb there is as gentle as guide_slope allows
    assert np.abs(np.diff(z[:45])).max() <= 1.0 * 0.02 + 1e-12


def test_a_profile_that_would_need_to_be_steeper_than_allowed_is_none():
    n, n_z, dz = 11, 101, 0.01
    free = np.zeros((n, n_z), dtype=bool)
    free[:5, 0] = True                  # on the ground, then only 1 m up one step later
    free[5:, 100] = True
    q = cheapest_profile(free, np.full(n - 1, 0.02), dz, 0, 100, 3.0, 1.0, MAX_SLOPE)
    assert q.size == 0


def box(center, size, yaw):
    return Obstacle(type="box", center=list(center), size=list(size), yaw=yaw)


def test_a_table_whose_leg_the_shortest_path_grazes_is_driven_under():
    # a course of `twdrone courses --seed 0` (course 20): the grid's path passes a leg at the
    # clearance itself; the smoothing once cut that corner, and the cut point's lift (over the
    # table top, 1.11 m) made the guide fly over a table it can drive under
    # (its table top and four legs as the course file writes them, to the mm)
    obs = [box((2.412, -0.217, 0.745), (1.358, 1.745, 0.04), 2.22)] + [
        box((x, y, 0.363), (0.05, 0.05, 0.725), 2.22)
        for x, y in ((1.341, -0.21), (2.69, 0.817), (2.134, -1.251), (3.482, -0.224))]
    ref, worst = guide_of((6.112, -0.703, 0.0), obs)
    assert ref.found and worst > 0.0
    assert ref.path[:, 2].max() == 0.0                 # driven, never lifted
    under = [p for p in ref.path if min(clearance(p[0], p[1], 0.9, r) for r in
             pack_obstacles(obs[:1], CFG.vehicle.d, CFG.vehicle.l, 0.0)) < 0.0]
    assert under, "the path goes under the table top, not round the table"


def test_a_goal_in_the_air_is_climbed_to_and_held():
    """From rest on the ground below a goal 0.8 m up (a reference that stays there), the planner
    closed on its own model takes off and hovers within 3 cm of the goal. Before the thrust's
    effort was measured from hover where the reference flies, and before the flight input space
    had its own (smaller) pitch and roll noise, it stayed on the ground 0.8 m below."""
    from twdrone_mav.model.dynamics import predict_step
    from twdrone_mav.planner.planner import Planner, attitude_transition
    planner = Planner(CFG)

    class Above:
        def sample(self, t):
            out = np.zeros((len(t), 6))
            out[:, 0], out[:, 2] = 3.0, 0.8
            return out
    planner.set_reference(Above())
    v = CFG.vehicle
    att = attitude_transition(CFG.attitude.k_eta, CFG.attitude.k_eta_dot, CFG.planner.dt)
    x, z = np.zeros(12), []
    x[0] = 3.0
    for k in range(250):
        u = planner.plan(x, k * CFG.planner.dt, k).u
        nxt = np.empty(12)
        predict_step(x, u, att, v.m, v.g, v.e, CFG.planner.dt, v.g * CFG.planner.dt, nxt, None)
        x = nxt
        z.append(x[2])
    assert np.all(np.abs(np.array(z[-50:]) - 0.8) < 0.03)   # the last second, hovering
    assert np.hypot(x[0] - 3.0, x[1]) < 0.03 and np.linalg.norm(x[6:9]) < 0.05


def test_smoothing_keeps_the_grids_points_where_it_would_lift_them_also_on_a_short_path():
    """smooth_keeping_lift on a path shorter than its window (a goal given 0.4 m away: once a
    ValueError, the goal refused): where smoothing lifts a point above what the grid's path needs
    nearby, those points and a window either side stay the grid's; elsewhere smoothed."""
    from twdrone_mav.planner.guide import smooth, smooth_keeping_lift
    for n in (24, 200):   # 24 points: shorter than the 31-point dilation
        pts = np.column_stack([np.linspace(0.0, 1.0, n), 0.05 * (np.arange(n) % 2)])   # zig-zag
        # a "table leg" at y < 0.02 around the path's middle: points there need a 1 m lift
        # (the grid's points at y = 0 or 0.05 are clear, the smoothed ones at y ~ 0.025 are not)
        lift_at = lambda q: np.where((q[:, 1] > 0.015) & (q[:, 1] < 0.035) &  # noqa: E731
                                     (np.abs(q[:, 0] - 0.5) < 0.2), 1.0, 0.0)
        out, lift = smooth_keeping_lift(pts, lift_at, 15)
        assert out.shape == pts.shape and lift.shape == (n,)
        smoothed = smooth(pts, 15)
        ground = np.column_stack([smoothed, np.zeros(n)])
        raised = lift_at(ground) > 0
        assert raised.any()
        if raised.any():
            assert np.all(lift == 0.0)   # the cut points were put back where the grid had them
            assert np.array_equal(out[raised], pts[raised])
        else:
            assert np.array_equal(out, smoothed)
