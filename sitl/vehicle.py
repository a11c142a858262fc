"""The SITL vehicle's logic: modes, arming, setpoints, the setpoint-loss failsafe and the plant.

Nothing here speaks MAVLink: the server (sitl/server.py) decodes messages into calls on
`Vehicle` (values already converted to the paper's NWU/FLU frame and SI units) and encodes the
`Event`s it returns. Every timeout is measured on the wall clock passed in as `now`
(time.monotonic() in the server), so the logic is testable without sockets or sleeps.

Modes (PX4 custom-mode numbers, DESIGN.md 4):

    MANUAL     main 1        idle: zero thrust and zero torque, armed or not
    OFFBOARD   main 6        follow the latest setpoint (attitude + thrust, or torque + thrust)
    AUTO_LAND  main 4 sub 6  level, descend at about LAND_SPEED, disarm LAND_DISARM_DELAY after touchdown

Transitions (anything not listed is refused with DENIED):

    MANUAL    -> OFFBOARD    request, only while a setpoint stream is live
    MANUAL    -> AUTO_LAND   request, only while armed
    OFFBOARD  -> MANUAL      request, not while armed in the air (it would cut the motors)
    OFFBOARD  -> AUTO_LAND   request while armed, or the failsafe (no setpoint for sitl.setpoint_timeout)
    AUTO_LAND -> OFFBOARD    request, only while a setpoint stream is live
    AUTO_LAND -> MANUAL      request, not while armed in the air
    any       -> MANUAL      on disarm (commanded, or after an AUTO_LAND touchdown)
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from twdrone_mav.attitude import attitude_torque
from twdrone_mav.obstacles import clearance
from sitl.plant import Plant

LAND_SPEED = 0.7            # m/s: the failsafe's target descent rate (PX4's MPC_LAND_SPEED)
LAND_GAIN = 0.5             # 1/(m/s): thrust/(m g) per m/s of descent-rate error
LAND_THRUST = (0.6, 1.2)    # thrust range of the failsafe, in units of m g
LAND_DISARM_DELAY = 0.5     # s of sim time on the ground before the failsafe disarms
FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in the air

_ZERO3 = np.zeros(3)


class Result(enum.IntEnum):
    """Outcome of a command; the values are MAVLink's MAV_RESULT."""
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class Mode(enum.Enum):
    MANUAL = (1, 0)
    OFFBOARD = (6, 0)
    AUTO_LAND = (4, 6)

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]

    @property
    def custom_mode(self) -> int:
        """PX4 encoding of HEARTBEAT.custom_mode: main_mode << 16 | sub_mode << 24."""
        return (self.main << 16) | (self.sub << 24)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> "Mode | None":
        for mode in cls:
            if (mode.main, mode.sub) == (main, sub):
                return mode
        return None


# Requested transitions and their guards (see the module docstring).
_REQUESTABLE = {
    (Mode.MANUAL, Mode.OFFBOARD), (Mode.MANUAL, Mode.AUTO_LAND),
    (Mode.OFFBOARD, Mode.MANUAL), (Mode.OFFBOARD, Mode.AUTO_LAND),
    (Mode.AUTO_LAND, Mode.OFFBOARD), (Mode.AUTO_LAND, Mode.MANUAL),
}


@dataclass(frozen=True)
class AttitudeSetpoint:
    eta_d: np.ndarray   # (3,) [psi, theta, phi], paper frame
    thrust: float       # N


@dataclass(frozen=True)
class TorqueSetpoint:
    tau: np.ndarray     # (3,) N m, body FLU
    thrust: float       # N


@dataclass(frozen=True)
class Event:
    """Something the server announces: kind "collision" (with obstacle), "failsafe" or "disarmed"."""
    kind: str
    text: str
    obstacle: int = -1
    clearance: float = 0.0


