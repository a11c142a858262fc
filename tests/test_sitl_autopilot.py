"""The SITL as PX4 (issue 10), seen from plain pymavlink clients: parameters, missions, TIMESYNC,
Takeoff / Hold / Return / Land, offboard position and body-rate setpoints, PX4's auto-disarm and
the companion's answer to it, links (serial, TCP, routing between links) and bad link URLs.

Servers run in threads on free loopback ports. Anything that PX4 times on its own clock (the
auto-disarm timers, Takeoff) is checked in lockstep or on sim time, so no test waits 10 s.
"""
from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import twdrone_mav.sitl.server as server_mod  # MAVLink 2 before pymavlink is imported
from twdrone_mav.sitl import links
from twdrone_mav.sitl.modes import Mode
from twdrone_mav.sitl.vehicle import Vehicle
from twdrone_mav.sitl.vehicle_io import HOME_LAT_LON_ALT, RETURN_REACHED_M, Result
from twdrone_mav.model import frames
from twdrone_mav.link.dialect import ARDUPILOT_RULES, PX4_RULES
from twdrone_mav.link.params import check
from twdrone_mav.errors import LinkError, VehicleRefused
from twdrone_mav.settings import load_config

from helpers.mavlink_peers import QUICK, Client, Sitl, peers, udpout

mavlink = server_mod.mavlink
REPO = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "twdrone_mav.cli"]
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


# -- helpers ---------------------------------------------------------------------------------
def armed(hb):
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def int32(raw):
    return struct.unpack("<i", struct.pack("<f", raw))[0]


@pytest.fixture
def cfg():
    return load_config()


@pytest.fixture
def make():
    yield from peers(QUICK)


# -- parameters, missions, the small services ------------------------------------------------
def test_full_parameter_list_and_set_round_trip(cfg, make):
    s, c = make(cfg)
    c.conn.mav.param_request_list_send(1, 1)
    got = {}
    while (m := c.recv("PARAM_VALUE", 1.0)) is not None and len(got) < m.param_count:
        got[m.param_index] = m
    count = len(s.server.vehicle.params)
    assert sorted(got) == list(range(count)) and all(m.param_count == count for m in got.values())
    by_name = {m.param_id: m for m in got.values()}
    for name in ("COM_DISARM_LAND", "COM_DISARM_PRFLT", "COM_OF_LOSS_T", "MIS_TAKEOFF_ALT",
                 "RTL_RETURN_ALT", "SYS_HITL", "SITL_TELEM_HZ"):
        assert name in by_name
    assert by_name["COM_DISARM_LAND"].param_value == 2.0         # PX4's defaults
    assert by_name["COM_DISARM_PRFLT"].param_value == 10.0
    assert by_name["COM_OF_LOSS_T"].param_value == pytest.approx(cfg.sitl.setpoint_timeout)
    hitl = by_name["SYS_HITL"]                                     # INT32: bytewise, as PX4
    assert hitl.param_type == mavlink.MAV_PARAM_TYPE_INT32 and int32(hitl.param_value) == 0
    assert int32(by_name["MAV_SYS_ID"].param_value) == cfg.link.system_id
    # PARAM_SET echoes the stored value; PARAM_REQUEST_READ by name and by index agree.
    echo = c.param_set("COM_DISARM_PRFLT", -1.0)
    assert echo is not None and echo.param_value == -1.0
    assert s.server.vehicle.params["COM_DISARM_PRFLT"] == -1.0
    c.conn.mav.param_request_read_send(1, 1, b"COM_DISARM_PRFLT", -1)
    assert c.recv("PARAM_VALUE", 1.0, lambda m: m.param_id == "COM_DISARM_PRFLT").param_value == -1.0
    index = by_name["MIS_TAKEOFF_ALT"].param_index
    c.conn.mav.param_request_read_send(1, 1, b"", index)
    assert c.recv("PARAM_VALUE", 1.0).param_id == "MIS_TAKEOFF_ALT"
    # out of range is clamped; an INT32 set bytewise; a read-only one keeps its value
    assert c.param_set("COM_DISARM_LAND", 99.0).param_value == 20.0
    raw = struct.unpack("<f", struct.pack("<i", 7))[0]
    assert int32(c.param_set("SITL_ACCEPT_SYS", raw, mavlink.MAV_PARAM_TYPE_INT32).param_value) == 7
    assert s.server.accept_from == 7
    c.conn.mav.param_set_send(1, 1, b"SITL_ACCEPT_SYS", 0.0, mavlink.MAV_PARAM_TYPE_INT32)
    time.sleep(0.2)
    assert s.server.accept_from == 7       # only system 7 may talk now: this one was refused
    # an unknown name: PX4's STATUSTEXT, no PARAM_VALUE
    s.server.accept_from = 0
    c.drain()
    c.conn.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    assert c.recv("STATUSTEXT", 1.0, lambda m: "NO_SUCH_PARAM" in m.text) is not None


