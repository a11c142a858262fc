"""The guide rebuilt on the sensed map (control/map_replan.py) and things that move tracked in
the ring's returns (model/tracks.py): on hand-made maps and frames whose answer is known."""
from __future__ import annotations

import math
import time

import numpy as np

from twdrone_mav.control.map_replan import MapReplanner
from twdrone_mav.model.occupancy import OccupancyConfig, OccupancyMap
from twdrone_mav.model.tracks import Tracker
from twdrone_mav.planner.guide import make_reference
from twdrone_mav.planner.guide_map import MapSnapshot
from twdrone_mav.settings import load_config

CFG = load_config(None, ["scenario.obstacles=[]", "sensing.enabled=true"])


class PlannerStub:
    """What the replanner reads and sets of the planner."""

    def __init__(self, cfg):
        sc = cfg.scenario
        self.obstacles, self.fence = np.zeros((0, 9)), None
        self.reference = make_reference(sc.start, sc.goal, sc, cfg.planner, self.obstacles)

    def set_reference(self, reference):
        self.reference = reference


def map_with_wall():
    """A 12 x 12 x 3 m map with a wall 0.2 m thick at x 1.5 across y -0.6..1.5, seen to 2.9 m
    (the paper's goal (3, 0.5) lies beyond it, the straight line crosses it)."""
    m = OccupancyMap(OccupancyConfig(), 0.3, center=(0.0, 0.0, 0.0))
    i0, j0, _ = np.floor((np.array([1.5, -0.6, 0.0]) - m.origin) / m.resolution).astype(int)
    i1, j1, _ = np.floor((np.array([1.7, 1.5, 0.0]) - m.origin) / m.resolution).astype(int)
    m.blocked[i0:i1, j0:j1, :] = 1
    m.known[i0:i1, j0:j1, :] = 1
    return m


def test_a_path_the_map_blocks_is_rebuilt_round_it_at_once_in_lockstep():
    planner = PlannerStub(CFG)
    r = MapReplanner(CFG, planner, background=False)
    m = map_with_wall()
    x = np.zeros(12)
    x[6] = 0.4                                    # moving at 0.4 m/s along x
    change, taken = r.step(m, x, 1.0)
    assert taken and change is not None and change.purpose == "map" and change.t0 == 1.0
    assert change.velocity == [0.4, 0.0, 0.0]
    path = planner.reference.path
    assert not MapSnapshot.of(m).blocked_along(path).any()
    assert np.allclose(path[-1], CFG.scenario.goal)
    assert planner.reference.arc(np.array([1.0]))[1][0] > 0.0   # taken over in motion
    # the new path is clear: no second build; an unblocked map asks none at all
    assert r.step(m, x, 2.0) == (None, False)
    assert r.summary()["replans"] == 1 and r.summary()["replans_asked"] == 1


def test_off_the_control_thread_it_is_handed_over_once_built_and_dropped_for_another_goal():
    planner = PlannerStub(CFG)
    r = MapReplanner(CFG, planner, background=True)
    m = map_with_wall()
    first = planner.reference
    change, taken = r.step(m, np.zeros(12), 1.0)
    assert taken and change is None and planner.reference is first   # asked, not yet flown
    r._building[0].result(timeout=30)
    change, taken = r.step(m, np.zeros(12), 1.1)
    assert change is not None and change.t0 == 1.1 and not taken and planner.reference is not first
    # a build for a goal no longer flown (a goal at run time came meanwhile) is dropped
    m2 = map_with_wall()
    r._t_last = -math.inf
    planner.reference = make_reference([0, 0, 0], [3.0, 0.5, 0.0], CFG.scenario, CFG.planner,
                                       planner.obstacles)
    assert r.step(m2, np.zeros(12), 2.0) == (None, True)
    r._building[0].result(timeout=30)
    planner.reference = make_reference([0, 0, 0], [-2.0, 0.0, 0.0], CFG.scenario, CFG.planner,
                                       planner.obstacles)
    assert r.step(m2, np.zeros(12), 2.1)[0] is None
    assert r.summary()["replans_dropped"] == 1
    r.close()


