"""Telemetry -> the paper-frame state and the vehicle's status; the telemetry rate requests.

ODOMETRY, when the vehicle streams it, gives the whole state at once; otherwise LOCAL_POSITION_NED
gives (xi, xi_dot) and ATTITUDE / ATTITUDE_QUATERNION give (eta, Omega). A state's vehicle time is
the older of its parts' stamps (time_boot_ms, or ODOMETRY.time_usec), so in lockstep
``wait_state_after(t)`` returns only once every part of the telemetry set stamped after t has
arrived. A lockstep vehicle sends telemetry only after a setpoint: ``request_state()``
(MAV_CMD_REQUEST_MESSAGE) fetches the first set without advancing. Non-finite telemetry is kept
but flags the state invalid (and is counted); it is never silently used. Frames: model/frames.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkTimeout
from ..model import frames
from .commands import Commands, enum_name
from .transport import Transport

# ODOMETRY wins unless the other parts are this much newer, both by when they arrived and by their
# stamps: in lockstep a planning step of over a second lets the next set's LOCAL_POSITION_NED and
# ATTITUDE arrive just before its ODOMETRY, newer by wall time but not by the vehicle's clock
ODOMETRY_PREFERENCE_S = 1.0
EPOCH_STAMP_S = 1e9                     # an ODOMETRY.time_usec this large is UNIX time, not boot time
STATE_MESSAGES = ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION")
# HEARTBEAT too: its mode and armed flag tell the loop that a pilot took over (PX4 sends it at
# 1 Hz unless asked; an autopilot that refuses leaves the loop to notice within its own period)
STATUS_MESSAGES = ("EXTENDED_SYS_STATE", "SYS_STATUS", "HEARTBEAT", "BATTERY_STATUS")
STATUS_RATE_MAX_HZ = 10.0
# With ODOMETRY accepted, the other state messages only back it up: parsing them at the full rate
# (three more messages per state, 10-30 us each here, 4x that on a slow companion computer) is
# work the control thread waits for through the GIL.
BACKUP_RATE_HZ = STATUS_RATE_MAX_HZ


def _odometry_stale(o, p, a) -> bool:
    """The other parts arrived ODOMETRY_PREFERENCE_S after ODOMETRY did and are stamped that much
    later (the stamps only where both are boot times: MAVLink lets time_usec be UNIX time)."""
    later = min(p.rx, a.rx) > o.rx + ODOMETRY_PREFERENCE_S
    if o.t < EPOCH_STAMP_S:
        later = later and min(p.t, a.t) > o.t + ODOMETRY_PREFERENCE_S
    return later


class StateSample(NamedTuple):
    """One paper-frame state: x = [xi, eta, xi_dot, eta_dot] (12,), NWU/FLU, SI units."""
    t_vehicle: float     # s, the vehicle's stamp (sim time in lockstep); nan before any state
    x: np.ndarray        # (12,)
    t_received: float    # time.monotonic() when its oldest part arrived; nan before any state
    valid: bool          # complete and finite


@dataclass(frozen=True)
class VehicleStatus:
    """The vehicle's last HEARTBEAT and EXTENDED_SYS_STATE, and its estimator's health."""
    heartbeats: int          # count of vehicle HEARTBEATs received since open()
    t_heartbeat: float       # time.monotonic() of the last one (nan if none)
    armed: bool              # the last HEARTBEAT's, or our last accepted arm/disarm if newer
    base_mode: int
    custom_mode: int         # likewise after an accepted mode switch
    system_status: int       # MAV_STATE
    offboard: bool           # in the offboard-like mode of link.autopilot
    landed_state: int        # MAV_LANDED_STATE (0 = undefined / never reported)
    # SYS_STATUS's MAV_SYS_STATUS_AHRS health where present and enabled (PX4 fills it from its
    # estimator's attitude / local position health); None: not reported
    estimator_ok: bool | None = None
    rc_kill: str | None = None   # a kill switch in RC_CHANNELS in its stopping position (rc_kill.py)

    @property
    def on_ground(self) -> bool:
        return self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND

    @property
    def flight_terminated(self) -> bool:
        """MAV_STATE_FLIGHT_TERMINATION: PX4's RC kill switch (motors off, still armed and in
        its mode) or flight termination."""
        return self.system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION


class BatterySample(NamedTuple):
    """The vehicle's battery as last reported (SYS_STATUS, BATTERY_STATUS id 0); a field the
    vehicle does not report (MAVLink's -1 / UINT16_MAX) is None."""
    voltage: float | None        # V, the pack's
    current: float | None        # A
    remaining: float | None      # fraction 0..1
    energy_j: float | None       # J consumed since boot (BATTERY_STATUS.energy_consumed)
    t_received: float            # time.monotonic() of the last battery field
    count: int                   # messages with a battery field received


def _known(value, unknown, scale):
    return None if value in unknown else value * scale


class _Part:
    """One piece of the state as last received (reader thread writes, under the lock)."""
    __slots__ = ("t", "rx", "a", "b", "finite")

    def __init__(self):
        self.t = -math.inf       # vehicle stamp, s
        self.rx = math.nan       # monotonic receive time
        self.a = None            # xi or eta (3,)
        self.b = None            # xi_dot or Omega (3,)
        self.finite = False


class Telemetry:
    """The state and status as last received (under the transport's lock)."""

    def __init__(self, transport: Transport, commands: Commands, dialect, rc_kill):
        self._t = transport
        self._commands = commands
        self._dialect = dialect
        self._odom, self._pos, self._att = _Part(), _Part(), _Part()
        self._hb_count = 0
        self._hb_rx = math.nan
        self._base_mode = 0
        self._custom_mode = 0
        self._system_status = 0
        self._landed_state = 0
        self._estimator_ok = None
        self._battery = None     # BatterySample once a battery field arrived
        self.rc_kill = rc_kill   # link/rc_kill.RcKill: RC_CHANNELS against the dialect's kill switches
        transport.handlers.update({
            "HEARTBEAT": self._on_heartbeat,
            "LOCAL_POSITION_NED": self._on_local_position,
            "ATTITUDE": self._on_attitude,
            "ATTITUDE_QUATERNION": self._on_attitude_quaternion,
            "ODOMETRY": self._on_odometry,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "SYS_STATUS": self._on_sys_status,
            "BATTERY_STATUS": self._on_battery_status,
        })

    # ---------------------------------------------------------------- waiting

    def wait_heartbeat(self, timeout: float | None = None) -> VehicleStatus:
        """Block until the vehicle's autopilot HEARTBEAT has arrived (LinkTimeout otherwise)."""
        t = self._t
        timeout = t.cfg.heartbeat_timeout if timeout is None else timeout
        if not t.wait_for(lambda: self._hb_count > 0, timeout):
            raise LinkTimeout(
                f"no HEARTBEAT from system {t.sysid} on {t.url} within {timeout:.1f} s; "
                f"is the vehicle running / is the URL right?{t.diagnosis()}")
        return self.vehicle_status()

    def wait_state_after(self, t_vehicle: float | None, timeout: float | None = None) -> StateSample:
        """Block until a state stamped later than t_vehicle (s) is complete; None = any state.

        The lockstep wait: after a setpoint the vehicle advances and sends one telemetry set
        stamped with its new time; this returns once all of that set's state parts are in.
        LinkTimeout (naming the URL and the last stamp seen) if none comes within timeout
        (default link.telemetry_timeout).
        """
        t = self._t
        timeout = t.cfg.telemetry_timeout if timeout is None else timeout
        after = -math.inf if t_vehicle is None else float(t_vehicle)
        box = []

        def ready():
            s = self._compose_locked()
            if s is not None and s.t_vehicle > after:
                box.append(s)
                return True
            return False

        if not t.wait_for(ready, timeout):
            with t.lock:
                last = self._compose_locked()
            seen = "none yet" if last is None else f"the last is stamped {last.t_vehicle:.3f} s"
            want = "state telemetry" if t_vehicle is None else f"telemetry stamped after {after:.3f} s"
            raise LinkTimeout(
                f"no {want} from system {t.sysid} on {t.url} within {timeout:.3g} s ({seen}); "
                f"is the vehicle streaming ODOMETRY or LOCAL_POSITION_NED + ATTITUDE? (in lockstep it "
                f"sends one set per setpoint: call request_state() for the first){t.diagnosis()}")
        return box[-1]

    # ---------------------------------------------------------------- reading

    def latest_state(self) -> StateSample:
        """The newest paper-frame state (never blocks on I/O; valid False until complete)."""
        with self._t.lock:
            s = self._compose_locked()
        if s is None:
            return StateSample(math.nan, np.full(12, math.nan), math.nan, False)
        return s

    def vehicle_status(self) -> VehicleStatus:
        with self._t.lock:
            return self.status_locked()

    def status_locked(self) -> VehicleStatus:
        """vehicle_status() for a caller that holds the transport's lock."""
        custom_enabled = bool(self._base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        return VehicleStatus(
            heartbeats=self._hb_count, t_heartbeat=self._hb_rx,
            armed=bool(self._base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            base_mode=self._base_mode, custom_mode=self._custom_mode,
            system_status=self._system_status,
            offboard=custom_enabled and self._dialect.is_offboard(self._custom_mode),
            landed_state=self._landed_state, estimator_ok=self._estimator_ok, rc_kill=self.rc_kill.engaged)

    def battery(self) -> BatterySample | None:
        """The battery as last reported, or None while the vehicle has reported none."""
        with self._t.lock:
            return self._battery

    def refresh_battery(self, timeout: float = 0.5) -> BatterySample | None:
        """Ask for BATTERY_STATUS once and wait up to timeout for it (a fresh reading at the
        run's start and end; in lockstep the wall-clock streams lag sim time). None: no battery."""
        if self.battery() is None:
            return None
        before = self.battery().count
        self.request_message("BATTERY_STATUS", ack_timeout=timeout)
        self._t.wait_for(lambda: self._battery.count > before, timeout)
        return self.battery()

    def request_battery_rate(self, hz: float, **kw) -> str:
        """SYS_STATUS at hz (SET_MESSAGE_INTERVAL): in lockstep its wall-clock rate would hold
        each reading over many cycles of sim time. Returns the MAV_RESULT name or "TIMEOUT"."""
        try:
            return enum_name("MAV_RESULT", self._commands.command(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                (mavlink.MAVLINK_MSG_ID_SYS_STATUS, round(1e6 / hz), 0, 0, 0, 0, 0), **kw))
        except LinkTimeout:
            return "TIMEOUT"

    def assume(self, armed: bool | None = None, custom_mode: int | None = None) -> None:
        """An accepted command updates the vehicle status at once (the next HEARTBEAT, at 1 Hz,
        overrides it), so a stop path right after arm() knows the vehicle is armed."""
        cond = self._t.cond
        with cond:
            if armed is not None:
                flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                self._base_mode = (self._base_mode | flag) if armed else (self._base_mode & ~flag)
            if custom_mode is not None:
                self._base_mode |= mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                self._custom_mode = custom_mode
            cond.notify_all()

    def _compose_locked(self) -> StateSample | None:
        o, p, a = self._odom, self._pos, self._att
        use_odom = o.a is not None and not (p.a is not None and a.a is not None and _odometry_stale(o, p, a))
        if use_odom:
            t, rx, finite = o.t, o.rx, o.finite
            xi, xi_dot, (eta, omega) = o.a[0], o.b[0], (o.a[1], o.b[1])
        elif p.a is not None and a.a is not None:
            t, rx, finite = min(p.t, a.t), min(p.rx, a.rx), p.finite and a.finite
            xi, xi_dot, eta, omega = p.a, p.b, a.a, a.b
        else:
            return None
        try:
            eta_dot = frames.euler_rates_from_body_rates(eta, omega)
        except ZeroDivisionError:               # exactly at theta = +-pi/2
            eta_dot = np.full(3, math.nan)
        x = np.concatenate((xi, eta, xi_dot, eta_dot))
        valid = bool(finite and np.all(np.isfinite(x)))
        return StateSample(t, x, rx, valid)

    # ---------------------------------------------------------------- rates

    def request_message(self, name: str, **kw) -> str:
        """MAV_CMD_REQUEST_MESSAGE for one message by name (e.g. "ODOMETRY"); returns the
        MAV_RESULT name (or "TIMEOUT"). The vehicle sends the message once, after its ACK."""
        msgid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
        if msgid is None:
            raise ValueError(f"unknown MAVLink message {name!r}")
        try:
            return enum_name("MAV_RESULT", self._commands.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (msgid,), **kw))
        except LinkTimeout:
            return "TIMEOUT"

    def request_state(self, **kw) -> dict[str, str]:
        """Ask for one current telemetry set without advancing a lockstep vehicle: requests
        ODOMETRY, LOCAL_POSITION_NED, ATTITUDE_QUATERNION and EXTENDED_SYS_STATE once each;
        follow with wait_state_after(None). Returns {message: MAV_RESULT name or "TIMEOUT"}."""
        return {name: self.request_message(name, **kw)
                for name in ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE")}

    def request_rates(self, hz: float | None = None, **kw) -> dict[str, str]:
        """MAV_CMD_SET_MESSAGE_INTERVAL for ODOMETRY at hz (default link.telemetry_hz); the other
        state messages at hz too where ODOMETRY was not accepted, else at min(hz, BACKUP_RATE_HZ);
        EXTENDED_SYS_STATE/SYS_STATUS/HEARTBEAT/BATTERY_STATUS at min(hz, 10). Returns {message:
        MAV_RESULT name or "TIMEOUT"}; refusals are reported, not raised (default streams may
        already suffice)."""
        hz = self._t.cfg.telemetry_hz if hz is None else float(hz)
        if not hz > 0:
            raise ValueError(f"telemetry rate must be > 0 Hz (got {hz})")
        out = {}
        for name in STATE_MESSAGES + STATUS_MESSAGES + self._dialect.rc_messages:   # (a kill switch: at hz)
            if name in ("ODOMETRY", "RC_CHANNELS"):
                rate = hz
            elif name in STATE_MESSAGES:
                rate = min(hz, BACKUP_RATE_HZ) if out["ODOMETRY"] == "MAV_RESULT_ACCEPTED" else hz
            else:
                rate = min(hz, STATUS_RATE_MAX_HZ)
            msgid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            try:
                result = self._commands.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                (msgid, round(1e6 / rate), 0, 0, 0, 0, 0), **kw)
                out[name] = enum_name("MAV_RESULT", result)
            except LinkTimeout:
                out[name] = "TIMEOUT"
        return out

    # ---------------------------------------------------------------- handlers
    # They run in the I/O thread with the transport's cond held.

    def _on_heartbeat(self, m, now):
        if m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            self._t.counts["foreign"] += 1     # not an autopilot's heartbeat
            return
        self._hb_count += 1
        self._hb_rx = now
        self._base_mode, self._custom_mode, self._system_status = m.base_mode, m.custom_mode, m.system_status

    def _store(self, part: _Part, t: float, now: float, a, b, finite_extra: bool = True) -> None:
        if t < part.t and t > part.t - 1.0:     # reordered datagram; a big jump back is a reboot
            self._t.counts["stale"] += 1
            return
        finite = bool(finite_extra and np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and math.isfinite(t))
        if not finite:
            self._t.counts["nonfinite"] += 1
        part.t, part.rx, part.a, part.b, part.finite = t, now, a, b, finite

    def _on_local_position(self, m, now):
        self._store(self._pos, m.time_boot_ms * 1e-3, now,
                    frames.vec_ned_to_nwu((m.x, m.y, m.z)), frames.vec_ned_to_nwu((m.vx, m.vy, m.vz)))

    def _on_attitude(self, m, now):
        self._store(self._att, m.time_boot_ms * 1e-3, now,
                    frames.euler_ned_to_nwu(m.yaw, m.pitch, m.roll),
                    frames.body_rates_frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed)))

    def _on_attitude_quaternion(self, m, now):
        eta, ok = _quat_to_eta((m.q1, m.q2, m.q3, m.q4))
        self._store(self._att, m.time_boot_ms * 1e-3, now, eta,
                    frames.body_rates_frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed)), ok)

    def _on_odometry(self, m, now):
        if m.frame_id != mavlink.MAV_FRAME_LOCAL_NED:
            self._t.counts["odometry_frame_unsupported"] += 1
            return
        q = tuple(m.q)
        eta, ok = _quat_to_eta(q)
        v = np.array([m.vx, m.vy, m.vz], dtype=float)
        if m.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:       # PX4 and the SITL: body axes
            v_nwu = frames.velocity_body_frd_to_nwu(eta, v) if ok else np.full(3, math.nan)
        elif m.child_frame_id in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            v_nwu = frames.vec_ned_to_nwu(v)
        else:
            self._t.counts["odometry_frame_unsupported"] += 1
            return
        ok = ok and getattr(m, "quality", 0) != -1
        xi = frames.vec_ned_to_nwu((m.x, m.y, m.z))
        omega = frames.body_rates_frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed))
        self._store(self._odom, m.time_usec * 1e-6, now, (xi, eta), (v_nwu, omega), ok)

    def _on_extended_sys_state(self, m, now):
        self._landed_state = m.landed_state

    def _update_battery(self, now, **fields):
        if all(v is None for v in fields.values()):
            return                      # a vehicle without a battery monitor
        old = self._battery or BatterySample(None, None, None, None, now, 0)
        keep = {k: v for k, v in fields.items() if v is not None}
        self._battery = old._replace(**keep, t_received=now, count=old.count + 1)

    def _on_sys_status(self, m, now):
        ahrs = mavlink.MAV_SYS_STATUS_AHRS
        reported = getattr(m, "onboard_control_sensors_present", 0) & getattr(
            m, "onboard_control_sensors_enabled", 0)
        if reported & ahrs:
            self._estimator_ok = bool(m.onboard_control_sensors_health & ahrs)
        self._update_battery(now, voltage=_known(m.voltage_battery, (0, 0xFFFF), 1e-3),
                             current=_known(m.current_battery, (-1,), 1e-2),
                             remaining=_known(m.battery_remaining, (-1,), 1e-2))

    def _on_battery_status(self, m, now):
        if m.id != 0:
            return                      # the first battery only (PX4's BAT1)
        cells = [v for v in m.voltages if v != 0xFFFF]
        self._update_battery(now, voltage=sum(cells) * 1e-3 if cells else None,
                             current=_known(m.current_battery, (-1,), 1e-2),
                             remaining=_known(m.battery_remaining, (-1,), 1e-2),
                             energy_j=_known(m.energy_consumed, (-1,), 100.0))


def _quat_to_eta(q) -> tuple[np.ndarray, bool]:
    """NED/FRD quaternion -> paper eta; (nan, False) when the quaternion is not usable."""
    try:
        return frames.attitude_ned_quaternion_to_nwu(q), True
    except ValueError:
        return np.full(3, math.nan), False
