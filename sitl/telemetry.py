"""The SITL's telemetry: HEARTBEAT, the streams (sim-time and wall-time), STATUSTEXT and the
vehicle's events, each message built as PX4 sends it."""
from __future__ import annotations

import math
import time

from twdrone_mav.model import frames
from twdrone_mav.model.dynamics import wrap_angle

from .faults import STATE_STREAMS
from .mav2 import mavlink
from .modes import Mode
from .vehicle_io import HOME_LAT_LON_ALT, Event


HEARTBEAT_PERIOD = 1.0           # s, wall clock
SYS_STATUS_HZ = 2.0
EXTENDED_SYS_STATE_HZ = 5.0
PX4_VERSION = (1, 14, 0)         # what AUTOPILOT_VERSION reports (QGC warns below 1.14 / "old PX4")
EARTH_RADIUS = 6378137.0         # m, for HOME_POSITION's latitude/longitude

# Telemetry that follows sim time (real time: at its rate; lockstep: one set per advance), in
# the order of a lockstep set.
SIM_STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY",
               "EXTENDED_SYS_STATE")
BATTERY_STATUS_HZ = 1.0
WALL_STREAMS = ("SYS_STATUS", "HOME_POSITION", "SYSTEM_TIME", "BATTERY_STATUS")
WALL_DEFAULTS = {"SYS_STATUS": 1.0 / SYS_STATUS_HZ, "HOME_POSITION": 2.0, "SYSTEM_TIME": 1.0,
                 "BATTERY_STATUS": 1.0 / BATTERY_STATUS_HZ}
STREAM_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in SIM_STREAMS + WALL_STREAMS}
REQUESTABLE_IDS = {**STREAM_IDS, "HEARTBEAT": mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                   "AUTOPILOT_VERSION": mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
_NAME_BY_ID = {v: k for k, v in REQUESTABLE_IDS.items()}


def message_ids(names) -> dict[str, int]:
    """{name: MAVLink message id} (a personality's streams: sitl/ardupilot.py)."""
    return {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in names}

_SYS_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS)
# the bits PX4 fills from its estimator's health (SYS_STATUS.hpp: attitude / local position estimate)
_ESTIMATOR = mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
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


_BATTERY = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY


def _battery_fields(bat):
    """(voltage mV, current cA, remaining %) as SYS_STATUS and BATTERY_STATUS carry them."""
    return (min(int(round(bat.voltage * 1000)), 0xFFFE), min(int(round(bat.current * 100)), 0x7FFF),
            int(round(bat.soc * 100)))


def _charge_state(soc, params):
    """MAV_BATTERY_CHARGE_STATE from PX4's BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR."""
    if soc <= params["BAT_EMERGEN_THR"]:
        return mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
    if soc <= params["BAT_CRIT_THR"]:
        return mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
    if soc <= params["BAT_LOW_THR"]:
        return mavlink.MAV_BATTERY_CHARGE_STATE_LOW
    return mavlink.MAV_BATTERY_CHARGE_STATE_OK


