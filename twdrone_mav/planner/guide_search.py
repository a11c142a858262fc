"""The guide's search (guide.py, steps 1 and 2): which ground cells need a lift, and the cheapest
path over the grid of them from start to goal.

required_lift: the lowest height above a point at which the CoG keeps the guide's clearance from
every inflated obstacle (BLOCKED where none up to max_height does). grid_path: Dijkstra
(guide_grid.py) on a grid that starts GRID_MARGIN_M beyond the start-goal box and grows where it
finds no path, up to `planner.guide_range`; its GuideSearch says whether a path was found and why
not. goal_problem: a goal the guide cannot end at.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..model.obstacles import clearance, near_in_plan
from .guide_grid import dijkstra, flood

GRID_STEP_M = 0.05        # ground-grid cell
HEIGHT_STEP_M = 0.01      # resolution of the lift search
GRID_MARGIN_M = 1.5       # the first grid reaches this far beyond start and goal (then it grows)
GUIDE_RANGE_M = 15.0      # planner.guide_range's default: the grid grows at most this far
BLOCKED = -1.0
HIGH_FLIGHT_FACTOR = 3.0  # a metre flown higher than guide_max_height costs this much more again


@njit(cache=True, nogil=True)   # nogil: guides are built off the control thread
def required_lift(points, obstacles, margin, max_height, dz, bounds=None):
    """(N,) lowest lift in [0, max_height] above each point at which the CoG keeps margin from
    every obstacle; BLOCKED where no lift up to max_height does. bounds: plan_bounds of the
    obstacles, to skip those far from a point in plan (None: try every one)."""
    out = np.full(points.shape[0], BLOCKED)
    n_z = int(max_height / dz + 1e-9) + 1
    near = np.empty(obstacles.shape[0], dtype=np.int64)
    for i in range(points.shape[0]):
        n_ob = 0
        for k in range(obstacles.shape[0]):
            if bounds is None or near_in_plan(points[i, 0], points[i, 1], bounds[k], margin):
                near[n_ob] = k
                n_ob += 1
        if n_ob == 0:
            out[i] = 0.0
            continue
        last = 0   # the obstacle that blocked the height below: it is tried first (a post blocks all)
        for q in range(n_z):
            z = points[i, 2] + q * dz
            free = True
            for k in range(n_ob):
                o = near[(last + k) % n_ob]
                if clearance(points[i, 0], points[i, 1], z, obstacles[o]) < margin:
                    free = False
                    last = (last + k) % n_ob
                    break
            if free:
                out[i] = q * dz
                break
    return out


@dataclass
class GuideSearch:
    """What the guide's search found: the xy path from start to goal, or why there is none.
    reason is short (a STATUSTEXT carries it); build_ms: the search's time (the whole reference's
    in GuideReference.search)."""
    path: np.ndarray | None   # (N, 2) xy, start to goal; None when not found
    found: bool
    reason: str | None
    build_ms: float
    margin_m: float           # how far beyond start and goal the last grid searched reached

    def summary(self) -> dict:
        """summary.json's `guide` key."""
        return {"found": self.found, "reason": self.reason, "build_ms": round(self.build_ms, 3)}


def goal_problem(goal, obstacles) -> str | None:
    """Why the guide cannot end at goal: it lies inside an inflated obstacle (index into
    obstacles); None when it can. (A goal in the guide's clearance band is searched for: its cell
    is enterable, and where the band encloses it the search says "goal enclosed".)"""
    g = np.asarray(goal, dtype=float)
    for i in range(len(obstacles)):
        if clearance(g[0], g[1], g[2], obstacles[i]) < 0.0:
            return f"goal inside obstacle {i}"
    return None


def grid_path(start, goal, lift_and_cost, fly_cost: float, guide_range: float = GUIDE_RANGE_M,
              step: float = GRID_STEP_M, high_above: float = math.inf) -> GuideSearch:
    """Cheapest 8-connected path over the grid from start to goal (xy).

    lift_and_cost(points (N, 3)) -> ((N,) required lift or BLOCKED, (N,) cost factor of each
    point). Cost per metre: 1 on the ground, 1 + fly_cost where a lift is needed,
    HIGH_FLIGHT_FACTOR times that where the lift is above high_above (guide_max_height: flown
    over only where going round is much longer), all times the point's factor. The start
    and goal cells are always enterable. The grid
    first reaches GRID_MARGIN_M beyond the start-goal box (the library's courses are found
    there); where it finds no path it doubles that margin, up to guide_range, and stops early
    when the start's or the goal's free region is enclosed within the grid (no larger grid
    changes that): not found then means proven blocked within guide_range.
    """
    t_start = time.perf_counter()
    margin = min(GRID_MARGIN_M, guide_range)
    while True:
        pts, enclosed = _search(start, goal, lift_and_cost, fly_cost, margin, step, high_above)
        ms = 1e3 * (time.perf_counter() - t_start)
        if pts is not None:
            return GuideSearch(pts, True, None, ms, margin)
        if enclosed or margin >= guide_range:
            why = f"{enclosed} enclosed" if enclosed else f"no path within {guide_range:g} m"
            return GuideSearch(None, False, why, ms, margin)
        margin = min(2.0 * margin, guide_range)


def _search(start, goal, lift_and_cost, fly_cost, margin, step, high_above=math.inf):
    """One grid reaching margin beyond the start-goal box: (xy path or None, None or which end
    ("start", "goal") is enclosed by blocked cells inside the grid)."""
    lo = np.minimum(start[:2], goal[:2]) - margin
    hi = np.maximum(start[:2], goal[:2]) + margin
    nx, ny = (np.ceil((hi - lo) / step).astype(int) + 1)
    xs, ys = lo[0] + step * np.arange(nx), lo[1] + step * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cells = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    lift, extra = lift_and_cost(cells)
    lift, extra = lift.reshape(nx, ny), extra.reshape(nx, ny)
    factor = np.where(lift > 0.0, 1.0 + fly_cost, 1.0)
    factor = extra * np.where(lift > high_above, HIGH_FLIGHT_FACTOR * (1.0 + fly_cost), factor)
    s = tuple(np.clip(np.round((start[:2] - lo) / step).astype(int), 0, [nx - 1, ny - 1]))
    g = tuple(np.clip(np.round((goal[:2] - lo) / step).astype(int), 0, [nx - 1, ny - 1]))
    factor[s] = factor[g] = 1.0
    blocked = lift == BLOCKED
    blocked[s] = blocked[g] = False
    dist, prev = dijkstra(factor, blocked, s[0], s[1], g[0], g[1], step)
    if not np.isfinite(dist[g]):
        # Dijkstra flooded the start's whole free region: enclosed if it never met the border
        if not _touches_border(np.isfinite(dist)):
            return None, "start"
        if not _touches_border(flood(blocked, g[0], g[1])):
            return None, "goal"
        return None, None
    path = [g]
    while path[-1] != s:
        path.append(tuple(prev[path[-1]]))
    idx = np.array(path[::-1])
    pts = np.stack([xs[idx[:, 0]], ys[idx[:, 1]]], axis=1)
    pts[0], pts[-1] = start[:2], goal[:2]
    return pts, None


def _touches_border(mask) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
