"""The server's side of the ArduPilot personality (sitl.autopilot = "ardupilot"; the vehicle's
side and the tables: sitl/ardupilot.py): ArduCopter's commands and their COMMAND_ACKs, its stream
groups (SR0_*, REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL without ODOMETRY), its BATTERY_STATUS,
EKF_STATUS_REPORT and AUTOPILOT_VERSION, and SET_ATTITUDE_TARGET as GCS_MAVLINK_Copter reads it.
A mixin on SitlServer; each handler is used only where `self.vehicle.ap` is set."""
from __future__ import annotations

import math

import numpy as np

from twdrone_mav.model import frames

from .ardupilot import (ARMING_TEXT, COPTER_VERSION, DISARMING_TEXT, GUIDED, GUIDED_OPTION_THRUST,
                        LAND, PREARM_DISPLAY_S, specs)
from .mav2 import mavlink
from .modes import Mode
from .vehicle_io import AttitudeSetpoint, Result

# the messages of each SRn_ stream group this SITL sends (ArduCopter's GCS_Mavlink.cpp lists more)
STREAM_GROUPS = {"EXT_STAT": ("SYS_STATUS",), "POSITION": ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
                 "RC_CHAN": ("RC_CHANNELS",),   # (and SERVO_OUTPUT_RAW, not sent here)
                 "EXTRA1": ("ATTITUDE",), "EXTRA3": ("SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT")}
# REQUEST_DATA_STREAM's MAV_DATA_STREAM -> SRn_ group
DATA_STREAMS = {mavlink.MAV_DATA_STREAM_RAW_SENSORS: "RAW_SENS",
                mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: "EXT_STAT",
                mavlink.MAV_DATA_STREAM_RC_CHANNELS: "RC_CHAN",
                mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: "RAW_CTRL",
                mavlink.MAV_DATA_STREAM_POSITION: "POSITION", mavlink.MAV_DATA_STREAM_EXTRA1: "EXTRA1",
                mavlink.MAV_DATA_STREAM_EXTRA2: "EXTRA2", mavlink.MAV_DATA_STREAM_EXTRA3: "EXTRA3"}
# (RC_CHANNELS first: a lockstep companion has it before its state is complete)
SIM_STREAMS = ("RC_CHANNELS", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE",
               "ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE")
WALL_STREAMS = ("SYS_STATUS", "SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT", "HOME_POSITION")
LOCKSTEP_ALWAYS = ("EXTENDED_SYS_STATE",)   # in every lockstep set (the companion never asks for it there)
_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                 | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
                 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)   # (no FTP here)
_EKF_OK = (mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
           | mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_POS_VERT_ABS
           | mavlink.EKF_PRED_POS_HORIZ_REL | mavlink.EKF_PRED_POS_HORIZ_ABS)


def stream_defaults(cfg) -> tuple[dict, dict]:
    """(sim-time, wall-time) {message: interval s or None} from the SR0_ defaults."""
    rates = {sp.name[4:]: sp.default for sp in specs(cfg) if sp.name.startswith("SR0_")}
    group_of = {msg: g for g, msgs in STREAM_GROUPS.items() for msg in msgs}

    def interval(name):
        rate = rates.get(group_of.get(name, ""), 0.0)
        return 1.0 / rate if rate > 0 else None
    return {n: interval(n) for n in SIM_STREAMS}, {n: interval(n) for n in WALL_STREAMS}


