"""The SITL vehicle: plant, arming, PX4 modes, setpoints, failsafe and auto-disarm.

This module holds the vehicle's state, its setpoint inputs and its time; the commander (arming,
modes, auto modes, auto-disarm) is sitl/commander.py, the controllers sitl/flight_control.py,
the types that cross its boundary sitl/vehicle_io.py.

No MAVLink here: the server (sitl/server.py) decodes messages into calls on `Vehicle` (values
already converted to the paper's NWU/FLU frame and SI units) and encodes the `Event`s it returns.
Stream liveness is measured on the wall clock passed in as `now` (time.monotonic() in the server);
everything the vehicle flies (Takeoff, Return, auto-disarm timers) runs on sim time, as PX4's
lockstep SITL does, so tests need no wall-clock waits.

Modes, their PX4 encodings and switching rules: sitl/modes.py. In short: every mode may be asked
for at any time except OFFBOARD without a live stream and MANUAL while armed in the air; a
refusal is TEMPORARILY_REJECTED with PX4's reason in `last_refusal`. Land and Return cannot be
armed in. Disarming returns to MANUAL (so a re-arm never resumes a stale auto mode).

Faults ([[sitl.faults]]): sitl/faults.py, checked at every plant step on sim time; an RC kill
cuts the motors (command() gives no thrust) and disarms after COM_KILL_DISARM s.

Failsafe: armed in OFFBOARD with no setpoint for COM_OF_LOSS_T (wall clock): Land.
Crash: roll or pitch beyond TIPPED_OVER_RAD, or a plant state that is no longer finite (a
simulation that diverged): motors off (disarmed), the plant frozen at its last finite state (the
vehicle lies where it fell; time goes on), arming refused from then on, and a CRITICAL
STATUSTEXT that says which - never a NaN state served or written as truth.
Auto-disarm (PX4 Commander::checkForAutoDisarm): armed and never airborne for COM_DISARM_PRFLT s,
or on the ground and not rolling (below LANDED_XY_SPEED: PX4's land detector wants little
horizontal motion) for COM_DISARM_LAND s after having been airborne; <= 0 turns each off. "On the
ground" is the plant's contact state (PX4's land detector adds its own ~1 s of hysteresis).
"""
from __future__ import annotations

import math
import time

import numpy as np

from . import position
from .battery import Battery
from .cascade import Px4Cascade
from .commander import Commander
from .effects import make_effects, true_vehicle
from .faults import Faults
from .flight_control import LANDED_XY_SPEED, FlightControl
from .modes import Mode
from .param_table import Params
from .plant import Plant
from .world import WorldMotion, world_obstacles
from .ardupilot import ArduCopter
from .vehicle_io import (_ZERO3, FORCE_DISARM_MAGIC, HOME_LAT_LON_ALT, POSITION_PERIOD,
                         TIPPED_OVER_RAD, AttitudeSetpoint, Event, PositionSetpoint, Result, TorqueSetpoint)

__all__ = ["Mode", "Result", "Vehicle", "Event", "AttitudeSetpoint", "TorqueSetpoint",
           "PositionSetpoint", "FORCE_DISARM_MAGIC", "HOME_LAT_LON_ALT", "steps_per", "make_plant"]

# sitl.autopilot -> the rules on top of PX4's (None: PX4's own)
PERSONALITIES = {"px4": None, "ardupilot": ArduCopter}


