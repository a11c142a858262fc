"""The run's battery use (summary.json `battery`): from the vehicle's reports, one per cycle.

used_Wh is the vehicle's own energy_consumed (BATTERY_STATUS) over the run where it reports it and
the run used enough for its unit (hJ: 100 J steps) to be within 1 %, else V I integrated over
vehicle time between the run's cycles (each reading held until the next);
used_pct is the fall of the reported remaining charge; min_V the lowest pack voltage seen. A
vehicle that reports no battery gives None (summary `battery: null`), never a zero.
"""
from __future__ import annotations

import math

COUNTER_MIN_J = 100 * 100.0   # energy_consumed's 100 J steps are 1 % of this

class BatteryMeter:
    def __init__(self):
        self.first = None          # the first BatterySample of the run
        self.last = None
        self.integrated_j = 0.0    # V I dt over the run's cycles
        self.integrated = False    # some interval had both V and I
        self.min_v = math.inf
        self._t = None

    def add(self, sample, t_vehicle: float) -> None:
        """One cycle's reading (a link.telemetry.BatterySample or None) at vehicle time t."""
        if sample is None or not math.isfinite(t_vehicle):
            return
        if self.first is None:
            self.first = sample
        prev, self.last = self.last, sample
        if prev is not None and self._t is not None and prev.voltage is not None \
                and prev.current is not None and t_vehicle > self._t:
            self.integrated_j += prev.voltage * prev.current * (t_vehicle - self._t)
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
        pct = (None if a.remaining is None or b.remaining is None
               else 100.0 * (a.remaining - b.remaining))
        return {"used_Wh": used, "used_pct": pct,
                "min_V": self.min_v if math.isfinite(self.min_v) else None,
                "remaining": b.remaining, "source": source, "energy_consumed_Wh": counted}
