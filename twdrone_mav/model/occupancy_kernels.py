"""The occupancy map's numba kernels (model/occupancy.py holds the arrays and calls these): pure
functions over preallocated arrays, no Python objects, no I/O.

Grids are C-ordered (nx, ny, nz) arrays, cell (i, j, k) spanning [corner + (i, j, k) res,
corner + (i + 1, j + 1, k + 1) res) in world NWU; the update kernels take their flat views
(f = (i ny + j) nz + k). The lookups the planner's kernels call (blocked_at, known_at,
logodds_at) take the 3-D grid, the window's corner (3,) and the resolution.

One sensor frame is cast in two passes (OctoMap's computeUpdate): cast_rays marks each cell a
ray crosses (FREE_BIT) or ends in (HIT_BIT) in a scratch grid and lists each marked cell once;
apply_updates then changes each listed cell's log-odds once (a hit wins over a miss in the same
frame) and clears the scratch. Rays of one frame that end in the same voxel as an earlier ray of
the same kind are skipped (END_* bits): from one origin they cross nearly the same cells, and a
depth frame's cost becomes the number of distinct end voxels, not of pixels.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

FREE_BIT = 1     # a ray crossed the cell this frame
HIT_BIT = 2      # a ray ended in the cell (the cell's hit; wins over FREE_BIT)
END_HIT = 4      # a hit ray already ended in this cell this frame: later ones are skipped
END_FREE = 8     # likewise a free ray (a max-range return, or one that leaves the window)
END_FLOOR = 16   # likewise a hit below min_hit_z (clears its ray, marks nothing at its end)

# the planner's flags (OccupancyMap.flags, refresh_flags): one gather gives both
FLAG_BLOCKED = 1  # within the inflation of an occupied cell (`blocked`)
FLAG_UNKNOWN = 2  # neither seen free nor occupied (not `known`); outside the window too


@njit(cache=True, inline="always")
def _mark(touched, cells, n, f, bit):
    old = touched[f]
    if old == 0:
        cells[n] = f
        n += 1
    touched[f] = old | bit
    return n


@njit(cache=True, inline="always")
def _clip(o, d, size, t0, t1):
    """The segment o + t d (t in [t0, t1]) clipped to [0, size] along one axis: (t0, t1)."""
    if d == 0.0:
        if o < 0.0 or o > size:
            return 1.0, 0.0
        return t0, t1
    ta = (0.0 - o) / d
    tb = (size - o) / d
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@njit(cache=True, inline="always")
def _cell(u, n):
    """floor(u) clamped to [0, n - 1]."""
    c = int(math.floor(u))
    return 0 if c < 0 else (n - 1 if c > n - 1 else c)


@njit(cache=True, inline="always")
def _boundary(c, step, o, d):
    """The t at which the ray o + t d leaves cell c along one axis (inf if it never does)."""
    if step > 0:
        return (c + 1 - o) / d
    if step < 0:
        return (c - o) / d
    return np.inf


@njit(cache=True)
def cast_rays(touched, cells, n, nx, ny, nz, corner, res, sensor, points, hit, min_hit_z):
    """Marks the cells of each ray sensor -> points[r] (3-D DDA, Amanatides & Woo 1987) in
    touched (flat uint8 scratch, 0 outside this frame's cells) and lists newly marked cells in
    cells[n:]; returns the new n. A hit ray (hit[r], its end in the window, z >= min_hit_z)
    marks its end HIT_BIT and the cells before FREE_BIT; a free ray marks all its cells FREE_BIT,
    its end included; a floor hit marks the cells before its end. The part of a ray outside the
    window is dropped (an end outside makes the ray free up to where it leaves)."""
    sx, sy, sz = float(nx), float(ny), float(nz)
    ox = (sensor[0] - corner[0]) / res
    oy = (sensor[1] - corner[1]) / res
    oz = (sensor[2] - corner[2]) / res
    for r in range(points.shape[0]):
        px = (points[r, 0] - corner[0]) / res
        py = (points[r, 1] - corner[1]) / res
        pz = (points[r, 2] - corner[2]) / res
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            continue
        dx, dy, dz = px - ox, py - oy, pz - oz
        t0, t1 = _clip(ox, dx, sx, 0.0, 1.0)
        t0, t1 = _clip(oy, dy, sy, t0, t1)
        t0, t1 = _clip(oz, dz, sz, t0, t1)
        if t0 > t1:
            continue                                   # the ray misses the window
        inside = 0.0 <= px < sx and 0.0 <= py < sy and 0.0 <= pz < sz
        if inside:
            ei, ej, ek = int(math.floor(px)), int(math.floor(py)), int(math.floor(pz))
        else:
            ei, ej, ek = _cell(ox + t1 * dx, nx), _cell(oy + t1 * dy, ny), _cell(oz + t1 * dz, nz)
        kind = END_FREE
        if inside and hit[r]:
            kind = END_HIT if points[r, 2] >= min_hit_z else END_FLOOR
        fe = (ei * ny + ej) * nz + ek
        if touched[fe] & kind:
            continue                                   # a ray of this kind already ended here
        n = _mark(touched, cells, n, fe, kind)
        i, j, k = _cell(ox + t0 * dx, nx), _cell(oy + t0 * dy, ny), _cell(oz + t0 * dz, nz)
        si = 1 if dx > 0 else (-1 if dx < 0 else 0)
        sj = 1 if dy > 0 else (-1 if dy < 0 else 0)
        sk = 1 if dz > 0 else (-1 if dz < 0 else 0)
        ri, rj, rk = abs(ei - i), abs(ej - j), abs(ek - k)   # steps left along each axis
        tx, ty, tz = _boundary(i, si, ox, dx), _boundary(j, sj, oy, dy), _boundary(k, sk, oz, dz)
        ddx = 1.0 / abs(dx) if dx != 0.0 else np.inf
        ddy = 1.0 / abs(dy) if dy != 0.0 else np.inf
        ddz = 1.0 / abs(dz) if dz != 0.0 else np.inf
        # exactly ri + rj + rk steps, each along the axis whose boundary comes first among those
        # with steps left: the walk ends in the end cell whatever the rounding
        for _ in range(ri + rj + rk):
            f = (i * ny + j) * nz + k                  # _mark, written out: 4x faster here
            old = touched[f]
            if old == 0:
                cells[n] = f
                n += 1
            touched[f] = old | FREE_BIT
            bx = tx if ri > 0 else np.inf
            by = ty if rj > 0 else np.inf
            bz = tz if rk > 0 else np.inf
            if bx <= by and bx <= bz:
                i += si
                tx += ddx
                ri -= 1
            elif by <= bz:
                j += sj
                ty += ddy
                rj -= 1
            else:
                k += sk
                tz += ddz
                rk -= 1
        if kind == END_HIT:
            n = _mark(touched, cells, n, fe, HIT_BIT)
        elif kind == END_FREE:
            n = _mark(touched, cells, n, fe, FREE_BIT)
    return n


@njit(cache=True)
def apply_updates(logodds, known, touched, cells, n, hit, miss, lo, hi, free_thr, occ_thr):
    """Each listed cell's log-odds changed once: + hit if a ray ended in it, else + miss if one
    crossed it; clamped to [lo, hi]; known refreshed; the scratch cleared."""
    for m in range(n):
        c = cells[m]
        b = touched[c]
        touched[c] = 0
        if b & HIT_BIT:
            v = logodds[c] + hit
        elif b & FREE_BIT:
            v = logodds[c] + miss
        else:
            continue
        v = lo if v < lo else (hi if v > hi else v)
        logodds[c] = v
        known[c] = 1 if (v <= free_thr or v >= occ_thr) else 0


@njit(cache=True)
def decay(logodds, known, occupied, factor, free_thr, occ_thr, changes):
    """Every cell's log-odds times factor (toward 0, unknown); known refreshed; the cells whose
    occupied flag no longer holds listed in changes; returns how many."""
    n = 0
    f32 = np.float32(factor)
    for c in range(logodds.shape[0]):
        v = logodds[c] * f32
        logodds[c] = v
        known[c] = 1 if (v <= free_thr or v >= occ_thr) else 0
        if occupied[c] != 0 and not v >= occ_thr:
            changes[n] = c
            n += 1
    return n


@njit(cache=True, inline="always")
def _stamp(c, delta, offsets, nx, ny, nz, count, blocked):
    i = c // (ny * nz)
    j = (c // nz) % ny
    k = c % nz
    for m in range(offsets.shape[0]):
        ii, jj, kk = i + offsets[m, 0], j + offsets[m, 1], k + offsets[m, 2]
        if 0 <= ii < nx and 0 <= jj < ny and 0 <= kk < nz:
            f = (ii * ny + jj) * nz + kk
            if delta > 0:
                count[f] += 1
                if count[f] == 1:
                    blocked[f] = 1
            else:
                count[f] -= 1
                if count[f] == 0:
                    blocked[f] = 0


@njit(cache=True)
def restamp(logodds, occupied, occ_thr, cells, n, offsets, nx, ny, nz, count, blocked):
    """The inflation updated around the listed cells only: a cell that became occupied adds one
    to count in its structuring element (offsets (M, 3)), one that stopped takes one away;
    blocked = count > 0. Returns how many cells changed state."""
    changed = 0
    for m in range(n):
        c = cells[m]
        now = 1 if logodds[c] >= occ_thr else 0
        if now == occupied[c]:
            continue
        occupied[c] = now
        _stamp(c, 1 if now else -1, offsets, nx, ny, nz, count, blocked)
        changed += 1
    return changed


@njit(cache=True)
def rebuild(occupied, offsets, nx, ny, nz, count, blocked):
    """count and blocked from scratch: every occupied cell's structuring element stamped."""
    count[:] = 0
    blocked[:] = 0
    for c in range(occupied.shape[0]):
        if occupied[c]:
            _stamp(c, 1, offsets, nx, ny, nz, count, blocked)


@njit(cache=True)
def shift(grid, di, dj, dk, fill):
    """In place: grid[i, j, k] = old grid[i + di, j + dj, k + dk], fill where that lies outside
    (the window moved by (di, dj, dk) cells). Each axis is walked in the order that reads a cell
    before it is overwritten."""
    nx, ny, nz = grid.shape
    i0, i1, si = (0, nx, 1) if di >= 0 else (nx - 1, -1, -1)
    j0, j1, sj = (0, ny, 1) if dj >= 0 else (ny - 1, -1, -1)
    k0, k1, sk = (0, nz, 1) if dk >= 0 else (nz - 1, -1, -1)
    for i in range(i0, i1, si):
        a = i + di
        for j in range(j0, j1, sj):
            b = j + dj
            for k in range(k0, k1, sk):
                c = k + dk
                if 0 <= a < nx and 0 <= b < ny and 0 <= c < nz:
                    grid[i, j, k] = grid[a, b, c]
                else:
                    grid[i, j, k] = fill


@njit(cache=True)
def refresh_flags(blocked, known, flags):
    """flags (flat uint8) from blocked and known (flat): FLAG_BLOCKED where blocked, FLAG_UNKNOWN
    where not known. A pass over the window (432 000 cells by default), after each change."""
    for f in range(flags.shape[0]):
        flags[f] = blocked[f] | (np.uint8(FLAG_UNKNOWN) if known[f] == 0 else np.uint8(0))


@njit(cache=True, inline="always")
def value_at(grid, origin, res, x, y, z, outside):
    """grid's value in the cell holding the world point; `outside` outside the window (NaN
    included). Written without a helper returning (i, j, k): a tuple-returning helper made each
    lookup 4x slower (benchmarks/occupancy_bench.py lookup)."""
    fx = (x - origin[0]) / res
    fy = (y - origin[1]) / res
    fz = (z - origin[2]) / res
    if fx >= 0.0 and fy >= 0.0 and fz >= 0.0:
        i, j, k = int(fx), int(fy), int(fz)
        if i < grid.shape[0] and j < grid.shape[1] and k < grid.shape[2]:
            return grid[i, j, k]
    return outside


@njit(cache=True, inline="always")
def flags_at(grid, origin, res, x, y, z):
    """The planner's flags (FLAG_*) of the cell holding the world point (grid: the map's
    `flags`); FLAG_UNKNOWN outside the window beside it or under it: not blocked, not seen.
    Above its top (beside the window too) also FLAG_BLOCKED: the map holds nothing there, and
    the window never moves vertically (model/occupancy.py), so its top is the sensed vehicle's
    ceiling (measured: with nothing above the window, the vehicle escaping a walker climbed to
    2.4-3.1 m and met the posts' parts no map held)."""
    if (z - origin[2]) / res >= grid.shape[2]:
        return np.int64(FLAG_BLOCKED | FLAG_UNKNOWN)
    return np.int64(value_at(grid, origin, res, x, y, z, np.uint8(FLAG_UNKNOWN)))


@njit(cache=True, inline="always")
def flag_at(grid, origin, res, x, y, z):
    """Whether the cell of grid (any (nx, ny, nz) uint8 array) holding the world point is
    non-zero; False outside the window."""
    return value_at(grid, origin, res, x, y, z, np.uint8(0)) != 0


@njit(cache=True, inline="always")
def blocked_at(grid, origin, res, x, y, z):
    """Whether the world point (NWU) lies in a blocked cell (grid: the map's `blocked`): within
    the inflation of an occupied one. Outside the window: False (known_at says it is unknown)."""
    return flag_at(grid, origin, res, x, y, z)


@njit(cache=True, inline="always")
def known_at(grid, origin, res, x, y, z):
    """Whether the world point lies in a cell seen free or occupied (grid: the map's `known`).
    Outside the window: False."""
    return flag_at(grid, origin, res, x, y, z)


@njit(cache=True, inline="always")
def logodds_at(grid, origin, res, x, y, z):
    """The log-odds of the cell holding the world point; 0.0 (unknown) outside the window."""
    return value_at(grid, origin, res, x, y, z, np.float32(0.0))
