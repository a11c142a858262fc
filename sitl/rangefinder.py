"""The SITL's rangefinder (issue 32): one beam on the body, cast against the world as the ring's
rays are (sitl/sensors.py cast), sent as DISTANCE_SENSOR from the autopilot's component, as PX4
and ArduPilot send each of their rangefinders. [sitl.rangefinder], off by default: a TF-Luna /
VL53L1-like single-point ToF lidar (0.05-8 m, 20 Hz) facing forward.

Sent with the ring's frame, before the lockstep telemetry set (sitl/telemetry.py _send_sensors),
on its own clock of vehicle time: each reading is taken by the companion's cycle that follows
it, run after run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twdrone_mav.model import frames
from twdrone_mav.model.dynamics import rotation
from twdrone_mav.settings_loader import ConfigError, Vec3, in_range

NO_RETURN_ADD_CM = 100   # nothing within range: max + 1 m, as ArduPilot's Benewake and Lightware
                         # drivers report it (the companion reads >= max as "nothing": frames.py)
INVALID_QUALITY = 1      # MAVLink's signal_quality "invalid signal": a dropout (PX4 sends it so)
MAV_DISTANCE_SENSOR_LASER = 0   # the message's type (common.xml; not imported: the settings
                                # import this module, and they need no MAVLink dialect)


@dataclass(frozen=True)
class RangefinderConfig:
    """[sitl.rangefinder]: one single-beam rangefinder on the body (it turns with the body),
    sent as DISTANCE_SENSOR. orientation: a fixed MAV_SENSOR_ORIENTATION (0 forward, 2 right,
    6 left, 24 up, 25 down; model/frames.py SENSOR_ORIENTATIONS); mount: where it sits, m,
    body FLU (the companion's sensing.rangefinder_mount must say the same)."""
    enabled: bool = False
    orientation: int = 0
    mount: Vec3 = (0.0, 0.0, 0.1)
    min_range: float = 0.05      # m: nearer reads as current_distance 0 ("cannot measure")
    max_range: float = 8.0       # m: farther is "nothing within range"
    rate_hz: float = 20.0        # readings per second of vehicle time
    noise: float = 0.0           # range noise std, per m of range
    dropout: float = 0.0         # fraction of readings that return nothing (signal_quality 1)
    sensor_id: int = 0           # the message's id

    def check(self):
        p = "sitl.rangefinder"
        if not isinstance(self.orientation, int) or isinstance(self.orientation, bool) \
                or self.orientation not in frames.SENSOR_ORIENTATIONS:
            raise ConfigError(f"{p}.orientation must be a fixed MAV_SENSOR_ORIENTATION "
                              f"(0-37, 39, 40; got {self.orientation!r})")
        if not all(math.isfinite(v) and abs(v) <= 2.0 for v in self.mount):
            raise ConfigError(f"{p}.mount must be within 2 m of the CoG (got {self.mount})")
        in_range(f"{p}.min_range", self.min_range, 0.0, 600.0)
        in_range(f"{p}.max_range", self.max_range, 0.1, 600.0)   # uint16 cm, and room for + 1 m
        if not self.max_range > self.min_range:
            raise ConfigError(f"{p}.max_range ({self.max_range:g}) must be above min_range "
                              f"({self.min_range:g})")
        in_range(f"{p}.rate_hz", self.rate_hz, 0.1, 1000.0)
        in_range(f"{p}.noise", self.noise, 0.0, 0.5)
        in_range(f"{p}.dropout", self.dropout, 0.0, 1.0)
        in_range(f"{p}.sensor_id", self.sensor_id, 0, 255)


class Rangefinder:
    """[sitl.rangefinder] on the plant: reading(x, rows, t) -> DISTANCE_SENSOR's fields in
    distance_sensor_send's order, due every 1 / rate_hz s of vehicle time."""

    def __init__(self, cfg, vehicle_cfg, seed: int):
        from .sensors import cast   # numba's kernels: only with a rangefinder (as the ring's)
        self._cast = cast
        self.cfg = cfg
        self.floor_z = -0.5 * vehicle_cfg.d
        self.rng = np.random.default_rng(seed + 2)   # apart from the ring's and the camera's
        self.ray = frames.distance_sensor_ray(cfg.orientation)   # body FLU
        self.next_t = 0.0
        self._out = np.empty(1)
        self.readings = 0

    def due(self, t: float) -> bool:
        return self.cfg.enabled and t >= self.next_t - 1e-9

    def distance(self, x, rows) -> float:
        """m along the beam to the first surface, inf for nothing within max_range; noise and
        dropouts (nan) applied."""
        c = self.cfg
        R = rotation(np.asarray(x[3:6], dtype=float))
        origin = np.asarray(x[0:3], dtype=float) + R @ np.asarray(c.mount, dtype=float)
        self._cast(origin, (R @ self.ray).reshape(1, 3), rows, self.floor_z, c.max_range, self._out)
        r = float(self._out[0])
        if c.noise > 0 and math.isfinite(r):
            r += float(self.rng.normal()) * c.noise * r
        if c.dropout > 0 and self.rng.random() < c.dropout:
            r = math.nan
        return r

    def reading(self, x, rows, t: float) -> tuple:
        """(time_boot_ms, min, max, current (cm), type, id, orientation, covariance): a hit in
        cm (nearer than min_range: 0), max + 1 m for nothing within range, 0 with signal_quality
        1 for a dropout; then hfov, vfov, quaternion, signal_quality (0: unknown)."""
        c = self.cfg
        self.next_t = t + 1.0 / c.rate_hz
        self.readings += 1
        min_cm, max_cm = int(round(c.min_range * 100)), int(round(c.max_range * 100))
        r, quality = self.distance(x, rows), 0
        if math.isnan(r):
            current, quality = 0, INVALID_QUALITY
        elif not math.isfinite(r):
            current = min(max_cm + NO_RETURN_ADD_CM, 0xFFFF)
        else:
            current = int(round(r * 100))
            current = 0 if current < min_cm else min(current, max_cm - 1)   # a hit stays a hit
        return (int(round(t * 1e6)) // 1000, min_cm, max_cm, current,
                MAV_DISTANCE_SENSOR_LASER, c.sensor_id, c.orientation, 0,
                0.0, 0.0, (0.0, 0.0, 0.0, 0.0), quality)


def rangefinder_on(cfg):
    """The plant's Rangefinder when [sitl.rangefinder] is enabled, else None."""
    c = cfg.sitl.rangefinder
    return Rangefinder(c, cfg.vehicle, cfg.sitl.seed) if c.enabled else None
