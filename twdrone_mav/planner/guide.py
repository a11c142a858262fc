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
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..model.obstacles import clearance, near_in_plan, plan_bounds
from .guide_profile import (END_ZONE_M, MAX_SLOPE, band_entries, free_heights, height_levels,
                            vertical_profile)
from .reference import TrapezoidReference

GRID_STEP_M = 0.05        # ground-grid cell
HEIGHT_STEP_M = 0.01      # resolution of the lift search
RESAMPLE_M = 0.02         # spacing of the smoothed path's points
SMOOTH_WINDOW_M = 0.3     # moving-average window over the path (straightens the grid's zig-zag)
SMOOTH_LIFT_JUMP_M = 0.1  # smoothing that lifts a point more than this is undone there
GRID_MARGIN_M = 1.5       # the first grid reaches this far beyond start and goal (then it grows)
GUIDE_RANGE_M = 15.0      # planner.guide_range's default: the grid grows at most this far
BLOCKED = -1.0
ENDS_SLOPE = 4.0          # dz/ds of the guide's last descent onto the goal (and first climb)
HIGH_FLIGHT_FACTOR = 3.0  # a metre flown higher than guide_max_height costs this much more again
GUIDE_CEILING_M = 2.0     # planner.guide_ceiling's default: the guide never plans higher


@njit(cache=True)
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


def grid_path(start, goal, lift_at, fly_cost: float, guide_range: float = GUIDE_RANGE_M,
              step: float = GRID_STEP_M, high_above: float = math.inf) -> GuideSearch:
    """Cheapest 8-connected path over the grid from start to goal (xy).

    lift_at(points (N, 3)) -> (N,) required lift or BLOCKED. Cost per metre: 1 on the ground,
    1 + fly_cost where a lift is needed, HIGH_FLIGHT_FACTOR times that where the lift is above
    high_above (guide_max_height: flown over only where going round is much longer). The start
    and goal cells are always enterable. The grid
    first reaches GRID_MARGIN_M beyond the start-goal box (the library's courses are found
    there); where it finds no path it doubles that margin, up to guide_range, and stops early
    when the start's or the goal's free region is enclosed within the grid (no larger grid
    changes that): not found then means proven blocked within guide_range.
    """
    t_start = time.perf_counter()
    margin = min(GRID_MARGIN_M, guide_range)
    while True:
        pts, enclosed = _search(start, goal, lift_at, fly_cost, margin, step, high_above)
        ms = 1e3 * (time.perf_counter() - t_start)
        if pts is not None:
            return GuideSearch(pts, True, None, ms, margin)
        if enclosed or margin >= guide_range:
            why = f"{enclosed} enclosed" if enclosed else f"no path within {guide_range:g} m"
            return GuideSearch(None, False, why, ms, margin)
        margin = min(2.0 * margin, guide_range)


def _search(start, goal, lift_at, fly_cost, margin, step, high_above=math.inf):
    """One grid reaching margin beyond the start-goal box: (xy path or None, None or which end
    ("start", "goal") is enclosed by blocked cells inside the grid)."""
    lo = np.minimum(start[:2], goal[:2]) - margin
    hi = np.maximum(start[:2], goal[:2]) + margin
    nx, ny = (np.ceil((hi - lo) / step).astype(int) + 1)
    xs, ys = lo[0] + step * np.arange(nx), lo[1] + step * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cells = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    lift = lift_at(cells).reshape(nx, ny)
    factor = np.where(lift > 0.0, 1.0 + fly_cost, 1.0)
    factor = np.where(lift > high_above, HIGH_FLIGHT_FACTOR * (1.0 + fly_cost), factor)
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


@njit(cache=True, inline="always")
def _before(d1, i1, j1, d2, i2, j2):
    """Heap order (d, i, j): the order of Python's heapq on (d, (i, j)), so the path found is
    the one the earlier pure-Python search found, tie for tie."""
    if d1 != d2:
        return d1 < d2
    if i1 != i2:
        return i1 < i2
    return j1 < j2