def test_mission_count_zero_timesync_home_version_and_prearm_bit(cfg, make):
    s, c = make(cfg)
    for mission_type in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                         mavlink.MAV_MISSION_TYPE_RALLY):
        c.conn.mav.mission_request_list_send(1, 1, mission_type)
        m = c.recv("MISSION_COUNT", 1.0, lambda m, t=mission_type: m.mission_type == t)
        assert m is not None and m.count == 0 and (m.target_system, m.target_component) == (255, 190)
    c.conn.mav.mission_count_send(1, 1, 3, 0)
    assert c.recv("MISSION_ACK", 1.0).type == mavlink.MAV_MISSION_UNSUPPORTED
    # TIMESYNC: tc1 is the vehicle's clock, ts1 our stamp echoed
    time.sleep(0.1)
    c.conn.mav.timesync_send(0, 123456789)
    ts = c.recv("TIMESYNC", 1.0, lambda m: m.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0
    assert c.recv("SYSTEM_TIME", 2.0).time_unix_usec > 1.6e15
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == 0
    home = c.recv("HOME_POSITION", 1.0)
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)              # the start point
    assert home.latitude == round(HOME_LAT_LON_ALT[0] * 1e7) and home.altitude == 488000
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    ver = c.recv("AUTOPILOT_VERSION", 1.0)
    assert ver.flight_sw_version >> 16 == (1 << 8 | 14)             # PX4 1.14
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET, mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT):
        assert ver.capabilities & cap
    assert not ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP   # a GCS would try it
    # pre-arm bit: set while armable (MAVSDK's is_armable), clear in Land (cannot arm there)
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert c.recv("SYS_STATUS", 2.0).onboard_control_sensors_health & prearm
    assert c.set_mode(Mode.AUTO_LAND) == Result.ACCEPTED
    c.drain()
    st = c.recv("SYS_STATUS", 2.0)
    assert st.onboard_control_sensors_present & prearm and not st.onboard_control_sensors_health & prearm
    # refusals: PX4's code and its reason as STATUSTEXT, before the ACK
    c.drain()
    c.conn.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    text = c.recv("STATUSTEXT", 1.0)
    ack = c.recv("COMMAND_ACK", 1.0, lambda m: m.command == ARM)
    assert ack.result == Result.TEMPORARILY_REJECTED and text.text == "Arming denied: not possible in Land mode"
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, 3, 0) == Result.TEMPORARILY_REJECTED
    assert any(m.text == "Switching to Position is currently not available" for m in c.seen
               if m.get_type() == "STATUSTEXT")