class Vehicle(Commander, FlightControl):
    """The vehicle: the plant plus armed state, mode, setpoints, navigation and the failsafes."""

    def __init__(self, cfg):
        self.cfg = cfg
        veh = cfg.vehicle
        x0 = np.zeros(12)
        x0[0:3] = cfg.scenario.start
        # the realistic profile's seam (docs/sitl.md): the true vehicle and its effects, and PX4's
        # attitude cascade instead of the paper's law
        self.plant = make_plant(cfg, x0)
        self.cascade = Px4Cascade(cfg) if cfg.sitl.attitude_control == "px4" else None
        b = cfg.sitl.battery
        self.battery = Battery(b, cfg.sitl.air_density) if b.enabled else None
        # the MAVLink personality: None for PX4 (sitl/modes.py ...), else ArduCopter's rules
        # (sitl.autopilot = "ardupilot", sitl/ardupilot.py) over the same plant and commander
        personality = PERSONALITIES[cfg.sitl.autopilot]
        self.ap = None if personality is None else personality(cfg)
        self.params = Params(cfg) if self.ap is None else self.ap.params(cfg)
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
        self.crashed = ""                 # why the vehicle crashed (tipped over, diverged), or ""
        self.counters = {"setpoints": 0, "failsafes": 0, "arms": 0, "disarms": 0, "mode_changes": 0,
                         "auto_disarms": 0, "crashes": 0}
        self.wall_clock = time.monotonic  # the server's clock: a fault's switch to Offboard asks it
        self.faults = Faults(cfg.sitl.faults)   # [[sitl.faults]]; those at 0 s apply before any step
        self.log = None                   # the DataFlash log (sitl.dataflash; the server opens it)
        self.flown = None
        if self.ap is not None:   # ArduCopter's RC input: RC_CHANNELS, its kill switch
            from .ardupilot_rc import RcInput
            self.faults.rc = RcInput(self.params)
        self._events += self.faults.update(self, 0.0)

    @property
    def timeout(self) -> float:
        """Setpoint-stream timeout, s of wall time (COM_OF_LOSS_T; in lockstep at least
        sitl.lockstep_stall_timeout: there sim time stands still while the companion plans, so a
        slow planning step on a loaded machine is no lost stream, and only a companion that has
        stopped sending for that long is)."""
        return max(self.params["COM_OF_LOSS_T"], self.min_timeout)

    # -- setpoints -------------------------------------------------------------------------
    def set_attitude_target(self, eta_d, thrust: float, now: float, rates=None,
                            attitude: bool = True, climb: float = math.nan) -> None:
        """A finite attitude setpoint (paper frame), thrust (N) and optional body rates (FLU),
        received at wall time `now`. attitude=False: follow the rates from the current attitude.
        climb (ArduPilot): the climb rate asked for instead of a thrust (m/s up)."""
        prev = self.setpoint
        if not (isinstance(prev, AttitudeSetpoint) and prev.rates is not None and not prev.attitude):
            self._eta_ref = self.plant.x[3:6].copy()   # a rate stream starts from where we are
        if not isinstance(prev, AttitudeSetpoint):
            self._stale = True
        r = None if rates is None else np.array(rates, dtype=float)
        self.setpoint = AttitudeSetpoint(np.array(eta_d, dtype=float), float(thrust), r, attitude,
                                         float(climb))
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

    # -- time ------------------------------------------------------------------------------
    def update(self, now: float) -> list[Event]:
        """Wall-clock checks (the setpoint-loss failsafe), plus anything queued by a command."""
        events, self._events = self._events, []
        if self.ap is not None:   # ArduCopter: GUID_TIMEOUT levels and holds altitude, no mode change
            if self.armed and self.mode is Mode.OFFBOARD and not self.stream_live(now):
                self.ap.timed_out = True
            return events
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
            if self.crashed:
                if self.log is not None:
                    self.log.on_step(self, 0.0, _ZERO3, None)
                self.plant.rest()
                continue
            before = self.plant.x
            f, tau = self.command()
            if self.log is not None:   # the state now and what the loop flies from now on
                self.log.on_step(self, f, tau, self.flown)
            if self.plant.step(f, tau):
                events.extend(self._collision_events())
            if not self._upright(self.plant.x):
                events.extend(self._crash(before))
                continue
            if self.battery is not None:
                self.battery.step(self.plant.thrust, self.plant.dt)
            if self.faults.busy:
                events.extend(self.faults.update(self, self.plant.t))
            if self.armed:
                events.extend(self._after_step())
        return events

    @staticmethod
    def _upright(x) -> bool:
        # a NaN fails every comparison: a diverged state is never "upright"
        return (abs(x[4]) <= TIPPED_OVER_RAD and abs(x[5]) <= TIPPED_OVER_RAD
                and math.isfinite(x.sum()))

    def _crash(self, before):
        """The vehicle tipped over or its simulation diverged: motors off, the plant frozen."""
        x = self.plant.x
        if math.isfinite(x.sum()):
            self.crashed = (f"Crash: vehicle tipped over (roll {math.degrees(x[5]):.0f}, "
                            f"pitch {math.degrees(x[4]):.0f} deg)")
        else:
            self.crashed = "Crash: simulation diverged (non-finite state)"
            x = before
        self.plant.come_to_rest(x)
        self.counters["crashes"] += 1
        if self.ap is not None:   # Copter's crash_check: one STATUSTEXT, motors off
            if self.armed:
                self._disarm()
            return [Event("crash", "Crash: Disarming")]
        events = [Event("crash", self.crashed)]
        if self.armed:
            self._disarm()
            events.append(Event("disarmed", "Disarmed: motors off after a crash"))
        return events

    def _after_step(self):
        p = self.plant
        if not p.on_ground:
            self.taken_off = True
        if self.ap is not None:
            return self.ap.after_step(self)
        if self.faults.killed and p.t - self.faults.killed_at >= self.params["COM_KILL_DISARM"] - 1e-9:
            return self._auto_disarm("Disarmed by kill-switch") + [Event("status", "")]
        if self.mode.is_auto and p.steps % self.pos_div == 0:
            self._navigate()
        land_t, pre_t = self.params["COM_DISARM_LAND"], self.params["COM_DISARM_PRFLT"]
        if land_t > 0 and self.taken_off:
            if not p.on_ground or math.hypot(*p.x[6:8]) > LANDED_XY_SPEED:   # PX4: not yet landed
                self._landed_since = None
                return []
            if self._landed_since is None:
                self._landed_since = p.t
            if p.t - self._landed_since >= land_t - 1e-9:
                return self._auto_disarm("Disarmed by landing")
        elif pre_t > 0 and not self.taken_off and p.t - self._armed_t >= pre_t - 1e-9:
            return self._auto_disarm("Disarmed by auto preflight disarming")
        return []



def make_plant(cfg, x0):
    """The plant sitl.plant names ("paper": sitl/plant.py, "mujoco": sitl/mujoco_plant.py, imported
    only then) for the true vehicle, with the [sitl] effects."""
    args = (true_vehicle(cfg), world_obstacles(cfg), cfg.sitl.plant_dt, x0)
    if cfg.sitl.plant == "mujoco":   # (no moving obstacles: the config says so)
        from .mujoco_plant import MujocoPlant
        return MujocoPlant(*args, effects=make_effects(cfg))
    return Plant(*args, effects=make_effects(cfg), motion=WorldMotion(cfg))


def steps_per(period: float, dt: float) -> int:
    """Whole plant steps in `period` (at least 1)."""
    return max(1, int(round(period / dt)))

