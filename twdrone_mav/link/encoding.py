"""PX4's wire encodings, the one copy that the companion's link and the bundled SITL both import
(and ArduCopter's mode numbers, which both also read: link/dialect.py, sitl/ardupilot.py).

custom_mode. HEARTBEAT.custom_mode (and SET_MODE's) is PX4's `union px4_custom_mode`
(src/modules/commander/px4_custom_mode.h): byte 2 holds main_mode and byte 3 sub_mode, so
custom_mode = main << 16 | sub << 24 (OFFBOARD: main 6, custom_mode 393216). The numbers below are
that header's PX4_CUSTOM_MAIN_MODE_* and PX4_CUSTOM_SUB_MODE_AUTO_*.

Parameters. PX4 sends integer parameters bytewise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE):
PARAM_VALUE / PARAM_SET.param_value is a float whose four bytes are the int32's. A value given for an
integer parameter is rounded to the nearest integer first (Python's round, half to even), so a
number that went through float32 (6.9999995) still means 7. Every integer type (UINT8 .. INT32)
travels as an int32, as PX4 stores them.
"""
from __future__ import annotations

import struct

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = range(1, 8)
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_MISSION, SUB_AUTO_RTL, SUB_AUTO_LAND = range(1, 7)

# ArduCopter: HEARTBEAT.custom_mode is the mode number (ArduCopter/mode.h Mode::Number)
ARDUCOPTER_MODE_GUIDED_NOGPS = 20
ARDUCOPTER_MODE_LAND = 9
ARDUCOPTER_MODE_NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                         6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                         15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB",
                         20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW",
                         24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL"}

PARAM_TYPE_INT32 = 6                    # MAV_PARAM_TYPE_INT32
PARAM_TYPE_REAL32 = 9                   # MAV_PARAM_TYPE_REAL32
INT_PARAM_TYPES = frozenset(range(1, 7))   # MAV_PARAM_TYPE_UINT8 .. INT32


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of PX4 mode (main, sub)."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


def px4_mode_of(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode (the inverse of px4_custom_mode)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


_PX4_MAIN = {MAIN_MANUAL: "MANUAL", MAIN_ALTCTL: "ALTCTL", MAIN_POSCTL: "POSCTL", MAIN_AUTO: "AUTO",
             MAIN_ACRO: "ACRO", MAIN_OFFBOARD: "OFFBOARD", MAIN_STABILIZED: "STABILIZED"}
_PX4_AUTO = {SUB_AUTO_READY: "READY", SUB_AUTO_TAKEOFF: "TAKEOFF", SUB_AUTO_LOITER: "LOITER",
             SUB_AUTO_MISSION: "MISSION", SUB_AUTO_RTL: "RTL", SUB_AUTO_LAND: "LAND"}


def px4_mode_label(custom_mode: int) -> str:
    """PX4's internal name of a custom_mode ("AUTO.LOITER", "OFFBOARD"); numbers it does not use
    as "main 9 sub 0"."""
    main, sub = px4_mode_of(custom_mode)
    name = _PX4_MAIN.get(main)
    if name is None:
        return f"main {main} sub {sub}"
    if main == MAIN_AUTO:
        return f"AUTO.{_PX4_AUTO.get(sub, sub)}"
    return name


def param_to_wire(value: float, ptype: int) -> float:
    """The float that param_value carries for `value` of MAV_PARAM_TYPE `ptype` (PX4: bytewise)."""
    if ptype in INT_PARAM_TYPES:
        return struct.unpack("<f", struct.pack("<i", int(round(value))))[0]
    return float(value)


def param_from_wire(raw: float, ptype: int) -> float:
    """The number a param_value of MAV_PARAM_TYPE `ptype` means (the inverse of param_to_wire)."""
    if ptype in INT_PARAM_TYPES:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def param_name(raw) -> str:
    """A param_id field (bytes or str, NUL padded to 16 characters) as a plain name."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
