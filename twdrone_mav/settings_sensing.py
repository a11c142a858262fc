"""The [sensing] section (issue 32): what the companion does with the vehicle's range sensors.
Part of settings.Config; re-exported by settings.py."""
from __future__ import annotations

from dataclasses import dataclass, field

from .model.occupancy_settings import OccupancyConfig
from .settings_loader import in_range


@dataclass(frozen=True)
class SensingConfig:
    """Off by default: the companion plans on the obstacles it was told only. On: every range
    frame the vehicle sends (OBSTACLE_DISTANCE) goes into a 3-D occupancy map around it
    ([sensing.map], model/occupancy.py) that the planner's obstacle cost reads every cycle
    (control/sensing.py), besides the obstacles of the config."""
    enabled: bool = False
    ring_height: float = 0.1     # m: the range ring's height above the CoG (body z), where it sits
    margin: float = 0.05         # m added to the vehicle's inflation around a sensed cell
    map: OccupancyConfig = field(default_factory=OccupancyConfig)

    def check(self):
        in_range("sensing.ring_height", self.ring_height, -1.0, 1.0)
        in_range("sensing.margin", self.margin, 0.0, 1.0)
        self.map.check()
