"""The two ends of a loopback MAVLink test: a SitlServer served by a thread, and a plain
pymavlink client (a GCS, or with sysid 1 / compid 191 a companion) that talks to it."""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import twdrone_mav.sitl.server as server_mod  # MAVLink 2 before pymavlink is imported
from pymavlink import mavutil
from twdrone_mav.sitl.modes import Mode
from twdrone_mav.sitl.server import SitlServer

mavlink = server_mod.mavlink
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
LEVEL = (1.0, 0.0, 0.0, 0.0)
POS_ONLY = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


def udpout(port: int) -> str:
    """The URL a client uses to reach a SITL listening on loopback UDP `port`."""
    return f"udpout:127.0.0.1:{port}"


class Sitl:
    """A SitlServer on the given links (default one udpin on a free port), served by a thread."""

    def __init__(self, cfg, listen=("udpin:127.0.0.1:0",), lockstep=False, key=None):
        self.server = SitlServer(cfg, list(listen), lockstep=lockstep, key=key)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self.server.serve, args=(self._stop.is_set,), daemon=True)
        self.thread.start()

    def port(self, i=0):
        """The local port of link i (a udpin's or tcpin's; 0 asked the OS for a free one)."""
        return self.server.ports[i].port.getsockname()[1]

    def stop(self):
        self._stop.set()
        self.thread.join(timeout=5)
        assert not self.thread.is_alive(), "SITL thread did not stop"
        self.server.close()

    @property
    def counters(self):
        return self.server.truth()["counters"]


@dataclass(frozen=True)
class Waits:
    """A client's default bounds (s) on a wait. Each test file keeps its own: a hang fails either
    way, but a wait for something that must not come lasts the whole bound."""
    recv: float
    command: float
    heartbeat: float
    step: float


# test_sitl_autopilot.py: short bounds (its many must-not-come waits stay quick)
QUICK = Waits(recv=2.0, command=1.0, heartbeat=3.0, step=2.0)
# test_sitl_server.py: generous bounds, seconds where the answer takes milliseconds
PATIENT = Waits(recv=5.0, command=5.0, heartbeat=5.0, step=10.0)


