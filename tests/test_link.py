"""The companion link against a tiny scripted fake vehicle on a loopback UDP port (no SITL)."""
from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twdrone_mav.model import frames
from twdrone_mav.errors import LinkError, LinkTimeout, VehicleRefused
from twdrone_mav.link.connection import Link, parse_connection
from twdrone_mav.model.dynamics import phi_matrix
from twdrone_mav.settings import LinkConfig
from twdrone_mav.settings import VehicleConfig as Vehicle
from twdrone_mav.link.signing import SigningKeyError, load_signing_key

from helpers.polling import wait_until
from helpers.ports import free_tcp_port

VEHICLE = Vehicle(m=0.938, J=(0.00933, 0.00285, 0.0113), d=0.28, l=0.35, e=0.1)
KEY_HEX = "00112233445566778899aabbccddeeff" * 2
PX4_OFFBOARD = 6 << 16


class FakeVehicle:
    """A scripted vehicle: UDP server on 127.0.0.1, system 1 component 1, MAVLink 2.

    results: command id -> list of MAV_RESULTs to answer with, in order ('drop' = no answer);
    commands not listed are ACCEPTED. Everything received is kept in .received.
    """

    def __init__(self, key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.mav = self._mav(1, 1, key)
        self.parser = self._mav(1, 1, key)
        self.peer = None
        self.received = []
        self.results: dict[int, list] = {}
        self.armed = False
        self.custom_mode = 0
        self.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
        self.on_land = None
        self.on_mode = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @staticmethod
    def _mav(sysid, compid, key=None):
        m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        m.robust_parsing = True
        if key is not None:
            m.signing.secret_key = key
            m.signing.sign_outgoing = True
            m.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        return m

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()

    def url(self):
        return f"udpout:127.0.0.1:{self.port}"

    def send(self, msg, mav=None):
        assert wait_until(lambda: self.peer is not None), "the link never sent anything"
        self.send_raw(msg.pack(mav or self.mav))

    def send_raw(self, data: bytes):
        self.sock.sendto(bytes(data), self.peer)

    def heartbeat(self, mav=None):
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                            self.custom_mode, mavlink.MAV_STATE_STANDBY), mav)

    def of_type(self, name):
        return [m for m in self.received if m.get_type() == name]

    def _run(self):
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
            except (socket.timeout, OSError):
                continue
            self.peer = addr
            for m in self.parser.parse_buffer(data) or ():
                self.received.append(m)
                if m.get_type() == "COMMAND_LONG":
                    self._answer(m)

    def _answer(self, m):
        script = self.results.get(m.command)
        result = script.pop(0) if script else mavlink.MAV_RESULT_ACCEPTED
        if result == "drop":
            return
        if isinstance(result, tuple) and result[0] == "in_progress":
            # ("in_progress", total s, every s): progress updates, the final ACCEPTED after total
            _, total, every = result
            for k in range(int(total / every) + 1):
                threading.Timer(k * every, self.send, (self.mav.command_ack_encode(
                    m.command, mavlink.MAV_RESULT_IN_PROGRESS, 10 * k, 0, m.get_srcSystem(),
                    m.get_srcComponent()),)).start()
            threading.Timer(total, self._accept, (m,)).start()
            return
        self._accept(m, result)

    def _accept(self, m, result=mavlink.MAV_RESULT_ACCEPTED):
        if result == mavlink.MAV_RESULT_ACCEPTED:
            if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = m.param1 == 1
            elif m.command == mavlink.MAV_CMD_DO_SET_MODE:
                self.custom_mode = int(m.param2) << 16 | int(m.param3) << 24
                if self.on_mode:
                    self.on_mode(int(m.param2))
            elif m.command == mavlink.MAV_CMD_NAV_LAND and self.on_land:
                self.on_land()
        if result == mavlink.MAV_RESULT_DENIED:
            self.send(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL,
                                                         b"Arming denied: not in a good mood"))
        self.send(self.mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(),
                                              m.get_srcComponent()))
        self.heartbeat()
        self.send(self.mav.extended_sys_state_encode(0, self.landed_state))

    # telemetry helpers (NED/FRD, as a vehicle sends them)
    def lpn(self, t_ms, p, v, mav=None):
        self.send(self.mav.local_position_ned_encode(t_ms, *p, *v), mav)

    def attitude(self, t_ms, ypr, pqr, mav=None):
        yaw, pitch, roll = ypr
        self.send(self.mav.attitude_encode(t_ms, roll, pitch, yaw, *pqr), mav)


@pytest.fixture
def fake():
    v = FakeVehicle()
    yield v
    v.close()


def make_link(url, **kw):
    cfg = LinkConfig(connection=url, heartbeat_timeout=2.0, telemetry_timeout=1.0, **kw)
    return Link(cfg, VEHICLE)


@pytest.fixture
def link(fake):
    with make_link(fake.url()) as lk:
        assert wait_until(lambda: fake.peer is not None)
        fake.heartbeat()
        lk.wait_heartbeat()
        yield lk


