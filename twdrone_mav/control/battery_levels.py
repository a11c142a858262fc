"""The battery levels that act mid-run (safety.battery_return, safety.battery_land; 0 = off).

A level acts once the vehicle's reported remaining charge has stayed at or below it for
CONFIRM_S of vehicle time over at least CONFIRM_REPORTS reports: under thrust the pack's
voltage sags, and an autopilot that estimates the charge from the voltage (PX4 does, load
compensated only in part) reports a dip that recovers when the load eases. One low sample, or a
short climb, must not turn the vehicle round. Each level acts at most once; landing also ends
any return.
"""
from __future__ import annotations

import math

CONFIRM_S = 2.0        # s of vehicle time at or below the level ...
CONFIRM_REPORTS = 3    # ... over at least this many battery reports
RETURN, LAND = "return", "land"


class BatteryLevels:
    def __init__(self, safety):
        self.levels = {LAND: safety.battery_land, RETURN: safety.battery_return}   # lowest first
        self.acted = {}     # level -> the remaining charge (fraction) it acted at
        self._below = {}    # level -> (vehicle time, report count) when the charge went below it

    def update(self, sample, t_vehicle: float) -> str | None:
        """One cycle's reading (link BatterySample or None) at vehicle time t: the level that
        acts now (LAND or RETURN), or None."""
        if sample is None or sample.remaining is None or not math.isfinite(t_vehicle):
            return None
        for level, value in self.levels.items():
            if value <= 0.0 or level in self.acted:
                continue
            if sample.remaining > value:
                self._below.pop(level, None)
                continue
            since, count = self._below.setdefault(level, (t_vehicle, sample.count))
            if t_vehicle - since >= CONFIRM_S and sample.count - count + 1 >= CONFIRM_REPORTS:
                self.acted[level] = sample.remaining
                if level == LAND:
                    self.acted.setdefault(RETURN, None)   # no return after a landing
                return level
        return None

    def summary(self) -> dict:
        """summary.json battery's return_at / land_at: the charge each acted at (None: never)."""
        return {"return_at": self.acted.get(RETURN), "land_at": self.acted.get(LAND)}


HOME, ENDED_HOME = "home", "battery return: back at the start"


def battery_decision(level: str | None, home_refused: str | None, back_home: bool,
                     reading) -> tuple[str | None, str | None, str | None]:
    """(what the loop does, in words, the charge in words) on a planned cycle: (HOME, ...) the return reached the
    start: the run ends; (RETURN, text) turn back to the start; (LAND, stopped_by) end the run
    where the vehicle is (at safety.battery_land, or a return with no way back); (None, None).
    level: BatteryLevels.update's; home_refused: why the way back could not be built, or None."""
    if back_home:
        return HOME, ENDED_HOME, None
    if level is None and home_refused is None:
        return None, None, None
    charge = ("battery" if reading is None or reading.remaining is None
              else f"battery {100 * reading.remaining:.0f} %")
    if level is not None and level != LAND:
        return RETURN, f"{charge}: returning to the start", charge
    why = "" if level == LAND else f" (no way back: {home_refused})"
    return LAND, f"{charge}: landing where it is{why}", charge
