"""The SITL vehicle: plant, arming, PX4 modes, setpoints, failsafe and auto-disarm.

No MAVLink here: the server (sitl/server.py) decodes messages into calls on `Vehicle` (values
already converted to the paper's NWU/FLU frame and SI units) and encodes the `Event`s it returns.
Stream liveness is measured on the wall clock passed in as `now` (time.monotonic() in the server);
everything the vehicle flies (Takeoff, Return, auto-disarm timers) runs on sim time, as PX4's
lockstep SITL does, so tests need no wall-clock waits.

Modes, their PX4 encodings and switching rules: sitl/modes.py. In short: every mode may be asked
for at any time except OFFBOARD without a live stream and MANUAL while armed in the air; a
refusal is TEMPORARILY_REJECTED with PX4's reason in `last_refusal`. Land and Return cannot be
armed in. Disarming returns to MANUAL (so a re-arm never resumes a stale auto mode).

Failsafe: armed in OFFBOARD with no setpoint for COM_OF_LOSS_T (wall clock): Land.
Auto-disarm (PX4 Commander::checkForAutoDisarm): armed and never airborne for COM_DISARM_PRFLT s,
or on the ground for COM_DISARM_LAND s after having been airborne; <= 0 turns each off. "On the
ground" is the plant's contact state (PX4's land detector adds its own ~1 s of hysteresis).
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from twdrone_mav.model import frames
from twdrone_mav.model.attitude import attitude_torque
from twdrone_mav.model.obstacles import clearance
from . import position
from .cascade import Px4Cascade
from .effects import make_effects, true_vehicle
from .modes import Mode, switch_refusal
from .param_table import Params
from .plant import Plant

__all__ = ["Mode", "Result", "Vehicle", "Event", "AttitudeSetpoint", "TorqueSetpoint",
           "PositionSetpoint", "FORCE_DISARM_MAGIC", "HOME_LAT_LON_ALT", "steps_per"]

FORCE_DISARM_MAGIC = 21196   # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in the air
POSITION_PERIOD = 0.01       # s: the position controller's rate (PX4 runs it at 50-100 Hz)
TAKEOFF_DONE_M = 0.1         # m from the takeoff altitude: Takeoff hands over to Hold
RETURN_REACHED_M = 0.2       # m: Return's climb / flight home is done within this
HOME_LAT_LON_ALT = (47.397742, 8.545594, 488.0)   # PX4 SITL's default home (deg, deg, m AMSL)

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
    """Something the server announces: kind "collision" (with obstacle), "failsafe", "disarmed"
    or "info" (a STATUSTEXT PX4 would send)."""
    kind: str
    text: str
    obstacle: int = -1
    clearance: float = 0.0


class Vehicle:
    """The vehicle: the plant plus armed state, mode, setpoints, navigation and the failsafes."""

    def __init__(self, cfg):
        self.cfg = cfg
        veh = cfg.vehicle
        x0 = np.zeros(12)
        x0[0:3] = cfg.scenario.start
        # the realistic profile's seam (docs/sitl.md): the true vehicle and its effects, and PX4's
        # attitude cascade instead of the paper's law
        self.plant = Plant(true_vehicle(cfg), cfg.scenario.obstacles, cfg.sitl.plant_dt, x0,
                           effects=make_effects(cfg))
        self.cascade = Px4Cascade(cfg) if cfg.sitl.attitude_control == "px4" else None
        self.params = Params(cfg)
        self.home = self.plant.x[0:3].copy()
        self.J = np.array(veh.J, dtype=float)
        self.k_eta = np.array(cfg.attitude.k_eta, dtype=float)
        self.k_eta_dot = np.array(cfg.attitude.k_eta_dot, dtype=float)
        self.att_div = steps_per(1.0 / cfg.attitude.rate_hz, cfg.sitl.plant_dt)
        self.pos_div = steps_per(POSITION_PERIOD, cfg.sitl.plant_dt)
        self.hover = veh.m * veh.g
        self.armed = False
        self.mode = Mode.MANUAL
        self.setpoint: AttitudeSetpoint | TorqueSetpoint | PositionSetpoint | None = None
        self.last_setpoint_wall = -float("inf")
        self.last_refusal = ""
        self.failsafe = False             # in the setpoint-loss Land (HEARTBEAT says CRITICAL)
        self.taken_off = False            # airborne since arming (PX4 _have_taken_off_since_arming)
        self._armed_t = 0.0
        self._landed_since: float | None = None
        self._nav: position.Target | None = None   # what the auto mode flies to
        self._rtl_phase = ""
        self._takeoff_alt = 0.0
        self._yaw_ref = 0.0               # yaw held by position control
        self._eta_ref = np.zeros(3)       # the reference that body-rate setpoints move
        self._pos_out = (0.0, np.zeros(3))
        self._tau = np.zeros(3)
        self._stale = True                # recompute the held controller outputs at the next step
        self.min_timeout = 0.0            # the lockstep server raises it (timeout)
        self._events: list[Event] = []
        self.counters = {"setpoints": 0, "failsafes": 0, "arms": 0, "disarms": 0, "mode_changes": 0,
                         "auto_disarms": 0}

    @property
    def timeout(self) -> float:
        """Setpoint-stream timeout, s of wall time (COM_OF_LOSS_T; in lockstep at least
        sitl.lockstep_stall_timeout: there sim time stands still while the companion plans, so a
        slow planning step on a loaded machine is no lost stream, and only a companion that has
        stopped sending for that long is)."""
        return max(self.params["COM_OF_LOSS_T"], self.min_timeout)

    # -- setpoints -------------------------------------------------------------------------
    def set_attitude_target(self, eta_d, thrust: float, now: float, rates=None,
                            attitude: bool = True) -> None:
        """A finite attitude setpoint (paper frame), thrust (N) and optional body rates (FLU),
        received at wall time `now`. attitude=False: follow the rates from the current attitude."""
        prev = self.setpoint
        if not (isinstance(prev, AttitudeSetpoint) and prev.rates is not None and not prev.attitude):
            self._eta_ref = self.plant.x[3:6].copy()   # a rate stream starts from where we are
        if not isinstance(prev, AttitudeSetpoint):
            self._stale = True
        r = None if rates is None else np.array(rates, dtype=float)
        self.setpoint = AttitudeSetpoint(np.array(eta_d, dtype=float), float(thrust), r, attitude)
        self._touch(now)

    def set_torque_target(self, tau, thrust: float, now: float) -> None:
        """A finite body torque (FLU, N m) and thrust (N), received at wall time `now`."""
        self.setpoint = TorqueSetpoint(np.array(tau, dtype=float), float(thrust))
        self._touch(now)

    def set_position_target(self, target: position.Target, now: float, yaw_rate=math.nan) -> None:
        """Offboard position / velocity / acceleration (paper frame, NaN = not given)."""
        if not isinstance(self.setpoint, PositionSetpoint):
            self._yaw_ref = float(self.plant.x[3])
            self._stale = True
        self.setpoint = PositionSetpoint(target, float(yaw_rate))
        self._touch(now)

    def _touch(self, now):
        self.last_setpoint_wall = now
        self.counters["setpoints"] += 1

    def stream_live(self, now: float) -> bool:
        return self.setpoint is not None and now - self.last_setpoint_wall <= self.timeout

    # -- commands --------------------------------------------------------------------------
    def _refuse(self, text: str) -> Result:
        self.last_refusal = text
        return Result.TEMPORARILY_REJECTED

    def arming_refusal(self, now: float) -> str | None:
        """Why arming would be refused now (PX4's pre-arm checks as emulated); None if it can."""
        if not self.plant.on_ground:
            return "Arming denied: vehicle not landed"
        if not self.mode.armable:
            return f"Arming denied: not possible in {self.mode.px4_name} mode"
        if self.mode is Mode.OFFBOARD and not self.stream_live(now):
            return "Arming denied: no offboard signal"
        return None

    def can_arm(self, now: float) -> bool:
        return not self.armed and self.arming_refusal(now) is None

    def arm(self, now: float) -> Result:
        if self.armed:
            return Result.ACCEPTED
        reason = self.arming_refusal(now)
        if reason:
            return self._refuse(reason)
        self.armed = True
        self.taken_off = False
        self._armed_t = self.plant.t
        self._landed_since = None
        self._stale = True
        if self.cascade is not None:
            self.cascade.reset()
        self.counters["arms"] += 1
        if self.mode.is_auto:
            self._enter(self.mode)   # Takeoff / Hold start from here
        return Result.ACCEPTED

    def disarm(self, force: bool = False) -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not self.plant.on_ground and not force:
            return self._refuse("Disarming denied: not landed")
        self._disarm()
        return Result.ACCEPTED

    def _disarm(self):
        self.armed = False
        self.failsafe = False
        self.counters["disarms"] += 1
        self._set_mode(Mode.MANUAL)

    def request_mode(self, mode: Mode, now: float) -> Result:
        if mode is self.mode:
            return Result.ACCEPTED
        if mode is Mode.AUTO_TAKEOFF:      # a mode switch (not NAV_TAKEOFF): PX4 uses MIS_TAKEOFF_ALT
            self._takeoff_alt = self.home[2] + self.params["MIS_TAKEOFF_ALT"]
        return self._switch(mode, now)

    def _switch(self, mode: Mode, now: float) -> Result:
        reason = switch_refusal(mode, armed=self.armed, in_air=not self.plant.on_ground,
                                stream_live=self.stream_live(now))
        if reason:
            return self._refuse(reason)
        self.failsafe = False
        self._enter(mode)
        return Result.ACCEPTED

    def takeoff(self, alt_amsl: float, now: float) -> Result:
        """MAV_CMD_NAV_TAKEOFF: param7 is AMSL (PX4); at least MIS_TAKEOFF_ALT above home."""
        minimum = self.params["MIS_TAKEOFF_ALT"]
        home_amsl = HOME_LAT_LON_ALT[2]
        alt = alt_amsl - home_amsl if math.isfinite(alt_amsl) else minimum
        if alt < minimum:
            if math.isfinite(alt_amsl) and alt < minimum - 0.1:
                self._events.append(Event("info", f"Using minimum takeoff altitude: {minimum:.2f} m"))
            alt = minimum
        self._takeoff_alt = self.home[2] + alt
        if self.mode is Mode.AUTO_TAKEOFF:
            self._enter(Mode.AUTO_TAKEOFF)
            return Result.ACCEPTED
        return self._switch(Mode.AUTO_TAKEOFF, now)

    def _set_mode(self, mode):
        if mode is not self.mode:
            self.counters["mode_changes"] += 1
        self.mode = mode
        self._stale = True

    def _enter(self, mode):
        """Switch and set up what an auto mode flies to, from the current state."""
        x = self.plant.x
        yaw = float(x[3])
        self._yaw_ref = yaw
        if mode is Mode.AUTO_LOITER:
            z = self.home[2] if self.plant.on_ground else x[2]
            self._nav = position.Target.at((x[0], x[1], z), yaw)
        elif mode is Mode.AUTO_TAKEOFF:
            alt = self._takeoff_alt
            self._nav = position.Target(np.array([x[0], x[1], alt]), _NAN3.copy(), yaw=yaw,
                                        vel_up_max=self.params["MPC_TKO_SPEED"])
        elif mode is Mode.AUTO_LAND:
            self._nav = self._land_target(x[0], x[1], yaw)
        elif mode is Mode.AUTO_RTL:
            self._start_return()
        self._set_mode(mode)

    def _land_target(self, px, py, yaw):
        return position.Target(np.array([px, py, math.nan]),
                               np.array([math.nan, math.nan, -self.params["MPC_LAND_SPEED"]]), yaw=yaw)

    def _start_return(self):
        x = self.plant.x
        if self.plant.on_ground:         # PX4: Return while landed stays landed
            self._rtl_phase, self._nav = "landed", None
            return
        self._rtl_alt = max(float(x[2]), self.home[2] + self.params["RTL_RETURN_ALT"])
        self._rtl_phase = "climb"
        self._nav = position.Target.at((x[0], x[1], self._rtl_alt), float(x[3]))

    # -- time ------------------------------------------------------------------------------
    def update(self, now: float) -> list[Event]:
        """Wall-clock checks (the setpoint-loss failsafe), plus anything queued by a command."""
        events, self._events = self._events, []
        if self.armed and self.mode is Mode.OFFBOARD and not self.stream_live(now):
            self._enter(Mode.AUTO_LAND)
            self.failsafe = True
            self.counters["failsafes"] += 1
            events.append(Event("failsafe", f"failsafe: no setpoint for {self.timeout:.2f} s, landing"))
        return events

    def advance(self, steps: int) -> list[Event]:
        """Run `steps` plant steps under the current command; returns what happened."""
        events, self._events = self._events, []
        for _ in range(steps):
            f, tau = self.command()
            if self.plant.step(f, tau):
                events.extend(self._collision_events())
            if self.armed:
                events.extend(self._after_step())
        return events

    def _after_step(self):
        p = self.plant
        if not p.on_ground:
            self.taken_off = True
        if self.mode.is_auto and p.steps % self.pos_div == 0:
            self._navigate()
        land_t, pre_t = self.params["COM_DISARM_LAND"], self.params["COM_DISARM_PRFLT"]
        if land_t > 0 and self.taken_off:
            if not p.on_ground:
                self._landed_since = None
                return []
            if self._landed_since is None:
                self._landed_since = p.t
            if p.t - self._landed_since >= land_t - 1e-9:
                return self._auto_disarm("Disarmed by landing")
        elif pre_t > 0 and not self.taken_off and p.t - self._armed_t >= pre_t - 1e-9:
            return self._auto_disarm("Disarmed by auto preflight disarming")
        return []

    def _auto_disarm(self, text):
        self._disarm()
        self.counters["auto_disarms"] += 1
        return [Event("disarmed", text)]

    def _navigate(self):
        """Mode progress: Takeoff -> Hold at altitude; Return's climb -> home -> land."""
        x, on_ground = self.plant.x, self.plant.on_ground
        if self.mode is Mode.AUTO_TAKEOFF:
            if not on_ground and abs(x[2] - self._takeoff_alt) < TAKEOFF_DONE_M:
                hold = position.Target.at((self._nav.pos[0], self._nav.pos[1], self._takeoff_alt),
                                          self._nav.yaw)
                self._set_mode(Mode.AUTO_LOITER)
                self._nav = hold
        elif self.mode is Mode.AUTO_RTL:
            home = self.home
            if self._rtl_phase == "climb" and abs(x[2] - self._rtl_alt) < RETURN_REACHED_M:
                self._rtl_phase = "return"
                self._nav = position.Target.at((home[0], home[1], self._rtl_alt), self._yaw_ref)
            elif (self._rtl_phase == "return"
                  and math.hypot(x[0] - home[0], x[1] - home[1]) < RETURN_REACHED_M):
                self._rtl_phase = "land"
                self._nav = self._land_target(home[0], home[1], self._yaw_ref)

    def landing(self) -> bool:
        """Descending to land (MAV_LANDED_STATE_LANDING while in the air)."""
        return self.mode is Mode.AUTO_LAND or (self.mode is Mode.AUTO_RTL and self._rtl_phase == "land")

    # -- what the vehicle flies --------------------------------------------------------------
    def command(self) -> tuple[float, np.ndarray]:
        """(thrust N, body torque FLU N m) for the next plant step."""
        if not self.armed:
            return 0.0, _ZERO3
        demand = self._demand()
        if demand is None:
            return 0.0, _ZERO3
        if isinstance(demand, TorqueSetpoint):
            return demand.thrust, demand.tau
        f, eta_d, eta_dot_d = demand
        return f, self._attitude_law(eta_d, eta_dot_d)

    def _demand(self):
        """What the mode asks of the attitude loop: (f, eta_d, eta_dot_d), a TorqueSetpoint to
        apply as is, or None for idle (no thrust, no torque)."""
        sp = self.setpoint
        if self.mode is Mode.OFFBOARD and sp is not None:
            if isinstance(sp, TorqueSetpoint):
                return sp
            if isinstance(sp, AttitudeSetpoint):
                return self._attitude_demand(sp)
            return self._position_demand(sp.target, sp.yaw_rate)
        if self.mode.is_auto and self._nav is not None:
            if self.plant.on_ground and (self.landing() or self._rtl_phase == "landed"
                                         and self.mode is Mode.AUTO_RTL):
                # landed: no thrust until disarmed; the attitude loop keeps it level
                return 0.0, np.array([self.plant.x[3], 0.0, 0.0]), _ZERO3
            return self._position_demand(self._nav, math.nan)
        return None

    def _attitude_demand(self, sp):
        if sp.rates is None:
            return sp.thrust, sp.eta_d, _ZERO3
        eta_dot_d = frames.euler_rates_from_body_rates(self._eta_ref if not sp.attitude else sp.eta_d,
                                                       sp.rates)
        if sp.attitude:
            return sp.thrust, sp.eta_d, eta_dot_d
        return sp.thrust, self._eta_ref, eta_dot_d

    def _position_demand(self, target, yaw_rate):
        if self._stale or self.plant.steps % self.pos_div == 0:
            if math.isfinite(target.yaw):
                self._yaw_ref = target.yaw
            elif math.isfinite(yaw_rate):
                self._yaw_ref += yaw_rate * self.pos_div * self.plant.dt
            p = self.plant
            # the autopilot knows the config's mass, not the true one (sitl.mass_scale)
            self._pos_out = position.control(p.x, target, self._yaw_ref, p.on_ground,
                                             self.cfg.vehicle.m, p.g, p.thrust_max)
        f, eta_d = self._pos_out
        return f, eta_d, _ZERO3

    def _attitude_law(self, eta_d, eta_dot_d):
        """The paper's attitude law at attitude.rate_hz (torque held between updates). A moving
        reference (body-rate setpoints) is integrated at the same rate."""
        if self.cascade is not None:  # the realistic profile: PX4's cascade tracks eta_d
            return self.cascade.torque(self.plant, eta_d)
        if self._stale or self.plant.steps % self.att_div == 0:
            x = self.plant.x
            sp = self.setpoint
            if (self.mode is Mode.OFFBOARD and isinstance(sp, AttitudeSetpoint)
                    and sp.rates is not None and not sp.attitude):
                self._eta_ref = self._eta_ref + eta_dot_d * (self.att_div * self.plant.dt)
                self._eta_ref[0] = math.remainder(self._eta_ref[0], 2 * math.pi)
            self._tau = attitude_torque(x[3:6].copy(), x[9:12].copy(), np.asarray(eta_d, dtype=float),
                                        np.asarray(eta_dot_d, dtype=float), self.J, self.k_eta,
                                        self.k_eta_dot)
            self._stale = False
        return self._tau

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

