"""The [sensing] section (issue 32): what the companion does with the vehicle's range sensors.
Part of settings.Config; re-exported by settings.py."""
from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass, field

from .errors import ConfigError
from .model.occupancy_settings import OccupancyConfig
from .settings_loader import Vec3, in_range

DEPTH_SOURCES = ("none", "sitl", "realsense")


@dataclass(frozen=True)
class DepthSourceConfig:
    """[sensing.depth]: where the depth camera's frames come from (link/depth_source.py).
    "none" (the default): no camera; "sitl": the SITL's [sitl.depth_camera] over UDP, on
    address:port (`twdrone sim` wires both ends up itself, on a free port); "realsense": an
    Intel RealSense on this computer (the `realsense` extra), resampled to width x height rays
    over its field of view, at mount and tilt_deg on the body (the SITL's frames carry their own)."""
    source: str = "none"
    address: str = "127.0.0.1"   # sitl: where the companion listens
    port: int = 14600            # sitl: the UDP port (0: a free one)
    width: int = 32              # realsense: rays across
    height: int = 24
    mount: Vec3 = (0.1, 0.0, 0.05)   # realsense: m, body FLU
    tilt_deg: float = 0.0        # realsense: down from the body's x
    min_range: float = 0.2       # realsense: m, nearer is no return
    max_range: float = 6.0       # realsense: m, farther is no return

    def check(self):
        if self.source not in DEPTH_SOURCES:
            raise ConfigError("sensing.depth.source must be one of "
                              f"{', '.join(map(repr, DEPTH_SOURCES))} (got {self.source!r})")
        try:
            ipaddress.IPv4Address(self.address)
        except ValueError:
            raise ConfigError(f"sensing.depth.address must be an IPv4 address such as 127.0.0.1 "
                              f"(got {self.address!r})") from None
        in_range("sensing.depth.port", self.port, 0, 65535)
        in_range("sensing.depth.width", self.width, 2, 640)
        in_range("sensing.depth.height", self.height, 2, 480)
        if not all(math.isfinite(v) and abs(v) <= 2.0 for v in self.mount):
            raise ConfigError(f"sensing.depth.mount must be within 2 m of the CoG (got {self.mount})")
        in_range("sensing.depth.tilt_deg", self.tilt_deg, -90.0, 90.0)
        in_range("sensing.depth.min_range", self.min_range, 0.0, 10.0)
        in_range("sensing.depth.max_range", self.max_range, 0.1, 65.0)   # uint16 mm on the wire
        if not self.max_range > self.min_range:
            raise ConfigError(f"sensing.depth.max_range ({self.max_range:g}) must be above "
                              f"min_range ({self.min_range:g})")


@dataclass(frozen=True)
class SensingConfig:
    """Off by default: the companion plans on the obstacles it was told only. On: every range
    frame the vehicle sends (OBSTACLE_DISTANCE, DISTANCE_SENSOR; a depth camera's) goes into a
    3-D occupancy map around it ([sensing.map], model/occupancy.py) that the planner's obstacle
    cost reads every cycle (control/sensing.py), besides the obstacles of the config."""
    enabled: bool = False
    ring_height: float = 0.1     # m: the range ring's height above the CoG (body z), where it sits
    # m, body FLU: where the rangefinders (DISTANCE_SENSOR) sit, all of them (the messages do not
    # say); by default where the ring sits, as the SITL's [sitl.rangefinder] does
    rangefinder_mount: Vec3 = (0.0, 0.0, 0.1)
    margin: float = 0.05         # m added to the vehicle's inflation around a sensed cell
    replan: bool = True          # rebuild the guide on the map when it blocks the path (map_replan.py)
    replan_period: float = 0.5   # s of vehicle time between two checks of the path ahead, at least
    track: bool = True           # track what moves in the ring's returns, predicted (model/tracks.py)
    # "centres": a cell is blocked within margin + the inflation of an occupied cell's centre;
    # "cells": of any point of it (no pair of points missed by the voxels; larger: docs/sensing.md)
    inflation: str = "centres"
    # per step, (m/s)^2 driven backwards on the ground (the camera looks ahead, the body's top
    # is seen nowhere else), and the prior turns round instead of reversing; 0: neither
    # (docs/sensing.md, "Driving where it looks")
    reverse_weight: float = 30000.0
    # per step, (m/s)^2 of speed above unknown_speed in a cell of the map neither seen free nor
    # occupied: unseen space is allowed, slowly; 0: off (docs/sensing.md, "Unseen space")
    unknown_weight: float = 0.0
    unknown_speed: float = 0.5   # m/s
    # opt-in: the guide's rebuild may fly over what it saw only from below (a lift through
    # unseen space up to unseen_lift_top m) at this times a flight's cost per metre, instead of
    # only where no way round is left (planner/guide_map.py; docs/sensing.md, "Over an unseen
    # top"); 0: off (the default: on the tuning set it hit the walker more often), else >= 1
    unseen_lift_cost: float = 0.0
    unseen_lift_top: float = 1.0   # m
    map: OccupancyConfig = field(default_factory=OccupancyConfig)
    depth: DepthSourceConfig = field(default_factory=DepthSourceConfig)

    def check(self):
        in_range("sensing.ring_height", self.ring_height, -1.0, 1.0)
        in_range("sensing.margin", self.margin, 0.0, 1.0)
        if not all(math.isfinite(v) and abs(v) <= 2.0 for v in self.rangefinder_mount):
            raise ConfigError("sensing.rangefinder_mount must be within 2 m of the CoG "
                              f"(got {self.rangefinder_mount})")
        in_range("sensing.replan_period", self.replan_period, 0.02, 60.0)
        in_range("sensing.reverse_weight", self.reverse_weight, 0.0, 1e6)
        in_range("sensing.unknown_weight", self.unknown_weight, 0.0, 1e6)
        in_range("sensing.unknown_speed", self.unknown_speed, 0.0, 10.0)
        if self.unseen_lift_cost != 0.0:
            in_range("sensing.unseen_lift_cost", self.unseen_lift_cost, 1.0, 1e6)
        in_range("sensing.unseen_lift_top", self.unseen_lift_top, 0.0, 10.0)
        if self.inflation not in ("centres", "cells"):
            raise ConfigError(f"sensing.inflation must be 'centres' or 'cells' "
                              f"(got {self.inflation!r})")
        self.map.check()
        self.depth.check()
