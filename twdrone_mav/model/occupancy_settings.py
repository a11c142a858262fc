"""The occupancy map's parameters (issue 32): a frozen dataclass with check(), in the house style
of settings.py; its table is [sensing.map] (settings_sensing.py), which the messages name.

Log-odds units: L = ln(p / (1 - p)); 0 is unknown (p = 0.5). The defaults are OctoMap's sensor
model (hit p = 0.7 -> +0.85, miss p = 0.4 -> -0.41, clamped to p in [0.12, 0.97]), with one hit
enough to call a cell occupied and one miss enough to call it free: a planner would rather see an
obstacle once too often than once too rarely.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..settings_loader import ConfigError, Vec3, all_positive, in_range, nonneg, positive

SECTION = "sensing.map"  # the table these keys live in (settings_sensing.py; messages name it)
MAX_CELLS = 16_000_000   # a window beyond this is a typo, not a map (64 MB of log-odds alone)


@dataclass(frozen=True)
class OccupancyConfig:
    resolution: float = 0.1                 # m: a voxel's edge
    size: Vec3 = (12.0, 12.0, 3.0)          # m: the window's extent along x, y, z (world NWU)
    below: float = 0.5                      # m: how far the window reaches below the start; it
                                            #    never moves vertically, and its top (2.5 m above
                                            #    the start by default) is the sensed vehicle's
                                            #    ceiling: above it the planner's cost is blocked
    recentre_distance: float = 1.0          # m: the vehicle's offset from the window's centre
                                            #    (x or y) beyond which the window is moved
    hit: float = 0.85                       # log-odds added to a ray's end cell
    miss: float = -0.4                      # log-odds added to each cell a ray crosses
    clamp_min: float = -2.0                 # log-odds kept within [clamp_min, clamp_max]
    clamp_max: float = 3.5
    occupied_threshold: float = 0.5         # L >= this: occupied (and blocks, inflated)
    free_threshold: float = -0.3            # L <= this: free; between the two: unknown
    half_life: float = 30.0                 # s: every cell's L halves toward 0 in this time
                                            #    (0: no decay)
    min_hit_z: float = -0.09                # m (world z): a hit below is the floor: its ray
                                            #    clears space, its end is not marked (the
                                            #    paper's ground plane lies d/2 = 0.14 m below
                                            #    z 0; -1e9 keeps every hit)

    def cells(self) -> tuple[int, int, int]:
        """(nx, ny, nz): the window in voxels (size / resolution, rounded)."""
        return tuple(max(1, int(round(s / self.resolution))) for s in self.size)

    def check(self):
        p = SECTION
        positive(self, p, "resolution", "recentre_distance", "hit", "clamp_max",
                 "occupied_threshold")
        nonneg(self, p, "half_life")
        all_positive(f"{p}.size", self.size)
        in_range(f"{p}.resolution", self.resolution, 0.005, 2.0)
        nx, ny, nz = self.cells()
        if min(nx, ny, nz) < 2:
            raise ConfigError(f"{p}.size {tuple(self.size)} holds fewer than 2 voxels of "
                              f"{p}.resolution = {self.resolution} m along an axis")
        if nx * ny * nz > MAX_CELLS:
            raise ConfigError(f"{p}.size / {p}.resolution gives {nx} x {ny} x {nz} = "
                              f"{nx * ny * nz} voxels, over {MAX_CELLS}: a coarser "
                              f"{p}.resolution or a smaller {p}.size")
        for axis, s in zip("xyz", self.size):
            if abs(s / self.resolution - round(s / self.resolution)) > 1e-6:
                raise ConfigError(f"{p}.size {axis} = {s} m is not a whole number of "
                                  f"{p}.resolution = {self.resolution} m voxels")
        in_range(f"{p}.below", self.below, 0.0, self.size[2])
        half = 0.5 * min(self.size[0], self.size[1])
        in_range(f"{p}.recentre_distance", self.recentre_distance, self.resolution, 0.5 * half)
        if not self.miss < 0:
            raise ConfigError(f"{p}.miss must be < 0: a ray lowers the log-odds of what it "
                              f"crosses (got {self.miss})")
        if not self.clamp_min < 0:
            raise ConfigError(f"{p}.clamp_min must be < 0 (got {self.clamp_min})")
        in_range(f"{p}.occupied_threshold", self.occupied_threshold, 1e-9, self.clamp_max)
        in_range(f"{p}.free_threshold", self.free_threshold, self.clamp_min, -1e-9)
        if not math.isfinite(self.min_hit_z):
            raise ConfigError(f"{p}.min_hit_z must be a height in m, -1e9 for no floor "
                              f"(got {self.min_hit_z})")
        return self

    def decay_factor(self, dt: float) -> float:
        """What L is multiplied by over dt seconds: 0.5 ** (dt / half_life); 1 if half_life is 0."""
        return 0.5 ** (max(dt, 0.0) / self.half_life) if self.half_life > 0 else 1.0
