"""Autopilot conventions the companion relies on, and the parameters a wheeled drone needs.

PX4 (and the bundled SITL, which emulates it): HEARTBEAT.custom_mode = main << 16 | sub << 24,
OFFBOARD is main mode 6, Hold is AUTO (4) / LOITER (3); parameters of INT32 type travel bytewise.
ArduCopter: custom_mode is the mode number (GUIDED_NOGPS 20, LAND 9); parameters are C-cast.

`RULES[autopilot]` lists the parameters that would stop a vehicle that drives as well as flies,
each with the value it needs and why. `check()` reads them at connect; each one that is wrong is
either set (link.configure_autopilot) or named in a VehicleRefused, so the companion never arms
a vehicle that its autopilot would disarm, or fly on after, in the middle of a run.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ..errors import VehicleRefused

PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
PX4_SUB_MODE_AUTO_LOITER = 3
ARDUCOPTER_MODE_GUIDED_NOGPS = 20
ARDUCOPTER_MODE_LAND = 9

# COM_OF_LOSS_T (PX4's setpoint-stream timeout) must lie between the longest stall the companion
# rides out without stopping its stream (its safe action still sends setpoints; 0.2 s is the
# default telemetry timeout) and the time after which the companion itself gives up on bad
# telemetry and lands (loop.TELEMETRY_LOST_S = 1.0 s): a dead companion must not leave the
# vehicle flying its last setpoint for longer than a live one would.
OFFBOARD_LOSS_RANGE_S = (0.2, 1.0)
OFFBOARD_LOSS_SET_S = 0.5


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


@dataclass(frozen=True)
class ParamRule:
    name: str
    ok: Callable[[float], bool]
    fix: Callable[[float], float]   # the value to set, from the current one
    need: str                       # the value needed, in words
    why: str


_PX4 = (
    ParamRule("COM_DISARM_LAND", lambda v: v <= 0, lambda v: -1.0, "-1 (off)",
              "PX4 disarms a vehicle that has been on the ground this long after a flight; this one "
              "drives on after it lands"),
    ParamRule("COM_DISARM_PRFLT", lambda v: v <= 0, lambda v: -1.0, "-1 (off)",
              "PX4 disarms a vehicle that has not taken off this long after arming; this one drives "
              "before it flies"),
    ParamRule("COM_OF_LOSS_T", lambda v: OFFBOARD_LOSS_RANGE_S[0] <= v <= OFFBOARD_LOSS_RANGE_S[1],
              lambda v: OFFBOARD_LOSS_SET_S,
              f"{OFFBOARD_LOSS_RANGE_S[0]:g}..{OFFBOARD_LOSS_RANGE_S[1]:g} s",
              "the setpoint-loss timeout: shorter lands the vehicle on a stall the companion rides "
              "out, longer flies its last setpoint on after the companion died"),
)

_ARDUPILOT = (
    ParamRule("DISARM_DELAY", lambda v: v == 0, lambda v: 0.0, "0 (off)",
              "ArduCopter disarms this many seconds after landing; this vehicle drives on the ground"),
    ParamRule("GUID_OPTIONS", lambda v: int(v) & 8 != 0, lambda v: float(int(v) | 8), "bit 3 set",
              "bit 3 makes SET_ATTITUDE_TARGET's thrust a thrust, not a climb rate"),
    ParamRule("GUID_TIMEOUT", lambda v: 0 < v <= OFFBOARD_LOSS_RANGE_S[1], lambda v: OFFBOARD_LOSS_SET_S,
              f"0 < value <= {OFFBOARD_LOSS_RANGE_S[1]:g} s",
              "the setpoint-loss timeout of GUIDED_NOGPS (default 3 s): longer flies the last "
              "setpoint on after the companion died"),
)

RULES = {"sitl": _PX4, "px4": _PX4, "ardupilot": _ARDUPILOT}


def configure_enabled(link_cfg) -> bool:
    """link.configure_autopilot: true, false, or "auto" (true for the bundled SITL only)."""
    value = link_cfg.configure_autopilot
    return link_cfg.autopilot == "sitl" if value == "auto" else bool(value)


def check(rules, read: Callable[[str], float | None], write: Callable[[str, float], float],
          configure: bool, who: str) -> list[str]:
    """Read each rule's parameter; set the wrong ones when `configure`, else raise VehicleRefused
    naming every wrong parameter and the value it needs. Returns what was changed, in words.
    A parameter the autopilot does not answer for is a refusal too: it cannot be checked."""
    changed, problems = [], []
    for rule in rules:
        value = read(rule.name)
        if value is None:
            problems.append(f"{rule.name} could not be read (no PARAM_VALUE), so auto-disarm and "
                            f"setpoint-loss settings cannot be checked")
            continue
        if rule.ok(value):
            continue
        if not configure:
            problems.append(f"{rule.name} = {value:g}: {rule.why}; set {rule.name} = {rule.fix(value):g} "
                            f"(needs {rule.need})")
            continue
        new = write(rule.name, rule.fix(value))
        if not rule.ok(new):
            problems.append(f"{rule.name} stayed {new:g} after setting {rule.fix(value):g} (needs {rule.need})")
            continue
        changed.append(f"{rule.name} {value:g} -> {new:g}")
    if problems:
        hint = "" if configure else " (or let the companion set them: link.configure_autopilot = true)"
        raise VehicleRefused(f"refusing to arm {who}: " + "; ".join(problems) + hint)
    return changed