# ------------------------------------------------------------------ URLs

@pytest.mark.parametrize("url, kind, device, baud", [
    ("udpin:0.0.0.0:14540", "udpin", "udpin:0.0.0.0:14540", None),
    ("udpout:127.0.0.1:14540", "udpout", "udpout:127.0.0.1:14540", None),
    ("tcp:localhost:5760", "tcp", "tcp:localhost:5760", None),
    ("tcpin:0.0.0.0:5760", "tcpin", "tcpin:0.0.0.0:5760", None),
    ("/dev/ttyACM0:921600", "serial", "/dev/ttyACM0", 921600),
    ("/dev/ttyUSB0", "serial", "/dev/ttyUSB0", 57600),
    ("COM3:115200", "serial", "COM3", 115200),
])
def test_parse_connection_accepts(url, kind, device, baud):
    a = parse_connection(url)
    assert (a.kind, a.device, a.baud) == (kind, device, baud)


@pytest.mark.parametrize("url", ["udp:127.0.0.1:14540", "127.0.0.1:14540", "udpin:host", "tcp:h:99999",
                                 "ttyACM0", "/dev/ttyACM0:fast", "serial:/dev/ttyACM0", "", "udpin:a b:1",
                                 "http://x:1"])
def test_parse_connection_rejects_with_the_accepted_forms(url):
    with pytest.raises(LinkError) as e:
        parse_connection(url)
    assert repr(url) in str(e.value) or "port" in str(e.value)
    if "port" not in str(e.value):
        assert "udpin:HOST:PORT" in str(e.value) and "/dev/ttyACM0" in str(e.value)


def test_link_rejects_a_bad_url_at_construction():
    with pytest.raises(LinkError, match="unsupported connection URL"):
        make_link("bogus")


# ------------------------------------------------------------------ heartbeat

def test_heartbeat_timeout_says_what_is_missing():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        with make_link(f"udpout:127.0.0.1:{port}") as lk:
            t0 = time.monotonic()
            with pytest.raises(LinkTimeout) as e:
                lk.wait_heartbeat(0.3)
            assert time.monotonic() - t0 >= 0.3   # not before its timeout
    finally:
        s.close()
    assert str(e.value).startswith(
        f"no HEARTBEAT from system 1 on udpout:127.0.0.1:{port} within 0.3 s; is the vehicle running")