class ArduPilotService:
    """SitlServer's ArduPilot handlers (a mixin; used where self.vehicle.ap is set)."""

    def _ap_streams(self, name):
        return self.sim_streams if name in self.sim_streams.interval else self.wall_streams

    def _ap_set_group(self, group: str, rate: float) -> None:
        """An SRn_ group's rate (Hz, 0: off) for each of its messages (a per-message interval set
        with SET_MESSAGE_INTERVAL is replaced, as ArduPilot's stream buckets do)."""
        for name in STREAM_GROUPS.get(group, ()):
            if name == "BATTERY_STATUS" and self.vehicle.battery is None:
                continue
            streams = self._ap_streams(name)
            interval = 1.0 / rate if rate > 0 else None
            streams.defaults[name] = interval
            streams.set_interval(name, None if interval is None else max(interval, self.dt))

    def _ap_apply_param(self, name: str) -> None:
        if self.vehicle.log is not None:   # ArduPilot logs each change as a PARM
            p = self.vehicle.params
            self.vehicle.log.param(self.vehicle.plant.t, name, p[name], p.spec(name).default)
        if name.startswith("SR0_"):
            self._ap_set_group(name[4:], self.vehicle.params[name])

    def _on_request_data_stream(self, msg):
        """REQUEST_DATA_STREAM (GCS_MAVLINK::handle_request_data_stream): a stream group's rate,
        all of them for MAV_DATA_STREAM_ALL; stop_start 0 stops it. PX4 ignores the message."""
        if self.vehicle.ap is None:
            self.counters["ignored"] += 1
            return
        if not self._for_me(msg):
            return
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        groups = (list(DATA_STREAMS.values()) if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                  else [DATA_STREAMS.get(msg.req_stream_id)])
        for group in filter(None, groups):
            self.vehicle.params.set(f"SR0_{group}", rate)
            self._ap_set_group(group, rate)

    def _ap_prearm(self, now: float) -> None:
        """AP_Arming::update: while disarmed, a failing check is said as "PreArm: ..." when it
        starts failing and every PREARM_DISPLAY_S s after."""
        v = self.vehicle
        reason = None if v.armed else v.ap.arming_failure(v)
        if reason is not None and (not self._prearm_failing or now - self._prearm_said >= PREARM_DISPLAY_S):
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {reason}")
            self._prearm_said = now
        self._prearm_failing = reason is not None

    # -- commands: (result, follow-up) as CommandService's handlers
    def _ap_text(self, text, severity=mavlink.MAV_SEVERITY_WARNING):
        if text:
            self.statustext(severity, text)

    def _ap_cmd_arm_disarm(self, p):
        v = self.vehicle
        if p[0] == 1.0:
            was = v.armed
            result = v.arm(self.clock(), force=p[1] == 2989.0 or p[1] == 21196.0)
            said = result == Result.ACCEPTED and not was
            return result, (lambda: self.statustext(mavlink.MAV_SEVERITY_INFO, ARMING_TEXT)) if said else None
        if p[0] == 0.0:
            was = v.armed
            result = v.disarm(force=p[1] == 21196.0)
            said = result == Result.ACCEPTED and was
            return result, (lambda: self.statustext(mavlink.MAV_SEVERITY_INFO, DISARMING_TEXT)) if said else None
        return Result.UNSUPPORTED, None

    def _ap_cmd_set_mode(self, p):
        if not all(math.isfinite(c) for c in p[:2]):
            return Result.DENIED, None
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Result.DENIED, None
        self._ap_log_gcs_mode()
        result, text = self.vehicle.ap.set_mode(self.vehicle, int(p[1]), self.clock())
        self._ap_text(text)
        return result, None

    def _ap_log_gcs_mode(self):
        if self.vehicle.log is not None:   # the log's MODE says why: a GCS's command
            self.vehicle.log.commanded_mode()

    def _ap_mode_command(self, number):
        self._ap_log_gcs_mode()
        result, text = self.vehicle.ap.set_mode(self.vehicle, number, self.clock())
        self._ap_text(text)
        return result, None

    def _ap_cmd_land(self, p):
        return self._ap_mode_command(LAND)

    def _ap_cmd_return(self, p):
        return self._ap_mode_command(6)

    def _ap_cmd_takeoff(self, p):
        """GUIDED's user takeoff (Mode::do_user_takeoff): armed, landed, param7 m above home."""
        v, alt = self.vehicle, p[6]
        if (not v.armed or not v.plant.on_ground or v.ap.custom_mode(v) != GUIDED
                or not math.isfinite(alt) or alt <= 0.0):
            return Result.FAILED, None
        v._takeoff_alt = v.home[2] + alt
        v._enter(Mode.AUTO_TAKEOFF)
        return Result.ACCEPTED, None

    def _ap_cmd_run_prearm_checks(self, p):
        v = self.vehicle
        if v.armed:
            return Result.TEMPORARILY_REJECTED, None
        reason = v.ap.arming_failure(v)
        if reason is None:
            return Result.ACCEPTED, None
        return Result.ACCEPTED, lambda: self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {reason}")

    def _ap_cmd_set_message_interval(self, p):
        """GCS_MAVLINK::set_message_interval: -1 off, 0 the stream group's rate; a message
        ArduPilot has no ap_message for (ODOMETRY) is refused with its STATUSTEXT."""
        if not math.isfinite(p[0]) or not math.isfinite(p[1]):
            return Result.FAILED, None
        msg_id, us = int(p[0]), int(p[1])
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat_interval(max(us, 0))
        name = self._stream_name(msg_id)
        if name is None:
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"No ap_message for mavlink id ({msg_id})")
            return Result.FAILED, None
        streams = self._ap_streams(name)
        if us == 0:
            if streams.defaults[name] is None:
                return Result.FAILED, None
            streams.set_interval(name, streams.defaults[name])
        elif us == -1:
            streams.set_interval(name, None)
        else:
            streams.set_interval(name, max(min(us, 60_000_000) * 1e-6, self.dt))
        return Result.ACCEPTED, None

    def _ap_cmd_get_message_interval(self, p):
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        name = self._stream_name(msg_id)
        if name is None:
            return Result.FAILED, lambda: self.mav.message_interval_send(max(msg_id, 0), 0)
        interval = self._ap_streams(name).interval[name]
        us = -1 if interval is None else int(round(interval * 1e6))
        return Result.ACCEPTED, lambda: self.mav.message_interval_send(msg_id, us)

    def _ap_cmd_request_message(self, p):
        name = self._requestable_name(p[0])
        if name is None:
            return Result.FAILED, None
        return Result.ACCEPTED, lambda: self._send_named(name)

    # -- telemetry
    def _ap_send_battery_status(self):
        """AP_BattMonitor's BATTERY_STATUS without cell monitoring: the pack voltage in the first
        cell, UINT16_MAX in the others; charge_state from BATT_LOW_* / BATT_CRT_*."""
        bat, params = self.vehicle.battery, self.vehicle.params
        if bat is None:
            return
        mv = min(int(round(bat.voltage * 1000)), 0xFFFE)
        cells = [mv] + [0xFFFF] * 9
        left_mah = params["BATT_CAPACITY"] - bat.charge_c / 3.6
        state = mavlink.MAV_BATTERY_CHARGE_STATE_OK
        if ((params["BATT_CRT_VOLT"] > 0 and bat.voltage < params["BATT_CRT_VOLT"])
                or (params["BATT_CRT_MAH"] > 0 and left_mah < params["BATT_CRT_MAH"])):
            state = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif ((params["BATT_LOW_VOLT"] > 0 and bat.voltage < params["BATT_LOW_VOLT"])
              or (params["BATT_LOW_MAH"] > 0 and left_mah < params["BATT_LOW_MAH"])):
            state = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
        self.mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                     0x7FFF, cells, min(int(round(bat.current * 100)), 0x7FFF),
                                     int(round(bat.charge_c / 3.6)), int(round(bat.energy_j / 100.0)),
                                     int(round(bat.soc * 100)), 0, state)

    def _ap_send_rc_channels(self):
        """GCS_MAVLINK::send_rc_channels: the RC input (sitl/ardupilot_rc.py)."""
        self.vehicle.faults.rc.send(self.mav, self._times()[1])

    def _ap_send_ekf_status(self):
        ok = self.vehicle.faults.estimator_ok
        flags, var = (_EKF_OK, 0.02) if ok else (0, 1.0)
        self.mav.ekf_status_report_send(flags, var, var, var, var, 0.0)

    def _ap_send_autopilot_version(self):
        major, minor, patch = COPTER_VERSION
        version = major << 24 | minor << 16 | patch << 8 | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        self.mav.autopilot_version_send(_CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8,
                                        [0] * 8, 0, 0, self.system_id)

    def _ap_attitude_target(self, msg):
        """SET_ATTITUDE_TARGET as GCS_MAVLINK_Copter::handle_message_set_attitude_target reads it.
        Ignored outside GUIDED / GUIDED_NOGPS (in lockstep it still advances time: it is the
        clock's tick); an ignored thrust, a quaternion not of unit length or one or two body rates
        given make it invalid (ArduCopter re-initialises guided; here it is dropped, counted)."""
        v, ap = self.vehicle, self.vehicle.ap
        mask = msg.type_mask
        q = [float(c) for c in msg.q]
        rates = [float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate)]
        if not all(math.isfinite(c) for c in (*q, *rates, float(msg.thrust))):
            self.counters["nan"] += 1
            return
        if not ap.takes_attitude(v):
            self.counters["ignored"] += 1
            self._lockstep_advance(self.attitude_steps)
            return
        ignored = [bool(mask & (1 << i)) for i in range(3)]
        no_attitude = bool(mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        if (mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE or any(ignored) != all(ignored)
                or (not no_attitude and abs(sum(c * c for c in q) - 1.0) > 1e-3)
                or (no_attitude and all(ignored))):
            self.counters["invalid"] += 1
            self._lockstep_advance(self.attitude_steps)
            return
        prev = v.setpoint if isinstance(v.setpoint, AttitudeSetpoint) else None
        eta_d = (frames.attitude_ned_quaternion_to_nwu(q) if not no_attitude
                 else prev.eta_d if prev is not None else np.array([v.plant.x[3], 0.0, 0.0]))
        body = None if all(ignored) else frames.body_rates_frd_to_flu(rates)
        p = v.params
        if int(p["GUID_OPTIONS"]) & GUIDED_OPTION_THRUST:     # thrust as thrust, -1..1 (>= 0 here)
            thrust = frames.normalized_to_thrust(min(max(float(msg.thrust), 0.0), 1.0), v.plant.thrust_max)
            climb = math.nan
        else:                                                 # 0.5 holds, 1 / 0 at WPNAV_SPEED_UP / _DN
            t = min(max(float(msg.thrust), 0.0), 1.0)
            if t == 0.5:
                climb = 0.0
            elif t > 0.5:
                climb = (t - 0.5) * 2.0 * p["WPNAV_SPEED_UP"] / 100.0
            else:
                climb = -(0.5 - t) * 2.0 * p["WPNAV_SPEED_DN"] / 100.0
            thrust = 0.0
        v.set_attitude_target(eta_d, thrust, self.clock(), rates=body, attitude=not no_attitude, climb=climb)
        ap.guided_setpoint(v)
        self._lockstep_advance(self.attitude_steps)