def test_a_goal_the_map_encloses_is_said_and_the_reference_flown_stays(caplog):
    planner = PlannerStub(CFG)
    r = MapReplanner(CFG, planner, background=False)
    m = map_with_wall()
    m.blocked[:, :, :] = 0
    gx, gy, _ = np.floor((np.array(CFG.scenario.goal) - m.origin) / m.resolution).astype(int)
    m.blocked[gx - 6:gx + 7, gy - 6:gy + 7, :] = 1       # a box round the goal, to the top
    m.blocked[gx - 4:gx + 5, gy - 4:gy + 5, :] = 0
    m.known[:] = 1
    said = []
    r.say = lambda text, warning: said.append(text if warning else None)
    first = planner.reference
    start = time.monotonic()
    change, taken = r.step(m, np.zeros(12), 1.0)
    assert taken and change is None and planner.reference is first
    assert r.summary()["replans_failed"] == 1 and "enclosed" in caplog.text
    assert time.monotonic() - start < 30
    # said to the ground station once, in a STATUSTEXT's room, and left in the cycle's record
    assert r.failed_now == "goal enclosed" and said == ["twdrone: map replan failed: goal enclosed"]
    assert len(said[0]) <= 50
    r.step(m, np.zeros(12), 1.1)                     # the next cycle: nothing failed in it
    assert r.failed_now is None
    r.step(m, np.zeros(12), 2.0)                     # asked again, failed again: not said again
    assert r.failed_now == "goal enclosed" and len(said) == 1
    assert r.summary()["replan_failures"] == {"goal enclosed": 2}


def test_a_low_wall_round_the_goal_seen_only_from_below_is_flown_over_through_unseen_space(
        caplog):
    """A wall 0.3 m high round the goal, nothing seen above it: with lifts only through space
    seen free the goal is enclosed (a false proof: what lies above was never seen), so the
    rebuild asks again with lifts through unseen space; that is flown, counted and said once,
    not a failure. A replay of the cycle builds the same reference."""
    planner = PlannerStub(CFG)
    r = MapReplanner(CFG, planner, background=False)
    m = OccupancyMap(OccupancyConfig(), 0.3, center=(0.0, 0.0, 0.0))
    gx, gy, _ = np.floor((np.array(CFG.scenario.goal) - m.origin) / m.resolution).astype(int)
    _, _, k1 = np.floor((np.array([0.0, 0.0, 0.3]) - m.origin) / m.resolution).astype(int)
    for grid in (m.blocked, m.known):
        grid[gx - 8:gx + 9, gy - 8:gy + 9, :k1] = 1
        grid[gx - 6:gx + 7, gy - 6:gy + 7, :k1] = 0
    m.known[:, :, :k1] = 1                                   # the ground around seen free
    change, taken = r.step(m, np.zeros(12), 1.0)
    assert taken and change is not None
    s = r.summary()
    assert s["replans"] == 1 and s["replans_failed"] == 0 and s["replans_through_unseen"] == 1
    assert "climbs through space not seen yet" in caplog.text
    path = planner.reference.path
    assert path[:, 2].max() > 0.3                            # over the wall, not through it
    assert not MapSnapshot.of(m).blocked_along(path).any()
    again = MapReplanner(CFG, PlannerStub(CFG), background=False)
    again.replay(m, True, change)
    np.testing.assert_array_equal(again.planner.reference.path, path)
    m.known[:] = 1                                           # seen to the top: enclosed indeed
    m.blocked[gx - 8:gx + 9, gy - 8:gy + 9, :] = m.blocked[gx - 8:gx + 9, gy - 8:gy + 9, :1]
    r2 = MapReplanner(CFG, PlannerStub(CFG), background=False)
    change, taken = r2.step(m, np.zeros(12), 1.0)
    assert taken and change is None and r2.summary()["replans_failed"] == 1


def ring_frame(origin, centre, radius, n=72, far=12.0):
    """A level ring at origin seeing a vertical cylinder: (ends (n, 3), hit (n,)) in sector order."""
    ends, hit = np.zeros((n, 3)), np.zeros(n, bool)
    for i in range(n):
        a = 2 * math.pi * i / n
        d = np.array([math.cos(a), math.sin(a)])
        oc = np.asarray(centre[:2]) - origin[:2]
        b = d @ oc
        disc = b * b - (oc @ oc - radius * radius)
        r = b - math.sqrt(disc) if disc >= 0 and b > 0 else far
        ends[i] = [origin[0] + r * d[0], origin[1] + r * d[1], origin[2]]
        hit[i] = r < far
    return ends, hit


def test_a_walker_crossing_gets_its_velocity_and_a_post_none():
    """A 0.25 m cylinder crossing 2 m ahead at 1.2 m/s, seen at 10 Hz: a mover within 0.25 m/s
    of its velocity within a second; a post beside it is never a mover."""
    tracker = Tracker()
    origin = np.array([0.0, 0.0, 0.1])
    for k in range(12):
        t = 0.1 * k
        walker = (2.0, 1.5 - 1.2 * t)
        e1, h1 = ring_frame(origin, walker, 0.25)
        e2, h2 = ring_frame(origin, (-1.5, 0.5), 0.1)
        ends, hit = np.where(h1[:, None], e1, e2), h1 | h2
        tracker.update(ends, hit, t, origin, math.radians(5.0), 0.0, -0.09, None)
    movers = tracker.movers(1.1)
    assert len(movers) == 1
    _, x, y, vx, vy, half = movers[0]
    assert math.hypot(vx - 0.0, vy + 1.2) < 0.25
    assert math.hypot(x - 2.0, y - (1.5 - 1.2 * 1.1)) < 0.15   # on its axis, not the side seen
    assert 0.1 < half < 0.3


