"""The SITL's MAVLink side: transport, message decoding, telemetry and the two time modes.

`SitlServer` owns one pymavlink connection and one `Vehicle`. It turns MAVLink messages into
calls on the vehicle (converting frames with twdrone_mav.frames only), streams telemetry, and
runs the plant either in real time (paced by time.monotonic with drift-free deadlines) or in
lockstep (each setpoint advances one control period, then one telemetry set goes out stamped with
the new sim time). docs/sitl.md describes the protocol for clients.
"""
from __future__ import annotations

import math
import os
import select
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

from twdrone_mav import frames  # noqa: E402
from twdrone_mav.model import wrap_angle  # noqa: E402
from sitl.vehicle import (FORCE_DISARM_MAGIC, AttitudeSetpoint, Event, Mode, Result, Vehicle,
                          steps_per)  # noqa: E402

AUTOPILOT_COMPONENT = 1          # MAV_COMP_ID_AUTOPILOT1
HEARTBEAT_PERIOD = 1.0           # s, wall clock
SYS_STATUS_HZ = 2.0
EXTENDED_SYS_STATE_HZ = 5.0
MAX_LAG = 0.25                   # s: real time further behind than this resynchronises (counted)
MAX_WAIT = 0.05                  # s: longest sleep, so a stop request is seen promptly
MAX_MESSAGES_PER_TICK = 500
MAX_HANDLER_TRACEBACKS = 5

# Telemetry that follows sim time (real time: at its rate; lockstep: one set per advance), in
# the order of a lockstep set.
SIM_STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY",
               "EXTENDED_SYS_STATE")
WALL_STREAMS = ("SYS_STATUS",)
STREAM_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in SIM_STREAMS + WALL_STREAMS}
REQUESTABLE_IDS = {**STREAM_IDS, "HEARTBEAT": mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                   "AUTOPILOT_VERSION": mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
_NAME_BY_ID = {v: k for k, v in REQUESTABLE_IDS.items()}

_SYS_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)
_ATT_IGNORE_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_ATT_IGNORE_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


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


def open_connection(url: str, system_id: int, key: bytes | None = None):
    """A pymavlink connection that sends as (system_id, component 1), signed when key is given."""
    conn = mavutil.mavlink_connection(url, source_system=system_id,
                                      source_component=AUTOPILOT_COMPONENT)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: False)
    return conn