# -- modes -----------------------------------------------------------------------------------
def test_takeoff_reaches_its_altitude_and_holds_then_returns_and_lands(cfg, make):
    s, c = make(cfg)
    assert c.param_set("MIS_TAKEOFF_ALT", 1.2).param_value == pytest.approx(1.2)
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0
    hb = c.heartbeat(lambda m: m.custom_mode == Mode.AUTO_TAKEOFF.custom_mode)
    assert hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    assert c.command(ARM, 1) == Result.ACCEPTED
    assert c.recv("EXTENDED_SYS_STATE", 3.0, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF)
    assert c.heartbeat(lambda m: m.custom_mode == Mode.AUTO_LOITER.custom_mode and armed(m), 8.0)
    # Hold: stays at the takeoff altitude over the start point
    c.drain()
    z = [(m.x, m.y, -m.z) for m in (c.recv("LOCAL_POSITION_NED", 1.0) for _ in range(30))]
    c.drain()
    time.sleep(1.0)
    z += [(m.x, m.y, -m.z) for m in (c.recv("LOCAL_POSITION_NED", 1.0) for _ in range(30))]
    z = np.array(z)
    assert np.all(np.abs(z[:, 2] - 1.2) < 0.1) and np.all(np.abs(z[:, :2]) < 0.05), z[[0, -1]]
    assert s.server.vehicle.mode is Mode.AUTO_LOITER
    # Return: back to the start point (it is above it), descends (LANDING), disarms after landing
    assert c.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == 0
    assert c.recv("EXTENDED_SYS_STATE", 8.0, lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_LANDING)
    assert c.recv("STATUSTEXT", 15.0, lambda m: m.text == "Disarmed by landing") is not None
    truth = s.server.truth()
    climbed_to = truth["params"]["RTL_RETURN_ALT"] - RETURN_REACHED_M    # Return's climb came first
    assert truth["on_ground"] and not truth["armed"] and truth["max_altitude"] > climbed_to
    assert math.hypot(*truth["state"][0:2]) < 0.1


def test_takeoff_altitude_is_amsl_with_mis_takeoff_alt_as_minimum(cfg):
    v = Vehicle(cfg)
    v.params.set("MIS_TAKEOFF_ALT", 0.5)
    assert v.takeoff(HOME_LAT_LON_ALT[2] + 1.5, 0.0) is Result.ACCEPTED and v._takeoff_alt == 1.5
    assert v.takeoff(HOME_LAT_LON_ALT[2] + 0.1, 0.0) is Result.ACCEPTED and v._takeoff_alt == 0.5
    assert [e.text for e in v.update(0.0)] == ["Using minimum takeoff altitude: 0.50 m"]
    assert v.arm(0.0) is Result.ACCEPTED
    v.advance(4000)
    assert v.mode is Mode.AUTO_LOITER and abs(v.plant.x[2] - 0.5) < 0.05
    # Takeoff asked for as a mode (DO_SET_MODE 4/2) climbs to MIS_TAKEOFF_ALT, not to the last
    # NAV_TAKEOFF's altitude
    v.params.set("MIS_TAKEOFF_ALT", 1.0)
    assert v.request_mode(Mode.AUTO_TAKEOFF, 0.0) is Result.ACCEPTED and v._takeoff_alt == 1.0


def test_hold_on_the_ground_brakes_and_stays(cfg):
    v = Vehicle(cfg)
    v.plant.x[6] = 0.5                       # rolling forward at 0.5 m/s (heading 0: along x)
    v.set_attitude_target([0, 0, 0], 0.0, now=0.0)
    assert v.request_mode(Mode.OFFBOARD, 0.0) is Result.ACCEPTED and v.arm(0.0) is Result.ACCEPTED
    v.params.set("COM_DISARM_PRFLT", -1)
    assert v.request_mode(Mode.AUTO_LOITER, 0.0) is Result.ACCEPTED
    v.advance(6000)
    assert v.plant.on_ground and v.armed
    assert abs(v.plant.x[6]) < 0.02 and abs(v.plant.x[0]) < 0.3      # stopped near where Hold began


# -- offboard setpoints --------------------------------------------------------------------------
def _offboard_lockstep(c, send):
    assert c.heartbeat() is not None
    for _ in range(3):
        c.step(send)
    assert c.set_mode(Mode.OFFBOARD) == Result.ACCEPTED
    assert c.command(ARM, 1) == Result.ACCEPTED


