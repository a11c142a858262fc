"""The companion's MAVLink link: one `Link` per vehicle, composed of a service per concern.

    Link(link_cfg, vehicle_cfg, on_raw=None)

    transport.py   the URL, the connection, the I/O thread (the only reader), heartbeat, sends
    telemetry.py   telemetry -> the paper-frame state and the vehicle status; rate requests
    commands.py    COMMAND_LONG with ack and retries (and the vehicle's STATUSTEXTs)
    action.py      arm, disarm, mode switches, land_and_disarm
    offboard.py    start_offboard, the attitude and torque setpoints
    params.py      PARAM_REQUEST_READ / PARAM_SET; the parameter check before arming
    probe.py       message rates, last SYS_STATUS / AUTOPILOT_VERSION, TIMESYNC (preflight)
    gcs.py         goal requests in, goal report and status texts out
    dialect.py     every PX4 / ArduPilot / SITL difference;  encoding.py  PX4's wire encodings

The control loop never blocks on I/O except in the calls that say they wait: ``wait_heartbeat``,
``wait_state_after``, the commands (``arm`` ...) and ``start_offboard``. Wire conventions:
MAVLink 2; targets (link.system_id, 1); thrust normalised by vehicle.thrust_max (0..1), torques by
vehicle.torque_max (-1..1, FRD).
"""
from __future__ import annotations

import logging
import math
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..settings import LinkConfig
from ..settings import VehicleConfig
from . import rc_kill
from .action import Action, link_lost
from .action import StopReport
from .commands import Commands, enum_name
from .dialect import dialect_for
from .gcs import POSITION_ONLY, GroundStation  # noqa: F401 - POSITION_ONLY: tools/goal.py imports it here
from .offboard import Offboard
from .params import Parameters
from .probe import Probe
from .ranges import RangeSensors
from .telemetry import StateSample, Telemetry, VehicleStatus
from .transport import DEFAULT_SERIAL_BAUD, RawTap, Transport, parse_connection  # noqa: F401

CRASH_STATES = (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_STATE_EMERGENCY)

log = logging.getLogger(__name__)

__all__ = ["Link", "StateSample", "StopReport", "VehicleStatus", "parse_connection",
           "DEFAULT_SERIAL_BAUD", "POSITION_ONLY"]