class SitlServer:
    """One MAVLink vehicle on one connection. `serve(should_stop)` runs until should_stop()."""

    def __init__(self, cfg, listen: str, lockstep: bool = False, key: bytes | None = None,
                 clock=time.monotonic):
        self.cfg = cfg
        self.vehicle = Vehicle(cfg)
        self.lockstep = lockstep
        self.clock = clock
        self.system_id = cfg.link.system_id
        self.accept_from = cfg.sitl.accept_system_id
        self.conn = open_connection(listen, self.system_id, key)
        self.signed = key is not None
        self.counters = Counter()
        dt = cfg.sitl.plant_dt
        self.dt = dt
        self.attitude_steps = steps_per(cfg.planner.dt, dt)
        self.torque_steps = steps_per(1.0 / cfg.link.torque_rate_hz, dt)
        tel = 1.0 / cfg.sitl.telemetry_hz
        self.sim_streams = Streams({name: 1.0 / EXTENDED_SYS_STATE_HZ if name == "EXTENDED_SYS_STATE"
                                    else tel for name in SIM_STREAMS})
        self.wall_streams = Streams({"SYS_STATUS": 1.0 / SYS_STATUS_HZ})
        self._next_heartbeat = 0.0
        self._pacer = None  # (wall t0, plant steps at t0) while real time runs
        self._tracebacks = 0
        self._status_id = 0

    # -- the loop ----------------------------------------------------------------------------
    @property
    def realtime(self) -> bool:
        """Real time unless lockstep; lockstep falls back to real time while the failsafe lands."""
        return not self.lockstep or self.vehicle.mode is Mode.AUTO_LAND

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
        try:
            select.select([self.conn.fd], [], [], timeout)
        except (OSError, ValueError):
            time.sleep(timeout)

    def close(self) -> None:
        self.conn.close()

    # -- input -------------------------------------------------------------------------------
    def _receive(self):
        for _ in range(MAX_MESSAGES_PER_TICK):
            msgs = self._read()
            if msgs is None:
                return
            for msg in msgs:
                self._dispatch(msg)

    def _read(self):
        """The messages of the next datagram ([] for one that held none), None when idle."""
        if not isinstance(self.conn, mavutil.mavudp):
            msg = self.conn.recv_msg()
            return None if msg is None else [msg]
        data = self.conn.recv()
        if not data:
            return None
        mav = self.conn.mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises more than MAVError on hostile input
            msgs = []
            self.counters["garbage"] += 1
        if mav.buf_len() > 0:  # a datagram holds whole messages: drop a truncated tail
            self.counters["garbage"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        return msgs

    def _dispatch(self, msg):
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if kind == "BAD_DATA":
            self._on_bad_data(msg)
            return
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
              and msg.target_component in (0, AUTOPILOT_COMPONENT))
        if not ok:
            self.counters["wrong_target"] += 1
        return ok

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
        """Execute and acknowledge. Commands are idempotent, so a retry gets the same ACK again."""
        self.counters["commands"] += 1
        handler = _COMMANDS.get(command)
        result, follow_up = (Result.UNSUPPORTED, None) if handler is None else handler(self, params)
        self.conn.mav.command_ack_send(command, int(result), 0, 0,
                                       msg.get_srcSystem(), msg.get_srcComponent())
        if follow_up is not None:
            follow_up()

    def _cmd_arm_disarm(self, p):
        now = self.clock()
        if p[0] == 1.0:
            return self.vehicle.arm(now), None
        if p[0] == 0.0:
            return self.vehicle.disarm(force=p[1] == FORCE_DISARM_MAGIC), None
        return Result.DENIED, None

    def _cmd_set_mode(self, p):
        return self._set_mode(p[0], p[1], p[2]), None

    def _set_mode(self, base_mode, main, sub):
        if not all(math.isfinite(v) for v in (base_mode, main)):
            return Result.DENIED
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Result.DENIED
        mode = Mode.from_px4(int(main), int(sub) if math.isfinite(sub) else 0)
        if mode is None:
            return Result.DENIED
        return self.vehicle.request_mode(mode, self.clock())

    def _cmd_land(self, p):
        return self.vehicle.request_mode(Mode.AUTO_LAND, self.clock()), None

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
        return Result.ACCEPTED, lambda: self.conn.mav.message_interval_send(STREAM_IDS[name], us)

    def _cmd_request_message(self, p):
        name = _NAME_BY_ID.get(int(p[0])) if math.isfinite(p[0]) else None
        if name is None:
            return Result.DENIED, None
        return Result.ACCEPTED, lambda: self._send_named(name)

    def _cmd_request_autopilot_version(self, p):
        return Result.ACCEPTED, self._send_autopilot_version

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
        result = self._set_mode(msg.base_mode, (cm >> 16) & 0xFF, (cm >> 24) & 0xFF)
        self.conn.mav.command_ack_send(mavlink.MAV_CMD_DO_SET_MODE, int(result), 0, 0,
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
        if not _finite(q or []) or (thrust is not None and not math.isfinite(thrust)):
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
        v.set_attitude_target(eta_d, f, self.clock())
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
        v = self.vehicle
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if v.mode is Mode.AUTO_LAND:
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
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
        x = self.vehicle.plant.x
        p, vel = frames.vec_nwu_to_ned(x[0:3]), frames.vec_nwu_to_ned(x[6:9])
        self.conn.mav.local_position_ned_send(self._times()[1], *p, *vel)

    def _attitude_ned(self):
        x = self.vehicle.plant.x
        yaw, pitch, roll = frames.euler_nwu_to_ned(x[3:6])
        rates = frames.body_rates_flu_to_frd(self.vehicle.plant.body_rates())
        return wrap_angle(yaw), pitch, roll, rates

    def _send_attitude(self):
        yaw, pitch, roll, w = self._attitude_ned()
        self.conn.mav.attitude_send(self._times()[1], roll, pitch, yaw, *w)

    def _send_attitude_quaternion(self):
        q = frames.attitude_nwu_to_ned_quaternion(self.vehicle.plant.x[3:6])
        w = self._attitude_ned()[3]
        self.conn.mav.attitude_quaternion_send(self._times()[1], *q, *w)

    def _send_odometry(self):
        x = self.vehicle.plant.x
        p = frames.vec_nwu_to_ned(x[0:3])
        q = frames.attitude_nwu_to_ned_quaternion(x[3:6])
        vb = frames.velocity_nwu_to_body_frd(x[3:6], x[6:9])
        w = self._attitude_ned()[3]
        unknown = [math.nan] + [0.0] * 20
        self.conn.mav.odometry_send(self._times()[0], mavlink.MAV_FRAME_LOCAL_NED,
                                    mavlink.MAV_FRAME_BODY_FRD, *p, list(q), *vb, *w,
                                    unknown, unknown, 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

    def _send_extended_sys_state(self):
        landed = (mavlink.MAV_LANDED_STATE_ON_GROUND if self.vehicle.plant.on_ground
                  else mavlink.MAV_LANDED_STATE_IN_AIR)
        self.conn.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def _send_sys_status(self):
        errors = min(self.counters["garbage"] + self.counters["nan"], 0xFFFF)
        # health also says "no geofence breach" (there is no fence): GCSs such as MAVProxy
        # otherwise announce a breach
        health = _SYS_SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE
        self.conn.mav.sys_status_send(_SYS_SENSORS, _SYS_SENSORS, health, 0, 0xFFFF, -1, -1,
                                      0, errors, 0, 0, 0, 0)

    def _send_autopilot_version(self):
        self.conn.mav.autopilot_version_send(_CAPABILITIES, 0x01000000, 0, 0, 0, [0] * 8, [0] * 8,
                                             [0] * 8, 0, 0, self.system_id)

    def _announce(self, events: list[Event]):
        for ev in events:
            if ev.kind == "collision":
                self.counters["collision_reports"] += 1
                self.conn.mav.collision_send(mavlink.MAV_COLLISION_SRC_ADSB, ev.obstacle,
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
        self.conn.mav.statustext_send(severity, text.encode()[:50], self._status_id, 0)

    # -- ground truth ------------------------------------------------------------------------
    def truth(self) -> dict:
        v, p = self.vehicle, self.vehicle.plant
        sig = self.conn.mav.signing
        counters = {**{k: 0 for k in ("garbage", "wrong_target", "nan", "invalid", "unsigned",
                                      "bad_signature", "rejected_source", "ignored",
                                      "handler_errors", "lag_resyncs", "commands")},
                    **self.counters, **v.counters}
        if self.signed:
            counters["signing_rejects"] = sig.reject_count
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
    "SET_ACTUATOR_CONTROL_TARGET": SitlServer._on_actuator_target,
}

_COMMANDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: SitlServer._cmd_arm_disarm,
    mavlink.MAV_CMD_DO_SET_MODE: SitlServer._cmd_set_mode,
    mavlink.MAV_CMD_NAV_LAND: SitlServer._cmd_land,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: SitlServer._cmd_set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: SitlServer._cmd_get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: SitlServer._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: SitlServer._cmd_request_autopilot_version,
}

_SENDERS = {
    "LOCAL_POSITION_NED": SitlServer._send_local_position,
    "ATTITUDE": SitlServer._send_attitude,
    "ATTITUDE_QUATERNION": SitlServer._send_attitude_quaternion,
    "ODOMETRY": SitlServer._send_odometry,
    "EXTENDED_SYS_STATE": SitlServer._send_extended_sys_state,
    "SYS_STATUS": SitlServer._send_sys_status,
}
