"""Vehicle actions: arm, disarm, mode switches, and the best-effort land-and-disarm stop.

Each one is a command (commands.py) that must be ACCEPTED (VehicleRefused otherwise); an accepted
one updates the vehicle status at once (Telemetry.assume). Which mode is offboard-like and how a
vehicle lands is the autopilot's dialect (dialect.py).
"""
from __future__ import annotations

import math
import time
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkError, VehicleRefused
from ..model.settle import Settle, at_rest, still
from .commands import Commands
from .dialect import ModeSwitch
from .telemetry import Telemetry
from .transport import Transport

FORCE_MAGIC = 21196                     # param2 of MAV_CMD_COMPONENT_ARM_DISARM: force
STATE_FRESH_S = 0.5                     # s: a state older than this says nothing of now
LINK_LOST_S = 3.0                       # no HEARTBEAT this long: the link is gone, nothing is tried


def link_lost(status) -> bool:
    """HEARTBEATs came, and none for LINK_LOST_S: the link is gone (nothing is worth trying)."""
    return status.heartbeats > 0 and time.monotonic() - status.t_heartbeat > LINK_LOST_S


class StopReport(NamedTuple):
    """What land_and_disarm() achieved; problems lists what went wrong, in words."""
    landed: bool
    disarmed: bool
    problems: tuple[str, ...]


