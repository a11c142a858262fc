"""The guide's search (planner/guide.py, issue 18): the grid grows only where no path is found,
finds an opening far to the side, proves a blocked course blocked, and says why (GuideSearch)."""
from __future__ import annotations

import heapq
import math
from pathlib import Path

import numpy as np
import pytest

from twdrone_mav.control.goals import unplannable
from twdrone_mav.model.obstacles import clearance, pack_obstacles
from twdrone_mav.planner import guide
from twdrone_mav.planner.guide import GRID_MARGIN_M, GRID_STEP_M, BLOCKED, grid_path, make_reference
from twdrone_mav.settings import ConfigError, Obstacle, load_config

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).parent / "data"
LIBRARY = sorted((ROOT / "config" / "scenarios").glob("*.toml"))


def old_grid_path(start, goal, lift_at, fly_cost, step=GRID_STEP_M):
    """The search before issue 18, verbatim but for its return: one grid GRID_MARGIN_M beyond
    the start-goal box, Dijkstra with Python's heapq. The library's paths must stay its paths."""
    lo = np.minimum(start[:2], goal[:2]) - GRID_MARGIN_M
    hi = np.maximum(start[:2], goal[:2]) + GRID_MARGIN_M
    nx, ny = (np.ceil((hi - lo) / step).astype(int) + 1)
    xs, ys = lo[0] + step * np.arange(nx), lo[1] + step * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cells = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    lift = lift_at(cells).reshape(nx, ny)
    factor = np.where(lift > 0.0, 1.0 + fly_cost, 1.0)
    s = tuple(np.clip(np.round((start[:2] - lo) / step).astype(int), 0, [nx - 1, ny - 1]))
    g = tuple(np.clip(np.round((goal[:2] - lo) / step).astype(int), 0, [nx - 1, ny - 1]))
    factor[s] = factor[g] = 1.0
    blocked = lift == BLOCKED
    blocked[s] = blocked[g] = False
    dist = np.full((nx, ny), np.inf)
    prev = np.full((nx, ny, 2), -1, dtype=int)
    dist[s] = 0.0
    heap = [(0.0, s)]
    moves = [(dx, dy, math.hypot(dx, dy)) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if (i, j) == g:
            break
        if d > dist[i, j]:
            continue
        for dx, dy, length in moves:
            a, b = i + dx, j + dy
            if 0 <= a < nx and 0 <= b < ny and not blocked[a, b]:
                nd = d + step * length * 0.5 * (factor[i, j] + factor[a, b])
                if nd < dist[a, b]:
                    dist[a, b] = nd
                    prev[a, b] = (i, j)
                    heapq.heappush(heap, (nd, (a, b)))
    if not np.isfinite(dist[g]):
        return None
    path = [g]
    while path[-1] != s:
        path.append(tuple(prev[path[-1]]))
    idx = np.array(path[::-1])
    pts = np.stack([xs[idx[:, 0]], ys[idx[:, 1]]], axis=1)
    pts[0], pts[-1] = start[:2], goal[:2]
    return pts


def unit_cost(lift_at):
    """grid_path's lift_and_cost from a plain lift_at: every point costs its flight or drive."""
    return lambda points: (lift_at(points), np.ones(len(points)))


def course(path, *overrides, obstacles=None):
    """(cfg, the planner's packed obstacles, lift_at, start, goal) of a config file."""
    cfg = load_config(path, list(overrides))
    p, v = cfg.planner, cfg.vehicle
    rows = pack_obstacles(obstacles if obstacles is not None else cfg.scenario.obstacles,
                          v.d, v.l, p.obstacle_margin)

    def lift_at(points):
        return guide.required_lift(points, rows, p.guide_clearance, p.guide_max_height,
                                   guide.HEIGHT_STEP_M)
    return cfg, rows, lift_at, np.asarray(cfg.scenario.start, float), np.asarray(cfg.scenario.goal, float)


@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: p.stem)
def test_the_library_keeps_its_paths_on_the_first_grid(path):
    cfg, _, lift_at, start, goal = course(path)
    found = grid_path(start, goal, unit_cost(lift_at), cfg.planner.guide_fly_cost, cfg.planner.guide_range)
    assert found.found and found.reason is None and found.margin_m == GRID_MARGIN_M
    np.testing.assert_array_equal(found.path, old_grid_path(start, goal, lift_at,
                                                            cfg.planner.guide_fly_cost))


def test_a_wall_with_its_opening_3_m_aside_is_found_by_growing_the_grid():
    cfg, rows, lift_at, start, goal = course(DATA / "wall_opening.toml")
    assert old_grid_path(start, goal, lift_at, cfg.planner.guide_fly_cost) is None   # the bug
    ref = make_reference(start, goal, cfg.scenario, cfg.planner, rows)
    assert ref.found and ref.search.margin_m > GRID_MARGIN_M and ref.search.build_ms > 0
    at_wall = ref.path[np.argmin(np.abs(ref.path[:, 0] - 3.0))]
    assert 2.4 < at_wall[1] < 3.6                           # through the opening (posts 2.4, 3.6)
    gaps = [min(clearance(x, y, z, row) for row in rows) for x, y, z in ref.path]
    assert min(gaps) > 0.0                                  # no point inside an inflated post
    assert np.all(ref.path[:, 2] == 0.0)                    # infinite posts: it drives
    assert unplannable(ref) is None


