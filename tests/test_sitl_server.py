"""The SITL vehicle, seen from a plain pymavlink client over loopback UDP.

Each server runs in a thread (one test runs the real CLI as a subprocess) on a free port; every
wait has a bound, so a hang fails, but a generous one (seconds where the answer takes
milliseconds): how fast the SITL answers is not under test. The waits for something that must
not come are the short ones.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import twdrone_mav.sitl.server as server_mod  # sets MAVLINK20 before pymavlink is imported
from twdrone_mav.sitl.server import SitlServer
from twdrone_mav.sitl.vehicle_io import FORCE_DISARM_MAGIC as FORCE
from twdrone_mav.sitl.modes import Mode
from twdrone_mav.sitl.vehicle import Vehicle
from twdrone_mav.sitl.vehicle_io import Result
from twdrone_mav.model import frames
from twdrone_mav.settings import Obstacle, load_config
from twdrone_mav.link.signing import SigningKeyError, load_signing_key

from helpers.clocks import FakeClock
from helpers.mavlink_peers import PATIENT, Client, Sitl, peers, udpout
from helpers.polling import wait_until

mavlink = server_mod.mavlink
REPO = Path(__file__).resolve().parent.parent
LEVEL = (1.0, 0.0, 0.0, 0.0)
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


# -- helpers ---------------------------------------------------------------------------------
def _round_trip(client):
    """A command and its ACK: the SITL has handled every datagram this client sent before."""
    assert client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                          timeout=10.0) == Result.ACCEPTED


def armed(hb):
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


@pytest.fixture
def cfg():
    return load_config()


@pytest.fixture
def make():
    yield from peers(PATIENT)


# -- frames and pure logic -------------------------------------------------------------------
def test_body_velocity_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(20):
        eta = rng.uniform(-1.2, 1.2, 3)
        v = rng.normal(size=3)
        vb = frames.velocity_nwu_to_body_frd(eta, v)
        assert np.allclose(frames.velocity_body_frd_to_nwu(eta, vb), v)
        assert np.isclose(np.linalg.norm(vb), np.linalg.norm(v))
    # Level, yaw 0: forward stays forward, NWU up is FRD -z.
    assert np.allclose(frames.velocity_nwu_to_body_frd(np.zeros(3), [1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    # Yawed +90 deg in NWU (nose to the west): a westward velocity is straight ahead.
    assert np.allclose(frames.velocity_nwu_to_body_frd([math.pi / 2, 0, 0], [0.0, 1.0, 0.0]), [1, 0, 0])


def test_mode_encoding_and_transitions(cfg):
    assert Mode.OFFBOARD.custom_mode == 6 << 16
    assert Mode.AUTO_LAND.custom_mode == (4 << 16) | (6 << 24)
    assert Mode.MANUAL.custom_mode == 1 << 16
    assert Mode.from_px4(4, 6) is Mode.AUTO_LAND and Mode.from_px4(4, 3) is Mode.AUTO_LOITER
    assert Mode.from_px4(4, 4) is None                                   # Mission: not here
    v = Vehicle(cfg)
    refused = Result.TEMPORARILY_REJECTED                                # PX4's refusal code
    assert v.request_mode(Mode.OFFBOARD, now=0.0) is refused             # no stream
    assert v.request_mode(Mode.AUTO_LAND, now=0.0) is Result.ACCEPTED    # as PX4: also disarmed
    assert v.arm(now=0.0) is refused and "Land" in v.last_refusal        # Land cannot be armed in
    assert v.request_mode(Mode.MANUAL, now=0.0) is Result.ACCEPTED
    v.set_attitude_target([0, 0, 0], 0.0, now=10.0)
    assert v.request_mode(Mode.OFFBOARD, now=10.6) is refused            # stream stale
    assert v.request_mode(Mode.OFFBOARD, now=10.2) is Result.ACCEPTED
    assert v.arm(now=10.2) is Result.ACCEPTED and v.arm(now=10.2) is Result.ACCEPTED
    v.set_attitude_target([0, 0, 0], 0.7 * cfg.vehicle.thrust_max, now=10.3)
    v.advance(300)
    assert not v.plant.on_ground
    assert v.disarm() is refused                                         # in the air
    assert v.request_mode(Mode.MANUAL, now=10.4) is refused              # would cut the motors
    assert v.arm(now=10.4) is Result.ACCEPTED
    events = v.update(now=10.3 + cfg.sitl.setpoint_timeout + 0.01)
    assert v.mode is Mode.AUTO_LAND and [e.kind for e in events] == ["failsafe"]
    events = v.advance(5000)
    assert not v.armed and v.mode is Mode.MANUAL and v.plant.on_ground
    assert [e.kind for e in events] == ["disarmed"]
    assert abs(v.plant.x[5]) < 1e-9 and v.counters["failsafes"] == 1


# -- flights ---------------------------------------------------------------------------------
def _arm_and_offboard(c, lockstep_step=None):
    hb = c.heartbeat()
    assert hb is not None, "no heartbeat from the SITL"
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & CUSTOM and not armed(hb) and hb.custom_mode == Mode.MANUAL.custom_mode
    if lockstep_step:
        for _ in range(3):
            lockstep_step(0.0)
    else:
        c.stream(0.0, 0.2)
    assert c.command(ARM, 1) == Result.ACCEPTED
    assert c.set_mode(Mode.OFFBOARD) == Result.ACCEPTED
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HEARTBEAT) == 0
    hb = c.heartbeat(timeout=5.0)
    assert hb is not None and armed(hb) and hb.custom_mode == Mode.OFFBOARD.custom_mode


def test_realtime_climb_and_land(cfg, make):
    s, c = make(cfg)
    _arm_and_offboard(c)
    up = c.stream(0.65, 20.0, lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -0.3)
    assert up is not None, "did not climb"
    air = c.stream(0.65, 10.0, lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                   and m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR)
    assert air is not None
    down = c.stream(0.0, 20.0, lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                    and m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
    assert down is not None, "did not land"
    truth = s.server.truth()
    assert truth["max_altitude"] > 0.3 and truth["touchdowns"] >= 1 and truth["on_ground"]
    assert truth["counters"]["handler_errors"] == 0
    # (how sim time follows the wall clock is tested on a controlled clock below)


def test_lockstep_climb_and_land(cfg, make):
    s, c = make(cfg, lockstep=True)
    dt = cfg.planner.dt
    step = lambda thrust: c.step(lambda: c.attitude(thrust), dt)  # noqa: E731
    assert c.heartbeat() is not None
    # REQUEST_MESSAGE gives the current state without advancing.
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ODOMETRY) == 0
    odo = c.recv("ODOMETRY", 5.0)
    assert odo is not None and odo.time_usec == 0 and s.server.vehicle.plant.steps == 0
    assert odo.frame_id == mavlink.MAV_FRAME_LOCAL_NED and odo.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
    _arm_and_offboard(c, step)
    t_start = s.server.vehicle.plant.t
    time.sleep(0.1)  # wall time passes, sim time does not ...
    _round_trip(c)   # ... while the SITL keeps serving (it answered a command meanwhile)
    assert s.server.vehicle.plant.t == t_start
    for _ in range(100):
        got = step(0.65)
        if got["LOCAL_POSITION_NED"].z < -0.3:
            break
    else:
        pytest.fail("did not climb")
    assert got["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert got["LOCAL_POSITION_NED"].time_boot_ms == got["ODOMETRY"].time_usec // 1000
    for _ in range(200):
        got = step(0.0)
        if got["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
            break
    else:
        pytest.fail("did not land")
    # Torque setpoints advance one torque period each.
    c.step(lambda: c.torque([0.0, 0.0, 0.0, 0.0]), 1.0 / cfg.link.torque_rate_hz)
    assert s.server.truth()["touchdowns"] >= 1


def test_failsafe_lands_and_disarms(cfg, make):
    s, c = make(cfg)
    _arm_and_offboard(c)
    assert c.stream(0.65, 20.0, lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -0.3)
    c.stream(0.4, 0.3)  # slow the climb, then go silent
    t_lost, seen = time.monotonic(), len(c.seen)
    text = c.wait_text("failsafe", 10.0, since=seen)
    assert text is not None and time.monotonic() - t_lost >= cfg.sitl.setpoint_timeout - 0.05
    assert c.heartbeat(lambda m: m.custom_mode == Mode.AUTO_LAND.custom_mode and armed(m))
    assert c.wait_text("Disarmed by landing", 30.0, since=seen) is not None
    hb = c.heartbeat()
    assert not armed(hb) and hb.custom_mode == Mode.MANUAL.custom_mode
    truth = s.server.truth()
    assert truth["on_ground"] and not truth["armed"] and truth["counters"]["failsafes"] == 1
    assert abs(truth["state"][5]) < 1e-9  # level on the ground



def _stall_once(server, seconds):
    """Make the server's next pass stall `seconds` before it handles anything (wall time in which
    it reads nothing and did not ask to wait). Returns (stall: set it to stall, stalling: set once the
    stall has begun)."""
    stall, stalling, tick = threading.Event(), threading.Event(), server.tick

    def stalled_tick(now):
        if stall.is_set():
            stall.clear()
            stalling.set()
            time.sleep(seconds)
        tick(now)

    server.tick = stalled_tick
    return stall, stalling


def test_a_stall_of_the_host_does_not_count_towards_the_setpoint_timeout(cfg, make):
    """The whole host stalls 0.8 s (a VM's host descheduled it): the SITL is not run, nor is the
    companion, which streams again a moment after it. A real autopilot, on its own hardware, saw
    the stream all along: the SITL must not fail safe. (A silent companion on a running host still
    lands: test_failsafe_lands_and_disarms.)"""
    s, c = make(cfg)
    _arm_and_offboard(c)
    c.stream(0.0, 0.3)
    stall, _ = _stall_once(s.server, 0.8)
    seen = len(c.seen)
    stall.set()
    time.sleep(0.95)                   # the companion is stalled alike, and runs a moment after it
    c.stream(0.0, 0.5)
    assert c.wait_text("failsafe", 0.0, since=seen) is None, "a host stall was taken for a lost stream"
    truth = s.server.truth()
    assert truth["counters"]["failsafes"] == 0 and truth["armed"] and truth["mode"] == "OFFBOARD"
    assert truth["counters"]["host_stalls"] == 1
    assert 780 <= truth["counters"]["host_stall_ms"] <= 1000, truth["counters"]["host_stall_ms"]


def test_a_command_that_waited_out_a_host_stall_sees_the_stream_live(cfg, make):
    """The companion streams, sends the switch to Offboard, and the host stalls before the SITL
    read it: the switch is judged on the stream as it was when it was sent (PX4 would have seen
    it at once), not refused as "not available"."""
    s, c = make(cfg)
    assert c.heartbeat() is not None
    c.stream(0.0, 0.3)
    stall, stalling = _stall_once(s.server, 0.8)
    stall.set()
    assert stalling.wait(2.0)
    assert c.set_mode(Mode.OFFBOARD) == Result.ACCEPTED, "refused after a host stall"
    assert s.server.truth()["counters"]["host_stalls"] == 1

def test_lockstep_failsafe_falls_back_to_real_time(make):
    # a long setpoint timeout: the climb's lockstep round trips, however slow this machine is
    # today, must not be taken for a lost stream (in lockstep the timeout is at least
    # sitl.lockstep_stall_timeout)
    cfg = load_config(None, ["sitl.setpoint_timeout=2.0", "sitl.lockstep_stall_timeout=2.0"])
    s, c = make(cfg, lockstep=True)
    step = lambda thrust: c.step(lambda: c.attitude(thrust), cfg.planner.dt)  # noqa: E731
    _arm_and_offboard(c, step)
    for _ in range(100):
        if step(0.65)["LOCAL_POSITION_NED"].z < -0.3:
            break
    for _ in range(15):
        step(0.4)
    t_stop = s.server.vehicle.plant.t
    assert not c.wait_text("failsafe", 0.0), "the failsafe came while setpoints still came"
    assert c.wait_text("failsafe", 30.0) is not None
    assert c.wait_text("Disarmed by landing", 30.0) is not None
    truth = s.server.truth()
    assert truth["on_ground"] and not truth["armed"] and truth["t"] > t_stop + 0.5
    assert s.server.vehicle.timeout == 2.0
    # Back in lockstep once disarmed: time stands still again.
    t = s.server.vehicle.plant.t
    time.sleep(0.1)
    _round_trip(c)
    assert s.server.vehicle.plant.t == t


@pytest.mark.parametrize("ob", [
    Obstacle(center=(0.0, 0.0, 0.6), axis=(0.0, 1.0, 0.0), radius=0.05),
    Obstacle(type="box", center=(0.0, 0.0, 0.65), size=(1.0, 0.6, 0.1), yaw=0.4),  # a ceiling
    Obstacle(type="sphere", center=(0.0, 0.0, 0.6), radius=0.05),
], ids=["cylinder", "box", "sphere"])
def test_collision_reported(cfg, make, ob):
    cfg = cfg.replace(scenario=dataclasses.replace(cfg.scenario, obstacles=(ob,)))
    s, c = make(cfg, lockstep=True)
    step = lambda thrust: c.step(lambda: c.attitude(thrust), cfg.planner.dt)  # noqa: E731
    _arm_and_offboard(c, step)
    for _ in range(100):
        step(0.65)
        if s.server.vehicle.plant.collisions:
            break
    hits = c.seen_of("COLLISION")
    assert len(hits) == 1 and hits[0].id == 0 and hits[0].horizontal_minimum_delta < 0
    assert [m.text for m in c.seen_of("STATUSTEXT")] == ["collision with obstacle 0"]
    assert s.server.truth()["collisions"] == 1 and s.server.truth()["min_clearance"][0] < 0


# -- commands and robustness -----------------------------------------------------------------
def test_offboard_denied_without_setpoints_and_command_acks(cfg, make):
    s, c = make(cfg)
    assert c.heartbeat() is not None
    assert c.set_mode(Mode.OFFBOARD) == Result.TEMPORARILY_REJECTED  # PX4's code for a refusal
    c.attitude(0.0)
    c.idle(cfg.sitl.setpoint_timeout + 0.1)
    assert c.set_mode(Mode.OFFBOARD) == Result.TEMPORARILY_REJECTED  # the stream went stale
    assert c.command(31010, 1, 2) == mavlink.MAV_RESULT_UNSUPPORTED  # MAV_CMD_USER_1... unknown
    # Arming: target_component 0 means any; a retry gets the same ACK again.
    assert c.command(ARM, 1, target_component=0) == Result.ACCEPTED
    assert c.command(ARM, 1, confirmation=1) == Result.ACCEPTED
    assert c.command(ARM, 7) == Result.DENIED
    assert c.command(ARM, 0) == Result.ACCEPTED
    # COMMAND_INT and the SET_MODE message are handled too.
    c.conn.mav.command_int_send(1, 1, 0, ARM, 0, 0, 1, 0, 0, 0, 0, 0, 0)
    assert c.recv("COMMAND_ACK", 5.0, lambda m: m.command == ARM).result == Result.ACCEPTED
    c.conn.mav.set_mode_send(1, CUSTOM, Mode.OFFBOARD.custom_mode)
    assert c.recv("COMMAND_ACK", 5.0, lambda m: m.command == SET_MODE).result == Result.TEMPORARILY_REJECTED
    # Message intervals and single requests.
    lpn = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, -1) == Result.ACCEPTED
    c.idle(0.05)
    assert c.recv("LOCAL_POSITION_NED", 0.3) is None
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, lpn) == Result.ACCEPTED
    assert c.recv("LOCAL_POSITION_NED", 5.0) is not None
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 50000) == Result.ACCEPTED
    assert c.recv("LOCAL_POSITION_NED", 5.0) is not None
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == Result.DENIED
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    assert c.recv("AUTOPILOT_VERSION", 5.0) is not None
    assert s.counters["handler_errors"] == 0


def test_garbage_nan_and_foreign_messages_are_counted_and_ignored(cfg, make):
    s, c = make(cfg)
    assert c.heartbeat() is not None
    sock = c.conn.port
    addr = ("127.0.0.1", s.port())
    good = c.conn.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.conn.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    garbage = [os.urandom(40), b"\xfd\xff\x00\x00\x00\x01\x01", good[:9], bytes(bad_crc), b"\x00" * 300]
    for g in garbage:
        sock.sendto(g, addr)
    # Hostile setpoints: NaN/inf fields, another system, another component.
    c.attitude(math.nan)
    c.attitude(0.5, q=(math.inf, 0, 0, 0))
    c.attitude(0.5, q=(0.0, 0.0, 0.0, 0.0))
    c.torque([0.0, math.nan, 0.0, 0.5])
    c.attitude(0.5, target=(7, 1))
    c.attitude(0.5, target=(1, 50))
    c.conn.mav.command_long_send(9, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    # Messages the vehicle does not handle.
    c.conn.mav.ping_send(0, 0, 0, 0)
    c.conn.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    c.conn.mav.file_transfer_protocol_send(0, 1, 1, [0] * 251)
    _round_trip(c)  # everything sent before it, on the same socket, has been handled
    n = s.counters
    assert n["garbage"] >= len(garbage) - 1
    assert n["nan"] == 3 and n["invalid"] == 1 and n["wrong_target"] == 3 and n["ignored"] >= 3
    assert n["setpoints"] == 0 and n["handler_errors"] == 0
    assert not s.server.vehicle.armed
    assert s.thread.is_alive()
    assert c.command(ARM, 1) == Result.ACCEPTED  # still answers
    # A datagram holding garbage before a valid message: the message still counts.
    sock.sendto(b"\x01\x02\x03" + good, addr)
    assert c.recv("COMMAND_ACK", 5.0, lambda m: m.command == ARM).result == Result.ACCEPTED


def test_restricted_source(cfg, make):
    cfg = load_config(None, ["sitl.accept_system_id=42"])
    s, c = make(cfg)
    assert c.heartbeat() is not None
    assert c.command(ARM, 1, timeout=0.3) is None
    assert s.counters["rejected_source"] == 1 and not s.server.vehicle.armed


def test_lockstep_is_deterministic(cfg):
    def run():
        s = Sitl(cfg, lockstep=True)
        c = Client(udpout(s.port()), waits=PATIENT)
        try:
            dt = cfg.planner.dt
            assert c.heartbeat() is not None
            for _ in range(3):
                c.step(lambda: c.attitude(0.0), dt)
            assert c.command(ARM, 1) == Result.ACCEPTED
            assert c.set_mode(Mode.OFFBOARD) == Result.ACCEPTED
            out = []
            for k in range(60):
                q = frames.attitude_nwu_to_ned_quaternion([0.3 * math.sin(0.1 * k), 0.1, -0.05])
                got = c.step(lambda: c.attitude(0.6 + 0.1 * math.sin(0.2 * k), q=q), dt)
                out.append(tuple(bytes(got[n].get_payload()) for n in server_mod.SIM_STREAMS))
            for k in range(20):
                got = c.step(lambda: c.torque([0.01 * k, -0.02, 0.01, 0.55]), 1 / cfg.link.torque_rate_hz)
                out.append(tuple(bytes(got[n].get_payload()) for n in server_mod.SIM_STREAMS))
            return out, s.server.truth()["state"]
        finally:
            c.close()
            s.stop()

    a, state_a = run()
    b, state_b = run()
    assert state_a[2] > 0.05  # it flew
    assert a == b and state_a == state_b


# -- signing -----------------------------------------------------------------------------------
def test_signing_rejects_unsigned_and_wrong_key(cfg, make, tmp_path):
    key_file = tmp_path / "mavlink.key"
    key_file.write_text(os.urandom(32).hex() + "\n")
    cfg = load_config(None, [f"link.signing_key_file={json.dumps(str(key_file))}"])
    key = load_signing_key(cfg.link.signing_key_file)
    s, signed = make(cfg, key=key, client_key=key)
    spoof = Client(udpout(s.port()), waits=PATIENT)
    wrong = Client(udpout(s.port()), waits=PATIENT, key=os.urandom(32))
    try:
        assert spoof.heartbeat() is not None  # everyone can listen
        assert spoof.command(ARM, 1, timeout=0.4) is None
        assert wrong.command(ARM, 1, timeout=0.4) is None
        rejected = s.counters["unsigned"]
        spoof.attitude(0.5)
        # wait for the SITL to have seen (and rejected) the spoofed setpoint
        assert wait_until(lambda: s.counters["unsigned"] > rejected), "the spoofed setpoint never arrived"
        assert not s.server.vehicle.armed and s.counters["setpoints"] == 0
        assert s.counters["unsigned"] >= 3 and s.counters["bad_signature"] >= 1
        hb = signed.heartbeat()
        assert hb is not None and hb.get_signed()  # the SITL signs what it sends
        assert signed.command(ARM, 1) == Result.ACCEPTED
        assert s.server.vehicle.armed
    finally:
        spoof.close()
        wrong.close()


def test_signing_key_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.key"
    bad.write_text("abc")
    with pytest.raises(SigningKeyError, match="bad.key"):
        load_signing_key(bad)


# -- the CLI as a subprocess ---------------------------------------------------------------------
def test_cli_subprocess_truth_file_and_sigterm(tmp_path):
    truth = tmp_path / "truth.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "twdrone_mav.sitl", "--listen", "udpin:127.0.0.1:0", "--lockstep",
         "--truth", str(truth), "--set", "sitl.telemetry_hz=50"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = _readline(proc, 30.0)
        assert line.startswith("twdrone-sitl: listening on udpin:127.0.0.1:"), line
        port = int(line.split()[3].rsplit(":", 1)[1])
        c = Client(udpout(port), waits=PATIENT)
        assert c.heartbeat(timeout=5.0) is not None
        for _ in range(5):
            c.step(lambda: c.attitude(0.0), 0.02)
        c.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    data = json.loads(truth.read_text())
    assert data["t"] == pytest.approx(0.1)
    assert len(data["state"]) == 12 and data["on_ground"] and data["mode"] == "MANUAL"
    for key in ("collisions", "min_clearance", "max_altitude", "flight_time", "ground_time",
                "touchdowns", "armed", "counters"):
        assert key in data
    assert len(data["min_clearance"]) == 3 and data["counters"]["setpoints"] == 5
    assert not list(tmp_path.glob(".*.tmp"))


def _readline(proc, timeout):
    out = []
    t = threading.Thread(target=lambda: out.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(timeout)
    assert out, "the SITL printed nothing"
    return out[0].strip()


# -- a server on a controlled clock: time, stream rates, setpoint fields, forced disarm ----------
def _clocked_server(cfg, lockstep=False):
    clock = FakeClock(start=500.0)
    server = SitlServer(cfg, "udpin:127.0.0.1:0", lockstep=lockstep, clock=clock.monotonic)
    sent = []
    server._send_stream = lambda name: sent.append((server.vehicle.plant.t, clock.t, name))
    return server, clock, sent


def _run(server, clock, seconds, tick=0.001):
    for _ in range(int(round(seconds / tick))):
        clock.t += tick
        server.tick(clock.t)


def test_real_time_sim_time_follows_the_clock_and_resyncs_when_behind(cfg):
    server, clock, _ = _clocked_server(cfg)
    plant, dt = server.vehicle.plant, cfg.sitl.plant_dt
    try:
        t_wall0 = clock.t
        server.tick(clock.t)
        rng = np.random.default_rng(3)
        for _ in range(300):   # uneven ticks, as a loaded machine gives them
            clock.t += float(rng.uniform(0.0002, 0.012))
            server.tick(clock.t)
            assert 0.0 <= (clock.t - t_wall0) - plant.t < dt + 1e-9   # whole plant steps, none ahead
        assert server.counters["lag_resyncs"] == 0
        # a stall longer than MAX_LAG: the plant catches up MAX_LAG only, and says so
        t_before = plant.t
        clock.t += 2.0
        server.tick(clock.t)
        assert server.counters["lag_resyncs"] == 1
        assert plant.t - t_before == pytest.approx(server_mod.MAX_LAG, abs=dt)
        t_sim, t_wall = plant.t, clock.t
        _run(server, clock, 0.2)
        assert plant.t - t_sim == pytest.approx(clock.t - t_wall, abs=dt)  # in step again
    finally:
        server.close()


@pytest.mark.parametrize("hz", [50.0, 100.0])
def test_stream_rates_are_as_configured(hz):
    cfg = load_config(None, [f"sitl.telemetry_hz={hz}"])
    server, clock, sent = _clocked_server(cfg)
    try:
        _run(server, clock, 2.0)

        t_start = clock.t - 2.0

        def rate(name, window=(0.5, 1.5)):
            """Sends per second: sim streams on the sim clock, wall streams on the wall clock."""
            if name in server_mod.WALL_STREAMS:
                times = [t_wall - t_start for _, t_wall, n in sent if n == name]
            else:
                times = [t_sim for t_sim, _, n in sent if n == name]
            return sum(window[0] <= t < window[1] for t in times) / (window[1] - window[0])

        for name in ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY"):
            assert rate(name) == pytest.approx(hz, abs=1), name
        assert rate("EXTENDED_SYS_STATE") == pytest.approx(server_mod.EXTENDED_SYS_STATE_HZ, abs=1)
        assert rate("SYS_STATUS") == pytest.approx(server_mod.SYS_STATUS_HZ, abs=1)
        assert rate("BATTERY_STATUS") == pytest.approx(server_mod.BATTERY_STATUS_HZ, abs=1)
        # MAV_CMD_SET_MESSAGE_INTERVAL: 40 ms for ODOMETRY, off for ATTITUDE, default again
        ids = server_mod.STREAM_IDS
        assert server._cmd_set_message_interval((ids["ODOMETRY"], 40000, 0, 0, 0, 0, 0))[0] == Result.ACCEPTED
        assert server._cmd_set_message_interval((ids["ATTITUDE"], -1, 0, 0, 0, 0, 0))[0] == Result.ACCEPTED
        sent.clear()
        _run(server, clock, 1.0)
        names = [e[2] for e in sent]
        assert names.count("ODOMETRY") == pytest.approx(25, abs=1)
        assert names.count("ATTITUDE") == 0
        assert names.count("LOCAL_POSITION_NED") == pytest.approx(hz, abs=1)
        assert server._cmd_set_message_interval((ids["ODOMETRY"], 0, 0, 0, 0, 0, 0))[0] == Result.ACCEPTED
        assert server.sim_streams.interval["ODOMETRY"] == pytest.approx(1.0 / hz)
        # an interval below one plant step is served at one per step; bad ones are refused
        assert server._cmd_set_message_interval((ids["ODOMETRY"], 10, 0, 0, 0, 0, 0))[0] == Result.ACCEPTED
        assert server.sim_streams.interval["ODOMETRY"] == cfg.sitl.plant_dt
        for bad in ((ids["ODOMETRY"], -5), (ids["ODOMETRY"], math.nan), (math.nan, 1000), (9999, 1000)):
            assert server._cmd_set_message_interval((*bad, 0, 0, 0, 0, 0))[0] == Result.DENIED
    finally:
        server.close()


def test_lockstep_sends_one_set_per_setpoint_whatever_the_rate(cfg):
    server, clock, sent = _clocked_server(load_config(None, ["sitl.telemetry_hz=7"]), lockstep=True)
    try:
        _run(server, clock, 0.5)
        assert server.vehicle.plant.t == 0.0
        assert not {e[2] for e in sent} & set(server_mod.SIM_STREAMS)   # wall-clock status only
        sent.clear()
        for k in range(3):
            server._on_attitude_target(_attitude_msg(0.0))
        assert [e[2] for e in sent] == list(server_mod.SIM_STREAMS) * 3
        assert server.vehicle.plant.t == pytest.approx(3 * cfg.planner.dt)
    finally:
        server.close()


def _attitude_msg(thrust, q=LEVEL, mask=0b111, target=(1, 1)):
    return mavlink.MAVLink_set_attitude_target_message(0, target[0], target[1], mask, list(q),
                                                       0.0, 0.0, 0.0, thrust)


def test_set_attitude_target_type_mask_ignore_bits(cfg):
    ignore_thrust = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE | 0b111
    ignore_attitude = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE | 0b111
    tmax = cfg.vehicle.thrust_max
    server, clock, _ = _clocked_server(cfg)
    v = server.vehicle
    try:
        server.vehicle.plant.x[3] = 0.4   # the vehicle's heading
        # nothing to keep yet: an ignored attitude is level at the current heading, thrust 0
        server._on_attitude_target(_attitude_msg(0.5, q=(math.nan,) * 4, mask=ignore_attitude))
        np.testing.assert_allclose(v.setpoint.eta_d, [0.4, 0.0, 0.0])
        assert v.setpoint.thrust == pytest.approx(0.5 * tmax)
        a = np.array([0.3, -0.1, 0.05])
        server._on_attitude_target(_attitude_msg(math.nan, q=frames.attitude_nwu_to_ned_quaternion(a),
                                                 mask=ignore_thrust))
        np.testing.assert_allclose(v.setpoint.eta_d, a, atol=1e-12)
        assert v.setpoint.thrust == pytest.approx(0.5 * tmax)      # kept
        server._on_attitude_target(_attitude_msg(0.7, q=(0.0, 0.0, 0.0, 0.0), mask=ignore_attitude))
        np.testing.assert_allclose(v.setpoint.eta_d, a, atol=1e-12)  # kept; the zero q is ignored
        assert v.setpoint.thrust == pytest.approx(0.7 * tmax)
        b = np.array([-0.2, 0.0, 0.1])
        server._on_attitude_target(_attitude_msg(0.2, q=frames.attitude_nwu_to_ned_quaternion(b)))
        np.testing.assert_allclose(v.setpoint.eta_d, b, atol=1e-12)
        assert v.setpoint.thrust == pytest.approx(0.2 * tmax)
        assert v.counters["setpoints"] == 4 and server.counters["nan"] == 0
        server._on_attitude_target(_attitude_msg(math.nan))           # not ignored: refused
        assert server.counters["nan"] == 1 and v.counters["setpoints"] == 4
        # a torque setpoint in between: an ignored attitude then falls back to level
        server._on_actuator_target(mavlink.MAVLink_set_actuator_control_target_message(
            0, 0, 1, 1, [0.0, 0.0, 0.0, 0.3, 0, 0, 0, 0]))
        server._on_attitude_target(_attitude_msg(0.6, mask=ignore_attitude))
        np.testing.assert_allclose(v.setpoint.eta_d, [0.4, 0.0, 0.0])
    finally:
        server.close()


def test_disarm_in_the_air_needs_force(cfg):
    server, clock, _ = _clocked_server(cfg)
    v = server.vehicle
    try:
        server._on_attitude_target(_attitude_msg(0.0))
        assert server._cmd_arm_disarm((1, 0, 0, 0, 0, 0, 0))[0] == Result.ACCEPTED
        assert server._set_mode(CUSTOM, Mode.OFFBOARD.main, 0) == Result.ACCEPTED
        for _ in range(400):
            clock.t += 0.001
            server._on_attitude_target(_attitude_msg(0.7))
            server.tick(clock.t)
        assert not v.plant.on_ground and v.armed
        refused = (Result.DENIED, Result.TEMPORARILY_REJECTED)
        assert server._cmd_arm_disarm((0, 0, 0, 0, 0, 0, 0))[0] in refused
        assert server._cmd_arm_disarm((0, 1234, 0, 0, 0, 0, 0))[0] in refused  # not the magic
        assert v.armed
        assert server._cmd_arm_disarm((0, FORCE, 0, 0, 0, 0, 0))[0] == Result.ACCEPTED
        assert not v.armed and v.mode is Mode.MANUAL and not v.plant.on_ground
        f, tau = v.command()
        assert f == 0.0 and np.all(tau == 0.0)                      # motors off: it falls
        assert server._cmd_arm_disarm((0.5, 0, 0, 0, 0, 0, 0))[0] == Result.DENIED
    finally:
        server.close()


def test_lockstep_stream_timeout_waits_for_a_stalled_planner(cfg, make):
    """In lockstep sim time stands still while the companion plans: the setpoint-loss timeout is
    at least sitl.lockstep_stall_timeout of wall time, in real time it is COM_OF_LOSS_T."""
    s, _ = make(cfg, lockstep=True)
    assert s.server.vehicle.timeout == cfg.sitl.lockstep_stall_timeout == 5.0
    r, _ = make(cfg, lockstep=False)
    assert r.server.vehicle.timeout == r.server.vehicle.params["COM_OF_LOSS_T"] < 5.0


def test_sitl_nice_is_applied_or_its_refusal_said(monkeypatch, capsys):
    import os
    from twdrone_mav.sitl.__main__ import apply_nice
    before = os.getpriority(os.PRIO_PROCESS, 0)
    assert apply_nice(0) == before
    calls = []

    def refuse(which, who, value):
        calls.append((which, who, value))
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "setpriority", refuse)
    assert apply_nice(-10) == before
    assert calls == [(os.PRIO_PROCESS, 0, -10)]
    assert "nice -10 refused (Operation not permitted)" in capsys.readouterr().err


def test_twdrone_sim_gives_the_sitl_the_companions_nice_when_asked_in_real_time_only(tmp_path):
    from argparse import Namespace
    from twdrone_mav.settings import load_config
    from twdrone_mav.tools.sim import SitlProcess, sitl_nice
    assert sitl_nice(load_config(), lockstep=False) == 0   # by default it yields to the companion
    cfg = load_config(overrides=["sitl.sim_nice=true"])
    assert sitl_nice(cfg, lockstep=False) == cfg.planner.realtime_nice != 0
    assert sitl_nice(cfg, lockstep=True) == 0
    args = Namespace(config=None, overrides=[])
    assert "--nice" not in SitlProcess(args, tmp_path, False, nice=0).cmd
    cmd = SitlProcess(args, tmp_path, False, nice=-10).cmd
    assert cmd[cmd.index("--nice") + 1] == "-10"
