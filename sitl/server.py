"""The SITL's MAVLink side: links, message decoding, telemetry and the two time modes.

`SitlServer` owns the links (sitl/links.py: one or more `--listen` URLs with a router between
them) and one `Vehicle`. It turns MAVLink messages into calls on the vehicle (converting frames
with twdrone_mav.model.frames only), answers the parameter / mission / TIMESYNC services
(sitl/services.py), streams telemetry, and runs the plant either in real time (paced by
time.monotonic with drift-free deadlines) or in lockstep (each setpoint advances one control
period, then one telemetry set goes out stamped with the new sim time). docs/sitl.md describes
the protocol for clients.
"""
from __future__ import annotations

import math
import os
import sys
import time
import traceback
from collections import Counter

os.environ.setdefault("MAVLINK20", "1")  # the SITL speaks MAVLink 2 only (signing needs it)
from pymavlink import mavutil  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # mavutil was imported before, as MAVLink 1
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect(mavutil.current_dialect)
mavlink = mavutil.mavlink

import numpy as np  # noqa: E402

from twdrone_mav.model import frames  # noqa: E402
from twdrone_mav.model.dynamics import wrap_angle  # noqa: E402
from twdrone_mav.link.encoding import px4_mode_of  # noqa: E402
from . import links, services  # noqa: E402
from .modes import Mode, not_available, px4_mode_name  # noqa: E402
from .position import Target  # noqa: E402
from .vehicle import (FORCE_DISARM_MAGIC, HOME_LAT_LON_ALT, AttitudeSetpoint, Event,  # noqa: E402
                          Result, Vehicle, steps_per)

AUTOPILOT_COMPONENT = 1          # MAV_COMP_ID_AUTOPILOT1
HEARTBEAT_PERIOD = 1.0           # s, wall clock
SYS_STATUS_HZ = 2.0
EXTENDED_SYS_STATE_HZ = 5.0
MAX_LAG = 0.25                   # s: real time further behind than this resynchronises (counted)
MAX_WAIT = 0.05                  # s: longest sleep, so a stop request is seen promptly
MAX_MESSAGES_PER_TICK = 500
MAX_HANDLER_TRACEBACKS = 5
PX4_VERSION = (1, 14, 0)         # what AUTOPILOT_VERSION reports (QGC warns below 1.14 / "old PX4")
EARTH_RADIUS = 6378137.0         # m, for HOME_POSITION's latitude/longitude

# Telemetry that follows sim time (real time: at its rate; lockstep: one set per advance), in
# the order of a lockstep set.
SIM_STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY",
               "EXTENDED_SYS_STATE")
