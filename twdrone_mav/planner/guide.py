"""The guide reference: a coarse path to the goal that drives around what cannot be flown over
and climbs over what cannot be driven around (`planner.guide`; false = the paper's straight line).

The paper's reference is the straight line start -> goal on the ground. MPPI explores only
around its priors (the auxiliary controller tracks the reference; the warm start follows the
last plan), about two seconds ahead, so it cannot find what lies far from that line: a gap in a
row of posts half a metre aside, or the climb over a bar whose inflated region reaches the
ground (measured: the drone stops in front of both, in every seed). The guide finds them once,
when the reference is built:

1. a grid over the ground plane (GRID_STEP_M cells) marks each cell free (the CoG on the ground
   keeps `guide_clearance` from every inflated obstacle), flyable (the lowest such CoG height
   is at most `guide_ceiling`) or blocked (a post, a wall);
2. Dijkstra on the 8-connected grid finds the cheapest path, a metre in the air costing
   (1 + `guide_fly_cost`) metres on the ground, and HIGH_FLIGHT_FACTOR times that above
   `guide_max_height`, so the drone drives whenever a ground path is not much longer, flies only
   across what it cannot drive around, and flies high only where nothing lower will do;
3. the path is resampled and smoothed (moving average), its lift recomputed exactly, and the
   lifts are joined by climbs and descents of slope `guide_slope`, so the drone takes off before
   the obstacle and lands after it. Where that profile enters the clearance band (a goal in the
   air beyond a bar, a bar just before the goal, a bar to pass under on the way up), the
   cheapest profile through free space in the path's vertical plane replaces it
   (guide_profile.py), and the reference then runs along its 3-D length;
4. the trapezoidal speed profile of the paper runs along the path's length.

The grid starts GRID_MARGIN_M beyond the start-goal box and grows where it finds no path, up to
`planner.guide_range` (grid_path). The result says whether a path was found and why not
(`GuideReference.search`: found, reason, build_ms); the loop refuses a goal with no path (the
scenario's before arming, one given at run time with a STATUSTEXT), so the straight line kept
in the object then is never flown.

The parts: guide_search.py (the lift and the grid search, steps 1-2; its Dijkstra and flood fill
in guide_grid.py), guide_path.py (resampling, smoothing and ramps, step 3), guide_profile.py
(the profile through free space); this module builds the reference from them. Their names stay
importable from here.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..model.obstacles import clearance, plan_bounds
from .guide_path import (RESAMPLE_M, SMOOTH_LIFT_JUMP_M, SMOOTH_WINDOW_M, ramp,  # noqa: F401
                         resample, smooth, smooth_keeping_lift)
from .guide_profile import (END_ZONE_M, MAX_SLOPE, band_entries, free_heights, height_levels,
                            vertical_profile)
from .guide_search import (BLOCKED, GRID_MARGIN_M, GRID_STEP_M, GUIDE_RANGE_M,  # noqa: F401
                           HEIGHT_STEP_M, HIGH_FLIGHT_FACTOR, GuideSearch, goal_problem,
                           grid_path, required_lift)
from .guide_grid import dijkstra, flood  # noqa: F401
from .reference import TrapezoidReference

ENDS_SLOPE = 4.0          # dz/ds of the guide's last descent onto the goal (and first climb)
GUIDE_CEILING_M = 2.0     # planner.guide_ceiling's default: the guide never plans higher


class GuideReference(TrapezoidReference):
    """The paper's trapezoid along the guide path; sample(t) -> (len(t), 6) [xi_d, xi_dot_d]."""

    def __init__(self, start, goal, accel, vmax, obstacles, clearance_m: float, slope: float,
                 max_height: float, fly_cost: float, t0: float = 0.0,
                 guide_range: float = GUIDE_RANGE_M, ceiling: float = GUIDE_CEILING_M,
                 fence=None, sensed=None, velocity=None):
        t_build = time.perf_counter()
        super().__init__(start, goal, accel, vmax, t0=t0)
        top = max(ceiling, max_height)
        if fence is not None and math.isfinite(fence.ceiling):   # no climb through the ceiling
            cap = max(0.0, fence.ceiling - fence.margin - clearance_m)
            max_height, top = min(max_height, cap), min(top, cap)

        bounds = plan_bounds(obstacles)

        def lift_and_cost(points):
            """(lift or BLOCKED, cost factor) of each ground point: the config's obstacles, the
            sensed map's (a lift only through unseen space costs more: guide_map.py), the fence."""
            lift = required_lift(points, obstacles, clearance_m, top, HEIGHT_STEP_M, bounds)
            factor = np.ones(len(points))
            if sensed is not None:   # the higher of the two lifts (either BLOCKED: blocked)
                seen, factor = sensed.lifts(points, clearance_m, top)
                lift = np.where((lift == BLOCKED) | (seen == BLOCKED), BLOCKED, np.maximum(lift, seen))
            if fence is None or not fence.active:
                return lift, factor
            # outside the fence (less its margin and the guide's clearance) is blocked
            outside = fence.horizontal_clearance(points) < fence.margin + clearance_m
            return np.where(outside, BLOCKED, lift), factor

        def lift_at(points):
            return lift_and_cost(points)[0]

        problem = goal_problem(self.goal, obstacles)
        if problem is not None:
            search = GuideSearch(None, False, problem, 0.0, 0.0)
        elif self.length > 0:
            search = grid_path(self.start, self.goal, lift_and_cost, fly_cost, guide_range,
                               high_above=max_height)
        else:
            search = GuideSearch(np.stack([self.start[:2], self.goal[:2]]), True, None, 0.0, 0.0)
        # not found: the line is kept only so the object is whole; the loop refuses such a goal
        # (found False, reason) and never flies it
        xy = search.path if search.found else np.stack([self.start[:2], self.goal[:2]])
        xy, lift = smooth_keeping_lift(resample(xy, RESAMPLE_M), lift_at,
                                       int(round(SMOOTH_WINDOW_M / RESAMPLE_M)) | 1)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        # the line's own height (start to goal), lifted where the path crosses an obstacle
        base = self.start[2] + (self.goal[2] - self.start[2]) * s / max(s[-1], 1e-12)
        lift = np.where(lift == BLOCKED, 0.0, lift)  # smoothing cut a corner: the planner copes
        if lift.any():
            # the guide starts and ends on the line (a goal just past a bar is landed on), so
            # near the ends the lift falls at ENDS_SLOPE, steeper than the climbs
            ends = ENDS_SLOPE * np.minimum(s, s[-1] - s)
            z = np.maximum(base, np.minimum(ramp(lift, s, slope), ends))
        else:
            z = base
        if search.found and len(obstacles):
            z, s, search = self._through_free_space(xy, s, z, search, obstacles, bounds,
                                                    clearance_m, top, fly_cost, slope)
        self.path = np.column_stack([xy, z])   # (N, 3) points of the guide, every RESAMPLE_M
        self.s_path = s
        self.tangent = np.gradient(self.path, s, axis=0) if len(s) > 2 else \
            np.repeat((self.path[1:] - self.path[:1]) / max(s[-1], 1e-12), len(s), 0)
        self._set_profile(float(s[-1]), 0.0 if velocity is None else
                          float(np.dot(velocity, self.tangent[0]) / max(np.linalg.norm(self.tangent[0]), 1e-12)))
        search.build_ms = 1e3 * (time.perf_counter() - t_build)   # the whole reference's
        self.search = search

    def _through_free_space(self, xy, s, z, search, obstacles, bounds, margin, ceiling, fly_cost,
                            slope):
        """(z, s, search): the lifted profile where it keeps the clearance; else the cheapest
        profile through free space (guide_profile.py), s then its 3-D length; else not found."""
        n_z = height_levels(ceiling, self.start[2], self.goal[2], HEIGHT_STEP_M)
        margins = np.full(len(xy), float(margin))
        for end in (self.start, self.goal):   # near an end, at most that end's own clearance
            own = max(min(clearance(end[0], end[1], end[2], ob) for ob in obstacles), 0.0)
            near = np.hypot(xy[:, 0] - end[0], xy[:, 1] - end[1]) < END_ZONE_M
            margins[near] = np.minimum(margins[near], own)
        xy = np.ascontiguousarray(xy)
        free = free_heights(xy, obstacles, bounds, margins, HEIGHT_STEP_M, n_z)
        path = np.ascontiguousarray(np.column_stack([xy, z]))
        if not band_entries(path, obstacles, margins, free.any(axis=1)).any():
            return z, s, search
        better = vertical_profile(free, s, self.start[2], self.goal[2], fly_cost, slope,
                                  MAX_SLOPE, HEIGHT_STEP_M)
        if better is None:
            return z, s, GuideSearch(None, False, f"no height profile below {ceiling:g} m over "
                                     "the path", search.build_ms, search.margin_m)
        steps = np.linalg.norm(np.diff(np.column_stack([xy, better]), axis=0), axis=1)
        return better, np.concatenate([[0.0], np.cumsum(steps)]), search

    @property
    def found(self) -> bool:
        return self.search.found

    def _set_profile(self, length: float, v0: float = 0.0):
        """The trapezoid (TrapezoidReference.arc) over the path's length instead of the line's,
        from speed v0 along it."""
        self.length = length
        self._set_speeds(v0)

    def sample(self, t):
        s, v = self.arc(np.atleast_1d(t))
        out = np.empty((len(s), 6))
        for k in range(3):
            out[:, k] = np.interp(s, self.s_path, self.path[:, k])
            out[:, 3 + k] = v * np.interp(s, self.s_path, self.tangent[:, k])
        return out


