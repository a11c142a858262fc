"""The guide on the sensed map (planner/guide_map.py) and a reference taken over in motion
(planner/reference.py's velocity), from first principles: what is blocked, what was seen, the
trapezoid's kinematics."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from twdrone_mav.planner.guide import GuideReference
from twdrone_mav.planner.guide_map import MapSnapshot, _clear, _seen, map_lift
from twdrone_mav.planner.guide_search import BLOCKED
from twdrone_mav.planner.reference import TrapezoidReference

RES = 0.1


def snapshot(shape=(60, 40, 30), origin=(-1.0, -2.0, -0.5)):
    """An empty map: blocked and known all 0; voxel (i, j, k) spans origin + [i, i + 1) RES."""
    return MapSnapshot(np.zeros(shape, np.uint8), np.zeros(shape, np.uint8),
                       np.array(origin, dtype=float), RES)


def cell(m, x, y, z):
    return tuple(int(math.floor((v - o) / RES)) for v, o in zip((x, y, z), m.origin))


def wall(m, x0, x1, top, y0=-2.0, y1=2.0, seen_above=True):
    """Blocked cells for x in [x0, x1), y in [y0, y1), from the window's floor up to top; the
    cells above it seen free (or left unknown)."""
    i0, j0, _ = cell(m, x0, y0, 0.0)
    i1, j1, k1 = cell(m, x1, y1, top)
    m.blocked[i0:i1, max(j0, 0):j1, :k1] = 1
    m.known[i0:i1, max(j0, 0):j1, :k1] = 1
    if seen_above:
        m.known[i0:i1, max(j0, 0):j1, k1:] = 1


def test_an_empty_or_unseen_map_asks_for_no_lift():
    m = snapshot()
    pts = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, 0.0], [50.0, 0.0, 0.0]])   # the last: outside
    np.testing.assert_array_equal(m.lift(pts, 0.1, 2.0), 0.0)


def test_a_wall_seen_over_is_flown_over_clear_of_its_cells_by_the_margin():
    m = snapshot()
    wall(m, 1.0, 1.2, 0.6)                       # blocked up to z 0.6 (cells k < 11)
    lift = m.lift(np.array([[1.1, 0.0, 0.0]]), 0.1, 2.0)[0]
    top = m.origin[2] + cell(m, 1.1, 0.0, 0.6)[2] * RES   # the first free cell's floor: 0.6
    assert lift != BLOCKED and top + 0.1 <= lift < top + 0.1 + RES
    # the CoG there, and margin above and below it, is in no blocked cell
    for dz in (-0.1, 0.0, 0.1):
        assert not m.blocked_along(np.array([[1.1, 0.0, lift + dz]])).any()
    # beside the wall nothing is asked
    assert m.lift(np.array([[0.5, 0.0, 0.0]]), 0.1, 2.0)[0] == 0.0


def test_a_wall_whose_top_was_never_seen_is_not_flown_over():
    """The seen-free rule: the space above what the sensors saw of a wall is unknown, and a
    lift only goes where space was seen free; with no such height below max_height: BLOCKED."""
    m = snapshot()
    wall(m, 1.0, 1.2, 0.6, seen_above=False)
    assert m.lift(np.array([[1.1, 0.0, 0.0]]), 0.1, 2.0)[0] == BLOCKED
    # a height seen free higher up is taken (the margin still kept from the wall's top)
    m.known[cell(m, 1.1, 0.0, 0.0)[0], cell(m, 1.1, 0.0, 0.0)[1], cell(m, 0, 0, 1.2)[2]] = 1
    lift = m.lift(np.array([[1.1, 0.0, 0.0]]), 0.1, 2.0)[0]
    assert 1.1 <= lift < 1.4


def test_on_the_second_ask_a_wall_whose_top_was_never_seen_is_flown_over_just_clear_of_it():
    """unseen_lifts (the rebuild's second ask, where the first found no way): a lift may climb
    through unknown space, and is the lowest that keeps the margin from the wall's seen cells,
    as over a wall seen over."""
    m = snapshot()
    wall(m, 1.0, 1.2, 0.6, seen_above=False)
    unseen = dataclasses.replace(m, unseen_lifts=True)
    lift = unseen.lift(np.array([[1.1, 0.0, 0.0]]), 0.1, 2.0)[0]
    top = m.origin[2] + cell(m, 1.1, 0.0, 0.6)[2] * RES
    assert m.lift(np.array([[1.1, 0.0, 0.0]]), 0.1, 2.0)[0] == BLOCKED
    assert lift != BLOCKED and top + 0.1 <= lift < top + 0.1 + RES
    assert unseen.lift(np.array([[0.5, 0.0, 0.0]]), 0.1, 2.0)[0] == 0.0


def test_both_lifts_of_one_climb_are_the_lowest_heights_that_meet_their_definitions():
    """map_lift's two outputs from one climb, checked point by point on a random map against
    the definition, height by height (steps of half a voxel): anywhere is the lowest height
    clear by the margin; seen the lowest that is also seen free (the ground itself counts as
    seen); BLOCKED where no height up to max_height is."""
    rng = np.random.default_rng(7)
    m = snapshot()
    m.blocked[...] = rng.random(m.blocked.shape) < 0.15   # dense enough that some columns
    m.known[...] = rng.random(m.known.shape) < 0.01       # find no lift, or none seen free
    pts = np.column_stack([rng.uniform(-1.0, 5.0, 200), rng.uniform(-2.0, 2.0, 200),
                           np.zeros(200)])
    seen, anywhere = map_lift(pts, m.blocked, m.known, m.origin, RES, 0.1, 1.5)
    heights = 0.5 * RES * np.arange(int(1.5 / (0.5 * RES) + 1e-9) + 1)

    def lowest(x, y, seen_too):
        for q, h in enumerate(heights):
            if _clear(m.blocked, m.origin, RES, x, y, h, 0.1) and \
                    (not seen_too or q == 0 or _seen(m.known, m.origin, RES, x, y, h)):
                return h
        return BLOCKED

    for (x, y, _), s, a in zip(pts, seen, anywhere):
        assert a == lowest(x, y, False) and s == lowest(x, y, True)
    both = (seen != BLOCKED)
    assert (anywhere[both] <= seen[both]).all() and (anywhere != BLOCKED).sum() >= both.sum()
    assert 0 < both.sum() < (anywhere != BLOCKED).sum() < len(pts)   # every case is met


def test_the_guide_goes_round_a_sensed_wall_through_its_gap():
    m = snapshot()
    wall(m, 1.0, 1.2, 3.0, y0=-2.0, y1=0.3)      # a wall to the window's top, gap above y 0.3
    wall(m, 1.0, 1.2, 3.0, y0=1.1, y1=2.0)
    ref = GuideReference([0.0, 0.0, 0.0], [2.5, 0.0, 0.0], 0.5, 0.5, np.zeros((0, 9)), 0.1, 1.0,
                         1.0, 2.0, sensed=m)
    assert ref.found
    assert not m.blocked_along(ref.path).any()
    crossing = ref.path[np.argmin(np.abs(ref.path[:, 0] - 1.1))]
    assert 0.3 < crossing[1] < 1.1 and crossing[2] < 0.05   # driven through the gap


def test_the_guide_finds_no_path_where_the_map_encloses_the_goal():
    m = snapshot()
    wall(m, 1.0, 1.2, 3.0)   # across the window (y -2..2), to its top; the guide's grid
                             # (guide_range 1.5: y -1.5..1.5) finds no way round it
    ref = GuideReference([0.0, 0.0, 0.0], [2.5, 0.0, 0.0], 0.5, 0.5, np.zeros((0, 9)), 0.1, 1.0,
                         1.0, 2.0, sensed=m, guide_range=1.5)
    assert not ref.found


@pytest.mark.parametrize("v0", [0.0, 0.2, 0.5, 3.0])
def test_a_reference_taken_over_in_motion_starts_at_the_vehicle_s_speed(v0):
    """s(0) = 0, v(0) = v0 (at most vmax, and what still stops within the length), v never
    above vmax, continuous, ends at rest at the goal; s is the integral of v."""
    ref = TrapezoidReference([0, 0, 0], [2.0, 0, 0], 0.5, 0.5, velocity=[v0, 0.3, 0.0])
    t = np.linspace(0.0, ref.t_end + 1.0, 20001)
    s, v = ref.arc(t)
    assert s[0] == 0.0 and v[0] == pytest.approx(min(v0, 0.5))
    assert np.all(v <= 0.5 + 1e-12) and s[-1] == pytest.approx(2.0) and v[-1] == 0.0
    assert np.max(np.abs(np.diff(v))) < 1e-3                  # continuous (dt 1e-4 s)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    np.testing.assert_allclose(integral, s, atol=1e-6)


def test_a_reference_from_rest_is_the_paper_s_trapezoid():
    ref = TrapezoidReference([0, 0, 0], [3.0, 0.5, 0], 0.5, 0.5)
    L = math.hypot(3.0, 0.5)
    assert ref.v0 == 0.0 and ref.t_up == ref.t_ramp == 1.0
    assert ref.t_cruise == pytest.approx((L - 0.5) / 0.5) and ref.t_end == pytest.approx(2.0 + (L - 0.5) / 0.5)
    s, v = ref.arc(np.array([0.5, 1.0, ref.t_end]))
    np.testing.assert_allclose(s, [0.0625, 0.25, L])
    np.testing.assert_allclose(v, [0.25, 0.5, 0.0], atol=1e-12)


def test_a_low_wall_whose_top_was_never_seen_is_flown_over_at_a_cost_on_the_first_ask():
    """unseen_cost (sensing.unseen_lift_cost): where no lift through space seen free clears, a
    lift through unknown space up to unseen_top is taken, just clear of the seen cells by the
    margin as on the second ask, and its cell costs unseen_cost times more; a higher one stays
    BLOCKED (a tall wall's top is left to the second ask), and a lift seen free costs 1."""
    m = snapshot()
    wall(m, 1.0, 1.2, 0.6, seen_above=False)
    costly = dataclasses.replace(m, unseen_cost=2.0, unseen_top=1.0)
    pts = np.array([[1.1, 0.0, 0.0], [0.5, 0.0, 0.0]])
    lift, factor = costly.lifts(pts, 0.1, 2.0)
    top = m.origin[2] + cell(m, 1.1, 0.0, 0.6)[2] * RES
    assert top + 0.1 <= lift[0] < top + 0.1 + RES and lift[1] == 0.0
    np.testing.assert_array_equal(factor, [2.0, 1.0])
    assert m.lifts(pts, 0.1, 2.0)[0][0] == BLOCKED                       # off: as before
    low_top = dataclasses.replace(costly, unseen_top=0.5)                # 0.7 needed: too high
    assert low_top.lifts(pts, 0.1, 2.0)[0][0] == BLOCKED
    seen = snapshot()
    wall(seen, 1.0, 1.2, 0.6)                                            # seen over: no cost
    lift, factor = dataclasses.replace(seen, unseen_cost=2.0, unseen_top=1.0).lifts(pts, 0.1, 2.0)
    assert lift[0] != BLOCKED and factor[0] == 1.0


def _ground_length(ref):
    return float(np.sum(np.linalg.norm(np.diff(ref.path[:, :2], axis=0), axis=1)))


def test_the_guide_weighs_flying_over_an_unseen_top_against_the_way_round():
    """A low wall seen only from below, with a gap at its end: on the first ask the guide goes
    round it through the gap (the only way without a lift through unseen space); with a cost
    for unseen lifts it flies over where going round is longer than that cost makes the
    flight, and goes round again where the cost is high."""
    def world():
        m = snapshot()
        wall(m, 1.0, 1.2, 0.3, y0=-2.0, y1=1.2, seen_above=False)   # gap above y 1.2
        return m
    args = ([0.0, 0.0, 0.0], [2.5, 0.0, 0.0], 0.5, 0.5, np.zeros((0, 9)), 0.1, 1.0, 1.0, 2.0)
    round_it = GuideReference(*args, sensed=world())
    over = GuideReference(*args, sensed=dataclasses.replace(world(), unseen_cost=1.5,
                                                              unseen_top=1.0))
    dear = GuideReference(*args, sensed=dataclasses.replace(world(), unseen_cost=20.0,
                                                              unseen_top=1.0))
    assert round_it.found and over.found and dear.found
    assert round_it.path[np.argmin(np.abs(round_it.path[:, 0] - 1.1)), 1] > 1.2   # the gap
    crossing = over.path[np.argmin(np.abs(over.path[:, 0] - 1.1))]
    assert abs(crossing[1]) < 0.5 and crossing[2] > 0.3                          # over it
    assert _ground_length(over) < _ground_length(round_it) - 1.0
    assert dear.path[np.argmin(np.abs(dear.path[:, 0] - 1.1)), 1] > 1.2          # round again