@njit(cache=True)
def dijkstra(factor, blocked, s0, s1, g0, g1, step):
    """Dijkstra on the 8-connected grid from (s0, s1), stopping at (g0, g1): (dist, prev); an
    edge costs step * its length * the mean of its cells' factors."""
    nx, ny = factor.shape
    dist = np.full((nx, ny), np.inf)
    prev = np.full((nx, ny, 2), -1, dtype=np.int64)
    cap = 1024
    hd, hi, hj = np.empty(cap), np.empty(cap, np.int64), np.empty(cap, np.int64)
    n = 1
    hd[0], hi[0], hj[0] = 0.0, s0, s1
    dist[s0, s1] = 0.0
    while n > 0:
        d, i, j = hd[0], hi[0], hj[0]
        n -= 1                      # pop: the last item sifts down from the root
        k = 0
        while True:
            c = 2 * k + 1
            if c >= n:
                break
            if c + 1 < n and _before(hd[c + 1], hi[c + 1], hj[c + 1], hd[c], hi[c], hj[c]):
                c += 1
            if not _before(hd[c], hi[c], hj[c], hd[n], hi[n], hj[n]):
                break
            hd[k], hi[k], hj[k] = hd[c], hi[c], hj[c]
            k = c
        hd[k], hi[k], hj[k] = hd[n], hi[n], hj[n]
        if i == g0 and j == g1:
            break
        if d > dist[i, j]:
            continue
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                if dx == 0 and dy == 0:
                    continue
                a, b = i + dx, j + dy
                if 0 <= a < nx and 0 <= b < ny and not blocked[a, b]:
                    length = math.hypot(float(dx), float(dy))
                    nd = d + step * length * 0.5 * (factor[i, j] + factor[a, b])
                    if nd < dist[a, b]:
                        dist[a, b] = nd
                        prev[a, b, 0], prev[a, b, 1] = i, j
                        if n == cap:        # push: grow the heap's arrays, then sift up
                            cap *= 2
                            hd2, hi2, hj2 = np.empty(cap), np.empty(cap, np.int64), np.empty(cap, np.int64)
                            hd2[:n], hi2[:n], hj2[:n] = hd[:n], hi[:n], hj[:n]
                            hd, hi, hj = hd2, hi2, hj2
                        k = n
                        n += 1
                        while k > 0:
                            p = (k - 1) // 2
                            if not _before(nd, a, b, hd[p], hi[p], hj[p]):
                                break
                            hd[k], hi[k], hj[k] = hd[p], hi[p], hj[p]
                            k = p
                        hd[k], hi[k], hj[k] = nd, a, b
    return dist, prev


@njit(cache=True)
def flood(blocked, i0, j0):
    """The cells reachable from (i0, j0) over unblocked 8-neighbours (a bool mask)."""
    nx, ny = blocked.shape
    seen = np.zeros((nx, ny), dtype=np.bool_)
    stack = np.empty((nx * ny, 2), dtype=np.int64)
    seen[i0, j0] = True
    stack[0, 0], stack[0, 1] = i0, j0
    n = 1
    while n > 0:
        n -= 1
        i, j = stack[n, 0], stack[n, 1]
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                a, b = i + dx, j + dy
                if 0 <= a < nx and 0 <= b < ny and not blocked[a, b] and not seen[a, b]:
                    seen[a, b] = True
                    stack[n, 0], stack[n, 1] = a, b
                    n += 1
    return seen


def resample(points, spacing: float):
    """Points every `spacing` metres along the polyline (both ends kept)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, k]) for k in range(points.shape[1])], axis=1)


def smooth(points, window: int, passes: int = 2):
    """Moving average over `window` points (ends held), `passes` times."""
    p = points.copy()
    half = window // 2
    if half < 1 or len(p) < 3:
        return p
    for _ in range(passes):
        padded = np.concatenate([np.repeat(p[:1], half, 0), p, np.repeat(p[-1:], half, 0)])
        kernel = np.ones(2 * half + 1) / (2 * half + 1)
        p = np.stack([np.convolve(padded[:, k], kernel, mode="valid")
                      for k in range(p.shape[1])], axis=1)
        p[0], p[-1] = points[0], points[-1]
    return p


def smooth_keeping_lift(points, lift_at, window: int):
    """(points, lift): the path smoothed (smooth), except where smoothing takes a point the grid
    drove to off the ground or into a wall (a corner cut into a table's leg: the drone would fly
    over the table it could drive under: a jump of more than SMOOTH_LIFT_JUMP_M); those points,
    and `window` either side, stay where the grid put them. lift: lift_at of the points kept."""
    smoothed = smooth(points, window)
    ground = lambda p: np.column_stack([p[:, 0], p[:, 1], np.zeros(len(p))])
    lift_raw, lift_smooth = lift_at(ground(points)), lift_at(ground(smoothed))
    # higher than the grid's path needs anywhere near (crossing a bar's edge a point earlier
    # is not a cut corner), or blocked where the grid's was not
    near = np.lib.stride_tricks.sliding_window_view(
        np.pad(np.where(lift_raw == BLOCKED, np.inf, lift_raw), window // 2, mode="edge"), window)
    worse = (lift_smooth > near.max(axis=1) + SMOOTH_LIFT_JUMP_M) | \
        ((lift_smooth == BLOCKED) & (lift_raw != BLOCKED))
    if not worse.any():
        return smoothed, lift_smooth
    # those points and `window` either side (a sliding any: np.convolve's "same" would return
    # the kernel's length on a path shorter than it)
    keep = np.lib.stride_tricks.sliding_window_view(
        np.pad(worse, window), 2 * window + 1).any(axis=1)
    out = np.where(keep[:, None], points, smoothed)
    return out, np.where(keep, lift_raw, lift_smooth)


def ramp(lift: np.ndarray, s: np.ndarray, slope: float) -> np.ndarray:
    """max over s' of lift(s') - slope |s - s'|: each lift approached and left along the slope."""
    return np.max(lift[None, :] - slope * np.abs(s[:, None] - s[None, :]), axis=1)


