"""PX4's flight modes as the SITL implements them: encodings, names and which switches are allowed.

HEARTBEAT.custom_mode is PX4's `union px4_custom_mode`, custom_mode = main << 16 | sub << 24; the
encoding and the mode numbers are twdrone_mav/link/encoding.py's, shared with the companion.

    mode          main sub  PX4 name   armable  what the SITL does
    MANUAL        1    0    Manual     yes      idle (no RC here: zero thrust and torque)
    OFFBOARD      6    0    Offboard   yes      follows the live setpoint stream
    AUTO_LOITER   4    3    Hold       yes      on the ground brake and stay; in the air hold position
    AUTO_TAKEOFF  4    2    Takeoff    yes      climb to the takeoff altitude, then Hold
    AUTO_LAND     4    6    Land       no       hold x, y and descend at MPC_LAND_SPEED; once down brake, then idle
    AUTO_RTL      4    5    Return     no       climb to RTL_RETURN_ALT, fly home, land

"armable: no" is PX4's mode_req_prevent_arming (Land and Return). Every other PX4 mode (Position,
Altitude, Mission, ...) is known by name and refused as PX4 refuses it without an RC or a
mission: TEMPORARILY_REJECTED with "Switching to X is currently not available".
"""
from __future__ import annotations

import enum

from twdrone_mav.link.encoding import (MAIN_ACRO, MAIN_ALTCTL, MAIN_AUTO, MAIN_MANUAL, MAIN_OFFBOARD,
                                       MAIN_POSCTL, MAIN_STABILIZED, SUB_AUTO_LAND, SUB_AUTO_LOITER,
                                       SUB_AUTO_MISSION, SUB_AUTO_READY, SUB_AUTO_RTL, SUB_AUTO_TAKEOFF,
                                       px4_custom_mode)


class Mode(enum.Enum):
    MANUAL = (MAIN_MANUAL, 0)
    OFFBOARD = (MAIN_OFFBOARD, 0)
    AUTO_LOITER = (MAIN_AUTO, SUB_AUTO_LOITER)
    AUTO_TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    AUTO_LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    AUTO_RTL = (MAIN_AUTO, SUB_AUTO_RTL)

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]

    @property
    def custom_mode(self) -> int:
        """PX4 encoding of HEARTBEAT.custom_mode: main_mode << 16 | sub_mode << 24."""
        return px4_custom_mode(self.main, self.sub)

    @property
    def px4_name(self) -> str:
        return _NAMES[self.value]

    @property
    def is_auto(self) -> bool:
        """Flown by the autopilot itself (no setpoint stream needed)."""
        return self.main == MAIN_AUTO

    @property
    def armable(self) -> bool:
        return self not in (Mode.AUTO_LAND, Mode.AUTO_RTL)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> "Mode | None":
        """The mode for a (main, sub) pair; sub is ignored for modes that have none (as PX4 does)."""
        for mode in cls:
            if mode.main == main and (mode.sub == sub or (mode.main != MAIN_AUTO and mode.sub == 0)):
                return mode
        return None


def px4_mode_name(main: int, sub: int) -> str | None:
    """PX4's name of any of its modes (for refusals), None for numbers PX4 does not use."""
    if main == MAIN_AUTO:
        return _NAMES.get((main, sub))
    return _NAMES.get((main, 0))


_NAMES = {
    (MAIN_MANUAL, 0): "Manual", (MAIN_ALTCTL, 0): "Altitude", (MAIN_POSCTL, 0): "Position",
    (MAIN_ACRO, 0): "Acro", (MAIN_OFFBOARD, 0): "Offboard", (MAIN_STABILIZED, 0): "Stabilized",
    (MAIN_AUTO, SUB_AUTO_READY): "Ready", (MAIN_AUTO, SUB_AUTO_TAKEOFF): "Takeoff",
    (MAIN_AUTO, SUB_AUTO_LOITER): "Hold", (MAIN_AUTO, SUB_AUTO_MISSION): "Mission",
    (MAIN_AUTO, SUB_AUTO_RTL): "Return", (MAIN_AUTO, SUB_AUTO_LAND): "Land",
    (MAIN_AUTO, 8): "Follow Target", (MAIN_AUTO, 9): "Precision Land",
}


def switch_refusal(target: Mode, *, armed: bool, in_air: bool, stream_live: bool) -> str | None:
    """Why PX4 (as emulated here) would refuse switching to `target` now; None when allowed."""
    if target is Mode.OFFBOARD and not stream_live:
        return not_available(target.px4_name)     # PX4: offboard signal lost
    if target is Mode.MANUAL and armed and in_air:
        return not_available(target.px4_name)     # no RC: it would cut the motors
    return None


def not_available(name: str) -> str:
    """PX4's Commander::printRejectMode text."""
    return f"Switching to {name} is currently not available"