def test_offboard_position_setpoint_is_reached(cfg, make):
    s, c = make(cfg, lockstep=True)
    goal_ned = (1.0, -0.5, -1.0)              # 1 m north, 0.5 m west... NED y = -0.5 is west
    _offboard_lockstep(c, lambda: c.position(goal_ned))
    for _ in range(600):                       # 12 s of sim time at most
        got = c.step(lambda: c.position(goal_ned))
        p = got["LOCAL_POSITION_NED"]
        err = math.dist((p.x, p.y, p.z), goal_ned)
        if err < 0.05 and math.hypot(p.vx, p.vy, p.vz) < 0.05:
            break
    else:
        pytest.fail(f"not reached: {(p.x, p.y, p.z)}")
    x = s.server.vehicle.plant.x
    assert np.allclose(x[0:3], frames.vec_ned_to_nwu(goal_ned), atol=0.05)
    # a velocity setpoint: climb at 0.4 m/s (NED vz = -0.4), position ignored
    vel_only = 0b0000_1101_1100_0111       # ignore x y z, accel, yaw rate; use vx vy vz and yaw
    for _ in range(100):
        got = c.step(lambda: c.position((0, 0, 0), mask=vel_only, vel=(0.0, 0.0, -0.4)))
    assert got["LOCAL_POSITION_NED"].vz == pytest.approx(-0.4, abs=0.03)
    assert abs(got["LOCAL_POSITION_NED"].vx) < 0.03


def test_offboard_body_rate_setpoint_turns_the_vehicle(cfg, make):
    s, c = make(cfg, lockstep=True)
    rate_only = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE   # MAVSDK's set_attitude_rate
    send = lambda: c.attitude(0.0, mask=rate_only, rates=(0.0, 0.0, 1.0))  # noqa: E731 yaw 1 rad/s (FRD)
    _offboard_lockstep(c, lambda: c.attitude(0.0))
    start = s.server.vehicle.plant.x[3]
    for _ in range(50):                        # 1 s of sim time
        got = c.step(send)
    yaw_ned = got["ATTITUDE"].yaw
    assert yaw_ned == pytest.approx(1.0 - 0.0, abs=0.1)           # 1 rad/s for 1 s, clockwise from above
    assert s.server.vehicle.plant.x[3] == pytest.approx(start - 1.0, abs=0.1)   # NWU yaw: the other way
    assert got["ATTITUDE"].yawspeed == pytest.approx(1.0, abs=0.1)


# -- PX4's auto-disarm ---------------------------------------------------------------------------
@pytest.mark.parametrize("prflt", [None, -1.0], ids=["default", "off"])
def test_auto_disarm_of_a_vehicle_that_never_takes_off(cfg, make, prflt):
    s, c = make(cfg, lockstep=True)
    if prflt is not None:
        assert c.param_set("COM_DISARM_PRFLT", prflt).param_value == prflt
    send = lambda: c.attitude(0.0)  # noqa: E731
    _offboard_lockstep(c, send)
    t_arm = s.server.vehicle.plant.t
    disarmed_at = None
    for _ in range(int(12.0 / cfg.planner.dt)):
        c.step(send)
        if not s.server.vehicle.armed:
            disarmed_at = s.server.vehicle.plant.t
            break
    if prflt is None:
        assert disarmed_at == pytest.approx(t_arm + 10.0, abs=cfg.planner.dt + 1e-9)
        texts = [m.text for m in c.seen if m.get_type() == "STATUSTEXT"]
        assert "Disarmed by auto preflight disarming" in texts
        assert c.heartbeat(lambda m: not armed(m)) is not None
    else:
        assert disarmed_at is None and s.server.vehicle.plant.t > t_arm + 11.9