def test_companion_heartbeat_identity(fake, link):
    assert wait_until(lambda: fake.of_type("HEARTBEAT"))
    hb = fake.of_type("HEARTBEAT")[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID


def test_vehicle_status_from_heartbeat(fake, link):
    fake.armed, fake.custom_mode = True, PX4_OFFBOARD
    fake.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
    fake.heartbeat()
    fake.send(fake.mav.extended_sys_state_encode(0, fake.landed_state))
    assert wait_until(lambda: link.vehicle_status().armed and link.vehicle_status().landed_state == 2)
    st = link.vehicle_status()
    assert st.offboard and not st.on_ground and st.heartbeats >= 2


# ------------------------------------------------------------------ state

def test_state_from_local_position_and_attitude(fake, link):
    pqr = (0.1, 0.2, 0.3)
    fake.lpn(1000, (1.0, 2.0, -3.0), (0.4, 0.5, -0.6))
    fake.attitude(1000, (math.pi / 2, 0.1, -0.2), pqr)
    s = link.wait_state_after(None, 1.0)
    assert s.valid and s.t_vehicle == pytest.approx(1.0)
    x = s.x
    np.testing.assert_allclose(x[0:3], [1.0, -2.0, 3.0])
    np.testing.assert_allclose(x[3:6], [-math.pi / 2, -0.1, -0.2], atol=1e-6)
    np.testing.assert_allclose(x[6:9], [0.4, -0.5, 0.6], rtol=1e-6)
    expected_eta_dot = phi_matrix(np.asarray(x[3:6])) @ np.array([0.1, -0.2, -0.3])
    np.testing.assert_allclose(x[9:12], expected_eta_dot, rtol=1e-5)
    assert abs(s.t_received - time.monotonic()) < 60.0   # the monotonic clock's domain, not a timing


def test_state_from_attitude_quaternion_yaw_90(fake, link):
    q = frames.euler_to_quaternion(math.pi / 2, 0.0, 0.0)
    fake.lpn(500, (1.0, 2.0, -3.0), (0, 0, 0))
    fake.send(fake.mav.attitude_quaternion_encode(500, *q, 0, 0, 0))
    s = link.wait_state_after(None, 1.0)
    np.testing.assert_allclose(s.x[0:3], [1.0, -2.0, 3.0])
    assert s.x[3] == pytest.approx(-math.pi / 2)


def test_state_from_odometry_with_body_frame_velocity(fake, link):
    yaw = math.pi / 2
    q = frames.euler_to_quaternion(yaw, 0.0, 0.0)
    nan9 = [math.nan] * 21
    # body FRD forward 1 m/s while yawed 90 deg (NED: facing east) -> NED v = (0, 1, 0)
    fake.send(fake.mav.odometry_encode(2_000_000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                       1.0, 2.0, -3.0, list(q), 1.0, 0.0, 0.0, 0.0, 0.0, 0.5,
                                       nan9, nan9, 0, 0, 100))
    s = link.wait_state_after(None, 1.0)
    assert s.valid and s.t_vehicle == pytest.approx(2.0)
    np.testing.assert_allclose(s.x[0:3], [1.0, -2.0, 3.0])
    np.testing.assert_allclose(s.x[3:6], [-math.pi / 2, 0, 0], atol=1e-6)
    np.testing.assert_allclose(s.x[6:9], [0.0, -1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(s.x[9:12], [-0.5, 0, 0], atol=1e-6)   # yaw rate NED r -> -psi_dot


def test_wait_state_after_needs_every_part_of_the_new_set(fake, link):
    fake.lpn(1000, (0, 0, 0), (0, 0, 0))
    fake.attitude(1000, (0, 0, 0), (0, 0, 0))
    s0 = link.wait_state_after(None, 1.0)
    assert s0.t_vehicle == pytest.approx(1.0)
    fake.lpn(1020, (0.1, 0, 0), (0, 0, 0))          # position of the next set only
    with pytest.raises(LinkTimeout, match="stamped after 1.000 s"):
        link.wait_state_after(s0.t_vehicle, 0.2)
    fake.attitude(1020, (0, 0, 0), (0, 0, 0))
    s1 = link.wait_state_after(s0.t_vehicle, 1.0)
    assert s1.t_vehicle == pytest.approx(1.02) and s1.x[0] == pytest.approx(0.1)


class SpyCondition(threading.Condition):
    """A Condition that records how each wait() ended: True when notified, False on timeout."""

    def __init__(self, lock):
        super().__init__(lock)
        self.waits = []

    def wait(self, timeout=None):
        woken = super().wait(timeout)
        self.waits.append(woken)
        return woken


def test_wait_state_after_is_woken_by_the_telemetry(fake, link):
    """The wait ends on the arrival of the state (a notify), not at its timeout."""
    fake.lpn(1000, (0, 0, 0), (0, 0, 0))
    fake.attitude(1000, (0, 0, 0), (0, 0, 0))
    link.wait_state_after(None, 1.0)
    link.transport.cond = spy = SpyCondition(link.transport.lock)
    threading.Timer(0.1, lambda: (fake.lpn(1020, (0, 0, 0), (0, 0, 0)),
                                  fake.attitude(1020, (0, 0, 0), (0, 0, 0)))).start()
    s = link.wait_state_after(1.0, 60.0)
    assert s.t_vehicle == pytest.approx(1.02)
    assert spy.waits and all(spy.waits), spy.waits   # every wait was ended by a notify


def test_nan_telemetry_flags_the_state_invalid(fake, link):
    fake.lpn(1000, (1.0, math.nan, 0.0), (0, 0, 0))
    fake.attitude(1000, (0, 0, 0), (0, 0, 0))
    s = link.wait_state_after(None, 1.0)
    assert not s.valid and math.isnan(s.x[1])
    assert link.counters()["nonfinite"] >= 1
    fake.lpn(1020, (1.0, 2.0, 0.0), (0, 0, 0))
    fake.attitude(1020, (0, math.inf, 0), (0, 0, 0))
    assert not link.wait_state_after(1.0, 1.0).valid
    fake.lpn(1040, (1.0, 2.0, 0.0), (0, 0, 0))
    fake.attitude(1040, (0, 0, 0), (0, 0, 0))
    assert link.wait_state_after(1.02, 1.0).valid


def test_garbage_and_foreign_messages_are_counted_and_ignored(fake, link):
    fake.lpn(1000, (1.0, 2.0, -3.0), (0, 0, 0))
    fake.attitude(1000, (0, 0, 0), (0, 0, 0))
    link.wait_state_after(None, 1.0)
    other_system = FakeVehicle._mav(2, 1)
    other_component = FakeVehicle._mav(1, 42)
    fake.send_raw(b"\x00\x01garbage, not mavlink\xff" * 3)
    fake.send_raw(b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00" + b"\x00" * 11)    # bad CRC
    fake.lpn(1020, (9.0, 9.0, 9.0), (0, 0, 0), mav=other_system)
    fake.attitude(1020, (1, 1, 1), (0, 0, 0), mav=other_system)
    fake.lpn(1020, (9.0, 9.0, 9.0), (0, 0, 0), mav=other_component)
    fake.attitude(1020, (1, 1, 1), (0, 0, 0), mav=other_component)
    fake.send(mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 1, 191),
              mav=other_system)
    assert wait_until(lambda: link.counters().get("foreign", 0) >= 5 and link.counters().get("bad_data", 0) >= 2)
    s = link.latest_state()
    assert s.t_vehicle == pytest.approx(1.0)
    np.testing.assert_allclose(s.x[0:3], [1.0, -2.0, 3.0])
    # the link still works afterwards
    fake.lpn(1040, (1.0, 2.0, -3.5), (0, 0, 0))
    fake.attitude(1040, (0, 0, 0), (0, 0, 0))
    assert link.wait_state_after(1.0, 1.0).x[2] == pytest.approx(3.5)


def test_raw_tap_sees_both_directions(fake):
    seen = []
    cfg = LinkConfig(connection=fake.url())
    with Link(cfg, VEHICLE, on_raw=lambda d, t, raw: seen.append((d, raw))) as lk:
        assert wait_until(lambda: fake.peer is not None)
        fake.heartbeat()
        lk.wait_heartbeat(1.0)
        lk.send_attitude(5.0, (0, 0, 0), 10)
    dirs = {d for d, _ in seen}
    assert dirs == {"rx", "tx"}
    assert all(raw[0] == 0xFD for _, raw in seen)


# ------------------------------------------------------------------ commands

def test_arm_and_offboard_are_acknowledged(fake, link):
    link.set_offboard()
    link.arm()
    cmds = fake.of_type("COMMAND_LONG")
    mode = [c for c in cmds if c.command == mavlink.MAV_CMD_DO_SET_MODE][0]
    assert mode.param1 == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and mode.param2 == 6
    assert (mode.target_system, mode.target_component) == (1, 1)
    arm = [c for c in cmds if c.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM][0]
    assert arm.param1 == 1 and arm.param2 == 0
    assert wait_until(lambda: link.vehicle_status().armed and link.vehicle_status().offboard)


def test_arm_denied_raises_with_the_result_name_and_vehicle_text(fake, link):
    fake.results[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = [mavlink.MAV_RESULT_DENIED]
    with pytest.raises(VehicleRefused) as e:
        link.arm()
    assert "refused to arm: MAV_RESULT_DENIED" in str(e.value)
    assert "not in a good mood" in str(e.value)


def test_command_is_resent_on_timeout(fake, link):
    fake.results[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = ["drop"]
    link.arm()
    arms = [c for c in fake.of_type("COMMAND_LONG") if c.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert [c.confirmation for c in arms] == [0, 1]


def test_command_without_any_ack_times_out(fake, link):
    fake.results[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = ["drop"] * 5
    t0 = time.monotonic()
    with pytest.raises(LinkTimeout, match="no COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM .* after "
                                          "3 tries of 0.1 s"):
        link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), ack_timeout=0.1, retries=2)
    assert time.monotonic() - t0 >= 0.3   # three full tries, not fewer
    assert wait_until(lambda: len(fake.of_type("COMMAND_LONG")) == 3)
    assert [c.confirmation for c in fake.of_type("COMMAND_LONG")] == [0, 1, 2]


def test_in_progress_extends_the_wait_for_the_ack(fake, link):
    # progress every 0.3 s for 2.5 s: far longer than one ack_timeout in all
    fake.results[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = [("in_progress", 2.5, 0.3)]
    result = link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), ack_timeout=1.0, retries=2)
    assert result == mavlink.MAV_RESULT_ACCEPTED     # the final answer, not IN_PROGRESS
    arms = [c for c in fake.of_type("COMMAND_LONG") if c.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert [c.confirmation for c in arms] == [0]     # waited on: never resent


@pytest.mark.parametrize("force, param2", [(False, 0), (True, 21196)])
def test_forced_arm_and_disarm(fake, link, force, param2):
    link.arm(force=force)
    link.disarm(force=force)
    cmds = [c for c in fake.of_type("COMMAND_LONG") if c.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert [(c.param1, c.param2) for c in cmds] == [(1, param2), (0, param2)]
    assert not link.vehicle_status().armed


def test_ardupilot_offboard_is_guided_nogps(fake):
    with make_link(fake.url(), autopilot="ardupilot") as lk:
        assert wait_until(lambda: fake.peer is not None)
        fake.heartbeat()
        lk.wait_heartbeat()
        lk.set_offboard()
    mode = [c for c in fake.of_type("COMMAND_LONG") if c.command == mavlink.MAV_CMD_DO_SET_MODE][0]
    assert mode.param1 == 1 and mode.param2 == 20


def test_ardupilot_lands_in_land_mode(fake):
    fake.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR

    def mode(number):
        if number == 9:   # ArduCopter LAND
            fake.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
    fake.on_mode = mode
    with make_link(fake.url(), autopilot="ardupilot") as lk:
        assert wait_until(lambda: fake.peer is not None)
        fake.heartbeat()
        lk.wait_heartbeat()
        lk.arm()
        assert wait_until(lambda: lk.vehicle_status().landed_state == mavlink.MAV_LANDED_STATE_IN_AIR)
        report = lk.land_and_disarm(timeout=5.0)
    assert report.landed and report.disarmed, report.problems
    cmds = fake.of_type("COMMAND_LONG")
    assert not any(c.command == mavlink.MAV_CMD_NAV_LAND for c in cmds)
    modes = [(c.param1, c.param2) for c in cmds if c.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert modes == [(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 9)]
    assert cmds[-1].command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and cmds[-1].param1 == 0


def test_start_offboard_streams_setpoints_before_switching(fake, link):
    def sp():
        link.send_attitude(VEHICLE.m * VEHICLE.g, (0, 0, 0), 0)

    link.start_offboard(sp, count=10, period=0.01)
    kinds = [m.get_type() if m.get_type() != "COMMAND_LONG" else m.command for m in fake.received
             if m.get_type() in ("SET_ATTITUDE_TARGET", "COMMAND_LONG")]
    first_mode = kinds.index(mavlink.MAV_CMD_DO_SET_MODE)
    assert kinds[:first_mode].count("SET_ATTITUDE_TARGET") >= 10
    assert kinds.index(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) > first_mode


def test_start_offboard_sends_each_command_right_after_a_setpoint_of_its_own():
    """A process that stalls wakes with the ACK it waited for; the arm must not go out before
    the helper's next setpoint (PX4 refuses it: no offboard signal). Here the helper streams
    only every 10 s and the mode switch's ACK takes 0.3 s: the arm still follows a setpoint
    by far less than PX4's COM_OF_LOSS_T (0.5 s here: 0.05 s asked)."""
    from twdrone_mav.link.offboard import Offboard
    sent, ages = [], {}

    class SlowAction:
        def _age(self, what):
            ages[what] = time.monotonic() - sent[-1]

        def set_offboard(self):
            self._age("mode")
            time.sleep(0.3)

        def arm(self):
            self._age("arm")

    Offboard(None, SlowAction(), VEHICLE).start_offboard(lambda: sent.append(time.monotonic()),
                                                         count=1, period=10.0)
    assert ages["mode"] < 0.05 and ages["arm"] < 0.05, ages
    assert len(sent) == 3           # the stream's one, then one before each command


def test_land_and_disarm_on_the_ground_just_disarms(fake, link):
    link.arm()
    assert wait_until(lambda: link.vehicle_status().armed and link.vehicle_status().on_ground)
    report = link.land_and_disarm(timeout=1.0)
    assert report.disarmed and report.landed and not report.problems
    assert not any(c.command == mavlink.MAV_CMD_NAV_LAND for c in fake.of_type("COMMAND_LONG"))


def test_land_and_disarm_in_the_air_lands_first(fake, link):
    fake.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
    link.arm()
    assert wait_until(lambda: link.vehicle_status().landed_state == mavlink.MAV_LANDED_STATE_IN_AIR)

    def touch_down():
        fake.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
    fake.on_land = touch_down
    report = link.land_and_disarm(timeout=2.0)
    assert report.landed and report.disarmed, report.problems
    cmds = [c.command for c in fake.of_type("COMMAND_LONG")]
    assert cmds.index(mavlink.MAV_CMD_NAV_LAND) < len(cmds) - 1 - cmds[::-1].index(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)


def test_land_and_disarm_asks_again_while_the_vehicle_refuses_to_disarm(fake, link):
    """Just down, a vehicle may bounce and refuse to disarm for a moment (the SITL does)."""
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    fake.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
    link.arm()
    fake.on_land = lambda: setattr(fake, "landed_state", mavlink.MAV_LANDED_STATE_ON_GROUND)
    fake.results[arm] = [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_DENIED]
    report = link.land_and_disarm(timeout=5.0)
    assert report == (True, True, ()), report
    disarms = [c for c in fake.of_type("COMMAND_LONG") if c.command == arm and c.param1 == 0]
    assert len(disarms) == 3
    # one that never agrees is reported once the timeout has passed
    link.arm()
    fake.results[arm] = [mavlink.MAV_RESULT_DENIED] * 100
    report = link.land_and_disarm(timeout=0.5)
    assert not report.disarmed and report.problems == (
        f"vehicle 1 on {fake.url()} refused to disarm: MAV_RESULT_DENIED; it said: Arming denied: "
        "not in a good mood",)


def test_request_rates(fake, link):
    fake.results[mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] = [mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED]
    out = link.request_rates(50.0)
    assert out["ODOMETRY"] == "MAV_RESULT_ACCEPTED" and out["LOCAL_POSITION_NED"] == "MAV_RESULT_UNSUPPORTED"
    cmds = [c for c in fake.of_type("COMMAND_LONG") if c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
    got = {int(c.param1): c.param2 for c in cmds}
    # ODOMETRY accepted: it carries the whole state; the others back it up at 10 Hz
    assert got[mavlink.MAVLINK_MSG_ID_ODOMETRY] == 20000
    assert got[mavlink.MAVLINK_MSG_ID_ATTITUDE] == 100000
    assert got[mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE] == 100000


def test_request_rates_without_odometry_asks_the_rest_at_the_full_rate(fake, link):
    fake.results[mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] = [mavlink.MAV_RESULT_UNSUPPORTED] + \
        [mavlink.MAV_RESULT_ACCEPTED] * 10
    out = link.request_rates(50.0)
    assert out["ODOMETRY"] == "MAV_RESULT_UNSUPPORTED"
    cmds = [c for c in fake.of_type("COMMAND_LONG") if c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
    got = {int(c.param1): c.param2 for c in cmds}
    for msg in ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION"):
        assert got[getattr(mavlink, f"MAVLINK_MSG_ID_{msg}")] == 20000, msg


# ------------------------------------------------------------------ setpoints

def test_attitude_setpoint_decodes_back(fake, link):
    eta_d = np.array([0.3, -0.1, 0.2])
    thrust = link.send_attitude(9.2, eta_d, 1234)
    assert thrust == pytest.approx(9.2 / VEHICLE.thrust_max)
    assert wait_until(lambda: fake.of_type("SET_ATTITUDE_TARGET"))
    m = fake.of_type("SET_ATTITUDE_TARGET")[-1]
    assert (m.get_srcSystem(), m.get_srcComponent(), m.target_system, m.target_component) == (1, 191, 1, 1)
    assert m.time_boot_ms == 1234 and m.type_mask == 0b111
    np.testing.assert_allclose(frames.attitude_ned_quaternion_to_nwu(m.q), eta_d, atol=1e-6)
    assert m.thrust * VEHICLE.thrust_max == pytest.approx(9.2, rel=1e-6)
    link.send_attitude(100.0, eta_d, 1254)
    link.send_attitude(-1.0, eta_d, 1274)
    assert wait_until(lambda: len(fake.of_type("SET_ATTITUDE_TARGET")) == 3)
    assert [m.thrust for m in fake.of_type("SET_ATTITUDE_TARGET")[1:]] == [1.0, 0.0]
    with pytest.raises(ValueError, match="non-finite"):
        link.send_attitude(math.nan, eta_d, 0)


def test_torque_setpoint_decodes_back(fake, link):
    tau = np.array([0.1, -0.2, 0.7])           # FLU; yaw beyond torque_max clips
    u, thrust = link.send_torque(tau, 4.6, 2000)
    assert wait_until(lambda: fake.of_type("SET_ACTUATOR_CONTROL_TARGET"))
    m = fake.of_type("SET_ACTUATOR_CONTROL_TARGET")[-1]
    assert m.group_mlx == 0 and m.time_usec == 2_000_000
    np.testing.assert_allclose(m.controls[:4], [0.2, 0.4, -1.0, 0.25], rtol=1e-6)
    np.testing.assert_allclose(u, [0.2, 0.4, -1.0])


# ------------------------------------------------------------------ signing

def test_signing_rejects_unsigned_telemetry(tmp_path):
    keyfile = tmp_path / "mavlink.key"
    keyfile.write_text(KEY_HEX + "\n")
    key = bytes.fromhex(KEY_HEX)
    fake = FakeVehicle(key=key)
    try:
        with make_link(fake.url(), signing_key_file=str(keyfile)) as lk:
            assert wait_until(lambda: fake.of_type("HEARTBEAT"))
            hb = fake.of_type("HEARTBEAT")[0]
            assert hb.get_signed()            # our outgoing messages are signed (and verified)
            fake.heartbeat()
            lk.wait_heartbeat(1.0)
            fake.lpn(1000, (1.0, 2.0, -3.0), (0, 0, 0))
            fake.attitude(1000, (0, 0, 0), (0, 0, 0))
            assert lk.wait_state_after(None, 1.0).valid
            unsigned = FakeVehicle._mav(1, 1)
            wrong = FakeVehicle._mav(1, 1, key=b"\x01" * 32)
            fake.lpn(1020, (5.0, 5.0, 5.0), (0, 0, 0), mav=unsigned)
            fake.attitude(1020, (0, 0, 0), (0, 0, 0), mav=unsigned)
            fake.lpn(1020, (5.0, 5.0, 5.0), (0, 0, 0), mav=wrong)
            with pytest.raises(LinkTimeout, match="failed signing"):
                lk.wait_state_after(1.0, 0.3)
            c = lk.counters()
            assert c["unsigned_rejected"] == 2 and c["bad_signature"] == 1
            assert lk.latest_state().x[0] == pytest.approx(1.0)
    finally:
        fake.close()


def test_signing_key_loader(tmp_path):
    good = tmp_path / "k"
    good.write_text(KEY_HEX)
    assert load_signing_key(good) == bytes.fromhex(KEY_HEX)
    with pytest.raises(SigningKeyError, match="not found"):
        load_signing_key(tmp_path / "missing")
    short = tmp_path / "short"
    short.write_text("abcd")
    with pytest.raises(SigningKeyError, match="holds 4 characters"):
        load_signing_key(short)
    bad = tmp_path / "bad"
    bad.write_text("g" * 64)
    with pytest.raises(SigningKeyError, match="non-hex"):
        load_signing_key(bad)
    with pytest.raises(LinkError, match=str(short.name)):
        make_link("udpout:127.0.0.1:9", signing_key_file=str(short)).open()


def test_open_failures_name_the_url():
    port = free_tcp_port()                      # nobody listens there now
    with pytest.raises(LinkError, match=f"cannot open tcp:127.0.0.1:{port}"):
        make_link(f"tcp:127.0.0.1:{port}").open()
    with pytest.raises(LinkError, match="cannot open /dev/ttyNOSUCHDEVICE"):
        make_link("/dev/ttyNOSUCHDEVICE:921600").open()


def test_land_and_disarm_without_a_vehicle_reports_instead_of_raising():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        with make_link(f"udpout:127.0.0.1:{s.getsockname()[1]}") as lk:
            lk_cmd = lk.commands.command
            lk.commands.command = lambda *a, **k: lk_cmd(*a, ack_timeout=0.05, retries=0)
            report = lk.land_and_disarm(timeout=0.1)
    finally:
        s.close()
    assert not report.disarmed
    assert any("no HEARTBEAT" in p for p in report.problems)
    assert any("no COMMAND_ACK" in p for p in report.problems)


def test_accepted_commands_update_the_status_before_the_next_heartbeat(fake, link):
    fake.heartbeat = lambda mav=None: None      # the vehicle's heartbeat is slow (1 Hz)
    link.set_offboard()
    link.arm()
    st = link.vehicle_status()
    assert st.armed and st.offboard
    link.disarm()
    assert not link.vehicle_status().armed


def test_request_state_asks_for_one_set(fake, link):
    out = link.request_state()
    asked = {int(c.param1) for c in fake.of_type("COMMAND_LONG") if c.command == mavlink.MAV_CMD_REQUEST_MESSAGE}
    assert mavlink.MAVLINK_MSG_ID_ODOMETRY in asked and mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED in asked
    assert set(out.values()) == {"MAV_RESULT_ACCEPTED"}


# ------------------------------------------------------------------ telemetry order and frames

def test_reordered_telemetry_is_dropped_and_a_reboot_is_followed(fake, link):
    fake.lpn(1020, (1.0, 0, 0), (0, 0, 0))
    fake.attitude(1020, (0, 0, 0), (0, 0, 0))
    assert link.wait_state_after(None, 1.0).t_vehicle == pytest.approx(1.02)
    fake.lpn(1000, (9.0, 0, 0), (0, 0, 0))      # an older datagram, arriving late
    fake.attitude(1000, (0.5, 0, 0), (0, 0, 0))
    assert wait_until(lambda: link.counters().get("stale", 0) == 2)
    s = link.latest_state()
    assert s.t_vehicle == pytest.approx(1.02) and s.x[0] == 1.0 and s.x[3] == 0.0
    # the vehicle reboots: its clock starts again (a jump back of more than 1 s) and is followed
    fake.lpn(5000, (2.0, 0, 0), (0, 0, 0))
    fake.attitude(5000, (0, 0, 0), (0, 0, 0))
    assert link.wait_state_after(1.02, 1.0).t_vehicle == pytest.approx(5.0)
    fake.lpn(100, (3.0, 0, 0), (0, 0, 0))
    fake.attitude(100, (0, 0, 0), (0, 0, 0))
    assert wait_until(lambda: link.latest_state().t_vehicle == pytest.approx(0.1))
    assert link.latest_state().x[0] == 3.0 and link.counters()["stale"] == 2


def _odometry(fake, frame, child, v=(1.0, 2.0, 3.0), quality=100, t_us=3_000_000):
    nan21 = [math.nan] * 21
    q = frames.euler_to_quaternion(0.0, 0.0, 0.0)
    fake.send(fake.mav.odometry_encode(t_us, frame, child, 1.0, 2.0, -3.0, list(q), *v, 0.0, 0.0, 0.0,
                                       nan21, nan21, 0, 0, quality))


def test_odometry_frames_and_quality(fake, link):
    # velocity in the local NED frame: converted as a world vector
    _odometry(fake, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED)
    s = link.wait_state_after(None, 1.0)
    assert s.valid and s.t_vehicle == pytest.approx(3.0)
    np.testing.assert_allclose(s.x[6:9], [1.0, -2.0, -3.0])
    # a pose in another frame, or a velocity in a frame we do not convert: ignored and counted
    _odometry(fake, mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_LOCAL_NED, t_us=3_100_000)
    _odometry(fake, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FLU, t_us=3_200_000)
    assert wait_until(lambda: link.counters().get("odometry_frame_unsupported", 0) == 2)
    assert link.latest_state().t_vehicle == pytest.approx(3.0)
    # quality -1: the estimator says the estimate is invalid: the state is flagged, not used
    _odometry(fake, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, quality=-1, t_us=3_300_000)
    s = link.wait_state_after(3.0, 1.0)
    assert s.t_vehicle == pytest.approx(3.3) and not s.valid and np.all(np.isfinite(s.x))
    _odometry(fake, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, quality=0, t_us=3_400_000)
    assert link.wait_state_after(3.3, 1.0).valid   # 0: quality unknown, usable


# ------------------------------------------------------------------ TCP

def _vehicle_bytes(mav, t_ms):
    return (mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(mav)
            + mav.local_position_ned_encode(t_ms, t_ms * 1e-3, 0, 0, 0, 0, 0).pack(mav)
            + mav.attitude_encode(t_ms, 0, 0, 0, 0, 0, 0).pack(mav))


def test_tcp_eof_is_reported_as_the_vehicle_closing(tmp_path):
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    try:
        with make_link(f"tcp:127.0.0.1:{port}") as lk:
            conn, _ = server.accept()
            conn.sendall(_vehicle_bytes(FakeVehicle._mav(1, 1), 1000))
            assert lk.wait_state_after(None, 5.0).t_vehicle == pytest.approx(1.0)
            conn.close()     # the vehicle goes away
            assert wait_until(lambda: lk.counters().get("io_errors", 0) == 1, 5.0)
            with pytest.raises(LinkTimeout, match=f"transport error: LinkError: the vehicle closed the "
                                                  f"TCP connection tcp:127.0.0.1:{port}"):
                lk.wait_state_after(1.0, 0.2)
            assert lk.vehicle_status().heartbeats == 1
    finally:
        server.close()


def test_tcpin_accepts_the_next_client_after_one_leaves():
    port = free_tcp_port()
    with make_link(f"tcpin:127.0.0.1:{port}") as lk:
        for k, t_ms in enumerate((1000, 2000)):
            client = socket.create_connection(("127.0.0.1", port), timeout=5.0)
            try:
                time.sleep(0.3)   # a vehicle that takes its time to say something after connecting
                client.sendall(_vehicle_bytes(FakeVehicle._mav(1, 1), t_ms))
                s = lk.wait_state_after(None if k == 0 else 1.0, 5.0)
                assert s.t_vehicle == pytest.approx(t_ms * 1e-3) and s.x[0] == pytest.approx(t_ms * 1e-3)
                # our heartbeat (1 Hz) reaches this client
                parser = FakeVehicle._mav(255, 1)
                got = []
                deadline = time.monotonic() + 5.0
                while not got and time.monotonic() < deadline:
                    got = [m for m in parser.parse_buffer(client.recv(4096)) or ()
                           if m.get_type() == "HEARTBEAT"]
                assert got and got[0].get_srcComponent() == 191
            finally:
                client.close()
        assert lk.vehicle_status().heartbeats == 2


def _odometry_at(fake, t_us, x):
    nan21 = [math.nan] * 21
    fake.send(fake.mav.odometry_encode(t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                       x, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                       nan21, nan21, 0, 0, 100))


def test_odometry_is_left_only_when_the_rest_is_newer_by_wall_time_and_by_its_stamps(fake, link, monkeypatch):
    """A lockstep step of over ODOMETRY_PREFERENCE_S: the next set's LOCAL_POSITION_NED and ATTITUDE
    arrive before its ODOMETRY. They are newer by wall time only, so the state stays ODOMETRY's;
    once ODOMETRY stops and the others' stamps are that much later too, they take over."""
    from twdrone_mav.link import telemetry
    monkeypatch.setattr(telemetry, "ODOMETRY_PREFERENCE_S", 0.2)
    _odometry_at(fake, 2_000_000, 1.0)                  # ODOMETRY x = 1 m
    s = link.wait_state_after(None, 1.0)
    assert s.x[0] == pytest.approx(1.0)
    time.sleep(0.35)                                  # a long planning step (wall time)
    fake.lpn(2020, (5.0, 0, 0), (0, 0, 0))            # the next set: 20 ms later by the vehicle's clock
    fake.attitude(2020, (0, 0, 0), (0, 0, 0))
    assert wait_until(lambda: link.wait_state_after(None, 1.0).t_vehicle >= 2.0)
    time.sleep(0.1)                                   # both parsed
    assert link.wait_state_after(None, 1.0).x[0] == pytest.approx(1.0)   # still ODOMETRY's
    fake.lpn(2500, (5.0, 0, 0), (0, 0, 0))            # ODOMETRY gone: 0.48 s later by the stamps
    fake.attitude(2500, (0, 0, 0), (0, 0, 0))
    assert wait_until(lambda: link.wait_state_after(None, 1.0).x[0] == pytest.approx(5.0), timeout=2.0)
