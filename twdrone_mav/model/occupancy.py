"""A bounded 3-D occupancy map around the vehicle (issue 32): what the sensors saw, for the planner.

A fixed window of voxels (OccupancyConfig: 12 x 12 x 3 m at 0.1 m = 120 x 120 x 30 by default)
whose corner lies on the world's voxel lattice and follows the vehicle by whole voxels
(`follow`): cells that leave the window are dropped, cells that enter it are unknown, so the
memory is the same whatever the run's length. `insert` takes one sensor frame in world NWU (the
sensor's origin, N ray ends, whether each ray hit: a max-range return only clears), ray-casts it
(model/occupancy_kernels.py) and lets every cell's log-odds relax toward 0 with the configured
half-life first, so a chair that was moved fades from the map when it is no longer seen, and
space seen free long ago becomes unknown again.

What the planner reads, as plain arrays (C-ordered (nx, ny, nz), index (i, j, k) along world x,
y, z) beside `origin` (3,) float64, the world NWU corner of cell (0, 0, 0), and `resolution`:
    blocked    uint8: 1 within the inflation radius of an occupied cell (centre to centre: a
               sphere, or a vertical cylinder when a half height is given; or of the cell's
               nearest point, whole_cells: sensing.inflation = "cells"), kept up to date
               incrementally around the cells that changed; read with blocked_at(...)
    known      uint8: 1 where the cell was seen free (L <= free_threshold) or occupied
               (L >= occupied_threshold); 0 unknown; known_at
    flags      uint8: what the planner's kernels read, blocked and unknown in one byte
               (FLAG_BLOCKED, FLAG_UNKNOWN: one gather per lookup), refreshed after each change;
               read with flags_at(...) (outside the window: unknown)
    logodds    float32 log-odds, and occupied uint8 (L >= occupied_threshold)
The jitted lookups blocked_at / known_at / logodds_at(grid, origin, res, x, y, z) are re-exported
here for the planner's kernels; outside the window a point is not blocked and not known.
"""
from __future__ import annotations

import math

import numpy as np

from .occupancy_kernels import (FLAG_BLOCKED, FLAG_UNKNOWN, apply_updates, blocked_at,  # noqa: F401
                                cast_rays, decay, flags_at, known_at, logodds_at, rebuild,
                                refresh_flags, restamp, shift)
from .occupancy_settings import OccupancyConfig

__all__ = ["OccupancyConfig", "OccupancyMap", "structuring_element", "blocked_at", "known_at",
           "logodds_at", "flags_at", "FLAG_BLOCKED", "FLAG_UNKNOWN"]


def structuring_element(radius: float, resolution: float, half_height: float | None = None,
                        whole_cells: bool = False):
    """(M, 3) int64 cell offsets within radius of a cell's centre, centre to centre: a sphere,
    or (half_height given) a vertical cylinder of that radius reaching half_height up and down.
    whole_cells: within radius of the cell's nearest point instead (the sphere only): an
    occupied cell says a surface lies somewhere in it and the lookup's point lies anywhere in
    its own cell, so centre to centre misses pairs up to a cell closer than their centres (the
    beam's underside above a vehicle's top: docs/sensing.md)."""
    if not radius >= 0 or (half_height is not None and not half_height >= 0):
        raise ValueError(f"inflation radius and half height must be >= 0 (got {radius}, "
                         f"{half_height})")
    if whole_cells and half_height is not None:
        raise ValueError("whole_cells inflates a sphere: no half height")
    eps = 1e-9
    r = radius / resolution
    n = int(math.floor(r + eps)) + (1 if whole_cells else 0)
    h = n if half_height is None else int(math.floor(half_height / resolution + eps))
    d = np.arange(-n, n + 1)
    dz = np.arange(-h, h + 1)
    i, j, k = (a.ravel() for a in np.meshgrid(d, d, dz, indexing="ij"))
    if whole_cells:   # the gap between the two cells along each axis: |d| - 1 cells, at least 0
        gi, gj, gk = (np.maximum(np.abs(a) - 1, 0) for a in (i, j, k))
        keep = gi * gi + gj * gj + gk * gk <= r * r + eps
    elif half_height is None:
        keep = i * i + j * j + k * k <= r * r + eps
    else:
        keep = i * i + j * j <= r * r + eps
    return np.ascontiguousarray(np.column_stack([i[keep], j[keep], k[keep]]), dtype=np.int64)


