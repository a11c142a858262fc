"""ArduCopter's RC input as the SITL plays it (sitl.autopilot = "ardupilot"): sixteen channels,
reported in RC_CHANNELS (stream group SRn_RC_CHAN), the RCn_OPTION parameters, and the motor
emergency stop switch that an `rc_kill` fault flips.

As ArduPilot 4.5 does it (libraries/RC_Channel/RC_Channel.cpp, GCS_MAVLink/GCS_Common.cpp):
- a channel whose RCn_OPTION is 31 (Motor Emergency Stop) stops the motors with its switch HIGH
  (PWM > 1800) and frees them LOW (< 1200); 165 (ARM/Emergency Motor Stop) stops them LOW and
  frees them MIDDLE (HIGH would also arm: the SITL's pilot never moves it there);
- a switch's new position counts once it has held for SWITCH_DEBOUNCE_TIME_MS (200 ms) (at boot:
  at once, unannounced, RC_Channel::init_aux); then a switch with an announcement says "RC<n>: MotorEStop HIGH" / "... LOW" (INFO; option 165 has
  none), and SRV_Channels::set_emergency_stop acts. The vehicle stays armed and in its mode;
  HEARTBEAT and SYS_STATUS do not change (GCS_MAVLINK_Copter::base_mode / vehicle_system_status
  read neither);
- RC_CHANNELS: time_boot_ms, chancount (the receiver's 16), each channel's PWM (0 past the
  sixteenth), rssi 255 (unknown: no RSSI_TYPE).
The SITL's transmitter has its kill switch on channel KILL_CHANNEL, and RC<KILL_CHANNEL>_OPTION
is 31 at boot (ArduCopter's default is 0); a fault when no channel has option 31 or 165 moves no
switch that stops anything, and the fault's record says so.
"""
from __future__ import annotations

import logging

from .mav2 import mavlink
from .param_table import Spec
from .vehicle_io import Event

log = logging.getLogger(__name__)

CHANNELS = 16
ESTOP, ARM_ESTOP = 31, 165          # RC_Channel::AUX_FUNC::MOTOR_ESTOP, ARM_EMERGENCY_STOP
KILL_CHANNEL = 8
DEBOUNCE_S = 0.2                    # SWITCH_DEBOUNCE_TIME_MS
LOW, MIDDLE, HIGH = 1000, 1500, 2000   # PWM of a switch's three positions
RC_HZ = 10                          # SR0_RC_CHAN here (ArduCopter: 0, a GCS asks)
# (PWM when the stop engages, PWM when it is released, the announcement, or None)
SWITCHES = {ESTOP: (HIGH, LOW, "MotorEStop"), ARM_ESTOP: (LOW, MIDDLE, None)}


def rc_specs() -> tuple[Spec, ...]:
    int16 = mavlink.MAV_PARAM_TYPE_INT16
    return tuple(Spec(f"RC{n}_OPTION", int16, float(ESTOP if n == KILL_CHANNEL else 0), -32768, 32767,
                      "RC input option: 31 motor emergency stop, 165 arm / emergency stop"
                      + (" (ArduCopter: 0; the SITL's transmitter has its kill switch here)"
                         if n == KILL_CHANNEL else "")) for n in range(1, CHANNELS + 1))


class RcInput:
    """The pilot's transmitter as the vehicle receives it: sticks centred, throttle down,
    switches LOW (a channel of option 165 at MIDDLE, its free position)."""

    def __init__(self, params):
        self.pwm = [MIDDLE, MIDDLE, LOW, MIDDLE] + [LOW] * (CHANNELS - 4)
        for n, option in self.kill_channels(params):
            self.pwm[n - 1] = SWITCHES[option][1]
        self._due = None        # (vehicle time, engage, [(channel, option)]) while debouncing

    @staticmethod
    def kill_channels(params) -> list[tuple[int, int]]:
        return [(n, int(params[f"RC{n}_OPTION"])) for n in range(1, CHANNELS + 1)
                if int(params[f"RC{n}_OPTION"]) in SWITCHES]

    @property
    def debouncing(self) -> bool:
        return self._due is not None

    def flip(self, vehicle, engage: bool, t: float) -> list[Event]:
        """The pilot moves the kill switch to stop (engage) or free the motors: RC_CHANNELS shows
        it at once, the vehicle acts after the debounce (update). Says nothing now."""
        channels = self.kill_channels(vehicle.params)
        if not channels:
            said = "no RCn_OPTION is 31 or 165: no switch stops the motors"
            log.warning("sitl: rc_kill at %.3f s: %s", t, said)
            vehicle.faults.record[-1]["text"] = said
            return []
        for n, option in channels:
            self.pwm[n - 1] = SWITCHES[option][0 if engage else 1]
        # at boot (t = 0) RC_Channel::init_aux runs the function at once, and says nothing
        self._due = (t + DEBOUNCE_S if t > 0 else 0.0, engage, channels)
        if engage:   # what the pilot did; "engaged" and what the vehicle said follow the debounce
            vehicle.faults.record[-1]["text"] = ", ".join(
                f"RC{n} {'HIGH' if SWITCHES[o][0] == HIGH else 'LOW'} (RC{n}_OPTION {o})" for n, o in channels)
        return []

    def update(self, vehicle, t: float) -> list[Event]:
        """The debounce over: set_emergency_stop and the announcement (no status to tell)."""
        if self._due is None or t < self._due[0] - 1e-9:
            return []
        _, engage, channels = self._due
        self._due = None
        faults = vehicle.faults
        if engage and not faults.killed:
            faults.killed, faults.killed_at = True, t
        elif not engage:
            faults.killed = False
        said = [f"RC{n}: {SWITCHES[o][2]} {'HIGH' if engage else 'LOW'}" for n, o in channels
                if SWITCHES[o][2] is not None and t > 0]
        entry = next((e for e in reversed(faults.record) if e["kind"] == "rc_kill"), None)
        if entry is not None:
            entry["engaged" if engage else "released"] = t
            if engage:
                entry["said"] = said
        return [Event("info", text) for text in said]

    def send(self, mav, time_boot_ms: int) -> None:
        mav.rc_channels_send(time_boot_ms, CHANNELS, *self.pwm, 0, 0, 255)
