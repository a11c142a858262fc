"""When a vehicle on the ground is still: the rule before anyone disarms it (the companion after
its own set-down, control/set_down.py; the autopilot's landing, link/action.py), as PX4's land
detector and COM_DISARM_LAND wait for a vehicle that has stopped, not one that touched down."""
from __future__ import annotations

import numpy as np

SETTLE_SPEED = 0.02     # m/s: still. Below reached_goal's 0.05: a vehicle disarmed rolling
#                         keeps rolling where nothing brakes it (the SITL's wheels: no resistance)
SETTLE_RATE = 0.1       # rad/s: no attitude rate above this (nothing pitching or rocking)
SETTLE_ALT = 0.03       # m: wheels down (z = 0 with both wheels on the ground)
SETTLE_DWELL_S = 0.5    # still this long, at a stretch


def still(x, on_ground: bool | None) -> bool:
    """Wheels down, speed and attitude rates below the thresholds. on_ground: the autopilot's
    landed state (None: it reports none)."""
    x = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(x)) or on_ground is False:
        return False
    return (x[2] <= SETTLE_ALT and float(np.linalg.norm(x[6:9])) < SETTLE_SPEED
            and float(np.max(np.abs(x[9:12]))) < SETTLE_RATE)


def at_rest(x) -> bool:
    """Speed and attitude rates below the thresholds, wherever it is and however it lies (a
    vehicle that tipped over comes to rest on its side)."""
    x = np.asarray(x, dtype=float)
    return (bool(np.all(np.isfinite(x[6:12]))) and float(np.linalg.norm(x[6:9])) < SETTLE_SPEED
            and float(np.max(np.abs(x[9:12]))) < SETTLE_RATE)


class Settle:
    """Still for SETTLE_DWELL_S at a stretch (vehicle time)."""

    def __init__(self, dwell_s: float = SETTLE_DWELL_S):
        self.dwell_s = dwell_s
        self.since = None

    def update(self, is_still: bool, t: float) -> bool:
        if not is_still:
            self.since = None
            return False
        if self.since is None:
            self.since = t
        return t - self.since >= self.dwell_s - 1e-9
