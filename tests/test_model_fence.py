"""The fence (model/fence.py) against first principles: a point inside or outside a polygon, its
distance to an edge; the kernels' fence cost (planner/kernels.py) against the same; the config's
errors; the guide keeps inside; goals outside refused; the autopilot's limits (control/fence.py)."""
import math

import numpy as np
import pytest

from twdrone_mav.control import fence as run_fence
from twdrone_mav.control.decisions import BREACH_TOLERANCE_M, fence_breach
from twdrone_mav.control.goals import GoalRequest, refusal
from twdrone_mav.model.fence import Fence, edge_distance2, inside_polygon, polygon_problem
from twdrone_mav.planner.kernels import COLLISION_TERM, LANES, outside_fence
from twdrone_mav.planner.packing import pack_fence
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import ConfigError, load_config

from test_planner import T_SMALL, W_OBS, score, state

SQUARE = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
# an L-shaped room: a corridor along x, then one along y; the straight line from (0, 0) to
# (3, 2.5) leaves it at x = 0.84 and comes back at x = 2.3
L_ROOM = ((-0.7, -0.7), (3.7, -0.7), (3.7, 3.2), (2.3, 3.2), (2.3, 0.7), (-0.7, 0.7))
L_ROOM_TOML = "[" + ", ".join(f"[{x}, {y}]" for x, y in L_ROOM) + "]"


# -- geometry --------------------------------------------------------------------------------
def test_inside_a_square_and_an_l_by_hand():
    x = np.array([0.5, 1.5, -0.1, 0.5, 0.999, 0.5])
    y = np.array([0.5, 0.5, 0.5, 1.2, 0.999, -1e-9])
    assert inside_polygon(SQUARE, x, y).tolist() == [True, False, False, False, True, False]
    assert inside_polygon(SQUARE[::-1], x, y).tolist() == [True, False, False, False, True, False]
    # the L: the notch (x < 2.3, y > 0.7) is outside; a ray through a vertex counts once
    px = np.array([0.0, 1.5, 3.0, 1.5, 3.0, 2.0])
    py = np.array([0.0, 1.5, 3.0, 0.7 - 1e-9, 0.7, 0.7])
    assert inside_polygon(L_ROOM, px, py).tolist() == [True, False, True, True, True, False]


def test_distance_to_an_edge_by_hand():
    # perpendicular foot on an edge, and past its end the distance to the vertex
    d2 = edge_distance2(SQUARE, np.array([0.5, 0.5, 2.0, 0.25]), np.array([-2.0, 0.5, 2.0, 0.5]))
    np.testing.assert_allclose(d2, [4.0, 0.25, 2.0, 0.0625], rtol=1e-15)
    f = Fence(polygon=SQUARE)
    np.testing.assert_allclose(f.clearance([[0.5, -2.0, 0.0], [0.5, 0.5, 9.0], [0.25, 0.5, 0.0]]),
                               [-2.0, 0.5, 0.25], rtol=1e-15)
    both = Fence(polygon=SQUARE, circle=(0.0, 0.0, 0.6), ceiling=1.0)
    np.testing.assert_allclose(both.clearance([[0.5, 0.5, 0.0], [0.1, 0.1, 0.9]]),
                               [0.6 - math.sqrt(0.5), 0.1], rtol=1e-12)


def test_polygon_problems_are_named():
    assert polygon_problem(SQUARE) is None and polygon_problem(L_ROOM) is None
    assert "at least 3" in polygon_problem(((0, 0), (1, 0)))
    assert "cross" in polygon_problem(((0, 0), (1, 1), (1, 0), (0, 1)))   # a bow tie
    assert "same point" in polygon_problem(((0, 0), (1, 0), (1, 0), (0, 1)))
    assert "no area" in polygon_problem(((0, 0), (1, 0), (2, 0)))


def test_problem_and_breach_words():
    f = Fence(polygon=SQUARE, ceiling=0.5, margin=0.1)
    assert f.problem([0.5, 0.5, 0.0]) is None
    assert f.problem([1.3, 0.5, 0.0]) == "0.30 m outside the fence"
    assert f.problem([0.5, 0.5, 0.7]) == "above the ceiling 0.5 m"
    x = state(x=1.0 + BREACH_TOLERANCE_M / 2, y=0.5)
    assert fence_breach(x, f) is None                       # within the tolerance
    assert fence_breach(state(x=1.1, y=0.5), f) == "0.10 m outside the fence"
    assert fence_breach(state(x=50.0), Fence()) is None      # no fence: never


