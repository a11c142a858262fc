"""The SITL vehicle's battery (sitl.battery, docs/sitl.md): it reports, it never changes the plant.

- Load: the rotors' power for the thrust the plant delivers, by momentum theory over the total
  disc area A of the rotors (equal share per rotor), divided by the figure of merit FM, plus the
  avionics: P = T^1.5 / sqrt(2 rho A) / FM + P_avionics. With no thrust only the avionics draw.
- Pack: `cells` LiPo cells in series, open-circuit voltage OCV(soc) interpolated from OCV_CURVE,
  internal resistance R. The current that delivers P at the terminals solves
  P = (OCV - I R) I, the smaller root; a load beyond the pack's maximum power (OCV^2 / 4R) gets
  that maximum (counted in `overloads`).
- A battery_sag fault (sitl/faults.py) lowers the open-circuit voltage by `sag_v`: the terminal
  voltage falls and the current for the same power rises.
- State: soc -= I dt / capacity, never below 0; energy_j integrates V I dt (what a power module
  measures), charge_c integrates I dt.
"""
from __future__ import annotations

import math

import numpy as np

# A LiPo cell's open-circuit voltage (V) against state of charge (resting-voltage tables as
# hobby chargers and PX4's estimator use them: 4.20 V full, ~3.7 V at 20 %, steep below 10 %).
OCV_SOC = np.array([0.0, 0.05, 0.10, 0.15, 0.20, 0.25, 0.30, 0.35, 0.40, 0.45, 0.50, 0.55, 0.60,
                    0.65, 0.70, 0.75, 0.80, 0.85, 0.90, 0.95, 1.0])
OCV_CELL = np.array([3.27, 3.61, 3.69, 3.71, 3.73, 3.75, 3.77, 3.79, 3.80, 3.82, 3.84, 3.85, 3.87,
                     3.91, 3.95, 3.98, 4.02, 4.08, 4.11, 4.15, 4.20])
V_EMPTY_CELL = 3.6      # V per cell, PX4 v1.14's BAT1_V_EMPTY default
V_CHARGED_CELL = 4.05   # V per cell, PX4's BAT1_V_CHARGED default


def rotor_power(thrust: float, rho: float, area: float, fm: float) -> float:
    """W the rotors draw to make `thrust` N (momentum theory / figure of merit)."""
    if thrust <= 0.0:
        return 0.0
    return thrust ** 1.5 / math.sqrt(2.0 * rho * area) / fm


class Battery:
    """One pack, made from the [sitl.battery] section (sitl/settings.py's BatteryConfig);
    `step(thrust, dt)` draws the load for one plant step."""

    def __init__(self, cfg_battery, rho: float):
        b = cfg_battery
        self.cells = int(b.cells)
        self.capacity_c = b.capacity_ah * 3600.0
        self.r = b.r_internal_ohm
        self.rho = rho
        self.area = b.rotor_count * math.pi * b.rotor_radius_m ** 2
        self.fm = b.figure_of_merit
        self.avionics_w = b.avionics_w
        self.soc = b.initial_soc
        self.sag_v = 0.0                  # V off the open-circuit voltage (a battery_sag fault)
        self.current = 0.0
        self.voltage = self.ocv()
        self.energy_j = 0.0
        self.charge_c = 0.0
        self.min_voltage = self.voltage
        self.overloads = 0

    def ocv(self) -> float:
        """The open-circuit voltage (V), less a fault's sag (never below 1 mV)."""
        return max(self.cells * float(np.interp(self.soc, OCV_SOC, OCV_CELL)) - self.sag_v, 1e-3)

    def sag(self, volts: float) -> None:
        """A fault: the open-circuit voltage drops by `volts` more (negative: it recovers)."""
        self.sag_v = max(self.sag_v + volts, 0.0)
        self.voltage = self.ocv() - self.current * self.r
        self.min_voltage = min(self.min_voltage, self.voltage)

    def power(self, thrust: float) -> float:
        return rotor_power(thrust, self.rho, self.area, self.fm) + self.avionics_w

    def step(self, thrust: float, dt: float) -> None:
        e = self.ocv()
        p = self.power(thrust)
        disc = e * e - 4.0 * self.r * p
        if disc < 0.0:
            self.overloads += 1
            disc = 0.0
        i = (e - math.sqrt(disc)) / (2.0 * self.r) if self.r > 0.0 else p / e
        self.current = i
        self.voltage = e - i * self.r
        self.energy_j += self.voltage * i * dt
        self.charge_c += i * dt
        self.soc = max(0.0, self.soc - i * dt / self.capacity_c)
        self.min_voltage = min(self.min_voltage, self.voltage)

    def cell_voltage(self) -> float:
        return self.voltage / self.cells

    def truth(self) -> dict:
        return {"soc": self.soc, "voltage": self.voltage, "current": self.current,
                "energy_j": self.energy_j, "energy_wh": self.energy_j / 3600.0,
                "charge_mah": self.charge_c / 3.6, "min_voltage": self.min_voltage,
                "overloads": self.overloads}