def make_reference(start, goal, scenario, planner_cfg, obstacles, t0: float = 0.0, fence=None,
                   sensed=None, velocity=None):
    """The planner's reference from start to goal: the guide (default) or the paper's line;
    t0: when it starts (a goal given at run time, reference.TrapezoidReference); fence: a
    model.fence.Fence the guide keeps inside (the line knows none: the planner's cost does). A
    goal straight above or below the start is the line (the guide's path runs along the ground
    and cannot hold a vertical move: a hold after a fence breach, control/fence.py). sensed: a
    guide_map.MapSnapshot whose blocked cells the guide goes round or over too (the line
    ignores it); velocity: the vehicle's where the reference takes over in motion."""
    if planner_cfg.guide and math.dist(start[:2], goal[:2]) > 0.0:
        return GuideReference(start, goal, scenario.accel, scenario.vmax, obstacles,
                              planner_cfg.guide_clearance, planner_cfg.guide_slope,
                              planner_cfg.guide_max_height, planner_cfg.guide_fly_cost, t0=t0,
                              guide_range=planner_cfg.guide_range,
                              ceiling=planner_cfg.guide_ceiling, fence=fence, sensed=sensed,
                              velocity=velocity)
    return TrapezoidReference(start, goal, scenario.accel, scenario.vmax, t0=t0, velocity=velocity)
