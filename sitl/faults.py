"""Fault injection ([[sitl.faults]], docs/sitl.md "Fault injection"): timed events in vehicle
(sim) time, from the SITL's start or (since = "arming") from the first arming, so a lockstep run
meets each at the same plant step every time.

    mode              a pilot's mode switch (PX4's name): the commander's own rules apply, a
                      refusal is PX4's STATUSTEXT
    disarm            a pilot's disarm (RC switch or GCS), as PX4 takes it: refused in the air
                      ("Disarming denied: not landed"), on the ground the motors stop at once,
                      rolling or not
    rc_kill           the RC kill switch, as PX4 1.14 does it (Commander: manual_lockdown): motors
                      off at once, still armed and in its mode, HEARTBEAT system_status
                      MAV_STATE_FLIGHT_TERMINATION, "Kill-switch engaged"; disarmed after
                      COM_KILL_DISARM s ("Disarmed by kill-switch"); arming refused while engaged.
                      ArduCopter: the switch of RCn_OPTION 31 / 165 moves (RC_CHANNELS), the motor
                      emergency stop follows its debounce (sitl/ardupilot_rc.py)
    battery_sag       the pack's open-circuit voltage drops by `volts` (for `duration`, 0: for
                      good) and/or its charge drops to `remaining` (for good)
    telemetry_freeze  the state messages (ODOMETRY, LOCAL_POSITION_NED, ATTITUDE[_QUATERNION])
                      stop for `duration` s; real time only (in lockstep the companion waits for them)
    telemetry_flap    they flow for `duty` of every `period` s, for `duration` s; real time only
    link_cut          every link goes dead both ways for `duration` s (a radio out of range, a
                      cable pulled): nothing sent, everything received dropped; the autopilot's
                      setpoint-loss failsafe acts on its own; real time only
    estimator_bad     SYS_STATUS reports the estimate unhealthy (MAV_SYS_STATUS_AHRS and
                      XY_POSITION_CONTROL present and enabled, not healthy: the bits PX4 fills from
                      its estimator's health) for `duration` s (0: for good)

A change the companion must see (mode, armed, kill, estimator) returns a "status" event: the
server then sends HEARTBEAT and SYS_STATUS at once, before the step's telemetry set. Every fault
and its end are recorded (`record`, in the truth file's "faults").
"""
from __future__ import annotations

import logging

from .modes import Mode
from .vehicle_io import Event, Result

log = logging.getLogger(__name__)

STATE_STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY",
                 "GLOBAL_POSITION_INT")
_BY_NAME = {m.px4_name: m for m in Mode}
_EPS = 1e-9