@pytest.mark.parametrize("land", [2.0, -1.0], ids=["default", "off"])
def test_auto_disarm_after_landing(cfg, land):
    v = Vehicle(cfg)
    v.params.set("COM_DISARM_LAND", land)
    v.set_attitude_target([0, 0, 0], 0.7 * cfg.vehicle.thrust_max, now=0.0)
    v.request_mode(Mode.OFFBOARD, 0.0)
    v.arm(0.0)
    v.advance(400)
    assert not v.plant.on_ground and v.taken_off
    v.set_attitude_target([0, 0, 0], 0.0, now=0.0)
    for _ in range(3000):
        v.advance(1)
        if v.plant.on_ground:
            break
    t_down = v.plant.t
    events = v.advance(2500)                    # 2.5 s on the ground (driving, for this vehicle)
    if land > 0:
        assert [e.text for e in events] == ["Disarmed by landing"] and not v.armed
        assert v.counters["auto_disarms"] == 1
    else:
        assert v.armed and v.plant.t > t_down + 2.4


# -- the companion and PX4's parameters ----------------------------------------------------------
def test_px4_check_sets_or_refuses_naming_the_parameter():
    values = {"COM_DISARM_LAND": 2.0, "COM_DISARM_PRFLT": 10.0, "COM_OF_LOSS_T": 1.0}
    written = {}

    def write(name, value):
        written[name] = value
        values[name] = value
        return value

    with pytest.raises(VehicleRefused) as info:
        check(PX4_RULES, values.get, write, configure=False, who="vehicle 1")
    msg = str(info.value)
    assert "COM_DISARM_LAND = 2" in msg and "set COM_DISARM_LAND = -1" in msg
    assert "COM_DISARM_PRFLT = 10" in msg and "COM_OF_LOSS_T" not in msg and not written
    changed = check(PX4_RULES, values.get, write, configure=True, who="vehicle 1")
    assert written == {"COM_DISARM_LAND": -1.0, "COM_DISARM_PRFLT": -1.0} and len(changed) == 2
    values["COM_OF_LOSS_T"] = 5.0                # flies a dead companion's setpoint for 5 s
    with pytest.raises(VehicleRefused, match="COM_OF_LOSS_T = 5"):
        check(PX4_RULES, values.get, write, configure=False, who="vehicle 1")
    with pytest.raises(VehicleRefused, match="DISARM_DELAY could not be read"):
        check(ARDUPILOT_RULES, {}.get, write, configure=True, who="vehicle 1")


def test_twdrone_run_refuses_when_the_autopilot_would_disarm_it(cfg, tmp_path):
    s = Sitl(cfg)
    try:
        proc = subprocess.run([*CLI, "run", "--connect", udpout(s.port()), "--quiet",
                               "--out", str(tmp_path), "--set", "link.configure_autopilot=false"],
                              cwd=REPO, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 1, proc.stderr[-2000:]
        err = proc.stderr.strip().splitlines()[-1]
        assert err.startswith("VehicleRefused: refusing to arm vehicle 1"), err
        assert "set COM_DISARM_LAND = -1" in err and "set COM_DISARM_PRFLT = -1" in err
        assert "Traceback" not in proc.stderr
        assert s.server.vehicle.counters["arms"] == 0 and s.server.vehicle.params["COM_DISARM_LAND"] == 2.0
    finally:
        s.stop()


# -- links -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("url", ["udp:127.0.0.1:14550", "tcp:localhost:5760", "bogus", "/dev/tty:x",
                                 "udpout:127.0.0.1:0"])