class TelemetryService:
    """SitlServer's senders (a mixin: `_SENDERS` in server.py names the streams)."""

    def _send_periodic(self, now):
        if now >= self._next_heartbeat:
            self.send_heartbeat()
            period = self.heartbeat_period
            nxt = self._next_heartbeat + period
            self._next_heartbeat = nxt if nxt > now else now + period
        for name in self.wall_streams.due(now):
            self._send_stream(name)

    def send_heartbeat(self):
        """PX4's HEARTBEAT: base_mode as its get_mavlink_navigation_mode() builds it (ArduCopter's:
        sitl/ardupilot.py)."""
        v = self.vehicle
        if v.ap is not None:
            self.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                    v.ap.base_mode(v), v.ap.custom_mode(v), v.ap.system_status(v))
            return
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        base |= _MANUAL_FLAGS if v.mode is Mode.MANUAL else _AUTO_FLAGS
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if v.faults.killed:   # PX4's HEARTBEAT.hpp: manual_lockdown overrides, armed or not
            status = mavlink.MAV_STATE_FLIGHT_TERMINATION
        elif v.crashed:
            status = mavlink.MAV_STATE_EMERGENCY
        elif v.failsafe:
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        self.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                base, v.mode.custom_mode, status)

    def _send_named(self, name):
        if name == "HEARTBEAT":
            self.send_heartbeat()
        elif name == "AUTOPILOT_VERSION":
            (self._send_autopilot_version if self.vehicle.ap is None else self._ap_send_autopilot_version)()
        else:
            self._send_stream(name)

    def _send_stream(self, name):
        if name in STATE_STREAMS and self.vehicle.faults.telemetry_withheld(self.vehicle.plant.t):
            self.counters["telemetry_withheld"] += 1   # a telemetry_freeze / _flap fault
            return
        _SENDERS[name](self)

    def _send_sensors(self):
        """The range ring's frame when one is due (OBSTACLE_DISTANCE; sitl/sensors.py), the
        depth camera's (over UDP, sitl/depth_link.py), then the rangefinder's reading
        (DISTANCE_SENSOR; sitl/rangefinder.py): what the sensors on the true body see of the
        true world, in this order each time."""
        p = self.vehicle.plant
        if self.depth is not None:
            self.depth.send_due(p)
        if self.ring is not None and self.ring.due(p.t):
            f = self.ring.frame(p.x, p.world_rows, p.t)
            self.mav.obstacle_distance_send(self._times()[0], mavlink.MAV_DISTANCE_SENSOR_LASER,
                                            f["distances"], f["increment"], f["min_distance"],
                                            f["max_distance"], f["increment_f"], f["angle_offset"],
                                            f["frame"])
            self.counters["sensor_frames"] += 1
        if self.rangefinder is not None and self.rangefinder.due(p.t):
            self.mav.distance_sensor_send(*self.rangefinder.reading(p.x, p.world_rows, p.t))
            self.counters["distance_readings_sent"] += 1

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

    def _home_lla(self):
        v = self.vehicle
        return HOME_LAT_LON_ALT if v.ap is None else v.ap.home_lla

    def _send_global_position(self):
        """GLOBAL_POSITION_INT: the local position from the origin (world 0) at the home
        location's latitude, longitude and altitude; relative_alt above home."""
        x = self.vehicle.plant.telemetry()[0]
        lat0, lon0, alt0 = self._home_lla()
        lat = lat0 + math.degrees(x[0] / EARTH_RADIUS)
        lon = lon0 - math.degrees(x[1] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        vel = frames.vec_nwu_to_ned(x[6:9])
        hdg = int(round(math.degrees(wrap_angle(-x[3])) * 100)) % 36000
        self.mav.global_position_int_send(
            self._times()[1], int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round((alt0 + x[2]) * 1000)), int(round((x[2] - self.vehicle.home[2]) * 1000)),
            *(int(round(c * 100)) for c in vel), hdg)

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
        if not self.vehicle.faults.estimator_ok:   # an estimator_bad fault
            health &= ~_ESTIMATOR
        if self.vehicle.armed or self.vehicle.can_arm(self.clock()):
            health |= _PREARM
        sensors = _SYS_SENSORS | _PREARM
        bat = self.vehicle.battery
        if bat is None:   # MAVLink's "unknown" for each battery field
            volts, amps, remaining = 0xFFFF, -1, -1
        else:             # PX4's units: mV, cA, %
            sensors |= _BATTERY
            health |= _BATTERY
            volts, amps, remaining = _battery_fields(bat)
        self.mav.sys_status_send(sensors, sensors, health, 0, volts, amps, remaining, 0, errors,
                                 0, 0, 0, 0)

    def _send_battery_status(self):
        bat = self.vehicle.battery
        if bat is None:
            return
        if self.vehicle.ap is not None:
            self._ap_send_battery_status()
            return
        mv, ca, remaining = _battery_fields(bat)
        cell = min(int(round(bat.cell_voltage() * 1000)), 0xFFFE)
        # PX4 reports an even split of the pack voltage when cells are not measured one by one
        cells = [cell] * min(bat.cells, 10) + [0xFFFF] * (10 - min(bat.cells, 10))
        self.mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                     0x7FFF, cells, ca, int(round(bat.charge_c / 3.6)),
                                     int(round(bat.energy_j / 100.0)), remaining, 0,
                                     _charge_state(bat.soc, self.vehicle.params))

    def _send_home_position(self):
        home = self.vehicle.home
        lat0, lon0, alt0 = self._home_lla()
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
            elif ev.kind == "crash" and self.vehicle.ap is not None:   # Copter's crash_check
                self.statustext(mavlink.MAV_SEVERITY_EMERGENCY, ev.text)
            elif ev.kind in ("failsafe", "kill", "refusal", "crash"):
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, ev.text)
            elif ev.kind == "status":   # a fault changed the vehicle's status: say so at once
                self.send_heartbeat()
                self._send_sys_status()
            else:
                self.statustext(mavlink.MAV_SEVERITY_INFO, ev.text)

    def statustext(self, severity, text):
        if self.vehicle.log is not None:   # ArduPilot logs each STATUSTEXT as a MSG
            self.vehicle.log.message(self.vehicle.plant.t, text)
        self._status_id = self._status_id % 0xFFFF + 1
        self.mav.statustext_send(severity, text.encode()[:50], self._status_id, 0)


_SENDERS = {
    "LOCAL_POSITION_NED": TelemetryService._send_local_position,
    "ATTITUDE": TelemetryService._send_attitude,
    "ATTITUDE_QUATERNION": TelemetryService._send_attitude_quaternion,
    "ODOMETRY": TelemetryService._send_odometry,
    "EXTENDED_SYS_STATE": TelemetryService._send_extended_sys_state,
    "SYS_STATUS": TelemetryService._send_sys_status,
    "HOME_POSITION": TelemetryService._send_home_position,
    "SYSTEM_TIME": TelemetryService._send_system_time,
    "BATTERY_STATUS": TelemetryService._send_battery_status,
    "GLOBAL_POSITION_INT": TelemetryService._send_global_position,
    "EKF_STATUS_REPORT": lambda self: self._ap_send_ekf_status(),
    "RC_CHANNELS": lambda self: self._ap_send_rc_channels(),
}