class Vehicle:
    """The vehicle: the plant plus armed state, mode, the latest setpoint and the failsafe."""

    def __init__(self, cfg):
        self.cfg = cfg
        veh = cfg.vehicle
        x0 = np.zeros(12)
        x0[0:3] = cfg.scenario.start
        self.plant = Plant(veh, cfg.scenario.obstacles, cfg.sitl.plant_dt, x0)
        self.J = np.array(veh.J, dtype=float)
        self.k_eta = np.array(cfg.attitude.k_eta, dtype=float)
        self.k_eta_dot = np.array(cfg.attitude.k_eta_dot, dtype=float)
        self.att_div = steps_per(1.0 / cfg.attitude.rate_hz, cfg.sitl.plant_dt)
        self.timeout = cfg.sitl.setpoint_timeout
        self.hover = veh.m * veh.g
        self.armed = False
        self.mode = Mode.MANUAL
        self.setpoint: AttitudeSetpoint | TorqueSetpoint | None = None
        self.last_setpoint_wall = -float("inf")
        self.land_eta_d = np.zeros(3)
        self._ground_since: float | None = None
        self._tau = np.zeros(3)
        self._tau_stale = True
        self.counters = {"setpoints": 0, "failsafes": 0, "arms": 0, "disarms": 0, "mode_changes": 0}

    # -- setpoints -------------------------------------------------------------------------
    def set_attitude_target(self, eta_d, thrust: float, now: float) -> None:
        """A finite attitude setpoint (paper frame) and thrust (N), received at wall time `now`."""
        if not isinstance(self.setpoint, AttitudeSetpoint):
            self._tau_stale = True
        self.setpoint = AttitudeSetpoint(np.array(eta_d, dtype=float), float(thrust))
        self._touch(now)

    def set_torque_target(self, tau, thrust: float, now: float) -> None:
        """A finite body torque (FLU, N m) and thrust (N), received at wall time `now`."""
        self.setpoint = TorqueSetpoint(np.array(tau, dtype=float), float(thrust))
        self._touch(now)

    def _touch(self, now):
        self.last_setpoint_wall = now
        self.counters["setpoints"] += 1

    def stream_live(self, now: float) -> bool:
        return self.setpoint is not None and now - self.last_setpoint_wall <= self.timeout

    # -- commands --------------------------------------------------------------------------
    def arm(self, now: float) -> Result:
        if self.armed:
            return Result.ACCEPTED
        if not self.plant.on_ground:
            return Result.DENIED
        if self.mode is Mode.OFFBOARD and not self.stream_live(now):
            return Result.DENIED
        self.armed = True
        self._tau_stale = True
        self.counters["arms"] += 1
        return Result.ACCEPTED

    def disarm(self, force: bool = False) -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not self.plant.on_ground and not force:
            return Result.DENIED
        self._disarm()
        return Result.ACCEPTED

    def _disarm(self):
        self.armed = False
        self.counters["disarms"] += 1
        self._set_mode(Mode.MANUAL)

    def request_mode(self, mode: Mode, now: float) -> Result:
        if mode is self.mode:
            return Result.ACCEPTED
        if (self.mode, mode) not in _REQUESTABLE:
            return Result.DENIED
        if mode is Mode.OFFBOARD and not self.stream_live(now):
            return Result.DENIED
        if mode is Mode.AUTO_LAND and not self.armed:
            return Result.DENIED
        if mode is Mode.MANUAL and self.armed and not self.plant.on_ground:
            return Result.DENIED
        if mode is Mode.AUTO_LAND:
            self._start_landing()
        self._set_mode(mode)
        return Result.ACCEPTED

    def _set_mode(self, mode):
        if mode is not self.mode:
            self.counters["mode_changes"] += 1
        self.mode = mode
        self._tau_stale = True

    def _start_landing(self):
        self.land_eta_d = np.array([self.plant.x[3], 0.0, 0.0])
        self._ground_since = None

    # -- time ------------------------------------------------------------------------------
    def update(self, now: float) -> list[Event]:
        """Wall-clock checks: the setpoint-loss failsafe."""
        if self.armed and self.mode is Mode.OFFBOARD and not self.stream_live(now):
            self._start_landing()
            self._set_mode(Mode.AUTO_LAND)
            self.counters["failsafes"] += 1
            return [Event("failsafe", f"failsafe: no setpoint for {self.timeout:.2f} s, landing")]
        return []

    def advance(self, steps: int) -> list[Event]:
        """Run `steps` plant steps under the current command; returns what happened."""
        events = []
        for _ in range(steps):
            f, tau = self.command()
            if self.plant.step(f, tau):
                events.extend(self._collision_events())
            if self.mode is Mode.AUTO_LAND:
                events.extend(self._landing_progress())
        return events

    def command(self) -> tuple[float, np.ndarray]:
        """(thrust N, body torque FLU N m) for the next plant step."""
        if not self.armed:
            return 0.0, _ZERO3
        sp = self.setpoint
        if self.mode is Mode.OFFBOARD and sp is not None:
            if isinstance(sp, TorqueSetpoint):
                return sp.thrust, sp.tau
            return sp.thrust, self._attitude_law(sp.eta_d)
        if self.mode is Mode.AUTO_LAND:
            return self._land_thrust(), self._attitude_law(self.land_eta_d)
        return 0.0, _ZERO3

    def _attitude_law(self, eta_d):
        """The paper's attitude law at attitude.rate_hz (torque held between updates)."""
        if self._tau_stale or self.plant.steps % self.att_div == 0:
            x = self.plant.x
            self._tau = attitude_torque(x[3:6].copy(), x[9:12].copy(), eta_d, _ZERO3,
                                        self.J, self.k_eta, self.k_eta_dot)
            self._tau_stale = False
        return self._tau

    def _land_thrust(self):
        vz = self.plant.x[8]
        ratio = 1.0 - LAND_GAIN * (vz + LAND_SPEED)
        return self.hover * min(max(ratio, LAND_THRUST[0]), LAND_THRUST[1])

    def _landing_progress(self):
        p = self.plant
        if not p.on_ground:
            self._ground_since = None
            return []
        if self._ground_since is None:
            self._ground_since = p.t
        if p.t - self._ground_since >= LAND_DISARM_DELAY - 1e-9 and self.armed:
            self._disarm()
            return [Event("disarmed", "landed, disarmed")]
        return []

    def _collision_events(self):
        x = self.plant.x
        events = []
        for i, row in enumerate(self.plant.obstacles):
            c = clearance(x[0], x[1], x[2], row)
            if c < 0.0:
                events.append(Event("collision", f"collision with obstacle {i}", i, float(c)))
        return events


def steps_per(period: float, dt: float) -> int:
    """Whole plant steps in `period` (at least 1)."""
    return max(1, int(round(period / dt)))