def test_an_enclosed_goal_and_an_enclosed_start_are_proven_so_on_a_small_grid():
    cfg, rows, lift_at, start, goal = course(DATA / "enclosed_goal.toml")
    ref = make_reference(start, goal, cfg.scenario, cfg.planner, rows)
    assert not ref.found and ref.search.reason == "goal enclosed" and ref.search.path is None
    assert ref.search.margin_m == GRID_MARGIN_M             # no need to grow: proven at once
    assert unplannable(ref) == "goal enclosed"
    back = make_reference(goal, start, cfg.scenario, cfg.planner, rows)
    assert back.search.reason == "start enclosed"
    assert ref.search.summary() == {"found": False, "reason": "goal enclosed",
                                    "build_ms": round(ref.search.build_ms, 3)}


def test_a_wall_with_no_opening_within_guide_range_is_not_found():
    wall = tuple(Obstacle(center=(3.0, round(-8 + 0.3 * k, 2), 0.0), axis=(0.0, 0.0, 1.0),
                          radius=0.05) for k in range(54))
    cfg, rows, lift_at, start, goal = course(DATA / "wall_opening.toml", "planner.guide_range=4",
                                             obstacles=wall)
    found = grid_path(start, goal, unit_cost(lift_at), cfg.planner.guide_fly_cost, cfg.planner.guide_range)
    assert not found.found and found.reason == "no path within 4 m" and found.margin_m == 4.0
    assert len("goal refused: " + found.reason) <= 50       # a STATUSTEXT carries it


def test_a_goal_inside_an_obstacle_is_refused_and_one_in_the_clearance_band_is_searched():
    cfg, rows, _, start, _ = course(ROOT / "config" / "scenarios" / "posts.toml")
    post = np.asarray(cfg.scenario.obstacles[0].center)
    pad = rows[0, 8] + rows[0, 6]                           # inflation + margin + radius
    inside = make_reference(start, post + [pad - 0.01, 0.0, 0.0], cfg.scenario, cfg.planner, rows)
    assert not inside.found and inside.search.reason == "goal inside obstacle 0"
    band = post + [pad + 0.5 * cfg.planner.guide_clearance, 0.0, 0.0]   # outside the inflation
    ref = make_reference(start, band, cfg.scenario, cfg.planner, rows)
    assert ref.found and np.allclose(ref.path[-1], band)   # its cell is enterable: it is reached


@pytest.mark.parametrize("bad", ["1.0", "-3", "101"])
def test_guide_range_is_validated(bad):
    with pytest.raises(ConfigError, match="planner.guide_range"):
        load_config(None, [f"planner.guide_range={bad}"])


def test_the_wall_with_its_opening_3_m_aside_is_flown_through_in_closed_loop():
    """In process (tools/harness.py), one seed: the drone drives through the far opening to the
    goal without touching a post (benchmarks: 10 seeds, docs/design.md 4)."""
    from twdrone_mav.tools.harness import run_closed_loop
    cfg = load_config(DATA / "wall_opening.toml", ["scenario.duration=20"])
    run = run_closed_loop(cfg, seed=0)
    assert run.success, (run.final_distance, run.collisions, run.min_clearance)
    assert min(run.min_clearance) > 0.0 and run.flight_time == 0.0   # posts only: it drives


def test_the_harness_refuses_a_blocked_course():
    from twdrone_mav.errors import GuideRefused
    from twdrone_mav.tools.harness import run_closed_loop
    with pytest.raises(GuideRefused, match="goal enclosed"):
        run_closed_loop(load_config(DATA / "enclosed_goal.toml", []), seed=0)


ROOM = ROOT / "config" / "maps" / "room.toml"


def test_the_room_map_is_guided_through_the_door_under_the_table_and_over_the_box():
    """config/maps/room.toml (a mesh: a wall with a door 0 < y < 1, a table with its top at
    0.6 m over 2 < x < 3, a box 0.3 m high across the room over 4 < x < 4.3): the guide goes
    through the door, drives under the table and flies over the box, clear of every box."""
    pytest.importorskip("trimesh")
    cfg, rows, _, start, goal = course(ROOM)
    ref = make_reference(start, goal, cfg.scenario, cfg.planner, rows)
    assert ref.found
    path = ref.path
    at_door = path[np.argmin(np.abs(path[:, 0] - 1.05))]
    assert 0.0 < at_door[1] < 1.0 and at_door[2] < 0.3                  # through the door
    under = path[(path[:, 0] > 2.1) & (path[:, 0] < 2.9)]
    assert len(under) and np.all(under[:, 2] == 0.0) and np.all(np.abs(under[:, 1]) < 0.9)
    over = path[(path[:, 0] > 4.0) & (path[:, 0] < 4.3)]
    assert len(over) and np.all(over[:, 2] > 0.3)                       # over the box
    gaps = [min(clearance(x, y, z, row) for row in rows) for x, y, z in path]
    assert min(gaps) > 0.0


def test_the_room_map_is_flown_through_the_door_in_closed_loop():
    """In process, one seed: through the door, under the table, over the box to the goal without
    touching a box (seen: 0.09 m the least clearance, 3.2 s in the air, at the goal by 12 s)."""
    pytest.importorskip("trimesh")
    from twdrone_mav.tools.harness import run_closed_loop
    run = run_closed_loop(load_config(ROOM, ["scenario.duration=14"]), seed=0)
    assert run.success, (run.final_distance, run.collisions, min(run.min_clearance))
    assert min(run.min_clearance) > 0.0 and run.flight_time > 0.0   # it flew over the box