WALL_STREAMS = ("SYS_STATUS", "HOME_POSITION", "SYSTEM_TIME")
WALL_DEFAULTS = {"SYS_STATUS": 1.0 / SYS_STATUS_HZ, "HOME_POSITION": 2.0, "SYSTEM_TIME": 1.0}
STREAM_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in SIM_STREAMS + WALL_STREAMS}
REQUESTABLE_IDS = {**STREAM_IDS, "HEARTBEAT": mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                   "AUTOPILOT_VERSION": mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
_NAME_BY_ID = {v: k for k, v in REQUESTABLE_IDS.items()}

_SYS_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
_PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
# What this SITL really does (no FTP, no mission items: a GCS would try them otherwise).
_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
_AUTO_FLAGS = (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
               | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
_MANUAL_FLAGS = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
_ATT_IGNORE_RATES = 0b111
_ATT_IGNORE_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_ATT_IGNORE_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_POS_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED)


class Streams:
    """Per-message intervals (None = disabled) and next due times on one clock."""

    def __init__(self, defaults: dict[str, float]):
        self.defaults = dict(defaults)
        self.interval = dict(defaults)
        self.next_due = {name: 0.0 for name in defaults}

    def set_interval(self, name: str, interval: float | None) -> None:
        self.interval[name] = interval

    def due(self, t: float) -> list[str]:
        out = []
        for name, interval in self.interval.items():
            if interval is None or t < self.next_due[name]:
                continue
            out.append(name)
            nxt = self.next_due[name] + interval
            self.next_due[name] = nxt if nxt > t else t + interval
        return out

    def time_to_next(self, t: float) -> float:
        waits = [self.next_due[n] - t for n, i in self.interval.items() if i is not None]
        return max(0.0, min(waits)) if waits else math.inf

    def enabled(self, name: str) -> bool:
        return self.interval.get(name) is not None


def _signing_state(mav, key: bytes) -> None:
    """Sign what mav sends and reject what it parses unless signed with key (pymavlink's own
    setup, as mavutil.setup_signing does it)."""
    epoch_2015 = 1420070400
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
    mav.signing.link_id = 0
    mav.signing.timestamp = int((max(time.time(), epoch_2015) - epoch_2015) * 100_000)


class SitlServer:
    """One MAVLink vehicle on one or more links. `serve(should_stop)` runs until should_stop()."""

    mavlink = mavlink

    def __init__(self, cfg, listen: str | list[str] | tuple[str, ...], lockstep: bool = False,
                 key: bytes | None = None, clock=time.monotonic):
        self.cfg = cfg
        self.vehicle = Vehicle(cfg)
        if lockstep:
            self.vehicle.min_timeout = cfg.sitl.lockstep_stall_timeout
        self.lockstep = lockstep
        self.clock = clock
        self.system_id = cfg.link.system_id
        self.accept_from = cfg.sitl.accept_system_id
        self.signed = key is not None
        self._key = key
        urls = [listen] if isinstance(listen, str) else list(listen)
        specs = [links.parse_listen(u) for u in urls]   # every URL checked before any opens
        ports = []
        try:
            for spec in specs:
                ports.append(links.open_port(spec, self._new_parser))
        except Exception:
            for p in ports:
                p.close()
            raise
        self.router = links.Router(ports, (self.system_id, AUTOPILOT_COMPONENT))
        self.mav = mavlink.MAVLink(self.router, srcSystem=self.system_id, srcComponent=AUTOPILOT_COMPONENT)
        if key is not None:
            _signing_state(self.mav, key)
        self.counters = Counter()
        dt = cfg.sitl.plant_dt
        self.dt = dt
        self.attitude_steps = steps_per(cfg.planner.dt, dt)
        self.torque_steps = steps_per(1.0 / cfg.link.torque_rate_hz, dt)
        tel = 1.0 / cfg.sitl.telemetry_hz
        self.sim_streams = Streams({name: 1.0 / EXTENDED_SYS_STATE_HZ if name == "EXTENDED_SYS_STATE"
                                    else tel for name in SIM_STREAMS})
        self.wall_streams = Streams(WALL_DEFAULTS)
        self._next_heartbeat = 0.0
        self._pacer = None  # (wall t0, plant steps at t0) while real time runs
        self._tracebacks = 0
        self._status_id = 0

    def _new_parser(self):
        mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=AUTOPILOT_COMPONENT)
        mav.robust_parsing = True
        if self._key is not None:
            _signing_state(mav, self._key)
        return mav

    @property
    def ports(self):
        return self.router.ports

    @property
    def conn(self):
        """The first link (tests read its socket: `server.conn.port.getsockname()`)."""
        return self.router.ports[0]

    # -- the loop ----------------------------------------------------------------------------
    @property
    def realtime(self) -> bool:
        """Real time unless lockstep; lockstep runs in real time while the autopilot itself flies
        (armed in Hold, Takeoff, Land, Return: nobody streams setpoints then)."""
        v = self.vehicle
        return not self.lockstep or (v.armed and v.mode.is_auto)

    def serve(self, should_stop, on_tick=None) -> None:
        while not should_stop():
            self.tick(self.clock())
            if on_tick is not None:
                on_tick(self)
            self._wait()

    def tick(self, now: float) -> None:
        """One pass: catch the plant up to `now` (real time), handle input, failsafe, periodic output."""
        if self.realtime:
            self._run_realtime(now)
        else:
            self._pacer = None
        self._receive()
        now = self.clock()
        self._announce(self.vehicle.update(now))
        self._send_periodic(now)

    def _run_realtime(self, now):
        plant = self.vehicle.plant
        if self._pacer is None:
            self._pacer = (now, plant.steps)
        t0, s0 = self._pacer
        due = int((now - t0) / self.dt) - (plant.steps - s0)
        if due * self.dt > MAX_LAG:
            self.counters["lag_resyncs"] += 1
            due = int(MAX_LAG / self.dt)
            self._pacer = (now, plant.steps + due)
        if due > 0:
            self._announce(self.vehicle.advance(due))
            for name in self.sim_streams.due(plant.t):
                self._send_stream(name)

    def _wait(self):
        now = self.clock()
        timeout = min(MAX_WAIT, max(0.0, self._next_heartbeat - now),
                      self.wall_streams.time_to_next(now))
        if self.realtime:
            timeout = min(timeout, self.sim_streams.time_to_next(self.vehicle.plant.t))
        self.router.wait(timeout)

    def close(self) -> None:
        for p in self.router.ports:
            p.close()

    # -- input -------------------------------------------------------------------------------
    def _receive(self):
        for _ in range(MAX_MESSAGES_PER_TICK // 50 or 1):
            got = self.router.receive()
            if not got:
                return
            for port, msg in got:
                self._dispatch(port, msg)

    def _dispatch(self, port, msg):
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._on_bad_data(msg)
            return
        self.router.route(port, msg)
        handler = _HANDLERS.get(kind) or services.HANDLERS.get(kind)
        if handler is None:
            if kind != "HEARTBEAT":
                self.counters["ignored"] += 1
            return
        if self.accept_from and msg.get_srcSystem() != self.accept_from:
            self.counters["rejected_source"] += 1
            return
        try:
            handler(self, msg)
        except Exception:
            self.counters["handler_errors"] += 1
            if self._tracebacks < MAX_HANDLER_TRACEBACKS:
                self._tracebacks += 1
                print(f"sitl: error handling {kind}:\n{traceback.format_exc()}", file=sys.stderr)

    def _on_bad_data(self, msg):
        if getattr(msg, "reason", "") == "Invalid signature":
            data = bytes(msg.data)
            signed = len(data) > 2 and data[0] == mavlink.PROTOCOL_MARKER_V2 and data[2] & mavlink.MAVLINK_IFLAG_SIGNED
            self.counters["bad_signature" if signed else "unsigned"] += 1
        else:
            self.counters["garbage"] += 1

    def _for_me(self, msg) -> bool:
        ok = (msg.target_system in (0, self.system_id)
              and getattr(msg, "target_component", 0) in (0, AUTOPILOT_COMPONENT))
        if not ok:
            self.counters["wrong_target"] += 1
        return ok

    def apply_param(self, name: str) -> None:
        """A PARAM_SET took effect: settings the server itself holds."""
        params = self.vehicle.params
        if name == "SITL_TELEM_HZ":
            for stream in SIM_STREAMS:
                if stream != "EXTENDED_SYS_STATE":
                    self.sim_streams.defaults[stream] = 1.0 / params[name]
                    self.sim_streams.set_interval(stream, 1.0 / params[name])
        elif name == "SITL_ACCEPT_SYS":
            self.accept_from = int(params[name])

    # -- commands ----------------------------------------------------------------------------
    def _on_command_long(self, msg):
        if self._for_me(msg):
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self._command(msg, msg.command, params)

    def _on_command_int(self, msg):
        if self._for_me(msg):
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            self._command(msg, msg.command, params)

    def _command(self, msg, command, params):
        """Execute and acknowledge. Commands are idempotent, so a retry gets the same ACK again.
        A refusal sends PX4's reason as STATUSTEXT first (PX4 logs it before answering)."""
        self.counters["commands"] += 1
        handler = _COMMANDS.get(command)
        self.vehicle.last_refusal = ""
        result, follow_up = (Result.UNSUPPORTED, None) if handler is None else handler(self, params)
        self._refusal_text(result)
        self.mav.command_ack_send(command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        if follow_up is not None:
            follow_up()

    def _refusal_text(self, result):
        if result != Result.ACCEPTED and self.vehicle.last_refusal:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, self.vehicle.last_refusal)

    def _cmd_arm_disarm(self, p):
        now = self.clock()
        if p[0] == 1.0:
            return self.vehicle.arm(now), None
        if p[0] == 0.0:
            return self.vehicle.disarm(force=p[1] == FORCE_DISARM_MAGIC), None
        self.vehicle.last_refusal = f"Unsupported ARM_DISARM param: {p[0]:.3f}"
        return Result.DENIED, None

    def _cmd_set_mode(self, p):
        return self._set_mode(p[0], p[1], p[2]), None

    def _set_mode(self, base_mode, main, sub):
        if not all(math.isfinite(v) for v in (base_mode, main)):
            return Result.DENIED
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Result.DENIED
        main, sub = int(main), int(sub) if math.isfinite(sub) else 0
        mode = Mode.from_px4(main, sub)
        if mode is None:
            name = px4_mode_name(main, sub)
            self.vehicle.last_refusal = (not_available(name) if name
                                         else f"Unsupported mode (main {main}, sub {sub})")
            return Result.TEMPORARILY_REJECTED
        return self.vehicle.request_mode(mode, self.clock())

    def _cmd_land(self, p):
        result = self.vehicle.request_mode(Mode.AUTO_LAND, self.clock())
        if result == Result.ACCEPTED:
            return result, lambda: self.statustext(mavlink.MAV_SEVERITY_INFO, "Landing at current position")
        return result, None

    def _cmd_takeoff(self, p):
        return self.vehicle.takeoff(p[6], self.clock()), None

    def _cmd_return(self, p):
        result = self.vehicle.request_mode(Mode.AUTO_RTL, self.clock())
        if result == Result.ACCEPTED:
            return result, lambda: self.statustext(mavlink.MAV_SEVERITY_INFO, "Returning to launch")
        return result, None

    def _cmd_set_message_interval(self, p):
        name = self._stream_name(p[0])
        if name is None or not math.isfinite(p[1]):
            return Result.DENIED, None
        streams = self.sim_streams if name in SIM_STREAMS else self.wall_streams
        us = p[1]
        if us == -1:
            streams.set_interval(name, None)
        elif us == 0:
            streams.set_interval(name, streams.defaults[name])
        elif us > 0:
            streams.set_interval(name, max(us * 1e-6, self.dt))
        else:
            return Result.DENIED, None
        return Result.ACCEPTED, None

    def _cmd_get_message_interval(self, p):
        name = self._stream_name(p[0])
        if name is None:
            return Result.DENIED, None
        streams = self.sim_streams if name in SIM_STREAMS else self.wall_streams
        interval = streams.interval[name]
        us = -1 if interval is None else int(round(interval * 1e6))
        return Result.ACCEPTED, lambda: self.mav.message_interval_send(STREAM_IDS[name], us)

    def _cmd_request_message(self, p):
        name = _NAME_BY_ID.get(int(p[0])) if math.isfinite(p[0]) else None
        if name is None:
            return Result.DENIED, None
        return Result.ACCEPTED, lambda: self._send_named(name)

    def _cmd_request_autopilot_version(self, p):
        return Result.ACCEPTED, self._send_autopilot_version

    def _cmd_get_home_position(self, p):
        return Result.ACCEPTED, self._send_home_position

    def _stream_name(self, msg_id):
        if not math.isfinite(msg_id):
            return None
        name = _NAME_BY_ID.get(int(msg_id))
        return name if name in STREAM_IDS else None

    def _on_set_mode(self, msg):
        if msg.target_system not in (0, self.system_id):
            self.counters["wrong_target"] += 1
            return
        self.counters["commands"] += 1
        cm = msg.custom_mode
        self.vehicle.last_refusal = ""
        result = self._set_mode(msg.base_mode, *px4_mode_of(cm))
        self._refusal_text(result)
        self.mav.command_ack_send(mavlink.MAV_CMD_DO_SET_MODE, int(result), 0, 0,
                                  msg.get_srcSystem(), msg.get_srcComponent())

    # -- setpoints ---------------------------------------------------------------------------
    def _on_attitude_target(self, msg):
        if not self._for_me(msg):
            return
        v = self.vehicle
        prev = v.setpoint if isinstance(v.setpoint, AttitudeSetpoint) else None
        mask = msg.type_mask
        q = None if mask & _ATT_IGNORE_ATTITUDE else [float(c) for c in msg.q]
        thrust = None if mask & _ATT_IGNORE_THRUST else float(msg.thrust)
        rates_frd = None
        if mask & _ATT_IGNORE_RATES != _ATT_IGNORE_RATES:   # PX4: an ignored axis is a zero rate
            rates_frd = [0.0 if mask & (1 << i) else float(r)
                         for i, r in enumerate((msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate))]
        if (not _finite(q or []) or (thrust is not None and not math.isfinite(thrust))
                or not _finite(rates_frd or [])):
            self.counters["nan"] += 1
            return
        try:
            eta_d = (frames.attitude_ned_quaternion_to_nwu(q) if q is not None
                     else prev.eta_d if prev is not None else _level(v.plant.x[3]))
        except ValueError:  # a zero quaternion
            self.counters["invalid"] += 1
            return
        f = (frames.normalized_to_thrust(thrust, v.plant.thrust_max) if thrust is not None
             else prev.thrust if prev is not None else 0.0)
        rates = None if rates_frd is None else frames.body_rates_frd_to_flu(rates_frd)
        v.set_attitude_target(eta_d, f, self.clock(), rates=rates, attitude=q is not None)
        self._lockstep_advance(self.attitude_steps)

    def _on_position_target(self, msg):
        if not self._for_me(msg):
            return
        if msg.coordinate_frame not in _POS_FRAMES or msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET:
            self.counters["unsupported_frame"] += 1
            return
        mask = msg.type_mask

        def axes(first_bit, values):
            return np.array([math.nan if mask & (1 << (first_bit + i)) else float(v)
                             for i, v in enumerate(values)])

        pos = axes(0, (msg.x, msg.y, msg.z))
        vel = axes(3, (msg.vx, msg.vy, msg.vz))
        acc = axes(6, (msg.afx, msg.afy, msg.afz))
        yaw = math.nan if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(msg.yaw)
        yaw_rate = math.nan if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else float(msg.yaw_rate)
        fields = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz)
        used = [v for i, v in enumerate(fields) if not mask & (1 << i)]
        used += [] if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else [msg.yaw]
        used += [] if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else [msg.yaw_rate]
        if not _finite(used):
            self.counters["nan"] += 1
            return
        if not any(math.isfinite(x) for x in (*pos, *vel, *acc)):
            self.counters["invalid"] += 1
            return
        v = self.vehicle
        if msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED:   # PX4: rotated by the vehicle's yaw
            if np.isfinite(pos).any():
                self.counters["unsupported_frame"] += 1         # body-frame positions: not here
                return
            yaw_ned = -float(v.plant.x[3])
            c, s = math.cos(yaw_ned), math.sin(yaw_ned)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            vel, acc = rot @ vel, rot @ acc
        target = Target(frames.vec_ned_to_nwu(pos), frames.vec_ned_to_nwu(vel), frames.vec_ned_to_nwu(acc),
                        yaw=-yaw if math.isfinite(yaw) else math.nan)
        v.set_position_target(target, self.clock(), yaw_rate=-yaw_rate if math.isfinite(yaw_rate) else math.nan)
        self._lockstep_advance(self.attitude_steps)

    def _on_actuator_target(self, msg):
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, AUTOPILOT_COMPONENT):
            self.counters["wrong_target"] += 1
            return
        if msg.group_mlx != 0:
            self.counters["ignored"] += 1
            return
        c = [float(x) for x in msg.controls[:4]]
        if not _finite(c):
            self.counters["nan"] += 1
            return
        v = self.vehicle
        tau_frd = [min(max(x, -1.0), 1.0) * m for x, m in zip(c[:3], v.plant.torque_max)]
        v.set_torque_target(frames.vec_ned_to_nwu(tau_frd),
                            frames.normalized_to_thrust(c[3], v.plant.thrust_max), self.clock())
        self._lockstep_advance(self.torque_steps)

    def _lockstep_advance(self, steps):
        if self.realtime:
            return
        self._announce(self.vehicle.advance(steps))
        for name in SIM_STREAMS:
            if self.sim_streams.enabled(name):
                self._send_stream(name)

    # -- output ------------------------------------------------------------------------------
    def _send_periodic(self, now):
        if now >= self._next_heartbeat:
            self.send_heartbeat()
            nxt = self._next_heartbeat + HEARTBEAT_PERIOD
            self._next_heartbeat = nxt if nxt > now else now + HEARTBEAT_PERIOD
        for name in self.wall_streams.due(now):
            self._send_stream(name)

    def send_heartbeat(self):
        """PX4's HEARTBEAT: base_mode as its get_mavlink_navigation_mode() builds it."""
        v = self.vehicle
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        base |= _MANUAL_FLAGS if v.mode is Mode.MANUAL else _AUTO_FLAGS
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if v.failsafe:
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        self.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                base, v.mode.custom_mode, status)

    def _send_named(self, name):
        if name == "HEARTBEAT":
            self.send_heartbeat()
        elif name == "AUTOPILOT_VERSION":
            self._send_autopilot_version()
        else:
            self._send_stream(name)

    def _send_stream(self, name):
        _SENDERS[name](self)

    def _times(self):
        usec = int(round(self.vehicle.plant.t * 1e6))
        return usec, usec // 1000

    def _send_local_position(self):
        x = self.vehicle.plant.telemetry()[0]  # the estimator's view (sitl/effects.py)
        p, vel = frames.vec_nwu_to_ned(x[0:3]), frames.vec_nwu_to_ned(x[6:9])
        self.mav.local_position_ned_send(self._times()[1], *p, *vel)

    def _attitude_ned(self):
        x, body_rates = self.vehicle.plant.telemetry()
        yaw, pitch, roll = frames.euler_nwu_to_ned(x[3:6])
        rates = frames.body_rates_flu_to_frd(body_rates)
        return wrap_angle(yaw), pitch, roll, rates

    def _send_attitude(self):
        yaw, pitch, roll, w = self._attitude_ned()
        self.mav.attitude_send(self._times()[1], roll, pitch, yaw, *w)

    def _send_attitude_quaternion(self):
        q = frames.attitude_nwu_to_ned_quaternion(self.vehicle.plant.telemetry()[0][3:6])
        w = self._attitude_ned()[3]
        self.mav.attitude_quaternion_send(self._times()[1], *q, *w)

    def _send_odometry(self):
        x = self.vehicle.plant.telemetry()[0]
        p = frames.vec_nwu_to_ned(x[0:3])
        q = frames.attitude_nwu_to_ned_quaternion(x[3:6])
        vb = frames.velocity_nwu_to_body_frd(x[3:6], x[6:9])
        w = self._attitude_ned()[3]
        unknown = [math.nan] + [0.0] * 20
        self.mav.odometry_send(self._times()[0], mavlink.MAV_FRAME_LOCAL_NED,
                               mavlink.MAV_FRAME_BODY_FRD, *p, list(q), *vb, *w,
                               unknown, unknown, 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

    def landed_state(self) -> int:
        v = self.vehicle
        if v.plant.on_ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if v.mode is Mode.AUTO_TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if v.landing():
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _send_extended_sys_state(self):
        self.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state())

    def _send_sys_status(self):
        errors = min(self.counters["garbage"] + self.counters["nan"], 0xFFFF)
        # health also says "no geofence breach" (there is no fence): GCSs such as MAVProxy
        # otherwise announce a breach; the pre-arm bit is what MAVSDK's is_armable reads
        health = _SYS_SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE
        if self.vehicle.armed or self.vehicle.can_arm(self.clock()):
            health |= _PREARM
        sensors = _SYS_SENSORS | _PREARM
        self.mav.sys_status_send(sensors, sensors, health, 0, 0xFFFF, -1, -1, 0, errors, 0, 0, 0, 0)

    def _send_home_position(self):
        home = self.vehicle.home
        lat0, lon0, alt0 = HOME_LAT_LON_ALT
        lat = lat0 + math.degrees(home[0] / EARTH_RADIUS)
        lon = lon0 - math.degrees(home[1] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        x, y, z = frames.vec_nwu_to_ned(home)
        self.mav.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                    int(round((alt0 + home[2]) * 1000)), x, y, z,
                                    [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._times()[0])

    def _send_system_time(self):
        self.mav.system_time_send(int(time.time() * 1e6), self._times()[1])

    def _send_autopilot_version(self):
        major, minor, patch = PX4_VERSION
        version = major << 24 | minor << 16 | patch << 8 | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        self.mav.autopilot_version_send(_CAPABILITIES, version, version, 0, 0, [0] * 8, [0] * 8,
                                        [0] * 8, 0, 0, self.system_id)

    def _announce(self, events: list[Event]):
        for ev in events:
            if ev.kind == "collision":
                self.counters["collision_reports"] += 1
                self.mav.collision_send(mavlink.MAV_COLLISION_SRC_ADSB, ev.obstacle,
                                        mavlink.MAV_COLLISION_ACTION_REPORT,
                                        mavlink.MAV_COLLISION_THREAT_LEVEL_HIGH,
                                        0.0, 0.0, ev.clearance)
                self.statustext(mavlink.MAV_SEVERITY_WARNING, ev.text)
            elif ev.kind == "failsafe":
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, ev.text)
            else:
                self.statustext(mavlink.MAV_SEVERITY_INFO, ev.text)

    def statustext(self, severity, text):
        self._status_id = self._status_id % 0xFFFF + 1
        self.mav.statustext_send(severity, text.encode()[:50], self._status_id, 0)

    # -- ground truth ------------------------------------------------------------------------
    def truth(self) -> dict:
        v, p = self.vehicle, self.vehicle.plant
        counters = {**{k: 0 for k in ("garbage", "wrong_target", "nan", "invalid", "unsigned",
                                      "bad_signature", "rejected_source", "ignored",
                                      "handler_errors", "lag_resyncs", "commands")},
                    **self.counters, **v.counters, **self.router.counters}
        counters["garbage"] += sum(port.counters["garbage"] for port in self.ports)
        if self.signed:
            counters["signing_rejects"] = sum(mav.signing.reject_count
                                              for port in self.ports for mav in port.parsers())
        return {
            "t": p.t,
            "state": [float(c) for c in p.x],
            "on_ground": bool(p.on_ground),
            "collisions": int(p.collisions),
            "min_clearance": [float(c) if math.isfinite(c) else None for c in p.min_clearance],
            "max_altitude": float(p.max_altitude),
            "flight_time": float(p.flight_time),
            "ground_time": float(p.ground_time),
            "touchdowns": int(p.touchdowns),
            "armed": bool(v.armed),
            "mode": v.mode.name,
            "lockstep": self.lockstep,
            "params": dict(v.params.values),
            "counters": counters,
        }