# -- the kernels ---------------------------------------------------------------------------------
def test_the_kernel_cost_is_w_obs_per_step_outside_the_fence_less_its_margin():
    """At rest on the ground (no thrust): every one of the T steps at x0 costs w_obs exactly when
    x0 lies outside the polygon less the margin, outside the circle less it, or above the ceiling
    less it (score() also checks the one-sample rollout_cost gives the same terms)."""
    T, zero = T_SMALL, np.zeros((T_SMALL, 4))
    fence = Fence(polygon=L_ROOM, margin=0.1)
    cases = [((0.0, 0.0), 0.0), ((1.5, 1.5), T * W_OBS), ((0.5, 0.65), T * W_OBS),   # in the margin
             ((0.5, 0.55), 0.0), ((3.0, 3.0), 0.0), ((5.0, 0.0), T * W_OBS)]
    for (x, y), expect in cases:
        _, terms = score(state(x=x, y=y), zero, zero, 16, np.zeros((0, 9)), fence=fence)
        np.testing.assert_array_equal(terms[:, COLLISION_TERM], expect, err_msg=f"{(x, y)}")
    circle = Fence(circle=(1.0, 0.0, 0.5), margin=0.1)
    for x, expect in ((1.0, 0.0), (1.35, 0.0), (1.45, T * W_OBS)):
        _, terms = score(state(x=x), zero, zero, 16, np.zeros((0, 9)), fence=circle)
        np.testing.assert_array_equal(terms[:, COLLISION_TERM], expect, err_msg=f"{x}")
    ceiling = Fence(ceiling=0.15, margin=0.1)   # the CoG at rest, z = 0, is below 0.05
    _, terms = score(state(), zero, zero, 16, np.zeros((0, 9)), fence=ceiling)
    assert np.all(terms[:, COLLISION_TERM] == 0.0)
    low = Fence(ceiling=0.1, margin=0.12)   # the plan's ceiling, -0.02 m, is below the ground
    _, terms = score(state(), zero, zero, 16, np.zeros((0, 9)), fence=low)
    np.testing.assert_array_equal(terms[:, COLLISION_TERM], T * W_OBS)


def test_the_one_sample_test_agrees_with_the_geometry():
    """outside_fence (the kernels' form, on packed arrays) == clearance < margin (model/fence.py),
    on random points with all three limits."""
    fence = Fence(polygon=L_ROOM, circle=(1.0, 0.5, 2.6), ceiling=1.2, margin=0.15)
    edges, bounds = pack_fence(fence)
    rng = np.random.default_rng(7)
    pts = rng.uniform([-1.5, -1.5, -0.2], [4.5, 4.0, 1.5], (4000, 3))
    c = fence.clearance(pts)
    keep = np.abs(c - fence.margin) > 1e-9   # not on the boundary itself
    got = np.array([outside_fence(*p, edges, bounds) for p in pts[keep]])
    np.testing.assert_array_equal(got, c[keep] < fence.margin)
    assert 0.1 < got.mean() < 0.9   # both kinds well represented


def test_the_planner_packs_the_configured_fence(cfg):
    p = Planner(load_config(None, [f"safety.fence={L_ROOM_TOML}", "safety.ceiling=1.0",
                                   "scenario.goal=[3.0, 2.5, 0.0]", "scenario.obstacles=[]"]))
    assert p.fence.polygon == L_ROOM and p.fence.ceiling == 1.0 and p.fence.margin == 0.1
    assert p.fence_edges.shape == (6, 6)
    assert Planner(cfg).fence_edges.shape[0] == 0 and not Planner(cfg).fence.active


# -- the config ------------------------------------------------------------------------------
@pytest.mark.parametrize("override, words", [
    ("safety.fence=[[0, 0], [1, 0]]", "safety.fence needs at least 3 vertices"),
    ("safety.fence=[[0, 0], [4, 4], [4, 0], [0, 4]]", "safety.fence edges 0 and 2 cross"),
    ("safety.fence=[[0, 0, 0], [4, 0, 0], [4, 4, 0]]", "safety.fence[0] must have 2 elements"),
    ('safety.fence_breach="return"', "safety.fence_breach must be \"hold\" or \"land\""),
    ("safety.ceiling=0.05", "safety.ceiling must be 0 (none) or above safety.fence_margin"),
    ("safety.ceiling=-1", "safety.ceiling must be 0 (none)"),
    ("safety.fence_margin=-0.1", "safety.fence_margin must be in [0.0, 5.0]"),
    ("safety.fence=[[-1, -1], [2, -1], [2, 2], [-1, 2]]", "scenario.goal = [3.0, 0.5, 0.0] lies "
                                                           "outside the fence"),
    ("safety.fence=[[1, -1], [4, -1], [4, 2], [1, 2]]", "scenario.start = [0.0, 0.0, 0.0] lies "
                                                         "outside the fence"),
    ("safety.fence=[[-1, -1], [3.05, -1], [3.05, 2], [-1, 2]]", "less than safety.fence_margin inside"),
])
def test_config_errors_name_the_key(override, words):
    with pytest.raises(ConfigError, match=None) as err:
        load_config(None, [override])
    assert words in str(err.value)


def test_a_goal_in_the_air_above_the_ceiling_is_a_config_error():
    with pytest.raises(ConfigError, match="scenario.goal .* outside the fence"):
        load_config(None, ["safety.ceiling=0.5", "scenario.goal=[3.0, 0.5, 0.45]"])
    load_config(None, ["safety.ceiling=0.5", "scenario.goal=[3.0, 0.5, 0.35]"])


