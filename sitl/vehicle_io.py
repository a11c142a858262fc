"""What goes into and comes out of the SITL vehicle: setpoints, command results, events, and the
constants the commander and the controllers share. No MAVLink: the server converts."""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from . import position

FORCE_DISARM_MAGIC = 21196   # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in the air
POSITION_PERIOD = 0.01       # s: the position controller's rate (PX4 runs it at 50-100 Hz)
TAKEOFF_DONE_M = 0.1         # m from the takeoff altitude: Takeoff hands over to Hold
RETURN_REACHED_M = 0.2       # m: Return's climb / flight home is done within this
HOME_LAT_LON_ALT = (47.397742, 8.545594, 488.0)   # PX4 SITL's default home (deg, deg, m AMSL)
# |roll| or |pitch| beyond this the vehicle lies on its side or its back: crashed. (Also where
# the plant's ZYX Euler angles stop describing it: their rates diverge at a pitch of 90 deg.)
TIPPED_OVER_RAD = math.radians(85.0)

_ZERO3 = np.zeros(3)
_NAN3 = np.full(3, math.nan)


class Result(enum.IntEnum):
    """Outcome of a command; the values are MAVLink's MAV_RESULT."""
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


@dataclass(frozen=True)
class AttitudeSetpoint:
    eta_d: np.ndarray               # (3,) [psi, theta, phi], paper frame
    thrust: float                   # N
    rates: np.ndarray | None = None  # (3,) body rates FLU rad/s, None = not given
    attitude: bool = True           # False: follow `rates` from wherever the vehicle is
    # ArduPilot (sitl/ardupilot.py): the climb rate (m/s up) the thrust field asked for with
    # GUID_OPTIONS bit 3 clear; NaN: `thrust` is the thrust
    climb: float = math.nan


@dataclass(frozen=True)
class TorqueSetpoint:
    tau: np.ndarray     # (3,) N m, body FLU
    thrust: float       # N


@dataclass(frozen=True)
class PositionSetpoint:
    target: position.Target
    yaw_rate: float = math.nan      # rad/s about z (paper frame), NaN = none


@dataclass(frozen=True)
class Event:
    """Something the server announces: kind "collision" (with obstacle), "failsafe", "crash",
    "disarmed" or "info" (a STATUSTEXT PX4 would send)."""
    kind: str
    text: str
    obstacle: int = -1
    clearance: float = 0.0