class GuideReference(TrapezoidReference):
    """The paper's trapezoid along the guide path; sample(t) -> (len(t), 6) [xi_d, xi_dot_d]."""

    def __init__(self, start, goal, accel, vmax, obstacles, clearance_m: float, slope: float,
                 max_height: float, fly_cost: float, t0: float = 0.0,
                 guide_range: float = GUIDE_RANGE_M, ceiling: float = GUIDE_CEILING_M,
                 fence=None):
        t_build = time.perf_counter()
        super().__init__(start, goal, accel, vmax, t0=t0)
        top = max(ceiling, max_height)
        if fence is not None and math.isfinite(fence.ceiling):   # no climb through the ceiling
            cap = max(0.0, fence.ceiling - fence.margin - clearance_m)
            max_height, top = min(max_height, cap), min(top, cap)

        bounds = plan_bounds(obstacles)

        def lift_at(points):
            lift = required_lift(points, obstacles, clearance_m, top, HEIGHT_STEP_M, bounds)
            if fence is None or not fence.active:
                return lift
            # outside the fence (less its margin and the guide's clearance) is blocked
            outside = fence.horizontal_clearance(points) < fence.margin + clearance_m
            return np.where(outside, BLOCKED, lift)

        problem = goal_problem(self.goal, obstacles)
        if problem is not None:
            search = GuideSearch(None, False, problem, 0.0, 0.0)
        elif self.length > 0:
            search = grid_path(self.start, self.goal, lift_at, fly_cost, guide_range,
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
        self._set_profile(float(s[-1]))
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

    def _set_profile(self, length: float):
        """The trapezoid (TrapezoidReference.arc) over the path's length instead of the line's."""
        ref = TrapezoidReference([0.0, 0.0, 0.0], [length, 0.0, 0.0], self.accel, self.vmax)
        self.length, self.vpeak, self.t_ramp = ref.length, ref.vpeak, ref.t_ramp
        self.t_cruise, self.t_end = ref.t_cruise, ref.t_end

    def sample(self, t):
        s, v = self.arc(np.atleast_1d(t))
        out = np.empty((len(s), 6))
        for k in range(3):
            out[:, k] = np.interp(s, self.s_path, self.path[:, k])
            out[:, 3 + k] = v * np.interp(s, self.s_path, self.tangent[:, k])
        return out


def make_reference(start, goal, scenario, planner_cfg, obstacles, t0: float = 0.0, fence=None):
    """The planner's reference from start to goal: the guide (default) or the paper's line;
    t0: when it starts (a goal given at run time, reference.TrapezoidReference); fence: a
    model.fence.Fence the guide keeps inside (the line knows none: the planner's cost does). A
    goal straight above or below the start is the line (the guide's path runs along the ground
    and cannot hold a vertical move: a hold after a fence breach, control/fence.py)."""
    if planner_cfg.guide and math.dist(start[:2], goal[:2]) > 0.0:
        return GuideReference(start, goal, scenario.accel, scenario.vmax, obstacles,
                              planner_cfg.guide_clearance, planner_cfg.guide_slope,
                              planner_cfg.guide_max_height, planner_cfg.guide_fly_cost, t0=t0,
                              guide_range=planner_cfg.guide_range,
                              ceiling=planner_cfg.guide_ceiling, fence=fence)
    return TrapezoidReference(start, goal, scenario.accel, scenario.vmax, t0=t0)