# -- the guide and goals ---------------------------------------------------------------------
def l_room_config(*more):
    return load_config(None, [f"safety.fence={L_ROOM_TOML}", "scenario.goal=[3.0, 2.5, 0.0]",
                              "scenario.obstacles=[]", *more])


def test_the_guide_goes_round_the_corner_the_straight_line_cuts():
    cfg = l_room_config()
    p = Planner(cfg)
    ref = p.reference
    assert ref.found
    line = np.linspace([0.0, 0.0, 0.0], [3.0, 2.5, 0.0], 50)
    assert p.fence.clearance(line).min() < -0.5            # the straight line leaves the room
    c = p.fence.clearance(ref.path)
    assert c.min() >= p.fence.margin, c.min()               # the guide keeps inside, margin and all
    assert np.allclose(ref.path[-1, :2], [3.0, 2.5])


def test_goals_outside_the_fence_are_refused():
    cfg = l_room_config()
    p = Planner(cfg)

    def req(x, y, z=0.0):
        return GoalRequest((x, y, z), (255, 190), 0.0, None)
    assert refusal(req(3.0, 2.0), cfg, p.obstacles, p.fence) is None
    assert refusal(req(1.5, 1.5), cfg, p.obstacles, p.fence) == "outside the fence"   # the notch
    assert refusal(req(3.65, 1.0), cfg, p.obstacles, p.fence) == "outside the fence"  # in the margin
    assert refusal(req(1.5, 1.5), cfg, p.obstacles) is None   # no fence given: not checked here


# -- the autopilot's limits ------------------------------------------------------------------
def test_the_autopilots_geofence_tightens_the_companions():
    own = Fence(polygon=L_ROOM, ceiling=2.0, margin=0.1, sources=("safety.fence (6 vertices)",))
    params = {"GF_MAX_HOR_DIST": 3.0, "GF_MAX_VER_DIST": 1.5}
    fence, notes = run_fence.with_autopilot(own, "px4", params.get, (0.5, 0.0, 0.0))
    assert fence.polygon == L_ROOM and fence.circle == (0.5, 0.0, 3.0) and fence.ceiling == 1.5
    assert notes == [] and "GF_MAX_HOR_DIST = 3 m around home" in fence.sources
    # the tighter ceiling wins; 0 means off; an unreadable one is said
    looser, notes = run_fence.with_autopilot(own, "sitl", {"GF_MAX_HOR_DIST": 0.0,
                                                           "GF_MAX_VER_DIST": 5.0}.get, (0, 0, 0))
    assert looser.circle is None and looser.ceiling == 2.0 and "above safety.ceiling" in notes[0]
    _, notes = run_fence.with_autopilot(own, "px4", lambda name: None, (0, 0, 0))
    assert len(notes) == 2 and "GF_MAX_HOR_DIST could not be read" in notes[0]
    # ArduCopter's: nothing unless FENCE_ENABLE; FENCE_TYPE's circle (2) and maximum altitude (1)
    ap = {"FENCE_ENABLE": 0.0, "FENCE_TYPE": 7.0, "FENCE_RADIUS": 3.0, "FENCE_ALT_MAX": 1.5}
    same, notes = run_fence.with_autopilot(own, "ardupilot", ap.get, (0.5, 0.0, 0.0))
    assert same == own and notes == []
    ap["FENCE_ENABLE"] = 1.0
    tight, notes = run_fence.with_autopilot(own, "ardupilot", ap.get, (0.5, 0.0, 0.0))
    assert tight.circle == (0.5, 0.0, 3.0) and tight.ceiling == 1.5
    assert "FENCE_RADIUS = 3 m around home" in tight.sources and "FENCE_ALT_MAX = 1.5 m" in tight.sources
    assert notes == ["the autopilot's fence has its polygon (FENCE_TYPE 4: the points are not read): "
                     "keep it wider than the companion's"]
    circle, notes = run_fence.with_autopilot(own, "ardupilot", {**ap, "FENCE_TYPE": 2.0}.get, (0, 0, 0))
    assert circle.circle == (0.0, 0.0, 3.0) and circle.ceiling == 2.0 and notes == []
    _, notes = run_fence.with_autopilot(own, "ardupilot", params.get, (0, 0, 0))   # PX4's names
    assert notes == ["FENCE_ENABLE could not be read: the autopilot's fence is not known"]
    # a goal outside the autopilot's circle cannot be flown
    assert "scenario.goal" in run_fence.outside_problem(fence, (0, 0, 0), (3.0, 2.5, 0.0))
    assert run_fence.outside_problem(fence, (0, 0, 0), (3.0, 0.0, 0.0)) is None
    assert run_fence.outside_problem(Fence(), (0, 0, 0), (99.0, 0.0, 0.0)) is None


def test_the_description_round_trips():
    f = Fence(polygon=L_ROOM, circle=(0.5, 0.0, 3.0), ceiling=1.5, margin=0.1, sources=("a", "b"))
    assert Fence.from_description(f.describe()) == f
    assert Fence.from_description(Fence(margin=0.1).describe()) == Fence(margin=0.1)
    assert LANES == 16   # the kernels' lanes (score() scores one block)
