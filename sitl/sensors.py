"""The SITL's range sensors (issue 32): rays cast against its world, as the vehicle's own sensors
would see it. A 360-degree range ring on the body (a 2-D lidar, [sitl.range_ring]) is sent as
OBSTACLE_DISTANCE, as an autopilot with a lidar sends it; a forward depth camera
([sitl.depth_camera], D435-like) gives DepthFrames, sent over UDP beside the MAVLink link
(sitl/depth_link.py), as a camera on the companion computer would give them.

`cast` is the one kernel: sphere tracing on the signed distance of the world's shapes (the
plant's uninflated rows, moving ones where they are now) and the floor, which lies at z = -d/2
(the paper's CoG height on its wheels). A ray ends at the first surface or at max_range.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from twdrone_mav.model.depth_camera import DepthFrame, pixel_rays
from twdrone_mav.model.dynamics import rotation
from twdrone_mav.model.obstacles import clearance

from .mav2 import mavlink

SECTORS_MAX = 72    # OBSTACLE_DISTANCE's distances[]
HIT_EPS = 1e-3      # m: this close to a surface is on it
MIN_STEP = 1e-3     # m: sphere tracing's smallest step (a grazing ray)


@njit(cache=True)
def cast(origin, dirs, rows, floor_z, max_range, out):
    """out[i] = the distance along unit dirs[i] from origin to the first surface of the rows'
    shapes or the floor (z = floor_z), inf when nothing is within max_range."""
    for i in range(dirs.shape[0]):
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        limit = max_range
        if dz < -1e-12:   # the floor, exactly
            t_floor = (floor_z - origin[2]) / dz
            if t_floor >= 0.0:
                limit = min(limit, t_floor)
        hit = math.inf if limit >= max_range else limit
        t = 0.0
        while t < limit:
            px, py, pz = origin[0] + t * dx, origin[1] + t * dy, origin[2] + t * dz
            sdf = math.inf
            for k in range(rows.shape[0]):
                sdf = min(sdf, clearance(px, py, pz, rows[k]))
            if sdf < HIT_EPS:
                hit = t
                break
            t += max(sdf, MIN_STEP)
        out[i] = hit


def ring_directions(sectors: int, eta, per_sector: int = 1) -> np.ndarray:
    """(sectors * per_sector, 3) world unit vectors of a ring in the body's x-y plane, sector k
    centred at k * 360 / sectors degrees clockwise from forward (OBSTACLE_DISTANCE's order in
    body FRD), its per_sector rays spread evenly across it (sector by sector): it tilts with the
    body, as a lidar on it does."""
    step = 360.0 / sectors
    a = np.radians((np.arange(sectors)[:, None] * step
                    + ((np.arange(per_sector) + 0.5) / per_sector - 0.5) * step).ravel())
    body = np.column_stack([np.cos(a), -np.sin(a), np.zeros(len(a))])   # clockwise: to the right (-y FLU)
    return body @ rotation(np.asarray(eta, dtype=float)).T


class RangeRing:
    """[sitl.range_ring] on the plant: frame(t) -> the OBSTACLE_DISTANCE fields, due every
    1 / rate_hz s of vehicle time."""

    def __init__(self, ring_cfg, vehicle_cfg, seed: int):
        self.cfg = ring_cfg
        self.floor_z = -0.5 * vehicle_cfg.d
        self.rng = np.random.default_rng(seed)
        self.next_t = 0.0
        self._out = np.empty(ring_cfg.sectors * ring_cfg.rays_per_sector)
        self.frames = 0

    def due(self, t: float) -> bool:
        return self.cfg.enabled and t >= self.next_t - 1e-9

    def ranges(self, x, rows) -> np.ndarray:
        """(sectors,) m: each sector's nearest return over its rays (a lidar's scan binned, as
        its driver fills OBSTACLE_DISTANCE), inf for nothing within max_range; noise and
        dropouts (nan) applied."""
        c = self.cfg
        eta = x[3:6]
        origin = np.asarray(x[0:3], dtype=float) + rotation(np.asarray(eta, dtype=float)) @ np.array([0.0, 0.0, c.height])
        cast(origin, ring_directions(c.sectors, eta, c.rays_per_sector), rows, self.floor_z,
             c.max_range, self._out)
        r = self._out.reshape(c.sectors, c.rays_per_sector).min(axis=1)
        if c.noise > 0:
            hit = np.isfinite(r)
            r[hit] += self.rng.normal(0.0, 1.0, int(hit.sum())) * c.noise * r[hit]
        if c.dropout > 0:
            r[self.rng.random(r.size) < c.dropout] = np.nan
        return r

    def frame(self, x, rows, t: float) -> dict:
        """OBSTACLE_DISTANCE's fields (MAV_FRAME_BODY_FRD, cm): a hit, max_distance + 1 for
        nothing within range, UINT16_MAX for a sector that returned nothing (a dropout)."""
        self.next_t = t + 1.0 / self.cfg.rate_hz
        self.frames += 1
        c = self.cfg
        min_cm, max_cm = int(round(c.min_range * 100)), int(round(c.max_range * 100))
        dist = []
        for r in self.ranges(x, rows):
            if math.isnan(r):
                dist.append(0xFFFF)
            elif not math.isfinite(r):
                dist.append(max_cm + 1)
            else:
                dist.append(int(min(max(round(r * 100), min_cm), max_cm)))
        step = 360.0 / c.sectors
        return {"distances": dist + [0xFFFF] * (SECTORS_MAX - len(dist)),   # the rest unused
                "increment": int(step) if step == int(step) else 0, "increment_f": step,
                "min_distance": min_cm, "max_distance": max_cm, "angle_offset": 0.0,
                "frame": mavlink.MAV_FRAME_BODY_FRD}


class DepthCamera:
    """[sitl.depth_camera] on the plant: frame(x, rows, t) -> a model.depth_camera.DepthFrame
    (ranges along each pixel's ray, 0 where nothing returns within max_range or a pixel drops
    out; range noise growing with the square of the range, as a stereo camera's does), due
    every 1 / rate_hz s of vehicle time."""

    def __init__(self, cam_cfg, vehicle_cfg, seed: int):
        self.cfg = c = cam_cfg
        self.floor_z = -0.5 * vehicle_cfg.d
        self.rng = np.random.default_rng(seed + 1)
        self.hfov, self.vfov, self.tilt = (math.radians(v) for v in (c.hfov_deg, c.vfov_deg, c.tilt_deg))
        self.rays = pixel_rays(c.width, c.height, self.hfov, self.vfov, self.tilt)
        self.next_t = 0.0
        self._out = np.empty(len(self.rays))
        self.frames = 0

    def due(self, t: float) -> bool:
        return self.cfg.enabled and t >= self.next_t - 1e-9

    def frame(self, x, rows, t: float) -> DepthFrame:
        c = self.cfg
        self.next_t = t + 1.0 / c.rate_hz
        self.frames += 1
        R = rotation(np.asarray(x[3:6], dtype=float))
        origin = np.asarray(x[0:3], dtype=float) + R @ np.asarray(c.mount, dtype=float)
        cast(origin, self.rays @ R.T, rows, self.floor_z, c.max_range, self._out)
        r = self._out.copy()
        if c.noise > 0:
            hit = np.isfinite(r)
            r[hit] += self.rng.normal(0.0, 1.0, int(hit.sum())) * c.noise * r[hit] ** 2
        r[~np.isfinite(r) | (r < c.min_range)] = 0.0
        if c.dropout > 0:
            r[self.rng.random(r.size) < c.dropout] = 0.0
        return DepthFrame(int(round(t * 1e6)), c.width, c.height, self.hfov, self.vfov, self.tilt,
                          tuple(c.mount), np.minimum(r, c.max_range).astype(np.float32),
                          c.min_range, c.max_range)
