"""The SITL's parameter table: a few PX4 parameters it emulates, plus its own settings.

Names, types and defaults are PX4's (v1.14 commander/navigator/mc_pos_control) unless the table
says otherwise; the SITL's own settings are prefixed SITL_. The PARAM_VALUE encoding (PX4: INT32
bytewise) is twdrone_mav/link/encoding.py's, shared with the companion; services.py speaks it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from twdrone_mav.link.encoding import PARAM_TYPE_INT32 as INT32
from twdrone_mav.link.encoding import PARAM_TYPE_REAL32 as REAL32

from .battery import V_CHARGED_CELL, V_EMPTY_CELL


@dataclass(frozen=True)
class Spec:
    name: str
    kind: int           # REAL32 or INT32
    default: float
    lo: float
    hi: float
    doc: str


def specs(cfg) -> tuple[Spec, ...]:
    """The table. SITL defaults that differ from PX4's say so in `doc`."""
    s = cfg.sitl
    b = s.battery
    return (
        Spec("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0,
             "s landed after a flight before auto-disarm (<= 0: off)"),
        Spec("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 20.0,
             "s armed without taking off before auto-disarm (<= 0: off)"),
        Spec("COM_KILL_DISARM", REAL32, 5.0, 0.0, 30.0,
             "s with the RC kill switch engaged before the vehicle disarms"),
        Spec("COM_OF_LOSS_T", REAL32, s.setpoint_timeout, 0.0, 60.0,
             "s without an offboard setpoint before the failsafe (Land); default sitl.setpoint_timeout "
             "(PX4: 1.0)"),
        Spec("MIS_TAKEOFF_ALT", REAL32, 2.5, 0.0, 80.0,
             "m above home: Takeoff's altitude and its minimum"),
        Spec("MPC_TKO_SPEED", REAL32, 1.5, 1.0, 5.0, "m/s climb rate of Takeoff"),
        Spec("MPC_LAND_SPEED", REAL32, 0.7, 0.6, 2.0, "m/s descent rate of Land"),
        Spec("RTL_RETURN_ALT", REAL32, 3.0, 0.0, 150.0,
             "m above home that Return climbs to before flying home (PX4: 60; the arena is small)"),
        Spec("GF_MAX_HOR_DIST", REAL32, 0.0, 0.0, 10000.0,
             "m from home, horizontally, the geofence allows (0: off); read by the companion, "
             "not enforced by the SITL"),
        Spec("GF_MAX_VER_DIST", REAL32, 0.0, 0.0, 10000.0,
             "m above home the geofence allows (0: off); read by the companion, not enforced"),
        Spec("BAT1_N_CELLS", INT32, b.cells, 0, 14, "cells in series (sitl.battery.cells; PX4: 0)"),
        Spec("BAT1_CAPACITY", REAL32, b.capacity_ah * 1000.0, -1.0, 100000.0,
             "mAh (sitl.battery.capacity_ah; PX4: -1, unknown)"),
        Spec("BAT1_R_INTERNAL", REAL32, b.r_internal_ohm / b.cells, -1.0, 0.2,
             "ohm per cell (sitl.battery.r_internal_ohm / cells; PX4: -1, estimated)"),
        Spec("BAT1_V_EMPTY", REAL32, V_EMPTY_CELL, 2.5, 4.2, "V per cell, empty"),
        Spec("BAT1_V_CHARGED", REAL32, V_CHARGED_CELL, 3.0, 4.5, "V per cell, full"),
        Spec("BAT_LOW_THR", REAL32, 0.15, 0.12, 0.5, "remaining fraction: low warning"),
        Spec("BAT_CRIT_THR", REAL32, 0.07, 0.05, 0.5, "remaining fraction: critical"),
        Spec("BAT_EMERGEN_THR", REAL32, 0.05, 0.03, 0.5, "remaining fraction: emergency"),
        Spec("SYS_HITL", INT32, 0, -1, 2, "0: not hardware in the loop (read by MAVSDK)"),
        Spec("MAV_SYS_ID", INT32, cfg.link.system_id, 1, 250, "this vehicle's system id (read only here)"),
        Spec("SITL_TELEM_HZ", REAL32, s.telemetry_hz, 1.0, 1000.0,
             "Hz of the sim-time telemetry streams (sitl.telemetry_hz)"),
        Spec("SITL_ACCEPT_SYS", INT32, s.accept_system_id, 0, 255,
             "0: commands from any system; else only this one (sitl.accept_system_id)"),
        Spec("SITL_PLANT_DT", REAL32, s.plant_dt, s.plant_dt, s.plant_dt,
             "s plant step (sitl.plant_dt; read only)"),
    )


class Params:
    """Name -> value, in table order; set() clamps to the spec's range.

    `table` replaces PX4's (another autopilot's parameters: sitl/ardupilot.py); `derived` maps the
    PX4 names the vehicle's code reads (COM_OF_LOSS_T, MPC_LAND_SPEED, ...) to a function of the
    table's values, in PX4's units, so one commander serves both personalities."""

    def __init__(self, cfg, table=None, derived=None):
        self.specs = specs(cfg) if table is None else tuple(table)
        self.index = {sp.name: i for i, sp in enumerate(self.specs)}
        self.values = {sp.name: float(sp.default) for sp in self.specs}
        self.derived = dict(derived or {})

    def __getitem__(self, name: str) -> float:
        if name in self.values:
            return self.values[name]
        return self.derived[name](self.values)

    def __len__(self) -> int:
        return len(self.specs)

    def spec(self, name: str) -> Spec | None:
        i = self.index.get(name)
        return None if i is None else self.specs[i]

    def set(self, name: str, value: float) -> float:
        """Store value clamped to the range (integers rounded); returns what was stored.
        KeyError for an unknown name, ValueError for a non-finite value."""
        sp = self.specs[self.index[name]]
        if not math.isfinite(value):
            raise ValueError(f"{name}: {value} is not finite")
        v = min(max(float(value), sp.lo), sp.hi)
        if sp.kind != REAL32:   # INT32 (PX4), INT8 / INT16 / INT32 (ArduPilot)
            v = float(int(round(v)))
        self.values[name] = v
        return v