class Faults:
    """The schedule of one vehicle's faults and the state they hold it in."""

    def __init__(self, faults):
        self._pending = list(faults)    # in config order; each fires once due
        self._active: list = []        # [(fault, end t)]
        self.armed_at = None           # sim time of the first arming (faults `since = "arming"`)
        self.record: list[dict] = []   # {kind, at, t, text[, ended]} for the truth file
        self.killed = False
        self.killed_at = 0.0
        self.estimator_ok = True
        self.rc = None                 # ArduCopter's RC input (sitl/ardupilot_rc.py), set by the vehicle

    @property
    def busy(self) -> bool:
        return bool(self._pending or self._active or self.rc is not None and self.rc.debouncing)

    def update(self, vehicle, t: float) -> list[Event]:
        """Start the faults due at vehicle time t and end those whose duration is over."""
        events = []
        for fault in [f for f in self._pending if self._due(f, t)]:
            self._pending.remove(fault)
            events += self._start(vehicle, fault, t)
        for entry in [e for e in self._active if t >= e[1] - _EPS]:
            self._active.remove(entry)
            events += self._end(vehicle, entry[0], t)
        if self.rc is not None:        # a kill switch's debounce (ArduCopter)
            events += self.rc.update(vehicle, t)
        return events

    def armed(self, t: float) -> None:
        """The vehicle armed at sim time t: the clock of the faults `since = "arming"` starts."""
        if self.armed_at is None:
            self.armed_at = t

    def _due(self, fault, t):
        if fault.since == "arming":
            return self.armed_at is not None and self.armed_at + fault.at <= t + _EPS
        return fault.at <= t + _EPS

    def telemetry_withheld(self, t: float) -> bool:
        """Whether the state messages are held back at vehicle time t (freeze, flap's off part)."""
        for fault, end in self._active:
            start = end - fault.duration
            if fault.kind == "telemetry_freeze":
                return True
            if fault.kind == "telemetry_flap" and (t - start) % fault.period >= fault.duty * fault.period:
                return True
        return False

    def link_cut(self) -> bool:
        return any(fault.kind == "link_cut" for fault, _ in self._active)

    # -- one fault -------------------------------------------------------------------------
    def _start(self, vehicle, fault, t):
        entry = {"kind": fault.kind, "at": fault.at, "since": fault.since, "t": t}
        self.record.append(entry)
        if fault.duration > 0 and fault.kind != "mode":
            self._active.append((fault, t + fault.duration))
        events = getattr(self, f"_start_{fault.kind}")(vehicle, fault)
        entry["text"] = "; ".join(e.text for e in events if e.text) or entry.get("text") or fault.kind
        log.info("sitl: fault %s at %.3f s: %s", fault.kind, t, entry["text"])
        return events

    def _end(self, vehicle, fault, t):
        for entry in self.record:
            if entry["kind"] == fault.kind and entry["at"] == fault.at and "ended" not in entry:
                entry["ended"] = t
                break
        if fault.kind == "rc_kill" and self.rc is not None:
            return self.rc.flip(vehicle, False, t)
        if fault.kind == "rc_kill":
            self.killed = False
            return [Event("info", "Kill-switch disengaged"), Event("status", "")]
        if fault.kind == "battery_sag":
            vehicle.battery.sag(-fault.volts)
            return [Event("status", "")]
        if fault.kind == "estimator_bad":
            self.estimator_ok = True
            return [Event("status", "")]
        return []

    def _start_mode(self, vehicle, fault):
        if vehicle.ap is not None:   # ArduCopter's mode name (sitl/ardupilot.py), its rules
            from .ardupilot import NUMBER
            result, text = vehicle.ap.set_mode(vehicle, NUMBER[fault.mode], vehicle.wall_clock())
            if result is not Result.ACCEPTED:
                return [Event("refusal", text)]
            return [Event("status", f"mode {fault.mode} (a pilot's switch)")]
        mode = _BY_NAME[fault.mode]
        if vehicle.request_mode(mode, vehicle.wall_clock()) is not Result.ACCEPTED:
            return [Event("refusal", vehicle.last_refusal)]
        return [Event("status", f"mode {mode.px4_name} (a pilot's switch)")]

    def _start_disarm(self, vehicle, fault):
        if vehicle.disarm() is not Result.ACCEPTED:
            return [Event("refusal", vehicle.last_refusal)] if vehicle.last_refusal else []
        return [Event("status", "disarmed (a pilot's switch)")]

    def _start_rc_kill(self, vehicle, fault):
        if self.rc is not None:        # ArduCopter: its RC switch, debounced (sitl/ardupilot_rc.py)
            return self.rc.flip(vehicle, True, vehicle.plant.t)
        if not self.killed:
            self.killed, self.killed_at = True, vehicle.plant.t
        return [Event("kill", "Kill-switch engaged"), Event("status", "")]

    def _start_battery_sag(self, vehicle, fault):
        bat = vehicle.battery
        if fault.volts:
            bat.sag(fault.volts)
        if fault.remaining >= 0:
            bat.soc = min(bat.soc, fault.remaining)
        return [Event("status", f"battery: {bat.voltage:.2f} V, {100 * bat.soc:.0f} %")]

    def _start_telemetry_freeze(self, vehicle, fault):
        return []

    _start_telemetry_flap = _start_telemetry_freeze
    _start_link_cut = _start_telemetry_freeze

    def _start_estimator_bad(self, vehicle, fault):
        self.estimator_ok = False
        return [Event("status", "estimator unhealthy")]