class Link:
    """The companion side of one vehicle's MAVLink link (see the module docstring)."""

    def __init__(self, link_cfg: LinkConfig, vehicle_cfg: VehicleConfig, on_raw: RawTap | None = None):
        self.cfg = link_cfg
        self.vehicle = vehicle_cfg
        self.url = link_cfg.connection
        self.dialect = dialect_for(link_cfg.autopilot)
        self.transport = Transport(link_cfg, on_raw)
        self.opened_at = None   # time.monotonic() of open()
        self.commands = Commands(self.transport)
        self.telemetry = Telemetry(self.transport, self.commands, self.dialect, rc_kill.RcKill(self.transport))
        self.action = Action(self.transport, self.commands, self.telemetry, self.dialect)
        self.offboard = Offboard(self.transport, self.action, vehicle_cfg)
        self.params = Parameters(self.transport, self.dialect)
        self.gcs = GroundStation(self.transport)
        self.ranges = RangeSensors(self.transport)   # OBSTACLE_DISTANCE (issue 32)
        self.depth = None   # a depth camera beside MAVLink (link/depth_source.py): attach_depth
        self.probe = Probe(self.transport)      # last: it wraps the handlers above (preflight)

    # ---------------------------------------------------------------- lifecycle

    def open(self) -> "Link":
        """Open the transport, start the I/O thread (reader + 1 Hz HEARTBEAT). Returns self."""
        self.transport.open()
        self.opened_at = time.monotonic()
        return self

    def close(self) -> None:
        """Stop the I/O thread and close the transport, and the depth source (idempotent)."""
        self.transport.close()
        if self.depth is not None:
            self.depth.close()

    def attach_depth(self, source) -> None:
        """A depth source (link/depth_source.py) whose frames take_range_frames() hands out too,
        closed with the link; a camera of its own is stamped with the vehicle's time (clock)."""
        self.depth = source
        source.clock = self.vehicle_usec_at

    def __enter__(self) -> "Link":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def counters(self) -> dict[str, int]:
        """Diagnostics: rx/tx counts, foreign (other system/component), bad_data, unknown,
        nonfinite, stale (older than the part already held), lost (sequence gaps),
        signature_rejected, unsigned_rejected, bad_signature, tap_errors, io_errors; with a
        depth source, its depth_frames, _dropped, _invalid, _lost."""
        depth = self.depth.counters() if self.depth is not None else {}
        return {**self.transport.counters(), **depth}

    def local_address(self) -> tuple[str, int] | None:
        """(host, port) this end of a UDP/TCP link is bound to (a peer that talks to the companion
        directly sends there); None for serial links, before open(), and for udpout before its
        first send (the first HEARTBEAT) has bound it."""
        return self.transport.local_address()

    # ---------------------------------------------------------------- telemetry

    def wait_heartbeat(self, timeout: float | None = None) -> VehicleStatus:
        return self.telemetry.wait_heartbeat(timeout)

    def wait_state_after(self, t_vehicle: float | None, timeout: float | None = None) -> StateSample:
        return self.telemetry.wait_state_after(t_vehicle, timeout)

    def latest_state(self) -> StateSample:
        return self.telemetry.latest_state()

    def vehicle_usec_at(self, t_monotonic: float) -> int | None:
        """The vehicle's time (usec) at time.monotonic() t_monotonic, from the latest state's
        stamp and arrival; None before any state."""
        s = self.telemetry.latest_state()
        if not (math.isfinite(s.t_vehicle) and math.isfinite(s.t_received)):
            return None
        return int(round(1e6 * (s.t_vehicle + t_monotonic - s.t_received)))

    def vehicle_status(self) -> VehicleStatus:
        return self.telemetry.vehicle_status()

    def battery(self):
        return self.telemetry.battery()

    def request_battery_rate(self, hz: float, **kw) -> str:
        return self.telemetry.request_battery_rate(hz, **kw)

    def refresh_battery(self, timeout: float = 0.5):
        return self.telemetry.refresh_battery(timeout)

    def request_message(self, name: str, **kw) -> str:
        return self.telemetry.request_message(name, **kw)

    def request_state(self, **kw) -> dict[str, str]:
        return self.telemetry.request_state(**kw)

    def request_rates(self, hz: float | None = None, **kw) -> dict[str, str]:
        return self.telemetry.request_rates(hz, **kw)

    # ---------------------------------------------------------------- commands and actions

    def command(self, command: int, params=(), **kw) -> int:
        return self.commands.command(command, params, **kw)

    def arm(self, force: bool = False) -> None:
        self.action.arm(force)

    def disarm(self, force: bool = False) -> None:
        self.action.disarm(force)

    def set_offboard(self) -> None:
        self.action.set_offboard()

    def land_and_disarm(self, timeout: float = 10.0) -> StopReport:
        return self.action.land_and_disarm(timeout)

    # ---------------------------------------------------------------- offboard

    def start_offboard(self, send_setpoint, **kw) -> None:
        self.offboard.start_offboard(send_setpoint, **kw)

    def send_attitude(self, f_newton: float, eta_d_nwu, t_ms: int) -> float:
        return self.offboard.send_attitude(f_newton, eta_d_nwu, t_ms)

    def send_torque(self, tau_flu, f_newton: float, t_ms: int):
        return self.offboard.send_torque(tau_flu, f_newton, t_ms)

    # ---------------------------------------------------------------- parameters

    def read_param(self, name: str, **kw) -> float | None:
        return self.params.read_param(name, **kw)

    def watch_kill_switches(self, found=None):
        """The dialect's RC kill switches (rc_kill.py: ArduCopter's RCn_OPTION 31 / 165) watched
        in RC_CHANNELS from now on: `found` (a preflight's read_switches) or read now. Returns
        what was found; None for a dialect whose kill switch shows in HEARTBEAT (PX4)."""
        if not self.dialect.kill_options:
            return None
        found = found or rc_kill.read_switches(self.dialect.kill_options, self.read_param)
        self.telemetry.rc_kill.watch(found.switches)
        return found

    def set_param(self, name: str, value: float, **kw) -> float:
        return self.params.set_param(name, value, **kw)

    def prepare_autopilot(self) -> list[str]:
        return self.params.prepare_autopilot()

    def other_controllers(self, since: float, kind: str | None = None) -> list[str]:
        """Other onboard controllers heard since `since` (time.monotonic()): their HEARTBEATs,
        or setpoints they sent this vehicle (kind), in words ("system 1 component 191")."""
        with self.transport.lock:
            heard = [key for key, t in self.transport.controllers.items() if t >= since]
        return sorted({f"system {s} component {c}" for s, c, k in heard if kind in (None, k)})

    def watch_until_at_rest(self, timeout: float) -> dict:
        return self.action.watch_until_at_rest(timeout)

    def crash_report(self) -> str | None:
        """The vehicle's own word that it crashed: its STATUSTEXT, or its HEARTBEAT's system
        status (MAV_STATE_EMERGENCY, or MAV_STATE_CRITICAL while disarmed); None when it said
        neither."""
        if self.commands.crash_text is not None:
            return self.commands.crash_text
        status = self.vehicle_status()
        if status is None or status.system_status not in CRASH_STATES:
            return None
        # CRITICAL while armed is PX4's failsafe flying the vehicle (e.g. its setpoint-loss
        # Land; decisions.takeover names it), not a crash; disarmed it is no failsafe
        if status.system_status == mavlink.MAV_STATE_CRITICAL and status.armed:
            return None
        return f"HEARTBEAT system_status {enum_name('MAV_STATE', status.system_status)}"

    def restore_autopilot(self) -> list[dict]:
        """Put back the parameters prepare_autopilot() changed (Parameters.restore); on a lost
        link (no HEARTBEAT for action.LINK_LOST_S) none is tried, and each is named."""
        if link_lost(self.vehicle_status()) and not self._link_back():
            return self.params.unrestored(
                f"the link is lost (waited {self.cfg.restore_wait:g} s, link.restore_wait); "
                f"the record beside the log names them, the next twdrone run restores them")
        return self.params.restore()

    def _link_back(self) -> bool:
        """A lost link at the end, with parameters left to restore: wait up to
        link.restore_wait for a HEARTBEAT (a radio back in range), said first."""
        if not self.params.changed or self.cfg.restore_wait <= 0:
            return False
        names = ", ".join(n for n, _, _ in self.params.changed)
        log.warning("twdrone: the link is lost; waiting up to %g s for it to come back to restore "
                    "%s (link.restore_wait)", self.cfg.restore_wait, names)
        seen = self.telemetry.vehicle_status().heartbeats
        back = self.transport.wait_for(lambda: self.telemetry.status_locked().heartbeats > seen,
                                       self.cfg.restore_wait)
        log.warning("twdrone: the link is back: restoring %s" if back else
                    "twdrone: the link did not come back: %s not restored", names)
        return back

    # ---------------------------------------------------------------- ground station

    def take_range_frames(self):
        """The OBSTACLE_DISTANCE frames since the last call, then the depth source's (each oldest
        first; control/sensing.py inserts them in this order, and a replay in the same)."""
        frames = self.ranges.take()
        return frames + self.depth.take_frames() if self.depth is not None else frames

    def take_goal_requests(self):
        return self.gcs.take_goal_requests()

    def set_reported_goal(self, goal_nwu) -> None:
        self.gcs.set_reported_goal(goal_nwu)

    def send_statustext(self, text: str, warning: bool = False) -> None:
        self.gcs.send_statustext(text, warning)
