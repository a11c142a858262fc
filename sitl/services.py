"""The SITL's small MAVLink services: parameters, an always-empty mission, TIMESYNC.

Each handler takes (server, msg). They answer as PX4 does:
- PARAM_REQUEST_LIST: every parameter as PARAM_VALUE (index, count); PARAM_REQUEST_READ by name
  (index -1) or index; PARAM_SET stores (clamped to the parameter's range) and echoes PARAM_VALUE.
  INT32 values travel bytewise. An unknown name gets STATUSTEXT "[pm] unknown param: NAME".
- MISSION_REQUEST_LIST (any mission type): MISSION_COUNT 0, so a GCS stops asking. An upload
  (MISSION_COUNT > 0) is refused with MISSION_ACK UNSUPPORTED; clearing is ACCEPTED.
- TIMESYNC with tc1 = 0: answered with tc1 = the vehicle's time (sim time, ns) and ts1 echoed.
"""
from __future__ import annotations

import math

from twdrone_mav.link.encoding import param_from_wire, param_name, param_to_wire


def _targets_me(server, msg) -> bool:
    return server._for_me(msg)


def send_param(server, name: str) -> None:
    params = server.vehicle.params
    sp = params.spec(name)
    # PX4: INT32 bytewise; ArduPilot: every type C-cast into the float (sitl/ardupilot.py)
    value = param_to_wire(params[name], sp.kind) if server.vehicle.ap is None else float(params[name])
    server.mav.param_value_send(name.encode(), value, sp.kind, len(params), params.index[name])


def on_param_request_list(server, msg):
    if _targets_me(server, msg):
        for sp in server.vehicle.params.specs:
            send_param(server, sp.name)


def on_param_request_read(server, msg):
    if not _targets_me(server, msg):
        return
    params = server.vehicle.params
    if msg.param_index >= 0:
        if msg.param_index < len(params):
            send_param(server, params.specs[msg.param_index].name)
        return
    name = param_name(msg.param_id)
    if params.spec(name) is None:
        if server.vehicle.ap is None:   # ArduPilot does not answer
            server.statustext(server.mavlink.MAV_SEVERITY_INFO, f"[pm] unknown param: {name}")
        return
    send_param(server, name)


def on_param_set(server, msg):
    if not _targets_me(server, msg):
        return
    name = param_name(msg.param_id)
    params = server.vehicle.params
    if server.vehicle.ap is not None:
        _ardupilot_param_set(server, msg, name)
        return
    if params.spec(name) is None:
        server.statustext(server.mavlink.MAV_SEVERITY_INFO, f"[pm] unknown param: {name}")
        return
    try:
        params.set(name, param_from_wire(msg.param_value, msg.param_type))
    except ValueError:
        server.counters["nan"] += 1
    server.counters["param_sets"] += 1
    server.apply_param(name)
    send_param(server, name)   # the echo, also for a rejected or clamped value


def _ardupilot_param_set(server, msg, name):
    """GCS_MAVLINK::handle_param_set: an unknown name or a non-finite value is dropped without a
    word; a read-only one gets "Param write denied (NAME)" and its value; else stored (the value
    is the float, C-cast) and echoed."""
    from .ardupilot import READ_ONLY
    params, value = server.vehicle.params, float(msg.param_value)
    if params.spec(name) is None or not math.isfinite(value):
        server.counters["param_sets_dropped"] += 1
        return
    if name in READ_ONLY:
        server.statustext(server.mavlink.MAV_SEVERITY_WARNING, f"Param write denied ({name})")
        send_param(server, name)
        return
    params.set(name, value)
    server.counters["param_sets"] += 1
    server.apply_param(name)
    send_param(server, name)


def on_mission_request_list(server, msg):
    if _targets_me(server, msg):
        server.mav.mission_count_send(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                      getattr(msg, "mission_type", 0))


def on_mission_count(server, msg):
    if _targets_me(server, msg):
        m = server.mavlink
        result = m.MAV_MISSION_ACCEPTED if msg.count == 0 else m.MAV_MISSION_UNSUPPORTED
        server.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                    getattr(msg, "mission_type", 0))


def on_mission_clear_all(server, msg):
    if _targets_me(server, msg):
        server.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(),
                                    server.mavlink.MAV_MISSION_ACCEPTED, getattr(msg, "mission_type", 0))


def on_timesync(server, msg):
    if msg.tc1 == 0:   # a request (a reply carries our time in tc1)
        server.counters["timesync"] += 1
        server.mav.timesync_send(int(round(server.vehicle.plant.t * 1e9)), msg.ts1)


HANDLERS = {
    "PARAM_REQUEST_LIST": on_param_request_list,
    "PARAM_REQUEST_READ": on_param_request_read,
    "PARAM_SET": on_param_set,
    "MISSION_REQUEST_LIST": on_mission_request_list,
    "MISSION_COUNT": on_mission_count,
    "MISSION_CLEAR_ALL": on_mission_clear_all,
    "TIMESYNC": on_timesync,
}