class OccupancyMap:
    """The map's arrays and the calls that keep them (see the module's docstring).

    cfg: OccupancyConfig; inflation_radius (m): how far around an occupied cell the planner's
    point is blocked (the vehicle's footprint, e.g. obstacles.inflation(d, l) + a margin);
    inflation_half_height (m) makes the element a vertical cylinder; whole_cells: blocked within
    the radius of any point of an occupied cell, not of its centre (structuring_element);
    center: where the vehicle is (world NWU); t: the clock the half-life runs on (s);
    planner_flags: keep `flags` for the planner's kernels (False: a map only drawn, the log's and
    the live view's mirrors, spares the pass over the window per frame; its flags stay unknown).
    """

    def __init__(self, cfg: OccupancyConfig, inflation_radius: float,
                 inflation_half_height: float | None = None, center=(0.0, 0.0, 0.0), t=0.0,
                 whole_cells: bool = False, planner_flags: bool = True):
        self.cfg = cfg.check()
        self.planner_flags = planner_flags
        self.resolution = float(cfg.resolution)
        self.shape = cfg.cells()
        n = int(np.prod(self.shape))
        self.offsets = structuring_element(inflation_radius, self.resolution, inflation_half_height,
                                           whole_cells)
        if len(self.offsets) >= np.iinfo(np.uint16).max:
            raise ValueError(f"inflation radius {inflation_radius} m is {len(self.offsets)} cells "
                             f"at {self.resolution} m: too many for the map's uint16 counts")
        self.logodds = np.zeros(self.shape, dtype=np.float32)
        self.known = np.zeros(self.shape, dtype=np.uint8)
        self.occupied = np.zeros(self.shape, dtype=np.uint8)
        self.blocked = np.zeros(self.shape, dtype=np.uint8)
        self.flags = np.full(self.shape, FLAG_UNKNOWN, dtype=np.uint8)
        self._count = np.zeros(self.shape, dtype=np.uint16)  # occupied cells whose element holds it
        self._touched = np.zeros(n, dtype=np.uint8)          # one frame's marks (cleared after)
        self._cells = np.empty(n, dtype=np.int32)            # the cells one frame marked
        self._changes = np.empty(n, dtype=np.int32)          # the cells decay unoccupied
        self._flat = tuple(a.reshape(-1) for a in (self.logodds, self.known, self.occupied,
                                                   self.blocked, self._count))
        self._flat_flags = self.flags.reshape(-1)
        size = np.array(self.shape, dtype=float) * self.resolution
        self._anchor = np.array([0.5 * size[0], 0.5 * size[1], cfg.below])  # vehicle - corner
        # horizontally the window follows the vehicle; vertically it stays where it was built
        # (`below` under the start): a window that followed the vehicle up dropped the floor's
        # bars and posts from the map, and the vehicle flew back down into them. Its top is the
        # sensed vehicle's ceiling (occupancy_kernels.flags_at: above it, blocked)
        self._slack = cfg.recentre_distance
        self.index = self._target(center)                     # corner in voxels from world 0
        self.origin = self.index * self.resolution            # corner, world NWU (m)
        self.t = float(t)

    # -- the window ---------------------------------------------------------------------------
    def _target(self, position) -> np.ndarray:
        p = np.asarray(position, dtype=float)
        return np.floor((p - self._anchor) / self.resolution + 0.5).astype(np.int64)

    def follow(self, position) -> bool:
        """Re-centres the window on the vehicle at position (NWU) once it is more than
        recentre_distance from the centre horizontally (vertically the window never moves);
        returns whether it moved. Moves are whole voxels: a world-fixed obstacle stays in the
        same world cell."""
        if not np.all(np.isfinite(np.asarray(position, dtype=float))):
            raise ValueError(f"vehicle position is not finite: {position!r}")
        target = self._target(position)
        target[2] = self.index[2]
        off = np.abs(target - self.index) * self.resolution
        if not np.any(off > self._slack + 1e-9):
            return False
        di, dj, dk = (int(v) for v in target - self.index)
        for grid in (self.logodds, self.known, self.occupied):
            shift(grid, di, dj, dk, grid.dtype.type(0))
        self.index = target
        self.origin = self.index * self.resolution
        nx, ny, nz = self.shape
        rebuild(self._flat[2], self.offsets, nx, ny, nz, self._flat[4], self._flat[3])
        self.refresh_flags()
        return True

    # -- sensing ------------------------------------------------------------------------------
    def decay_to(self, t: float) -> int:
        """Every cell's log-odds relaxed toward 0 over t - self.t (none if t is not later);
        returns how many cells stopped being occupied (the inflation follows)."""
        n = self._decay(t)
        self.refresh_flags()
        return n

    def _decay(self, t: float) -> int:
        dt = float(t) - self.t
        if not dt > 0:
            return 0
        self.t = float(t)
        factor = self.cfg.decay_factor(dt)
        if factor == 1.0:
            return 0
        cfg = self.cfg
        L, known, occ, blocked, count = self._flat
        n = decay(L, known, occ, factor, cfg.free_threshold, cfg.occupied_threshold, self._changes)
        nx, ny, nz = self.shape
        return restamp(L, occ, cfg.occupied_threshold, self._changes, n, self.offsets, nx, ny, nz,
                       count, blocked)

    def insert(self, sensor, points, hit, t: float) -> int:
        """One sensor frame: sensor (3,) its origin, points (N, 3) the rays' ends, hit (N,) bool
        whether each ray hit something (False: free up to its end, a max-range return), all
        world NWU, at time t (s). Decays to t, casts the rays, updates the log-odds and the
        inflation; returns how many cells the frame touched."""
        sensor = np.ascontiguousarray(sensor, dtype=np.float64).reshape(3)
        points = np.ascontiguousarray(points, dtype=np.float64)
        hit = np.ascontiguousarray(hit, dtype=np.bool_).reshape(-1)
        if points.ndim != 2 or points.shape[1] != 3 or len(hit) != len(points):
            raise ValueError(f"points must be (N, 3) and hit (N,): got {points.shape} and "
                             f"{hit.shape}")
        if not np.all(np.isfinite(sensor)):
            raise ValueError(f"sensor origin is not finite: {sensor!r}")
        self._decay(t)
        cfg = self.cfg
        nx, ny, nz = self.shape
        L, known, occ, blocked, count = self._flat
        n = cast_rays(self._touched, self._cells, 0, nx, ny, nz, self.origin, self.resolution,
                      sensor, points, hit, cfg.min_hit_z)
        apply_updates(L, known, self._touched, self._cells, n, cfg.hit, cfg.miss, cfg.clamp_min,
                      cfg.clamp_max, cfg.free_threshold, cfg.occupied_threshold)
        restamp(L, occ, cfg.occupied_threshold, self._cells, n, self.offsets, nx, ny, nz, count,
                blocked)
        self.refresh_flags()
        return n

    def rebuild_blocked(self):
        """The inflation from scratch (what restamp keeps incrementally; for checks and tests)."""
        nx, ny, nz = self.shape
        rebuild(self._flat[2], self.offsets, nx, ny, nz, self._flat[4], self._flat[3])
        self.refresh_flags()

    def refresh_flags(self):
        """flags from blocked and known, after any change to either (a pass over the window;
        the map's own calls do it: for arrays changed from outside, as the bench does); none
        for a map built with planner_flags False (a drawing's mirror)."""
        if self.planner_flags:
            refresh_flags(self._flat[3], self._flat[1], self._flat_flags)

    # -- lookups (Python side; the kernels call blocked_at / known_at directly) ---------------
    def blocked_at(self, x, y, z) -> bool:
        return bool(blocked_at(self.blocked, self.origin, self.resolution, x, y, z))

    def known_at(self, x, y, z) -> bool:
        return bool(known_at(self.known, self.origin, self.resolution, x, y, z))

    def flags_at(self, x, y, z) -> int:
        return int(flags_at(self.flags, self.origin, self.resolution, x, y, z))

    def logodds_at(self, x, y, z) -> float:
        return float(logodds_at(self.logodds, self.origin, self.resolution, x, y, z))

    def arrays(self) -> dict:
        """Every array the map holds (their nbytes are fixed when the map is built)."""
        return {"logodds": self.logodds, "known": self.known, "occupied": self.occupied,
                "blocked": self.blocked, "flags": self.flags, "count": self._count,
                "touched": self._touched,
                "cells": self._cells, "changes": self._changes, "offsets": self.offsets}
