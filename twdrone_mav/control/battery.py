"""The run's battery use (summary.json `battery`): from the vehicle's reports, one per cycle.

used_Wh is the vehicle's own energy_consumed (BATTERY_STATUS) over the run where it reports it and
the run used enough for its unit (hJ: 100 J steps) to be within 1 %, else V I integrated over
vehicle time between the run's cycles (each reading held until the next);
used_pct is the companion's own figure where the autopilot knows its pack: the charge used (I
integrated likewise) over the capacity parameter (pack_capacity, read once before arming); else
the fall of the reported remaining charge, whole percent (0.0 for a short run's 0.12 Wh), and
pct_source says which. min_V is the lowest pack voltage seen. A vehicle that reports no battery
gives None (summary `battery: null`), never a zero.
"""
from __future__ import annotations

import logging
import math

log = logging.getLogger(__name__)

COUNTER_MIN_J = 100 * 100.0   # energy_consumed's 100 J steps are 1 % of this
# link.autopilot -> the pack's capacity as the autopilot is told it, mAh (PX4: -1 = not set;
# ArduPilot: 0 = off); the bundled SITL speaks PX4's
CAPACITY_PARAM = {"px4": "BAT1_CAPACITY", "sitl": "BAT1_CAPACITY", "ardupilot": "BATT_CAPACITY"}
REMAINING = "battery_remaining (whole percent)"


def pack_capacity(link, autopilot: str) -> tuple[str, float] | None:
    """(parameter, mAh) of the vehicle's pack, or None where it is not known: no answer, not
    set (<= 0), or a link without parameters (an in-process fake). Read before arming: a
    parameter exchange has no place in a cycle."""
    name = CAPACITY_PARAM[autopilot]
    read = getattr(link, "read_param", None)
    mah = read(name) if read is not None else None
    if mah is None or not math.isfinite(mah) or mah <= 0:
        log.info("twdrone: battery: %s %s: used_pct from %s", name,
                 "not read" if mah is None else f"= {mah:g} (not set)", REMAINING)
        return None
    return name, float(mah)


class BatteryMeter:
    def __init__(self, capacity: tuple[str, float] | None = None):
        self.capacity = capacity   # pack_capacity's (parameter, mAh), or None: not known
        self.first = None          # the first BatterySample of the run
        self.last = None
        self.integrated_j = 0.0    # V I dt over the run's cycles
        self.integrated = False    # some interval had both V and I
        self.charge_c = 0.0        # I dt over the run's cycles
        self.charged = False       # some interval had I
        self.min_v = math.inf
        self._t = None

    def add(self, sample, t_vehicle: float) -> None:
        """One cycle's reading (a link.telemetry.BatterySample or None) at vehicle time t."""
        if sample is None or not math.isfinite(t_vehicle):
            return
        if self.first is None:
            self.first = sample
        prev, self.last = self.last, sample
        if prev is not None and self._t is not None and prev.current is not None \
                and t_vehicle > self._t:
            dt = t_vehicle - self._t
            self.charge_c += prev.current * dt
            self.charged = True
            if prev.voltage is not None:
                self.integrated_j += prev.voltage * prev.current * dt
                self.integrated = True
        self._t = t_vehicle
        if sample.voltage is not None:
            self.min_v = min(self.min_v, sample.voltage)

    def summary(self) -> dict | None:
        if self.first is None:
            return None
        a, b = self.first, self.last
        counted = (None if a.energy_j is None or b.energy_j is None
                   else (b.energy_j - a.energy_j) / 3600.0)
        if counted is not None and (counted * 3600.0 >= COUNTER_MIN_J or not self.integrated):
            used, source = counted, "energy_consumed"
        elif self.integrated:
            used, source = self.integrated_j / 3600.0, "integrated V I"
        else:
            used, source = None, None
        if self.capacity is not None and self.charged:
            name, mah = self.capacity
            pct, pct_source = 100.0 * self.charge_c / (mah * 3.6), f"charge / {name}"   # mAh = 3.6 C
        elif a.remaining is not None and b.remaining is not None:
            pct, pct_source = 100.0 * (a.remaining - b.remaining), REMAINING
        else:
            pct, pct_source = None, None
        return {"used_Wh": used, "used_pct": pct, "pct_source": pct_source,
                "used_mAh": self.charge_c / 3.6 if self.charged else None,
                "min_V": self.min_v if math.isfinite(self.min_v) else None,
                "remaining": b.remaining, "source": source, "energy_consumed_Wh": counted}
