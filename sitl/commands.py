"""The SITL's command service: COMMAND_LONG / COMMAND_INT / SET_MODE, executed on the vehicle and
acknowledged as PX4 does (a refusal's reason as STATUSTEXT first)."""
from __future__ import annotations

import math

from twdrone_mav.link.encoding import px4_mode_of

from .mav2 import mavlink
from .modes import Mode, not_available, px4_mode_name
from .telemetry import HEARTBEAT_PERIOD, SIM_STREAMS
from .vehicle_io import FORCE_DISARM_MAGIC, Result



class CommandService:
    """SitlServer's command handlers (a mixin: the dispatch table `_COMMANDS` in server.py names them)."""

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
        handler = (_COMMANDS if self.vehicle.ap is None else _AP_COMMANDS).get(command)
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

    def _cmd_run_prearm_checks(self, p):
        """PX4 runs its health and arming checks and says each failure as "Preflight Fail: ...";
        the checks of the vehicle itself, not those its mode or offboard stream would pass."""
        reason = self.vehicle.vehicle_refusal()
        if reason is None:
            return Result.ACCEPTED, None
        text = "Preflight Fail: " + reason.removeprefix("Arming denied: ")
        return Result.ACCEPTED, lambda: self.statustext(mavlink.MAV_SEVERITY_CRITICAL, text)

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
        if math.isfinite(p[0]) and int(p[0]) == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat_interval(p[1])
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

    def _heartbeat_interval(self, us):
        """HEARTBEAT's rate, as PX4 lets its streams be set: 0 the default (1 Hz), at most the
        plant rate; it is never turned off (-1 is refused)."""
        if not math.isfinite(us) or us < 0:
            return Result.DENIED, None
        self.heartbeat_period = HEARTBEAT_PERIOD if us == 0 else max(us * 1e-6, self.dt)
        self._next_heartbeat = min(self._next_heartbeat, self.clock() + self.heartbeat_period)
        return Result.ACCEPTED, None

    def _cmd_get_message_interval(self, p):
        name = self._stream_name(p[0])
        if name is None:
            return Result.DENIED, None
        streams = self.sim_streams if name in SIM_STREAMS else self.wall_streams
        interval = streams.interval[name]
        us = -1 if interval is None else int(round(interval * 1e6))
        return Result.ACCEPTED, lambda: self.mav.message_interval_send(self.stream_ids[name], us)

    def _cmd_request_message(self, p):
        name = self._requestable_name(p[0])
        if name is None:
            return Result.DENIED, None
        return Result.ACCEPTED, lambda: self._send_named(name)

    def _cmd_request_autopilot_version(self, p):
        return Result.ACCEPTED, lambda: self._send_named("AUTOPILOT_VERSION")

    def _cmd_get_home_position(self, p):
        return Result.ACCEPTED, self._send_home_position

    def _requestable_name(self, msg_id):
        if not math.isfinite(msg_id):
            return None
        return next((n for n, i in self.requestable.items() if i == int(msg_id)), None)

    def _stream_name(self, msg_id):
        """The stream of this personality with that message id (self.stream_ids), or None."""
        if not math.isfinite(msg_id):
            return None
        return next((n for n, i in self.stream_ids.items() if i == int(msg_id)), None)

    def _on_set_mode(self, msg):
        if msg.target_system not in (0, self.system_id):
            self.counters["wrong_target"] += 1
            return
        self.counters["commands"] += 1
        cm = msg.custom_mode
        self.vehicle.last_refusal = ""
        if self.vehicle.ap is not None:   # ArduPilot acks SET_MODE with command 11 (its message id)
            result, _ = self._ap_cmd_set_mode((msg.base_mode, cm))
            self.mav.command_ack_send(mavlink.MAVLINK_MSG_ID_SET_MODE, int(result), 0, 0,
                                      msg.get_srcSystem(), msg.get_srcComponent())
            return
        result = self._set_mode(msg.base_mode, *px4_mode_of(cm))
        self._refusal_text(result)
        self.mav.command_ack_send(mavlink.MAV_CMD_DO_SET_MODE, int(result), 0, 0,
                                  msg.get_srcSystem(), msg.get_srcComponent())


_COMMANDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: CommandService._cmd_arm_disarm,
    mavlink.MAV_CMD_DO_SET_MODE: CommandService._cmd_set_mode,
    mavlink.MAV_CMD_RUN_PREARM_CHECKS: CommandService._cmd_run_prearm_checks,
    mavlink.MAV_CMD_NAV_LAND: CommandService._cmd_land,
    mavlink.MAV_CMD_NAV_TAKEOFF: CommandService._cmd_takeoff,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: CommandService._cmd_return,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: CommandService._cmd_set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: CommandService._cmd_get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: CommandService._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: CommandService._cmd_request_autopilot_version,
    mavlink.MAV_CMD_GET_HOME_POSITION: CommandService._cmd_get_home_position,
}

# ArduCopter's (sitl.autopilot = "ardupilot"; sitl/ardupilot.py ArduPilotService)
_AP_COMMANDS = {
    **_COMMANDS,
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: lambda self, p: self._ap_cmd_arm_disarm(p),
    mavlink.MAV_CMD_DO_SET_MODE: lambda self, p: self._ap_cmd_set_mode(p),
    mavlink.MAV_CMD_RUN_PREARM_CHECKS: lambda self, p: self._ap_cmd_run_prearm_checks(p),
    mavlink.MAV_CMD_NAV_LAND: lambda self, p: self._ap_cmd_land(p),
    mavlink.MAV_CMD_NAV_TAKEOFF: lambda self, p: self._ap_cmd_takeoff(p),
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda self, p: self._ap_cmd_return(p),
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: lambda self, p: self._ap_cmd_set_message_interval(p),
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: lambda self, p: self._ap_cmd_get_message_interval(p),
    mavlink.MAV_CMD_REQUEST_MESSAGE: lambda self, p: self._ap_cmd_request_message(p),
}
