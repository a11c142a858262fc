"""The guide on a sensed map (issue 32): the lift the occupancy map asks for, beside the config's.

A `MapSnapshot` is a copy of the map's `blocked` cells (model/occupancy.py: within the vehicle's
inflation of an occupied cell) with the window's corner and voxel size, taken on the control
thread when the guide is to be rebuilt (control/map_replan.py), so the search off that thread
reads one fixed map. `map_lift` is required_lift's counterpart (guide_search.py): the lowest lift
above a ground point at which the CoG keeps `margin` from every blocked cell (a blocked cell
counts as the obstacle's inflated surface, as the packed rows do), BLOCKED where none up to
max_height does; it gives two, from one climb up each column: through space seen free, and
anywhere.

Unknown space on the ground is free: the guide drives through what it has not seen (slowly
enough to stop, the ring and the camera looking ahead), and replans where the map fills in. A
lift is only flown through space seen free (`known`): a wall seen to 1.2 m has a top the sensors
have not seen, and climbing at it to where its seen part ends flies into the rest (measured: the
courses' 2.2 m walls and endless rows of posts, every collision of the tuning set). So a column
whose clear height is unknown asks for the next height seen free above it, or is BLOCKED: the
guide goes round a wall until it has seen over it. Where that finds no way at all (a wall or a
bar across the whole window, seen only from below its top), the rebuild asks once more with
`unseen_lifts` (control/map_replan.py): a lift may then climb through unknown space, as the
ground does, and the map then says what is there (the planner's kernels keep out of what it
blocks). The map proves a goal enclosed only so: what it has not seen may be open.

Opt-in (`sensing.unseen_lift_cost`, `unseen_cost` here): the first ask may already climb
through unknown space, up to `unseen_top`, at that many times a flight's cost per metre, so the
guide weighs flying over a low bar seen only from below against driving round to where its
seen part ends (traced on the library's paper scenario; held out it reached 66/80, 53/80 off).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..model.occupancy_kernels import flag_at
from .guide_search import BLOCKED

RING_DIRECTIONS = 8   # horizontal directions at which the margin is probed around the CoG


@dataclass(frozen=True)
class MapSnapshot:
    """The sensed map as the guide reads it: blocked and known (nx, ny, nz) uint8
    (model/occupancy.py), the window's corner and its voxel size."""
    blocked: np.ndarray
    known: np.ndarray
    origin: np.ndarray
    resolution: float
    unseen_lifts: bool = False   # a lift may climb through unknown space too (the second ask)
    # the first ask: a lift only through unseen space costs unseen_cost more (0: none), up to
    # unseen_top m; higher ones wait for the second ask (sensing.unseen_lift_cost)
    unseen_cost: float = 0.0
    unseen_top: float = math.inf

    @classmethod
    def of(cls, occupancy_map, copy: bool = True) -> "MapSnapshot":
        """The map's cells now (copy False: views, read at once on the map's thread)."""
        blocked, known = occupancy_map.blocked, occupancy_map.known
        return cls(blocked.copy() if copy else blocked, known.copy() if copy else known,
                   np.array(occupancy_map.origin, dtype=float), float(occupancy_map.resolution))

    def lift(self, points, margin: float, max_height: float):
        """(N,) map_lift of the ground points (N, 3)."""
        return self.lifts(points, margin, max_height)[0]

    def lifts(self, points, margin: float, max_height: float):
        """((N,) map_lift of the ground points (N, 3), (N,) cost factor of each: unseen_cost
        where only a lift through unknown space clears, else 1)."""
        pts = np.ascontiguousarray(points, dtype=float)
        seen, anywhere = map_lift(pts, self.blocked, self.known, self.origin, self.resolution,
                                  float(margin), float(max_height))
        factor = np.ones(len(pts))
        if self.unseen_lifts:
            return anywhere, factor
        if self.unseen_cost == 0.0:
            return seen, factor
        only_unseen = (seen == BLOCKED) & (anywhere != BLOCKED) & (anywhere <= self.unseen_top)
        factor[only_unseen] = self.unseen_cost
        return np.where(only_unseen, anywhere, seen), factor

    def blocked_along(self, points) -> np.ndarray:
        """(N,) whether each point (N, 3) lies in a blocked cell."""
        return along(np.ascontiguousarray(points, dtype=float), self.blocked, self.origin,
                     self.resolution)


@njit(cache=True, nogil=True)
def _clear(grid, origin, res, x, y, z, margin):
    """No blocked cell at the point, nor margin away from it (above, below, RING_DIRECTIONS round)."""
    if flag_at(grid, origin, res, x, y, z):
        return False
    if margin <= 0.0:
        return True
    if flag_at(grid, origin, res, x, y, z + margin) or flag_at(grid, origin, res, x, y, z - margin):
        return False
    for q in range(RING_DIRECTIONS):
        a = 2.0 * math.pi * q / RING_DIRECTIONS
        if flag_at(grid, origin, res, x + margin * math.cos(a), y + margin * math.sin(a), z):
            return False
    return True


@njit(cache=True, nogil=True)
def _seen(known, origin, res, x, y, z):
    """The point's voxel or one of its 26 neighbours seen (a camera's rays lie farther apart
    than a voxel a few metres out: space it saw free is crossed by some of them, not all)."""
    for a in range(-1, 2):
        for b in range(-1, 2):
            for c in range(-1, 2):
                if flag_at(known, origin, res, x + a * res, y + b * res, z + c * res):
                    return True
    return False


@njit(cache=True, nogil=True)
def map_lift(points, grid, known, origin, res, margin, max_height):
    """Two (N,) lowest lifts in [0, max_height] (steps of half a voxel) above each point at which
    the CoG is clear of the map's blocked cells by margin: one (seen) where a lift above 0 is
    also seen free, one (anywhere) through unknown space too; BLOCKED where none up to
    max_height is. One climb up each column gives both: anywhere is met first, or with seen."""
    seen = np.full(points.shape[0], BLOCKED)
    anywhere = np.full(points.shape[0], BLOCKED)
    dz = 0.5 * res
    n_z = int(max_height / dz + 1e-9) + 1
    for i in range(points.shape[0]):
        x, y, z0 = points[i, 0], points[i, 1], points[i, 2]
        for q in range(n_z):
            z = z0 + q * dz
            if not _clear(grid, origin, res, x, y, z, margin):
                continue
            if anywhere[i] == BLOCKED:
                anywhere[i] = q * dz
            if q == 0 or _seen(known, origin, res, x, y, z):
                seen[i] = q * dz
                break
    return seen, anywhere


@njit(cache=True, nogil=True)
def along(points, grid, origin, res):
    out = np.zeros(points.shape[0], dtype=np.bool_)
    for i in range(points.shape[0]):
        out[i] = flag_at(grid, origin, res, points[i, 0], points[i, 1], points[i, 2])
    return out