def test_bad_listen_url_is_a_one_line_error(url):
    with pytest.raises(LinkError) as info:
        links.parse_listen(url)
    assert url in str(info.value) and "\n" not in str(info.value)
    proc = subprocess.run([sys.executable, "-m", "twdrone_mav.sitl", "--listen", url], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "udpin:HOST:PORT" in lines[0] and "tcpin:HOST:PORT" in lines[0], lines


def test_two_links_route_a_gcs_to_the_companion_and_back(cfg):
    s = Sitl(cfg, ["udpin:127.0.0.1:0", "udpin:127.0.0.1:0"])
    gcs = Client(udpout(s.port(0)), waits=QUICK, sysid=255, compid=190)
    companion = Client(udpout(s.port(1)), waits=QUICK, sysid=1, compid=191)
    try:
        time.sleep(0.2)
        gcs.beat()
        companion.beat()
        # broadcasts reach everyone: the companion's HEARTBEAT and STATUSTEXT reach the GCS
        companion.conn.mav.statustext_send(mavlink.MAV_SEVERITY_INFO, b"companion ready")
        assert gcs.recv("HEARTBEAT", 2.0, lambda m: (m.get_srcSystem(), m.get_srcComponent()) == (1, 191))
        assert gcs.recv("STATUSTEXT", 2.0, lambda m: m.text == "companion ready") is not None
        # a command for the companion (1, 191) goes to it, byte for byte, and its ACK comes back
        gcs.conn.mav.command_long_send(1, 191, mavlink.MAV_CMD_USER_1, 0, 1, 2, 3, 4, 5, 6, 7)
        cmd = companion.recv("COMMAND_LONG", 2.0, lambda m: m.command == mavlink.MAV_CMD_USER_1)
        assert cmd is not None and cmd.get_srcSystem() == 255 and cmd.param7 == 7
        companion.conn.mav.command_ack_send(mavlink.MAV_CMD_USER_1, 0, 0, 0, 255, 190)
        ack = gcs.recv("COMMAND_ACK", 2.0, lambda m: m.command == mavlink.MAV_CMD_USER_1)
        assert ack is not None and (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 191)
        # a command for the autopilot stays with it (the companion never sees it); the SITL answers
        companion.drain()
        assert gcs.command(ARM, 1) == Result.ACCEPTED
        time.sleep(0.2)
        assert not [m for m in companion.seen if m.get_type() == "COMMAND_LONG" and m.command == ARM]
        # the SITL's own messages go out on both links; unknown targets go nowhere
        assert companion.recv("HEARTBEAT", 2.0, lambda m: m.get_srcComponent() == 1 and armed(m))
        gcs.conn.mav.command_long_send(42, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        time.sleep(0.2)
        assert s.server.truth()["counters"]["unroutable"] >= 1
        assert s.server.truth()["counters"]["forwarded"] >= 3
    finally:
        gcs.close()
        companion.close()
        s.stop()


def test_udpout_and_tcpin_links(cfg):
    import socket
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # a GCS listening on a port,
    listener.bind(("127.0.0.1", 0))                                 # as QGC does on 14550
    listener.settimeout(3.0)
    gcs_port = listener.getsockname()[1]
    s = Sitl(cfg, [f"udpout:127.0.0.1:{gcs_port}", "tcpin:127.0.0.1:0"])
    try:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        data, addr = listener.recvfrom(4096)                        # the SITL talks first
        assert any(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(data) or [])
        tcp_port = s.server.ports[1].listen.getsockname()[1]
        c = Client(f"tcp:127.0.0.1:{tcp_port}", waits=QUICK)
        try:
            assert c.heartbeat() is not None
            assert c.command(ARM, 1) == Result.ACCEPTED
        finally:
            c.close()
    finally:
        listener.close()
        s.stop()


def _pty():
    import tty
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, os.ttyname(slave), slave


def test_serial_link_on_a_pty(cfg):
    master, path, slave = _pty()
    s = Sitl(cfg, [f"{path}:921600"])
    try:
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        mav.robust_parsing = True
        os.write(master, mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
        got, deadline = [], time.monotonic() + 3.0
        while time.monotonic() < deadline and not {"COMMAND_ACK", "HEARTBEAT"} <= {m.get_type() for m in got}:
            import select
            if select.select([master], [], [], 0.2)[0]:
                got += mav.parse_buffer(os.read(master, 4096)) or []   # a stream: split anywhere
        assert any(m.get_type() == "HEARTBEAT" for m in got)
        ack = [m for m in got if m.get_type() == "COMMAND_ACK"]
        assert ack and ack[0].result == Result.ACCEPTED and s.server.vehicle.armed
    finally:
        s.stop()
        os.close(master)
        os.close(slave)


def test_twdrone_sitl_and_run_over_serial_ptys(cfg, tmp_path):
    """`twdrone sitl --listen /dev/pts/A` and `twdrone run --connect /dev/pts/B`, the two ptys
    joined back to back (a null-modem cable): the companion connects, configures, arms and flies."""
    import select
    ma, path_a, sa = _pty()
    mb, path_b, sb = _pty()
    stop = threading.Event()

    def cable():
        while not stop.is_set():
            for src, dst in ((ma, mb), (mb, ma)):
                if select.select([src], [], [], 0.01)[0]:
                    try:
                        os.write(dst, os.read(src, 65536))
                    except OSError:
                        return

    threading.Thread(target=cable, daemon=True).start()
    sitl = subprocess.Popen([*CLI, "sitl", "--listen", f"{path_a}:921600", "--truth", str(tmp_path / "truth.json")],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = sitl.stdout.readline()
        assert f"listening on {path_a}:921600" in line, line + sitl.stderr.read()
        run = subprocess.run([*CLI, "run", "--connect", f"{path_b}:921600", "--quiet", "--out",
                              str(tmp_path / "run"), "--set", "scenario.duration=2"],
                             cwd=REPO, capture_output=True, text=True, timeout=240)
        assert run.returncode == 0, run.stderr[-3000:]
        assert "autopilot parameter COM_DISARM_LAND 2 -> -1" in run.stderr
        import json
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        # the mission's 100 cycles, then the companion's own set-down (control/set_down.py)
        assert summary["set_down"]["settled"], summary["set_down"]
        assert summary["cycles"] == 100 + summary["set_down"]["cycles"] and summary["stop"]["disarmed"], \
            summary["stop"]
        assert summary["link"].get("rx", 0) > 100
    finally:
        stop.set()
        sitl.terminate()
        sitl.wait(timeout=10)
        for fd in (ma, sa, mb, sb):
            os.close(fd)


def test_twdrone_sim_configures_the_autopilot_and_refuses_without(tmp_path):
    """`twdrone sim` runs against PX4's auto-disarm: it sets the parameters itself (the default for
    the bundled SITL); told not to, it refuses to arm instead of being disarmed mid-run."""
    ok = subprocess.run([*CLI, "sim", "--out", str(tmp_path / "on"), "--quiet", "--no-plots",
                         "--set", "scenario.duration=1"], cwd=REPO, capture_output=True, text=True,
                        timeout=300)
    assert ok.returncode == 0, ok.stderr[-2000:]
    assert "autopilot parameter COM_DISARM_PRFLT 10 -> -1" in ok.stderr
    import json
    truth = json.loads((tmp_path / "on" / "sitl_truth.json").read_text())
    # set for the run, put back at its end (issue 31), and the vehicle never auto-disarmed mid-run
    restored = {r["name"]: r for r in json.loads((tmp_path / "on" / "summary.json").read_text())[
        "params_restored"]}
    assert restored["COM_DISARM_LAND"]["set"] == -1.0 and restored["COM_DISARM_PRFLT"]["set"] == -1.0
    assert all(r["restored"] for r in restored.values())
    assert truth["params"]["COM_DISARM_LAND"] == 2.0 and truth["params"]["COM_DISARM_PRFLT"] == 10.0
    assert truth["armed"] and truth["counters"]["auto_disarms"] == 0
    off = subprocess.run([*CLI, "sim", "--out", str(tmp_path / "off"), "--quiet", "--no-plots",
                          "--set", "scenario.duration=1", "--set", "link.configure_autopilot=false"],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert off.returncode == 1 and "COM_DISARM_PRFLT = 10" in off.stderr, off.stderr[-2000:]