def _finite(values) -> bool:
    return all(math.isfinite(x) for x in values)


def _level(yaw):
    return [yaw, 0.0, 0.0]


_HANDLERS = {
    "COMMAND_LONG": SitlServer._on_command_long,
    "COMMAND_INT": SitlServer._on_command_int,
    "SET_MODE": SitlServer._on_set_mode,
    "SET_ATTITUDE_TARGET": SitlServer._on_attitude_target,
    "SET_POSITION_TARGET_LOCAL_NED": SitlServer._on_position_target,
    "SET_ACTUATOR_CONTROL_TARGET": SitlServer._on_actuator_target,
}

_COMMANDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: SitlServer._cmd_arm_disarm,
    mavlink.MAV_CMD_DO_SET_MODE: SitlServer._cmd_set_mode,
    mavlink.MAV_CMD_NAV_LAND: SitlServer._cmd_land,
    mavlink.MAV_CMD_NAV_TAKEOFF: SitlServer._cmd_takeoff,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: SitlServer._cmd_return,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: SitlServer._cmd_set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: SitlServer._cmd_get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: SitlServer._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: SitlServer._cmd_request_autopilot_version,
    mavlink.MAV_CMD_GET_HOME_POSITION: SitlServer._cmd_get_home_position,
}

_SENDERS = {
    "LOCAL_POSITION_NED": SitlServer._send_local_position,
    "ATTITUDE": SitlServer._send_attitude,
    "ATTITUDE_QUATERNION": SitlServer._send_attitude_quaternion,
    "ODOMETRY": SitlServer._send_odometry,
    "EXTENDED_SYS_STATE": SitlServer._send_extended_sys_state,
    "SYS_STATUS": SitlServer._send_sys_status,
    "HOME_POSITION": SitlServer._send_home_position,
    "SYSTEM_TIME": SitlServer._send_system_time,
}
