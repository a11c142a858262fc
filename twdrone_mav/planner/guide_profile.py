"""The guide's height along its path, searched in the vertical plane of the path.

The guide first lifts its ground path over what it crosses (guide.py: the lowest free height
above each point, joined by climbs of slope `guide_slope`). That is right for the library's
courses and wrong where free space is not "everything above the lowest free height": a goal in
the air beyond a bar (the line's climb runs into the bar), a bar just before the goal (the last
descent cuts through it), a bar high enough to drive under on the way to a goal in the air. Where
the lifted profile enters the guide's clearance band anywhere, this search replaces it:

- states: the path's points i (every RESAMPLE_M) x heights q * HEIGHT_STEP_M up to the ceiling,
  a state usable where the CoG keeps the guide's clearance from every inflated obstacle;
- a step i -> i+1 may change the height by at most MAX_SLOPE x the step's length (a multicopter
  may climb or descend straight up or down: a goal just past a bar is landed on from above); it
  costs its length, x (1 + fly_cost) unless both ends are on the ground, plus STEEP_COST per
  unit of slope beyond guide_slope (so climbs are as gentle as the room allows), plus a little
  per metre of height change (no wiggles);
- within END_ZONE_M of the start and the goal the clearance kept is at most their own (a goal
  the planner may reach, closer to a bar than the guide's band, is reached from above);
- the reference then runs along the profile's 3-D length, so a steep part takes its time;
- from the start's height to the goal's, cheapest first (dynamic programming over i).

No usable profile (the path must pass higher than the ceiling, or the goal's height is itself
blocked) is reported as such, and the loop refuses the goal.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..model.obstacles import clearance, near_in_plan

STEEP_COST = 20.0      # per unit of dz/ds beyond guide_slope, per metre
MAX_SLOPE = 30.0       # dz/ds the search allows at all (0.6 m per 2 cm step: nearly vertical)
END_ZONE_M = 0.5
CHANGE_COST = 0.05     # per metre of height change
UNREACHABLE = np.inf


@njit(cache=True)
def free_heights(path_xy, obstacles, bounds, margins, dz, n_z):
    """(N, n_z) bool: the CoG at path point i and height q dz keeps margins[i] from every
    obstacle. bounds: obstacles.plan_bounds (an obstacle far from the point in plan is skipped:
    200 posts over 20 m took 1.5 s without it)."""
    n = path_xy.shape[0]
    out = np.ones((n, n_z), dtype=np.bool_)
    near = np.empty(obstacles.shape[0], dtype=np.int64)
    for i in range(n):
        px, py = path_xy[i, 0], path_xy[i, 1]
        n_near = 0
        for k in range(obstacles.shape[0]):
            if near_in_plan(px, py, bounds[k], margins[i]):
                near[n_near] = k
                n_near += 1
        for q in range(n_z):
            z = q * dz
            for j in range(n_near):
                if clearance(px, py, z, obstacles[near[j]]) < margins[i]:
                    out[i, q] = False
                    break
    return out


@njit(cache=True)
def cheapest_profile(free, ds, dz, q_start, q_goal, fly_factor, slope, max_slope):
    """Height index per path point, start to goal, or an empty array when none is usable."""
    n, n_z = free.shape
    cost = np.full((n, n_z), np.inf)
    prev = np.full((n, n_z), -1, dtype=np.int64)
    if not free[0, q_start] or not free[n - 1, q_goal]:
        return np.empty(0, dtype=np.int64)
    cost[0, q_start] = 0.0
    for i in range(n - 1):
        step = ds[i]
        reach = int(max_slope * step / dz + 1e-9)
        for q in range(n_z):
            c0 = cost[i, q]
            if c0 == np.inf:
                continue
            lo, hi = max(q - reach, 0), min(q + reach, n_z - 1)
            for r in range(lo, hi + 1):
                if not free[i + 1, r]:
                    continue
                rise = abs(r - q) * dz
                c = c0 + step * (1.0 if (q == 0 and r == 0) else fly_factor) + CHANGE_COST * rise
                grade = rise / step if step > 0 else 0.0
                if grade > slope:
                    c += STEEP_COST * (grade - slope) * step
                if c < cost[i + 1, r]:
                    cost[i + 1, r] = c
                    prev[i + 1, r] = q
    if cost[n - 1, q_goal] == np.inf:
        return np.empty(0, dtype=np.int64)
    out = np.empty(n, dtype=np.int64)
    q = q_goal
    for i in range(n - 1, -1, -1):
        out[i] = q
        q = prev[i, q]
    return out


def height_levels(ceiling, start_z, goal_z, dz) -> int:
    """How many heights (q dz, q = 0 ..) the search has: up to the ceiling, the ends included."""
    return int(math.floor(max(ceiling, start_z, goal_z) / dz + 1e-9)) + 1


@njit(cache=True)
def band_entries(path, obstacles, margins, usable):
    """Points of the (N, 3) path closer than margin to an inflated obstacle, where some height
    at that point would not be (a corner the smoothing cut through a post is the planner's to
    round, not a profile's)."""
    out = np.zeros(path.shape[0], dtype=np.bool_)
    for i in range(path.shape[0]):
        if not usable[i]:
            continue
        for k in range(obstacles.shape[0]):
            if clearance(path[i, 0], path[i, 1], path[i, 2], obstacles[k]) < margins[i] - 1e-9:
                out[i] = True
                break
    return out


def vertical_profile(free, s, start_z, goal_z, fly_cost, slope, max_slope, dz):
    """(N,) heights along the path from start_z to goal_z through the free states (see the
    module docstring), or None when there is no such profile below the ceiling. Points with no
    free height at all (a cut corner) are passed at any height."""
    free = free.copy()
    free[~free.any(axis=1)] = True
    n_z = free.shape[1]
    q_start = min(int(round(start_z / dz)), n_z - 1)
    q_goal = min(int(round(goal_z / dz)), n_z - 1)
    free[0, q_start] = free[-1, q_goal] = True   # the ends are where they are (checked before)
    q = cheapest_profile(free, np.diff(s), dz, q_start, q_goal, 1.0 + fly_cost, slope, max_slope)
    if q.size == 0:
        return None
    z = q * dz
    z[0], z[-1] = start_z, goal_z
    return z