class Action:
    def __init__(self, transport: Transport, commands: Commands, telemetry: Telemetry, dialect):
        self._t = transport
        self._commands = commands
        self._telemetry = telemetry
        self._dialect = dialect

    def arm(self, force: bool = False) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1); VehicleRefused with the MAV_RESULT name if denied."""
        self._commands.command_ok("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                  (1, FORCE_MAGIC if force else 0))
        self._telemetry.assume(armed=True)

    def disarm(self, force: bool = False) -> None:
        self._commands.command_ok("disarm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                  (0, FORCE_MAGIC if force else 0))
        self._telemetry.assume(armed=False)

    def set_offboard(self) -> None:
        """Switch to the offboard-like mode: PX4/SITL OFFBOARD (main 6), ArduPilot GUIDED_NOGPS."""
        self.set_mode(self._dialect.offboard_mode)

    def set_mode(self, mode: ModeSwitch) -> None:
        self._commands.command_ok(mode.what, mavlink.MAV_CMD_DO_SET_MODE,
                                  (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode.main, mode.sub))
        self._telemetry.assume(custom_mode=self._dialect.custom_mode(mode.main, mode.sub))

    def land_and_disarm(self, timeout: float = 10.0) -> StopReport:
        """Best-effort stop for Ctrl-C/stop paths; never raises VehicleRefused or LinkError.

        Unless the vehicle already reports ON_GROUND and is still (the companion's own set-down):
        land (PX4/SITL MAV_CMD_NAV_LAND, ArduPilot LAND mode: the autopilot flies it from then on,
        no setpoint stream needed) and wait up to timeout s for ON_GROUND or for the vehicle to
        disarm itself, then up to timeout s until its telemetry says it is still (model.settle:
        speed and rates below thresholds for a dwell): a vehicle disarmed while it rolls or
        pitches coasts or tips. Then disarm if still armed, asking again while it refuses for up
        to timeout s. Problems are returned, in words.
        """
        t, telemetry = self._t, self._telemetry
        problems: list[str] = []
        st = telemetry.vehicle_status()
        if st.heartbeats == 0:
            problems.append(f"no HEARTBEAT from system {t.sysid} on {t.url}; its state is unknown")
        elif link_lost(st):   # nobody to land: say so at once
            problems.append(f"no HEARTBEAT from system {t.sysid} on {t.url} for "
                            f"{time.monotonic() - st.t_heartbeat:.0f} s: the link is lost; the "
                            f"autopilot's own failsafe lands it")
            return StopReport(st.on_ground, not st.armed, tuple(problems))
        landed = st.on_ground
        asked = False   # the autopilot was asked to land: it flies (and stops) the vehicle now
        if st.armed and not (landed and self._still_now()):
            try:
                self._land()
                asked = True
            except (VehicleRefused, LinkError) as exc:
                problems.append(str(exc))

            def settled():
                s = telemetry.status_locked()
                return s.on_ground or not s.armed

            if not t.wait_for(settled, timeout):
                problems.append(f"vehicle {t.sysid} did not report ON_GROUND within {timeout:.1f} s")
            landed = telemetry.vehicle_status().on_ground
        disarmed = st.heartbeats > 0 and not telemetry.vehicle_status().armed
        if not disarmed and asked and not self._wait_still(timeout):
            problems.append(f"vehicle {t.sysid} was not still within {timeout:.1f} s: disarmed "
                            f"moving")
        deadline = time.monotonic() + timeout
        while not disarmed:
            try:
                self.disarm()
                disarmed = True
            except VehicleRefused as exc:
                # a vehicle that has just touched down may still bounce or settle: ask again
                if time.monotonic() >= deadline:
                    problems.append(str(exc))
                    break
                time.sleep(0.2)
                disarmed = not telemetry.vehicle_status().armed
            except LinkError as exc:
                problems.append(str(exc))
                break
        return StopReport(landed, disarmed, tuple(problems))

    def _still_now(self) -> bool:
        """The last telemetry says still (no dwell), or there is none to judge by."""
        sample, status = self._telemetry.latest_state(), self._telemetry.vehicle_status()
        if not math.isfinite(sample.t_received):
            return True
        return still(sample.x, status.on_ground if status.landed_state else None)

    def _wait_still(self, timeout: float) -> bool:
        """Wait until the telemetry has said still (model.settle) for its dwell; True if so, and
        at once for a vehicle that has sent no state at all (nothing to judge it by)."""
        settle, telemetry = Settle(), self._telemetry
        if not math.isfinite(telemetry.latest_state().t_received):
            return True
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            sample, status = telemetry.latest_state(), telemetry.vehicle_status()
            on_ground = status.on_ground if status.landed_state else None
            if not status.armed or settle.update(still(sample.x, on_ground), time.monotonic()):
                return True
            time.sleep(0.02)
        return False

    def watch_until_at_rest(self, timeout: float) -> dict:
        """After the run, whoever holds the vehicle: wait up to timeout s until its telemetry
        says it is at rest (model.settle.at_rest for the dwell: speed and rates, upright or
        not), so that what the companion reports is how the vehicle ended, not how it was when
        the cycles stopped (a vehicle disarmed rolling coasts, or tips). {at_rest, waited_s,
        speed (m/s, the last state's)}; at once when there is no state or the link is lost."""
        settle, telemetry, t0 = Settle(), self._telemetry, time.monotonic()
        at_rest_now = False
        while time.monotonic() - t0 < timeout and not link_lost(telemetry.vehicle_status()):
            sample = telemetry.latest_state()
            if not math.isfinite(sample.t_received):
                break
            fresh = time.monotonic() - sample.t_received < STATE_FRESH_S   # not one old sample
            if settle.update(fresh and at_rest(sample.x), time.monotonic()):
                at_rest_now = True
                break
            time.sleep(0.02)
        x = telemetry.latest_state().x
        speed = float(math.hypot(*x[6:9])) if x is not None and len(x) >= 9 else None
        return {"at_rest": at_rest_now, "waited_s": round(time.monotonic() - t0, 2),
                "speed": None if speed is None or not math.isfinite(speed) else round(speed, 3)}

    def _land(self) -> None:
        if self._dialect.land_mode is not None:     # ArduPilot: a mode
            self.set_mode(self._dialect.land_mode)
            return
        nan = math.nan
        self._commands.command_ok("land", mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, nan, nan, nan, nan))