def test_a_track_stands_on_the_axis_behind_the_side_the_ring_sees():
    """A person-sized cylinder (r 0.25 m) seen by a finely scanned ring (1 degree) from 0.8 to
    5 m, on any bearing: its track starts within 5 cm of the axis, 8 cm at 5 m where six rays
    measure its width short (the returns' centroid lies 0.8-0.9 r in front of it)."""
    origin = np.array([0.3, -0.2, 0.1])
    for distance in (0.8, 1.5, 3.0, 5.0):
        for bearing in (0.0, 1.0, 2.5, -2.0):
            centre = origin[0:2] + distance * np.array([math.cos(bearing), math.sin(bearing)])
            ends, hit = ring_frame(origin, centre, 0.25, n=360)
            seen = ends[hit, 0:2].mean(axis=0)
            assert np.hypot(*(seen - centre)) > 0.18          # the side seen, in front of it
            tracker = Tracker()
            tracker.update(ends, hit, 0.0, origin, math.radians(1.0), 0.0)
            (track,) = tracker.tracks
            off = np.hypot(*(track.position(0.0) - centre))
            assert off < (0.05 if distance <= 3.0 else 0.08), (distance, bearing, off)


def test_what_never_stands_in_space_seen_free_is_not_a_mover():
    tracker = Tracker()
    origin = np.array([0.0, 0.0, 0.1])
    for k in range(12):
        ends, hit = ring_frame(origin, (2.0, 1.5 - 1.2 * 0.1 * k), 0.25)
        tracker.update(ends, hit, 0.1 * k, origin, math.radians(5.0), 0.0, -0.09,
                       np.zeros(len(ends), bool))
    assert tracker.movers(1.1) == []


def test_a_walker_that_continues_a_posts_track_becomes_a_mover_on_its_recent_frames():
    """A walker passing a post merges with it in the ring's returns and continues the post's
    track (seen standing for 5 s, never in space seen free); once it walks on into space seen
    free it is a mover within a second: the evidence is its last frames, not its whole life."""
    tracker = Tracker()
    origin = np.array([0.0, 0.0, 0.1])
    for k in range(50):   # 5 s: the post at (2, 0), its returns never in free space
        ends, hit = ring_frame(origin, (2.0, 0.0), 0.25)
        tracker.update(ends, hit, 0.1 * k, origin, math.radians(5.0), 0.0, -0.09,
                       np.zeros(len(ends), bool))
    assert tracker.movers(4.9) == []
    for k in range(50, 62):   # then it walks off along -y at 1.2 m/s, into space seen free
        t = 0.1 * k
        ends, hit = ring_frame(origin, (2.0, -1.2 * (t - 4.9)), 0.25)
        tracker.update(ends, hit, t, origin, math.radians(5.0), 0.0, -0.09, None)
    movers = tracker.movers(6.1)
    assert len(movers) == 1 and math.hypot(movers[0][3], movers[0][4] + 1.2) < 0.3, movers


def test_a_tilted_ring_is_not_read_and_the_tracks_coast():
    tracker = Tracker()
    origin = np.array([0.0, 0.0, 0.1])
    for k in range(8):
        ends, hit = ring_frame(origin, (2.0, 1.5 - 1.2 * 0.1 * k), 0.25)
        tracker.update(ends, hit, 0.1 * k, origin, math.radians(5.0), 0.0)
    (_, x0, y0, *_), = tracker.movers(0.7)
    for k in range(8, 20):   # 1.2 s tilted: nothing read, nothing dropped
        ends, hit = ring_frame(origin, (2.0, 1.5 - 1.2 * 0.1 * k), 0.25)
        tracker.update(ends, hit, 0.1 * k, origin, math.radians(5.0), 0.5)
    (_, x1, y1, *_), = tracker.movers(1.9)
    assert abs(y1 - (y0 - 1.2 * 1.2)) < 0.4


def test_a_wall_is_not_tracked():
    tracker = Tracker()
    origin = np.array([0.0, 0.0, 0.1])
    n = 72
    a = 2 * np.pi * np.arange(n) / n
    ends = np.stack([np.full(n, 2.0), 2.0 * np.tan(a), np.full(n, 0.1)], axis=1)
    hit = np.cos(a) > 0.3                    # the wall x = 2 ahead, over +-72 degrees
    ends[~hit] = 0.0
    for k in range(10):
        tracker.update(ends + [0.0, 0.05 * k, 0.0], hit, 0.1 * k, origin, math.radians(5.0))
    assert tracker.tracks == []