class Client:
    """A plain pymavlink GCS (or, with sysid 1 / compid 191, a companion) on one link."""

    def __init__(self, url, *, waits: Waits, key=None, sysid=255, compid=190):
        self.waits = waits
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.beat()
        self.t_usec = None  # last ODOMETRY time seen by step()
        self.seen = []  # every message received, whatever a recv_match filtered out
        self.conn.message_hooks.append(lambda conn, m: self.seen.append(m))

    def beat(self):
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def close(self):
        self.conn.close()

    # -- receiving ---------------------------------------------------------------------------
    def seen_of(self, kind):
        return [m for m in self.seen if m.get_type() == kind]

    def recv(self, types, timeout=None, cond=lambda m: True):
        deadline = time.monotonic() + (self.waits.recv if timeout is None else timeout)
        while (left := deadline - time.monotonic()) > 0:
            m = self.conn.recv_match(type=types, blocking=True, timeout=left)
            if m is not None and cond(m):
                return m
        return None

    def heartbeat(self, cond=lambda m: True, timeout=None):
        """The autopilot's (system 1, component 1) next HEARTBEAT for which cond holds."""
        return self.recv("HEARTBEAT", self.waits.heartbeat if timeout is None else timeout,
                         lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1 and cond(m))

    def wait_text(self, text, timeout, since=0):
        """The first STATUSTEXT containing text received after self.seen[since] (also one that a
        recv for other messages read and passed over), waiting up to timeout for it."""
        def found():
            return next((m for m in self.seen[since:] if m.get_type() == "STATUSTEXT" and text in m.text),
                        None)
        deadline = time.monotonic() + timeout
        while found() is None and time.monotonic() < deadline:
            self.conn.recv_match(blocking=True, timeout=0.05)
        return found()

    def drain(self):
        """Read what is queued (a client that stops reading overflows its socket buffer)."""
        while self.conn.recv_msg() is not None:
            pass

    def idle(self, seconds):
        """Keep reading, without sending, for `seconds`."""
        self.recv("COMMAND_ACK", seconds, lambda m: False)

    # -- commands and parameters -------------------------------------------------------------
    def command(self, cmd, *params, confirmation=0, target_component=1, timeout=None):
        """COMMAND_LONG to the autopilot; the result of its ACK, None if none came."""
        self.drain()
        p = list(params) + [math.nan] * (7 - len(params))
        self.conn.mav.command_long_send(1, target_component, cmd, confirmation, *p)
        ack = self.recv("COMMAND_ACK", self.waits.command if timeout is None else timeout,
                        lambda m: m.command == cmd)
        return None if ack is None else ack.result

    def set_mode(self, mode: Mode):
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, mode.main, mode.sub)

    def param_set(self, name, value, ptype=mavlink.MAV_PARAM_TYPE_REAL32):
        self.drain()
        self.conn.mav.param_set_send(1, 1, name.encode(), value, ptype)
        return self.recv("PARAM_VALUE", 1.0, lambda m: m.param_id == name)

    # -- setpoints ---------------------------------------------------------------------------
    def attitude(self, thrust=0.0, q=LEVEL, mask=0b111, rates=(0.0, 0.0, 0.0), target=(1, 1)):
        self.conn.mav.set_attitude_target_send(0, target[0], target[1], mask, q, *rates, thrust)

    def position(self, ned, mask=POS_ONLY, frame=mavlink.MAV_FRAME_LOCAL_NED, vel=(0, 0, 0)):
        self.conn.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, *ned, *vel, 0, 0, 0, 0, 0)

    def torque(self, controls, target=(1, 1)):
        self.conn.mav.set_actuator_control_target_send(0, 0, target[0], target[1],
                                                       list(controls) + [0.0] * 4)

    def stream(self, thrust, timeout, until=None, types=None, period=0.02):
        """Send attitude setpoints every `period` until until(msg) or the timeout; returns the msg."""
        deadline = time.monotonic() + timeout
        next_send = 0.0
        while (now := time.monotonic()) < deadline:
            if now >= next_send:
                self.attitude(thrust)
                next_send = now + period
            m = self.conn.recv_match(type=types, blocking=True, timeout=max(0.0, min(next_send, deadline) - now))
            if m is not None and until is not None and until(m):
                return m
        return None

    def step(self, send, expect_dt=None, timeout=None):
        """Lockstep: send one setpoint, return the telemetry set stamped after the last one (and,
        given expect_dt, check that the time advanced by exactly that)."""
        start = self.t_usec
        send()
        got = {}
        deadline = time.monotonic() + (self.waits.step if timeout is None else timeout)
        while (left := deadline - time.monotonic()) > 0:
            m = self.conn.recv_match(type=list(server_mod.SIM_STREAMS), blocking=True, timeout=left)
            if m is None:
                continue
            got[m.get_type()] = m
            if m.get_type() == "EXTENDED_SYS_STATE" and "ODOMETRY" in got:
                t = got["ODOMETRY"].time_usec
                if start is None or t > start:
                    if start is not None and expect_dt is not None:
                        assert t - start == int(round(expect_dt * 1e6))
                    self.t_usec = t
                    return got
                got.clear()
        raise AssertionError("no lockstep telemetry set")


def peers(waits: Waits):
    """The body of a `make` fixture: make(cfg, lockstep=False, listen=..., key=None,
    client_key=None) -> (Sitl, Client on its first link); all closed when the test ends."""
    made = []

    def make(cfg, lockstep=False, listen=("udpin:127.0.0.1:0",), key=None, client_key=None):
        s = Sitl(cfg, listen, lockstep=lockstep, key=key)
        c = Client(udpout(s.port()), waits=waits, key=client_key)
        made.append((s, c))
        return s, c

    yield make
    for s, c in made:
        c.close()
        s.stop()
