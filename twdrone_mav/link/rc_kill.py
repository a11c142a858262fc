"""The pilot's RC kill switch where the autopilot's HEARTBEAT does not show it: ArduCopter's motor
emergency stop.

ArduCopter (4.5, libraries/RC_Channel/RC_Channel.cpp): the RC channel whose RCn_OPTION is 31
(Motor Emergency Stop) stops the motors with its switch HIGH (PWM above 1800) and frees them LOW
(below 1200); 165 (ARM/Emergency Motor Stop) stops them LOW and frees them MIDDLE or HIGH. A PWM
at or below 800 or at or above 2200 (no RC) is no position. The vehicle stays armed and in its
mode, and HEARTBEAT and SYS_STATUS do not change: only RC_CHANNELS shows it (and, for option 31,
a STATUSTEXT "RC<n>: MotorEStop HIGH" once the vehicle's 200 ms debounce has passed).

So the companion, on a dialect with `kill_options` (link/dialect.py): reads RC1_OPTION ..
RC16_OPTION before arming (`read_switches`: which channels, and which could not be read),
asks for RC_CHANNELS with its state messages, and takes a kill switch in its stopping position
as a takeover from the first RC_CHANNELS that shows it (`RcKill.engaged`, in VehicleStatus.rc_kill;
control/decisions.takeover). PX4 needs none of it: its kill switch shows in HEARTBEAT
(MAV_STATE_FLIGHT_TERMINATION). Not read: RCn_REVERSED with RC_OPTIONS' switch reversal (a
reversed kill switch would read the wrong way round), and a kill switch set up after arming.
"""
from __future__ import annotations

from typing import NamedTuple

CHANNELS = 16
PWM_LOW, PWM_HIGH = 1200, 1800          # RC_Channel: AUX_SWITCH_PWM_TRIGGER_LOW / _HIGH
PWM_MIN, PWM_MAX = 800, 2200            # RC_MIN_LIMIT_PWM / RC_MAX_LIMIT_PWM: no reading outside
# RCn_OPTION -> (the position that stops the motors, the option in words)
ARDUPILOT_KILL_OPTIONS = {31: ("HIGH", "motor emergency stop"),
                          165: ("LOW", "arm / emergency motor stop")}


class KillSwitch(NamedTuple):
    channel: int        # 1-based
    option: int         # RCn_OPTION
    stops: str          # "HIGH" or "LOW"
    what: str

    def position(self, pwm: int) -> str | None:
        if pwm <= PWM_MIN or pwm >= PWM_MAX:
            return None
        return "LOW" if pwm < PWM_LOW else "HIGH" if pwm > PWM_HIGH else "MIDDLE"

    def describe(self) -> str:
        return f"RC{self.channel}_OPTION = {self.option} ({self.what}: {self.stops} stops the motors)"


class Switches(NamedTuple):
    """What the RCn_OPTION reads found."""
    switches: tuple[KillSwitch, ...]
    unread: tuple[str, ...]             # RCn_OPTION that could not be read

    def said(self) -> str:
        """In words (twdrone check's kill switch line, the run's log)."""
        found = ("; ".join(s.describe() for s in self.switches) if self.switches
                 else "no RCn_OPTION is " + " or ".join(map(str, ARDUPILOT_KILL_OPTIONS)))
        if self.unread:
            found += f"; {', '.join(self.unread)} could not be read (no PARAM_VALUE)"
        return found


def read_switches(options: dict, read_param) -> Switches:
    """RC1_OPTION .. RC16_OPTION through read_param(name) -> value or None; options: the dialect's
    kill options (RCn_OPTION value -> (stopping position, words))."""
    found, unread = [], []
    for n in range(1, CHANNELS + 1):
        name = f"RC{n}_OPTION"
        value = read_param(name)
        if value is None:
            unread.append(name)
        elif int(value) in options:
            found.append(KillSwitch(n, int(value), *options[int(value)]))
    return Switches(tuple(found), tuple(unread))


class RcKill:
    """RC_CHANNELS against the kill switches (the transport's handler; under its lock)."""

    def __init__(self, transport):
        self.switches: tuple[KillSwitch, ...] = ()
        self.messages = 0               # RC_CHANNELS received
        self._engaged: str | None = None
        transport.handlers["RC_CHANNELS"] = self._on_rc_channels

    def watch(self, switches: tuple[KillSwitch, ...]) -> None:
        self.switches = tuple(switches)

    @property
    def engaged(self) -> str | None:
        """Why the vehicle's motors are stopped by a kill switch, in words, or None."""
        return self._engaged

    def _on_rc_channels(self, m, now):
        self.messages += 1
        for s in self.switches:
            if s.channel > m.chancount:
                continue
            pwm = getattr(m, f"chan{s.channel}_raw")
            pos = s.position(pwm)
            if pos is None:
                continue                # no reading: the switch stays where it was
            if pos == s.stops:
                self._engaged = (f"RC kill switch engaged: RC{s.channel} {pos} ({pwm} us; "
                                 f"RC{s.channel}_OPTION {s.option}, {s.what}; RC_CHANNELS)")
                return
            if self._engaged is not None and self._engaged.startswith(f"RC kill switch engaged: RC{s.channel} "):
                self._engaged = None
