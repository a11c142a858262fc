"""The SITL vehicle's commander (PX4's Commander): arming and its checks, mode switches, Takeoff,
Return, Land, navigation of the auto modes and auto-disarm."""
from __future__ import annotations

import math

import numpy as np

from . import position
from .modes import Mode, switch_refusal
from .vehicle_io import _NAN3, HOME_LAT_LON_ALT, RETURN_REACHED_M, TAKEOFF_DONE_M, Event, Result


class Commander:
    """Vehicle's arming and mode logic (a mixin: Vehicle holds the state it reads and writes)."""

    def _refuse(self, text: str, result: Result = Result.TEMPORARILY_REJECTED) -> Result:
        self.last_refusal = text
        return result

    def arming_refusal(self, now: float) -> str | None:
        """Why arming would be refused now (PX4's pre-arm checks as emulated, or ArduCopter's:
        sitl/ardupilot.py); None if it can."""
        if self.ap is not None:
            return self.ap.arming_failure(self)
        if reason := self.vehicle_refusal():
            return reason
        if not self.mode.armable:
            return f"Arming denied: not possible in {self.mode.px4_name} mode"
        if self.mode is Mode.OFFBOARD and not self.stream_live(now):
            return "Arming denied: no offboard signal"
        return None

    def vehicle_refusal(self) -> str | None:
        """The part of arming_refusal about the vehicle itself, whatever its mode."""
        if self.faults.killed:
            return "Arming denied: kill-switch engaged"
        if self.crashed:
            return "Arming denied: vehicle crashed"
        if not self.plant.on_ground:
            return "Arming denied: vehicle not landed"
        return None

    def can_arm(self, now: float) -> bool:
        return not self.armed and self.arming_refusal(now) is None

    def arm(self, now: float, force: bool = False) -> Result:
        """force (ArduPilot's magic param2): arm without the checks."""
        if self.armed:
            return Result.ACCEPTED
        reason = None if force and self.ap is not None else self.arming_refusal(now)
        if reason and self.ap is not None:   # AP_Arming: "Arm: ..." while arming, MAV_RESULT_FAILED
            return self._refuse(f"Arm: {reason}", Result.FAILED)
        if reason:
            return self._refuse(reason)
        self.armed = True
        self.faults.armed(self.plant.t)
        self.taken_off = False
        self._armed_t = self.plant.t
        self._landed_since = None
        self._stale = True
        if self.cascade is not None:
            self.cascade.reset()
        if self.ap is not None:
            self.ap.on_arm(self)
        self.counters["arms"] += 1
        if self.mode.is_auto:
            self._enter(self.mode)   # Takeoff / Hold start from here
        return Result.ACCEPTED

    def disarm(self, force: bool = False) -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not self.plant.on_ground and not force:
            if self.ap is not None:   # AP_Arming_Copter::disarm: not from a GCS in flight, silently
                return self._refuse("", Result.FAILED)
            return self._refuse("Disarming denied: not landed")
        self._disarm()
        return Result.ACCEPTED

    def _disarm(self):
        self.armed = False
        self.failsafe = False
        self.counters["disarms"] += 1
        if self.ap is None:   # PX4 here: back to Manual; ArduCopter keeps its mode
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
