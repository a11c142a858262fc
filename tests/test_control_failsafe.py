"""The autopilot's own failsafe is named as one (issue 31): PX4 leaves the companion's mode and
says HEARTBEAT system_status MAV_STATE_CRITICAL while it flies its failsafe (the SITL likewise:
sitl/telemetry.py send_heartbeat); that is neither the pilot nor a crash."""
from __future__ import annotations

from types import SimpleNamespace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twdrone_mav.control import decisions as d
from twdrone_mav.link.connection import Link, VehicleStatus
from twdrone_mav.link.dialect import dialect_for

LAND = (6 << 24) | (4 << 16)     # PX4 AUTO.LAND: sub mode LAND (6), main mode AUTO (4)
OFFBOARD = 6 << 16


def _status(system_status, armed=True, offboard=False, custom_mode=LAND, heartbeats=6):
    return VehicleStatus(heartbeats=heartbeats, t_heartbeat=0.0, armed=armed, base_mode=0,
                         custom_mode=custom_mode, system_status=system_status,
                         offboard=offboard, landed_state=0)


def test_a_mode_change_with_critical_is_the_autopilots_failsafe_not_the_pilot():
    name = dialect_for("px4").mode_name
    assert name(LAND) == "AUTO.LAND"
    assert d.takeover(_status(mavlink.MAV_STATE_CRITICAL), 5, name) == \
        "autopilot failsafe: mode AUTO.LAND (HEARTBEAT system_status CRITICAL)"
    # the same mode switched to by a pilot: the autopilot says it is just active
    assert d.takeover(_status(mavlink.MAV_STATE_ACTIVE), 5, name) == \
        "pilot took control: mode AUTO.LAND"
    # critical but still in the companion's mode: nothing taken
    assert d.takeover(_status(mavlink.MAV_STATE_CRITICAL, offboard=True, custom_mode=OFFBOARD),
                      5, name) is None
    # no HEARTBEAT since engaging: not yet known
    assert d.takeover(_status(mavlink.MAV_STATE_CRITICAL, heartbeats=5), 5, name) is None


def _crash_report(status, crash_text=None):
    link = SimpleNamespace(commands=SimpleNamespace(crash_text=crash_text),
                           vehicle_status=lambda: status)
    return Link.crash_report(link)


def test_critical_is_a_crash_only_when_disarmed_emergency_always():
    assert _crash_report(_status(mavlink.MAV_STATE_CRITICAL, armed=True)) is None   # the failsafe
    assert _crash_report(_status(mavlink.MAV_STATE_CRITICAL, armed=False)) == \
        "HEARTBEAT system_status MAV_STATE_CRITICAL"
    for armed in (True, False):
        assert _crash_report(_status(mavlink.MAV_STATE_EMERGENCY, armed=armed)) == \
            "HEARTBEAT system_status MAV_STATE_EMERGENCY"
    assert _crash_report(_status(mavlink.MAV_STATE_ACTIVE)) is None
    assert _crash_report(None) is None
    # the autopilot's STATUSTEXT says more than any state
    assert _crash_report(_status(mavlink.MAV_STATE_CRITICAL), "Crash: vehicle tipped over") == \
        "Crash: vehicle tipped over"
