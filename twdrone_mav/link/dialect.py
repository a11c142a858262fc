"""Every difference between the autopilots the companion talks to, in one object per autopilot.

    dialect_for(link.autopilot) -> Px4 | ArduPilot

PX4 (and the bundled SITL, which emulates it): custom_mode = main << 16 | sub << 24 (encoding.py),
the offboard-like mode is OFFBOARD (main 6), landing is MAV_CMD_NAV_LAND, integer parameters
travel bytewise. ArduCopter: custom_mode is the mode number (GUIDED_NOGPS 20, LAND 9, landing is a
mode switch), parameters are C-cast (the float is the value). The SITL is PX4 whose parameters the
companion may set by default (link.configure_autopilot = "auto").

`rules` lists the parameters that would stop a vehicle that drives as well as flies, each with the
value it needs and why; params.check() reads them before arming.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

from ..errors import LinkError
from . import encoding
# ArduCopter's mode numbers live in encoding.py (the SITL reads them too); named here as before
from .encoding import ARDUCOPTER_MODE_GUIDED_NOGPS, ARDUCOPTER_MODE_LAND, ARDUCOPTER_MODE_NAMES
from .rc_kill import ARDUPILOT_KILL_OPTIONS

# COM_OF_LOSS_T (PX4's setpoint-stream timeout) must lie between the longest stall the companion
# rides out without stopping its stream (its safe action still sends setpoints; 0.2 s is the
# default telemetry timeout) and the time after which the companion itself gives up on bad
# telemetry and lands (loop.TELEMETRY_LOST_S = 1.0 s): a dead companion must not leave the
# vehicle flying its last setpoint for longer than a live one would.
OFFBOARD_LOSS_RANGE_S = (0.2, 1.0)
OFFBOARD_LOSS_SET_S = 0.5


@dataclass(frozen=True)
class ParamRule:
    name: str
    ok: Callable[[float], bool]
    fix: Callable[[float], float]   # the value to set, from the current one
    need: str                       # the value needed, in words
    why: str


class ModeSwitch(NamedTuple):
    """A MAV_CMD_DO_SET_MODE: what it does (in words, for refusals) and its custom mode numbers."""
    what: str
    main: int
    sub: int


PX4_RULES = (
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

ARDUPILOT_RULES = (
    ParamRule("DISARM_DELAY", lambda v: v == 0, lambda v: 0.0, "0 (off)",
              "ArduCopter disarms this many seconds after landing; this vehicle drives on the ground"),
    ParamRule("GUID_OPTIONS", lambda v: int(v) & 8 != 0, lambda v: float(int(v) | 8), "bit 3 set",
              "bit 3 makes SET_ATTITUDE_TARGET's thrust a thrust, not a climb rate"),
    ParamRule("ATC_ANGLE_BOOST", lambda v: v == 0, lambda v: 0.0, "0 (off)",
              "ArduCopter raises a thrust-as-thrust setpoint by 1 / cos(tilt) (angle boost); the "
              "planner's thrust is along the body already"),
    ParamRule("GUID_TIMEOUT", lambda v: 0 < v <= OFFBOARD_LOSS_RANGE_S[1], lambda v: OFFBOARD_LOSS_SET_S,
              f"0 < value <= {OFFBOARD_LOSS_RANGE_S[1]:g} s",
              "the setpoint-loss timeout of GUIDED_NOGPS (default 3 s): longer flies the last "
              "setpoint on after the companion died"),
)


@dataclass(frozen=True)
class Px4:
    """PX4 and the bundled SITL."""
    name: str = "px4"
    configure_by_default: bool = False      # link.configure_autopilot = "auto"
    offboard_mode = ModeSwitch("switch to OFFBOARD", encoding.MAIN_OFFBOARD, 0)
    land_mode = None                        # lands with MAV_CMD_NAV_LAND, not a mode switch
    rules = PX4_RULES
    kill_options = {}                       # its kill switch shows in HEARTBEAT (flight termination)
    rc_messages = ()

    @staticmethod
    def custom_mode(main: int, sub: int) -> int:
        return encoding.px4_custom_mode(main, sub)

    @staticmethod
    def is_offboard(custom_mode: int) -> bool:
        return encoding.px4_mode_of(custom_mode)[0] == encoding.MAIN_OFFBOARD

    @staticmethod
    def mode_name(custom_mode: int) -> str:
        return encoding.px4_mode_label(custom_mode)

    @staticmethod
    def param_to_wire(value: float, ptype: int) -> float:
        return encoding.param_to_wire(value, ptype)

    @staticmethod
    def param_from_wire(raw: float, ptype: int) -> float:
        return encoding.param_from_wire(raw, ptype)


@dataclass(frozen=True)
class ArduPilot:
    """ArduCopter."""
    name: str = "ardupilot"
    configure_by_default: bool = False
    offboard_mode = ModeSwitch("switch to GUIDED_NOGPS", ARDUCOPTER_MODE_GUIDED_NOGPS, 0)
    land_mode = ModeSwitch("switch to LAND", ARDUCOPTER_MODE_LAND, 0)
    rules = ARDUPILOT_RULES
    kill_options = ARDUPILOT_KILL_OPTIONS   # the motor emergency stop: RCn_OPTION, RC_CHANNELS (rc_kill.py)
    rc_messages = ("RC_CHANNELS",)          # asked for with the state messages, at their rate

    @staticmethod
    def custom_mode(main: int, sub: int) -> int:
        return main

    @staticmethod
    def is_offboard(custom_mode: int) -> bool:
        return custom_mode == ARDUCOPTER_MODE_GUIDED_NOGPS

    @staticmethod
    def mode_name(custom_mode: int) -> str:
        return ARDUCOPTER_MODE_NAMES.get(custom_mode, f"mode {custom_mode}")

    @staticmethod
    def param_to_wire(value: float, ptype: int) -> float:
        return float(value)                 # C-cast: the float is the value

    @staticmethod
    def param_from_wire(raw: float, ptype: int) -> float:
        return float(raw)


DIALECTS = {"sitl": Px4("sitl", configure_by_default=True), "px4": Px4(), "ardupilot": ArduPilot()}


def dialect_for(autopilot: str) -> Px4 | ArduPilot:
    """The dialect of link.autopilot; LinkError for an autopilot the companion does not know."""
    try:
        return DIALECTS[autopilot]
    except KeyError:
        raise LinkError(f"unknown link.autopilot {autopilot!r}; use one of: "
                        f"{', '.join(DIALECTS)}") from None
