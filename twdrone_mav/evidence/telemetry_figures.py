"""The summary's outcome figures estimated from telemetry, for runs with no ground truth.

`twdrone sim` takes collisions, clearance, altitude and flight/ground time from the SITL's plant
(checked at 1 kHz). Against any other vehicle (`twdrone run`) the only view is the state the
planner saw, once per control cycle; the same figures are computed from it here, with the same
definitions, and marked as estimates:

    min_clearance_m   per obstacle, the CoG's least signed distance to the obstacle inflated by
                      sqrt(d^2 + l^2) / 2 (the paper's inflation, no planner margin), as the plant
    collisions        entries into any inflated obstacle, seen at the cycle rate
    max_altitude_m    the highest CoG height
    ground_time_s     cycles whose state has z within model.GROUND_TOLERANCE of the ground, x dt;
    flight_time_s     the other cycles with a state, x dt

Cycles without a finite state (safe actions on lost telemetry) count in none of them. The rotor
energy (`energy_vs_hover`, quality.py) comes from the commands, in sim and run alike.
`add(record)` (a CycleRecord) runs on the control thread every cycle (control/summary.py's
one pass over the records): a few float operations per obstacle.
"""
from __future__ import annotations

import math

import numpy as np

from ..model.dynamics import GROUND_TOLERANCE
from ..model.obstacles import clearance, pack_obstacles
from .record import CycleRecord

ESTIMATED_KEYS = ("collisions", "collided", "min_clearance_m", "max_altitude_m", "flight_time_s",
                  "ground_time_s")


class TelemetryFigures:
    """Accumulates the figures over a run's cycle records; summary() gives them."""

    def __init__(self, cfg):
        v = cfg.vehicle
        self.obstacles = pack_obstacles(cfg.scenario.obstacles, v.d, v.l)
        self.dt = cfg.planner.dt
        self.min_clearance = np.full(len(self.obstacles), math.inf)
        self.collisions = 0
        self.inside = False
        self.max_altitude = -math.inf
        self.ground_cycles = self.flight_cycles = 0
        for row in self.obstacles:  # compile / load the kernel now, not in the first cycle
            clearance(0.0, 0.0, 0.0, row)

    def add(self, record: CycleRecord) -> None:
        xi = record.state.xi
        if not all(isinstance(c, (int, float)) and math.isfinite(c) for c in xi):
            return
        x, y, z = (float(c) for c in xi)
        inside = False
        for i, row in enumerate(self.obstacles):
            c = clearance(x, y, z, row)
            self.min_clearance[i] = min(self.min_clearance[i], c)
            inside |= c < 0.0
        self.collisions += inside and not self.inside
        self.inside = inside
        self.max_altitude = max(self.max_altitude, z)
        if z <= GROUND_TOLERANCE:
            self.ground_cycles += 1
        else:
            self.flight_cycles += 1

    def summary(self) -> dict:
        """The figures under the summary.json keys of a SITL run (None where nothing was seen)."""
        seen = self.ground_cycles + self.flight_cycles > 0
        return {
            "collisions": self.collisions if seen else None,
            "collided": self.collisions > 0 if seen else None,
            "min_clearance_m": [float(c) if math.isfinite(c) else None for c in self.min_clearance]
            if seen else None,
            "max_altitude_m": self.max_altitude if seen else None,
            "flight_time_s": self.flight_cycles * self.dt if seen else None,
            "ground_time_s": self.ground_cycles * self.dt if seen else None,
        }
