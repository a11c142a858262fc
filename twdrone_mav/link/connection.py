"""The companion's MAVLink link: the only module of the controller that speaks MAVLink.

    parse_connection(url) -> ConnectionArgs     one strict URL parser (LinkError on anything else)
    Link(link_cfg, vehicle_cfg, on_raw=None)    one object per vehicle

Threads. ``Link.open()`` starts one I/O thread, the only reader of the transport: it parses every
datagram with our own MAVLink 2 parser (robust: garbage becomes a counted BAD_DATA, never an
exception), filters by source (only ``link.system_id``, component 1 = the autopilot, counts;
everything else is counted and ignored), converts telemetry to the paper frame (through
``frames``) and publishes it under a lock, notifying a condition variable. The same thread
sends the companion HEARTBEAT at 1 Hz. Sends from any thread go through one lock around the
pymavlink write. The control loop never blocks on I/O except in the calls that say they wait:
``wait_heartbeat``, ``wait_state_after``, the commands (``arm`` ...) and ``start_offboard``.

Telemetry -> state. ODOMETRY, when the vehicle streams it, gives the whole state at once;
otherwise LOCAL_POSITION_NED gives (xi, xi_dot) and ATTITUDE / ATTITUDE_QUATERNION give
(eta, Omega). A state's vehicle time is the older of its parts' stamps (time_boot_ms, or
ODOMETRY.time_usec), so in lockstep ``wait_state_after(t)`` returns only once every part of the
telemetry set stamped after t has arrived. A lockstep vehicle sends telemetry only after a
setpoint: ``request_state()`` (MAV_CMD_REQUEST_MESSAGE) fetches the first set without advancing. Non-finite telemetry is kept but flags the state
invalid (and is counted); it is never silently used.

Goals. SET_POSITION_TARGET_LOCAL_NED addressed to the companion itself (link.system_id,
link.component_id) is taken from any sender (a GCS through the autopilot's routing, a script) and
queued, converted to the world frame, for the loop (``take_goal_requests``); every other message
from elsewhere than the autopilot is counted as foreign and ignored. The I/O thread reports the
goal being flown (``set_reported_goal``) as POSITION_TARGET_LOCAL_NED at 2 Hz.

Wire conventions: MAVLink 2; targets (link.system_id, 1); PX4 custom mode main << 16 | sub << 24
(OFFBOARD = main 6) for autopilot "sitl" and "px4", ArduCopter custom mode GUIDED_NOGPS = 20 for
"ardupilot"; thrust normalised by vehicle.thrust_max (0..1), torques by vehicle.torque_max
(-1..1, FRD). Parameters (``read_param`` / ``set_param``): PX4 INT32 values bytewise, ArduPilot's
C-cast; ``prepare_autopilot()`` checks (or sets) the ones px4.RULES names before arming.
"""
from __future__ import annotations

import collections
import contextlib
import math
import re
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..model import frames
from . import dialect as px4
from ..errors import LinkError, LinkTimeout, VehicleRefused
from ..control.goals import GoalRequest
from ..settings import Link as LinkConfig
from ..settings import Vehicle as VehicleConfig
from .signing import load_signing_key

AUTOPILOT_COMPONENT = 1                 # MAV_COMP_ID_AUTOPILOT1: the only component we trust
HEARTBEAT_PERIOD = 1.0                  # s
ACK_TIMEOUT = 0.5                       # s per try
ACK_RETRIES = 2                         # resends after the first try
DEFAULT_SERIAL_BAUD = 57600
PX4_MAIN_MODE_OFFBOARD = px4.PX4_MAIN_MODE_OFFBOARD
ARDUCOPTER_MODE_GUIDED_NOGPS = px4.ARDUCOPTER_MODE_GUIDED_NOGPS
ARDUCOPTER_MODE_LAND = px4.ARDUCOPTER_MODE_LAND
PARAM_TIMEOUT = 0.5                     # s per try of a parameter read or set
PARAM_RETRIES = 2
_INT_PARAM_TYPES = {1, 2, 3, 4, 5, 6}   # MAV_PARAM_TYPE_UINT8 .. INT32
FORCE_MAGIC = 21196                     # param2 of MAV_CMD_COMPONENT_ARM_DISARM: force
ATTITUDE_IGNORE_BODY_RATES = 0b0000_0111  # SET_ATTITUDE_TARGET type_mask bits 0-2
ODOMETRY_PREFERENCE_S = 1.0             # ODOMETRY wins unless the other parts are this much newer
STATE_MESSAGES = ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION")
STATUS_MESSAGES = ("EXTENDED_SYS_STATE", "SYS_STATUS")
STATUS_RATE_MAX_HZ = 10.0
GOAL_REPORT_PERIOD = 0.5                # s between POSITION_TARGET_LOCAL_NED reports of the goal
POSITION_IGNORE = 0b0000_0000_0111      # SET_POSITION_TARGET type_mask bits 0-2: x, y, z ignored
POSITION_ONLY = 0b1101_1111_1000        # ... velocity, acceleration, yaw and yaw rate ignored
GOAL_INBOX = 16                         # goal requests kept until the loop takes them

RawTap = Callable[[str, float, bytes], None]

ACCEPTED_URLS = ("udpin:HOST:PORT (listen), udpout:HOST:PORT (send to the vehicle), "
                 "tcp:HOST:PORT (connect), tcpin:HOST:PORT (listen), "
                 "/dev/ttyACM0:921600 or COM3:115200 (serial; the baud defaults to 57600)")


# --------------------------------------------------------------------------------------------
# Connection URLs

class ConnectionArgs(NamedTuple):
    """What ``mavutil.mavlink_connection`` gets: device string and baud (serial only)."""
    kind: str            # "udpin" | "udpout" | "tcp" | "tcpin" | "serial"
    device: str          # e.g. "udpout:127.0.0.1:14540" or "/dev/ttyACM0"
    baud: int | None     # serial only
    host: str | None
    port: int | None


_NET_RE = re.compile(r"^(udpin|udpout|tcp|tcpin):([A-Za-z0-9_.\-]+):(\d{1,5})$")
_SERIAL_RE = re.compile(r"^(/dev/[A-Za-z0-9_.\-/]+|COM\d{1,3})(?::(\d{1,8}))?$", re.IGNORECASE)


def parse_connection(url: str) -> ConnectionArgs:
    """Validate a connection URL; LinkError naming the URL and the accepted forms otherwise."""
    if not isinstance(url, str):
        raise LinkError(f"connection URL must be a string (got {url!r}); use one of: {ACCEPTED_URLS}")
    text = url.strip()
    m = _NET_RE.match(text)
    if m:
        kind, host, port = m.group(1), m.group(2), int(m.group(3))
        if not 1 <= port <= 65535:
            raise LinkError(f"connection URL {url!r}: port {port} is not in 1..65535")
        return ConnectionArgs(kind, f"{kind}:{host}:{port}", None, host, port)
    m = _SERIAL_RE.match(text)
    if m:
        baud = int(m.group(2)) if m.group(2) else DEFAULT_SERIAL_BAUD
        if baud <= 0:
            raise LinkError(f"connection URL {url!r}: baud rate must be > 0")
        return ConnectionArgs("serial", m.group(1), baud, None, None)
    hint = ""
    if text.startswith("udp:"):
        hint = " (say udpin: to listen or udpout: to send; plain udp: is ambiguous)"
    raise LinkError(f"unsupported connection URL {url!r}{hint}; use one of: {ACCEPTED_URLS}")


# --------------------------------------------------------------------------------------------
# What the link publishes

class StateSample(NamedTuple):
    """One paper-frame state: x = [xi, eta, xi_dot, eta_dot] (12,), NWU/FLU, SI units."""
    t_vehicle: float     # s, the vehicle's stamp (sim time in lockstep); nan before any state
    x: np.ndarray        # (12,)
    t_received: float    # time.monotonic() when its oldest part arrived; nan before any state
    valid: bool          # complete and finite


@dataclass(frozen=True)
class VehicleStatus:
    """The vehicle's last HEARTBEAT and EXTENDED_SYS_STATE."""
    heartbeats: int          # count of vehicle HEARTBEATs received since open()
    t_heartbeat: float       # time.monotonic() of the last one (nan if none)
    armed: bool              # the last HEARTBEAT's, or our last accepted arm/disarm if newer
    base_mode: int
    custom_mode: int         # likewise after an accepted mode switch
    system_status: int       # MAV_STATE
    offboard: bool           # in the offboard-like mode of link.autopilot
    landed_state: int        # MAV_LANDED_STATE (0 = undefined / never reported)

    @property
    def on_ground(self) -> bool:
        return self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


class StopReport(NamedTuple):
    """What land_and_disarm() achieved; problems lists what went wrong, in words."""
    landed: bool
    disarmed: bool
    problems: tuple[str, ...]


class _Part:
    """One piece of the state as last received (reader thread writes, under the lock)."""
    __slots__ = ("t", "rx", "a", "b", "finite")

    def __init__(self):
        self.t = -math.inf       # vehicle stamp, s
        self.rx = math.nan       # monotonic receive time
        self.a = None            # xi or eta (3,)
        self.b = None            # xi_dot or Omega (3,)
        self.finite = False


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum}({value})"


# --------------------------------------------------------------------------------------------

class Link:
    """The companion side of one vehicle's MAVLink link (see the module docstring)."""

    def __init__(self, link_cfg: LinkConfig, vehicle_cfg: VehicleConfig, on_raw: RawTap | None = None):
        self.cfg = link_cfg
        self.vehicle = vehicle_cfg
        self.url = link_cfg.connection
        self._args = parse_connection(link_cfg.connection)
        self._on_raw = on_raw
        self._sysid = link_cfg.system_id
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._tx_lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn = None
        self._mav = None
        self._counts: collections.Counter = collections.Counter()      # under _lock
        self._tx_counts: collections.Counter = collections.Counter()   # under _tx_lock
        self._io_error = ""
        self._last_seq: int | None = None
        # Published state (guarded by _lock).
        self._odom = _Part()
        self._pos = _Part()
        self._att = _Part()
        self._hb_count = 0
        self._hb_rx = math.nan
        self._base_mode = 0
        self._custom_mode = 0
        self._system_status = 0
        self._landed_state = 0
        self._acks: dict[int, int] = {}
        self._texts: collections.deque = collections.deque(maxlen=16)
        self._text_count = 0
        self._params: dict[str, tuple[float, int, int]] = {}   # name -> (raw value, type, arrivals)
        self._goal_inbox: collections.deque = collections.deque(maxlen=GOAL_INBOX)
        self._reported_goal = None      # NWU (3,) or None: what POSITION_TARGET_LOCAL_NED reports
        self._t_open = time.monotonic()
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "LOCAL_POSITION_NED": self._on_local_position,
            "ATTITUDE": self._on_attitude,
            "ATTITUDE_QUATERNION": self._on_attitude_quaternion,
            "ODOMETRY": self._on_odometry,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "COMMAND_ACK": self._on_command_ack,
            "STATUSTEXT": self._on_statustext,
            "PARAM_VALUE": self._on_param_value,
            "SYS_STATUS": lambda m, now: None,
        }

    # ---------------------------------------------------------------- lifecycle

    def open(self) -> "Link":
        """Open the transport, start the I/O thread (reader + 1 Hz HEARTBEAT). Returns self."""
        if self._conn is not None:
            raise LinkError(f"link to {self.url} is already open")
        key = load_signing_key(self.cfg.signing_key_file) if self.cfg.signing_key_file else None
        a = self._args
        try:
            conn = mavutil.mavlink_connection(
                a.device, baud=a.baud or DEFAULT_SERIAL_BAUD, source_system=self._sysid,
                source_component=self.cfg.component_id, autoreconnect=False, retries=0)
        except ImportError as exc:
            raise LinkError(f"cannot open {self.url}: {exc}; serial links need pyserial "
                            f"(`pip install pyserial`)") from None
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open {self.url}: {exc}; is the address free / the vehicle "
                            f"listening / the device present?") from None
        mav = mavlink.MAVLink(_Writer(self, conn), srcSystem=self._sysid,
                              srcComponent=self.cfg.component_id)
        mav.robust_parsing = True
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.allow_unsigned_callback = lambda _mav, _msgid: False   # reject, counted
            mav.signing.link_id = 0
            epoch_2015 = 1420070400
            mav.signing.timestamp = int((max(time.time(), epoch_2015) - epoch_2015) * 100_000)
        self._conn, self._mav = conn, mav
        self._t_open = time.monotonic()
        self._stop.clear()
        self._thread = threading.Thread(target=self._io_loop, name=f"mavlink-link {self.url}",
                                        daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the I/O thread and close the transport (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None
        self._mav = None

    def __enter__(self) -> "Link":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- waiting

    def wait_heartbeat(self, timeout: float | None = None) -> VehicleStatus:
        """Block until the vehicle's autopilot HEARTBEAT has arrived (LinkTimeout otherwise)."""
        timeout = self.cfg.heartbeat_timeout if timeout is None else timeout
        if not self._wait_for(lambda: self._hb_count > 0, timeout):
            raise LinkTimeout(
                f"no HEARTBEAT from system {self._sysid} on {self.url} within {timeout:.1f} s; "
                f"is the vehicle running / is the URL right?{self._diagnosis()}")
        return self.vehicle_status()

    def wait_state_after(self, t_vehicle: float | None, timeout: float | None = None) -> StateSample:
        """Block until a state stamped later than t_vehicle (s) is complete; None = any state.

        The lockstep wait: after a setpoint the vehicle advances and sends one telemetry set
        stamped with its new time; this returns once all of that set's state parts are in.
        LinkTimeout (naming the URL and the last stamp seen) if none comes within timeout
        (default link.telemetry_timeout).
        """
        timeout = self.cfg.telemetry_timeout if timeout is None else timeout
        after = -math.inf if t_vehicle is None else float(t_vehicle)
        box = []

        def ready():
            s = self._compose_locked()
            if s is not None and s.t_vehicle > after:
                box.append(s)
                return True
            return False

        if not self._wait_for(ready, timeout):
            last = self._compose_locked_safe()
            seen = "none yet" if last is None else f"the last is stamped {last.t_vehicle:.3f} s"
            want = "state telemetry" if t_vehicle is None else f"telemetry stamped after {after:.3f} s"
            raise LinkTimeout(
                f"no {want} from system {self._sysid} on {self.url} within {timeout:.3g} s ({seen}); "
                f"is the vehicle streaming ODOMETRY or LOCAL_POSITION_NED + ATTITUDE? (in lockstep it "
                f"sends one set per setpoint: call request_state() for the first){self._diagnosis()}")
        return box[-1]

    def _wait_for(self, predicate, timeout: float) -> bool:
        if self._mav is None:
            raise LinkError(f"link to {self.url} is not open; call open() first")
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._cond.wait(remaining)
            return True

    def _diagnosis(self) -> str:
        with self._lock:
            c = dict(self._counts)
            err = self._io_error
        bits = []
        if c.get("foreign"):
            bits.append(f"{c['foreign']} messages from other systems/components were ignored")
        if c.get("bad_data"):
            bits.append(f"{c['bad_data']} malformed chunks")
        if c.get("signature_rejected"):
            bits.append(f"{c['signature_rejected']} messages failed signing (check "
                        f"link.signing_key_file on both ends)")
        if err:
            bits.append(f"transport error: {err}")
        return (" (" + "; ".join(bits) + ")") if bits else ""

    # ---------------------------------------------------------------- reading state

    def latest_state(self) -> StateSample:
        """The newest paper-frame state (never blocks on I/O; valid False until complete)."""
        with self._lock:
            s = self._compose_locked()
        if s is None:
            return StateSample(math.nan, np.full(12, math.nan), math.nan, False)
        return s

    def vehicle_status(self) -> VehicleStatus:
        with self._lock:
            return self._status_locked()

    @property
    def landed_state(self) -> int:
        with self._lock:
            return self._landed_state

    def counters(self) -> dict[str, int]:
        """Diagnostics: rx/tx counts, foreign (other system/component), bad_data, unknown,
        nonfinite, stale (older than the part already held), lost (sequence gaps),
        signature_rejected, unsigned_rejected, bad_signature, tap_errors, io_errors."""
        with self._lock:
            c = collections.Counter(self._counts)
        with self._tx_lock:
            c.update(self._tx_counts)
        c = dict(c)
        if self._mav is not None and self._mav.signing.secret_key is not None:
            sg = self._mav.signing
            c["bad_signature"] = sg.badsig_count
            c["unsigned_rejected"] = sg.reject_count - sg.badsig_count
        return c

    def local_address(self) -> tuple[str, int] | None:
        """(host, port) this end of a UDP/TCP link is bound to (a peer that talks to the companion
        directly sends there); None for serial links, before open(), and for udpout before its
        first send (the first HEARTBEAT) has bound it."""
        sock = getattr(self._conn, "port", None)
        try:
            host, port = sock.getsockname()[:2]
        except (AttributeError, OSError, ValueError):
            return None
        return (host, port) if port else None

    def take_goal_requests(self) -> list[GoalRequest]:
        """The goal requests received since the last call, oldest first (never blocks on I/O)."""
        with self._lock:
            out = list(self._goal_inbox)
            self._goal_inbox.clear()
        return out

    def set_reported_goal(self, goal_nwu) -> None:
        """The goal the companion flies to, reported as POSITION_TARGET_LOCAL_NED at 2 Hz."""
        with self._lock:
            self._reported_goal = np.asarray(goal_nwu, dtype=float).copy()

    def status_texts(self) -> list[str]:
        """The vehicle's recent STATUSTEXT messages, oldest first."""
        with self._lock:
            return list(self._texts)

    def _status_locked(self) -> VehicleStatus:
        return VehicleStatus(
            heartbeats=self._hb_count, t_heartbeat=self._hb_rx,
            armed=bool(self._base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            base_mode=self._base_mode, custom_mode=self._custom_mode,
            system_status=self._system_status, offboard=self._is_offboard(self._custom_mode),
            landed_state=self._landed_state)

    def _is_offboard(self, custom_mode: int) -> bool:
        if not self._base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return False
        if self.cfg.autopilot == "ardupilot":
            return custom_mode == ARDUCOPTER_MODE_GUIDED_NOGPS
        return (custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD

    def _compose_locked_safe(self):
        with self._lock:
            return self._compose_locked()

    def _compose_locked(self) -> StateSample | None:
        o, p, a = self._odom, self._pos, self._att
        use_odom = o.a is not None and not (
            p.a is not None and a.a is not None and min(p.rx, a.rx) > o.rx + ODOMETRY_PREFERENCE_S)
        if use_odom:
            t, rx, finite = o.t, o.rx, o.finite
            xi, xi_dot, (eta, omega) = o.a[0], o.b[0], (o.a[1], o.b[1])
        elif p.a is not None and a.a is not None:
            t, rx, finite = min(p.t, a.t), min(p.rx, a.rx), p.finite and a.finite
            xi, xi_dot, eta, omega = p.a, p.b, a.a, a.b
        else:
            return None
        try:
            eta_dot = frames.euler_rates_from_body_rates(eta, omega)
        except ZeroDivisionError:               # exactly at theta = +-pi/2
            eta_dot = np.full(3, math.nan)
        x = np.concatenate((xi, eta, xi_dot, eta_dot))
        valid = bool(finite and np.all(np.isfinite(x)))
        return StateSample(t, x, rx, valid)

    # ---------------------------------------------------------------- I/O thread

    def _io_loop(self) -> None:
        conn, mav = self._conn, self._mav
        rx_guard = self._tx_lock if mav.signing.secret_key is not None else contextlib.nullcontext()
        next_hb = next_goal = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb = next_hb + HEARTBEAT_PERIOD if now - next_hb < HEARTBEAT_PERIOD else now + HEARTBEAT_PERIOD
            if now >= next_goal:
                self._send_goal_report()
                next_goal = now + GOAL_REPORT_PERIOD
            try:
                if not conn.select(min(0.05, max(0.0, min(next_hb, next_goal) - now))):
                    continue
                data = conn.recv(4096)
            except Exception as exc:  # noqa: BLE001 - any transport failure is recorded, not fatal
                self._note_io_error(exc)
                self._stop.wait(0.1)
                continue
            if not data:
                if self._args.kind == "tcp":        # EOF: the vehicle closed the connection
                    self._note_io_error(LinkError(f"the vehicle closed the TCP connection {self.url}"))
                    return
                if self._args.kind == "tcpin" and getattr(conn, "port", None) is not None \
                        and _peer_closed(conn.port):
                    conn.port.close()               # the client left: accept the next one
                    conn.port, conn.fd = None, conn.listen.fileno()
                self._stop.wait(0.001)              # e.g. an ICMP refusal on UDP: don't spin
                continue
            t_wall, now = time.time(), time.monotonic()
            try:
                # With signing, parsing updates the signing timestamp that sends increment.
                with rx_guard:
                    msgs = mav.parse_buffer(data) or ()
            except Exception:  # noqa: BLE001 - the parser must never kill the reader
                mav.buf, mav.buf_index = bytearray(), 0
                with self._lock:
                    self._counts["bad_data"] += 1
                continue
            for msg in msgs:
                self._dispatch(msg, now, t_wall)

    def _note_io_error(self, exc: Exception) -> None:
        with self._lock:
            self._counts["io_errors"] += 1
            self._io_error = f"{type(exc).__name__}: {exc}"

    def _tap(self, direction: str, t_wall: float, raw: bytes, counts) -> None:
        try:
            self._on_raw(direction, t_wall, raw)
        except Exception:  # noqa: BLE001 - a broken logger must not break the link; counted
            counts["tap_errors"] += 1

    def _dispatch(self, msg, now: float, t_wall: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            key = "signature_rejected" if "signature" in str(msg.reason) else "bad_data"
            with self._lock:
                self._counts[key] += 1
            return
        with self._cond:
            if self._on_raw is not None:
                self._tap("rx", t_wall, bytes(msg.get_msgbuf()), self._counts)
            self._counts["rx"] += 1
            if mtype == "SET_POSITION_TARGET_LOCAL_NED":  # a goal: from any sender (see the docstring)
                self._on_goal(msg, t_wall)
                return
            if msg.get_srcSystem() != self._sysid or msg.get_srcComponent() != AUTOPILOT_COMPONENT:
                self._counts["foreign"] += 1
                return
            seq = msg.get_seq()
            if self._last_seq is not None:
                self._counts["lost"] += (seq - self._last_seq - 1) % 256
            self._last_seq = seq
            handler = self._handlers.get(mtype)
            if handler is None:
                self._counts["unknown" if mtype.startswith("UNKNOWN") else "unhandled"] += 1
                return
            try:
                handler(msg, now)
            except (ValueError, TypeError, OverflowError):
                self._counts["bad_data"] += 1
                return
            self._cond.notify_all()

    # Handlers run in the I/O thread with _cond held.

    def _on_heartbeat(self, m, now):
        if m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            self._counts["foreign"] += 1     # not an autopilot's heartbeat
            return
        self._hb_count += 1
        self._hb_rx = now
        self._base_mode, self._custom_mode, self._system_status = m.base_mode, m.custom_mode, m.system_status

    def _store(self, part: _Part, t: float, now: float, a, b, finite_extra: bool = True) -> None:
        if t < part.t and t > part.t - 1.0:     # reordered datagram; a big jump back is a reboot
            self._counts["stale"] += 1
            return
        finite = bool(finite_extra and np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and math.isfinite(t))
        if not finite:
            self._counts["nonfinite"] += 1
        part.t, part.rx, part.a, part.b, part.finite = t, now, a, b, finite

    def _on_local_position(self, m, now):
        self._store(self._pos, m.time_boot_ms * 1e-3, now,
                    frames.vec_ned_to_nwu((m.x, m.y, m.z)), frames.vec_ned_to_nwu((m.vx, m.vy, m.vz)))

    def _on_attitude(self, m, now):
        self._store(self._att, m.time_boot_ms * 1e-3, now,
                    frames.euler_ned_to_nwu(m.yaw, m.pitch, m.roll),
                    frames.body_rates_frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed)))

    def _on_attitude_quaternion(self, m, now):
        eta, ok = _quat_to_eta((m.q1, m.q2, m.q3, m.q4))
        self._store(self._att, m.time_boot_ms * 1e-3, now, eta,
                    frames.body_rates_frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed)), ok)

    def _on_odometry(self, m, now):
        if m.frame_id != mavlink.MAV_FRAME_LOCAL_NED:
            self._counts["odometry_frame_unsupported"] += 1
            return
        q = tuple(m.q)
        eta, ok = _quat_to_eta(q)
        v = np.array([m.vx, m.vy, m.vz], dtype=float)
        if m.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:       # PX4 and the SITL: body axes
            v_nwu = frames.velocity_body_frd_to_nwu(eta, v) if ok else np.full(3, math.nan)
        elif m.child_frame_id in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            v_nwu = frames.vec_ned_to_nwu(v)
        else:
            self._counts["odometry_frame_unsupported"] += 1
            return
        ok = ok and getattr(m, "quality", 0) != -1
        xi = frames.vec_ned_to_nwu((m.x, m.y, m.z))
        omega = frames.body_rates_frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed))
        self._store(self._odom, m.time_usec * 1e-6, now, (xi, eta), (v_nwu, omega), ok)

    def _on_extended_sys_state(self, m, now):
        self._landed_state = m.landed_state

    def _on_command_ack(self, m, now):
        if m.target_system not in (0, self._sysid) or m.target_component not in (0, self.cfg.component_id):
            self._counts["foreign"] += 1
            return
        self._acks[m.command] = m.result

    def _on_param_value(self, m, now):
        name = m.param_id.decode("ascii", "replace") if isinstance(m.param_id, bytes) else str(m.param_id)
        name = name.split("\x00", 1)[0]
        count = self._params.get(name, (0.0, 0, 0))[2]
        self._params[name] = (float(m.param_value), int(m.param_type), count + 1)

    def _on_goal(self, m, t_wall):
        if m.target_system != self._sysid or m.target_component != self.cfg.component_id:
            self._counts["foreign"] += 1         # e.g. a setpoint for the autopilot passing by
            return
        problem = None
        if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            problem = f"frame {m.coordinate_frame} is not LOCAL_NED (1)"
        elif m.type_mask & POSITION_IGNORE:
            problem = "no position (type_mask ignores it)"
        goal = frames.vec_ned_to_nwu((m.x, m.y, m.z))
        self._goal_inbox.append(GoalRequest(tuple(float(c) for c in goal),
                                            (m.get_srcSystem(), m.get_srcComponent()), t_wall, problem))
        self._counts["goal_requests"] += 1

    def _on_statustext(self, m, now):
        text = m.text.decode("utf-8", "replace") if isinstance(m.text, bytes) else str(m.text)
        self._texts.append(text)
        self._text_count += 1

    # ---------------------------------------------------------------- sending

    def _send(self, msg) -> None:
        if self._mav is None:
            raise LinkError(f"link to {self.url} is not open; call open() first")
        with self._tx_lock:
            self._mav.send(msg)

    def _send_heartbeat(self) -> None:
        try:
            self._send(self._mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_ACTIVE))
        except Exception as exc:  # noqa: BLE001 - recorded; the next beat retries
            self._note_io_error(exc)

    def _send_goal_report(self) -> None:
        with self._lock:
            goal = self._reported_goal
        if goal is None:
            return
        x, y, z = frames.vec_nwu_to_ned(goal)
        t_ms = int(1e3 * (time.monotonic() - self._t_open)) & 0xFFFFFFFF
        try:
            self._send(self._mav.position_target_local_ned_encode(
                t_ms, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY, float(x), float(y), float(z),
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        except Exception as exc:  # noqa: BLE001 - recorded; the next report retries
            self._note_io_error(exc)

    def send_statustext(self, text: str, warning: bool = False) -> None:
        """STATUSTEXT, severity INFO or WARNING (broadcast; 50 characters at most, longer is
        cut); never raises."""
        severity = mavlink.MAV_SEVERITY_WARNING if warning else mavlink.MAV_SEVERITY_INFO
        try:
            self._send(self._mav.statustext_encode(severity, text[:50].encode("ascii", "replace")))
        except Exception as exc:  # noqa: BLE001 - best effort: a status text must not stop the loop
            self._note_io_error(exc)

    def send_attitude(self, f_newton: float, eta_d_nwu, t_ms: int) -> float:
        """SET_ATTITUDE_TARGET: q (NED/FRD) of eta_d, thrust f / thrust_max clipped to 0..1,
        body rates ignored. Returns the normalised thrust sent. ValueError on non-finite input."""
        eta = np.asarray(eta_d_nwu, dtype=float)
        if eta.shape != (3,) or not (np.all(np.isfinite(eta)) and math.isfinite(f_newton)):
            raise ValueError(f"refusing to send a non-finite attitude setpoint f={f_newton!r} eta_d={eta_d_nwu!r}")
        q = frames.attitude_nwu_to_ned_quaternion(eta)
        thrust = frames.thrust_to_normalized(float(f_newton), self.vehicle.thrust_max)
        self._send(self._mav.set_attitude_target_encode(
            int(t_ms) & 0xFFFFFFFF, self._sysid, AUTOPILOT_COMPONENT, ATTITUDE_IGNORE_BODY_RATES,
            [float(c) for c in q], 0.0, 0.0, 0.0, thrust))
        return thrust

    def send_torque(self, tau_flu, f_newton: float, t_ms: int) -> tuple[np.ndarray, float]:
        """SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..2] = tau (FRD) / torque_max clipped
        to -1..1, controls[3] = f / thrust_max clipped to 0..1; time_usec = t_ms * 1000.
        Returns (normalised FRD torques, normalised thrust) as sent."""
        tau = np.asarray(tau_flu, dtype=float)
        if tau.shape != (3,) or not (np.all(np.isfinite(tau)) and math.isfinite(f_newton)):
            raise ValueError(f"refusing to send a non-finite torque setpoint tau={tau_flu!r} f={f_newton!r}")
        u = np.clip(frames.vec_nwu_to_ned(tau) / np.asarray(self.vehicle.torque_max, dtype=float), -1.0, 1.0)
        thrust = frames.thrust_to_normalized(float(f_newton), self.vehicle.thrust_max)
        controls = [float(u[0]), float(u[1]), float(u[2]), thrust, 0.0, 0.0, 0.0, 0.0]
        self._send(self._mav.set_actuator_control_target_encode(
            int(t_ms) * 1000, 0, self._sysid, AUTOPILOT_COMPONENT, controls))
        return u, thrust

    # ---------------------------------------------------------------- commands

    def command(self, command: int, params=(), *, ack_timeout: float = ACK_TIMEOUT,
                retries: int = ACK_RETRIES) -> int:
        """Send COMMAND_LONG to the autopilot and wait for its COMMAND_ACK; return MAV_RESULT.

        The same command is resent (confirmation 1, 2, ...) when no ACK comes within
        ack_timeout; IN_PROGRESS extends the wait. One command in flight at a time.
        LinkTimeout when no ACK comes at all.
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        name = _enum_name("MAV_CMD", command)
        with self._cmd_lock:
            for attempt in range(retries + 1):
                with self._lock:
                    self._acks.pop(command, None)
                self._send(self._mav.command_long_encode(
                    self._sysid, AUTOPILOT_COMPONENT, command, attempt, *p))
                result = self._await_ack(command, ack_timeout)
                if result is not None:
                    return result
        raise LinkTimeout(
            f"no COMMAND_ACK for {name} from system {self._sysid} on {self.url} after "
            f"{retries + 1} tries of {ack_timeout:.2g} s; is the vehicle running and answering "
            f"commands?{self._diagnosis()}")

    def _await_ack(self, command: int, ack_timeout: float) -> int | None:
        deadline = time.monotonic() + ack_timeout
        with self._cond:
            while True:
                result = self._acks.pop(command, None)
                if result == mavlink.MAV_RESULT_IN_PROGRESS:
                    deadline = time.monotonic() + ack_timeout
                elif result is not None:
                    return result
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def _command_ok(self, what: str, command: int, params=(), **kw) -> None:
        with self._lock:
            n_before = self._text_count
        result = self.command(command, params, **kw)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            with self._lock:
                new = min(self._text_count - n_before, len(self._texts), 3)
                texts = list(self._texts)[len(self._texts) - new:] if new else []
            said = f"; it said: {' | '.join(texts)}" if texts else ""
            raise VehicleRefused(f"vehicle {self._sysid} on {self.url} refused to {what}: "
                                 f"{_enum_name('MAV_RESULT', result)}{said}")

    def arm(self, force: bool = False) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1); VehicleRefused with the MAV_RESULT name if denied."""
        self._command_ok("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, FORCE_MAGIC if force else 0))
        self._assume(armed=True)

    def disarm(self, force: bool = False) -> None:
        self._command_ok("disarm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, FORCE_MAGIC if force else 0))
        self._assume(armed=False)

    def set_offboard(self) -> None:
        """Switch to the offboard-like mode: PX4/SITL OFFBOARD (main 6), ArduPilot GUIDED_NOGPS."""
        if self.cfg.autopilot == "ardupilot":
            self._set_mode("switch to GUIDED_NOGPS", ARDUCOPTER_MODE_GUIDED_NOGPS, 0)
        else:
            self._set_mode("switch to OFFBOARD", PX4_MAIN_MODE_OFFBOARD, 0)

    def _set_mode(self, what: str, main: int, sub: int) -> None:
        self._command_ok(what, mavlink.MAV_CMD_DO_SET_MODE,
                         (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub))
        self._assume(custom_mode=main if self.cfg.autopilot == "ardupilot" else main << 16 | sub << 24)

    def _assume(self, armed: bool | None = None, custom_mode: int | None = None) -> None:
        """An accepted command updates the vehicle status at once (the next HEARTBEAT, at 1 Hz,
        overrides it), so a stop path right after arm() knows the vehicle is armed."""
        with self._cond:
            if armed is not None:
                flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                self._base_mode = (self._base_mode | flag) if armed else (self._base_mode & ~flag)
            if custom_mode is not None:
                self._base_mode |= mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                self._custom_mode = custom_mode
            self._cond.notify_all()

    def start_offboard(self, send_setpoint: Callable[[], None], *, count: int = 10,
                       period: float = 0.05, keepalive: bool = True) -> None:
        """The PX4 rule: stream setpoints first, then switch mode and arm.

        Calls send_setpoint() count times, period s apart (default 10 in 0.5 s), then
        set_offboard() and arm(). With keepalive, a helper thread keeps calling send_setpoint()
        every period s until both are acknowledged, so a slow ACK cannot starve the stream;
        pass keepalive=False in lockstep (each setpoint advances the vehicle; the stream stays
        live in sim time while nothing is sent). Raises what set_offboard()/arm() raise.
        """
        for i in range(count):
            send_setpoint()
            if i + 1 < count:
                time.sleep(period)
        if not keepalive:
            self.set_offboard()
            self.arm()
            return
        done = threading.Event()
        failure: list[BaseException] = []

        def stream():
            while not done.wait(period):
                try:
                    send_setpoint()
                except BaseException as exc:  # noqa: BLE001 - handed to the caller below
                    failure.append(exc)
                    return

        helper = threading.Thread(target=stream, name="offboard-keepalive", daemon=True)
        helper.start()
        try:
            self.set_offboard()
            self.arm()
        finally:
            done.set()
            helper.join(timeout=2.0)
        if failure:
            raise LinkError(f"the setpoint stream failed while entering offboard: {failure[0]!r}") from failure[0]

    def land_and_disarm(self, timeout: float = 10.0) -> StopReport:
        """Best-effort stop for Ctrl-C/stop paths; never raises VehicleRefused or LinkError.

        Unless the vehicle already reports ON_GROUND: land (PX4/SITL MAV_CMD_NAV_LAND,
        ArduPilot LAND mode) and wait up to timeout s for ON_GROUND or for the vehicle to
        disarm itself. Then disarm if still armed, asking again while it refuses (a vehicle just
        down may still bounce) for up to timeout s. Problems are returned, in words.
        """
        problems: list[str] = []
        st = self.vehicle_status()
        if st.heartbeats == 0:
            problems.append(f"no HEARTBEAT from system {self._sysid} on {self.url}; its state is unknown")
        landed = st.on_ground
        if st.armed and not landed:
            try:
                if self.cfg.autopilot == "ardupilot":
                    self._set_mode("switch to LAND", ARDUCOPTER_MODE_LAND, 0)
                else:
                    nan = math.nan
                    self._command_ok("land", mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, nan, nan, nan, nan))
            except (VehicleRefused, LinkError) as exc:
                problems.append(str(exc))

            def settled():
                s = self._status_locked()
                return s.on_ground or not s.armed

            if not self._wait_for(settled, timeout):
                problems.append(f"vehicle {self._sysid} did not report ON_GROUND within {timeout:.1f} s")
            landed = self.vehicle_status().on_ground
        disarmed = st.heartbeats > 0 and not self.vehicle_status().armed
        deadline = time.monotonic() + timeout
        while not disarmed:
            try:
                self.disarm()
                disarmed = True
            except VehicleRefused as exc:
                # a vehicle that has just touched down may still bounce or settle: ask again
                if time.monotonic() >= deadline:
                    problems.append(str(exc))
                    break
                time.sleep(0.2)
                disarmed = not self.vehicle_status().armed
            except LinkError as exc:
                problems.append(str(exc))
                break
        return StopReport(landed, disarmed, tuple(problems))

    # ---------------------------------------------------------------- parameters

    def _param_number(self, raw: float, ptype: int) -> float:
        if ptype in _INT_PARAM_TYPES and self.cfg.autopilot != "ardupilot":   # PX4: bytewise
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return raw

    def _param_raw(self, value: float, ptype: int) -> float:
        if ptype in _INT_PARAM_TYPES and self.cfg.autopilot != "ardupilot":
            return struct.unpack("<f", struct.pack("<i", int(round(value))))[0]
        return float(value)

    def _param_exchange(self, name: str, send, timeout: float, retries: int):
        """Send (and resend) until a PARAM_VALUE for name arrives; (value, type) or None."""
        for _ in range(retries + 1):
            with self._lock:
                before = self._params.get(name, (0.0, 0, 0))[2]
            send()
            if self._wait_for(lambda: self._params.get(name, (0.0, 0, 0))[2] > before, timeout):
                with self._lock:
                    raw, ptype, _ = self._params[name]
                return self._param_number(raw, ptype), ptype
        return None

    def read_param(self, name: str, *, timeout: float = PARAM_TIMEOUT,
                   retries: int = PARAM_RETRIES) -> float | None:
        """PARAM_REQUEST_READ by name; the value, or None when the autopilot never answers."""
        got = self._param_exchange(name, lambda: self._send(self._mav.param_request_read_encode(
            self._sysid, AUTOPILOT_COMPONENT, name.encode(), -1)), timeout, retries)
        return None if got is None else got[0]

    def set_param(self, name: str, value: float, *, timeout: float = PARAM_TIMEOUT,
                  retries: int = PARAM_RETRIES) -> float:
        """PARAM_SET (with the type the autopilot reported); returns the echoed value.
        LinkTimeout when no echo comes."""
        with self._lock:
            known = self._params.get(name)
        ptype = known[1] if known else mavlink.MAV_PARAM_TYPE_REAL32
        raw = self._param_raw(value, ptype)
        got = self._param_exchange(name, lambda: self._send(self._mav.param_set_encode(
            self._sysid, AUTOPILOT_COMPONENT, name.encode(), raw, ptype)), timeout, retries)
        if got is None:
            raise LinkTimeout(f"no PARAM_VALUE echo for {name} from system {self._sysid} on {self.url} "
                              f"after {retries + 1} tries{self._diagnosis()}")
        return got[0]

    def prepare_autopilot(self) -> list[str]:
        """Before arming: the parameters px4.RULES names for link.autopilot, set where
        link.configure_autopilot allows, else VehicleRefused naming each one and its value.
        Returns what was changed, in words."""
        rules = px4.RULES[self.cfg.autopilot]
        return px4.check(rules, self.read_param, self.set_param, px4.configure_enabled(self.cfg),
                         f"vehicle {self._sysid} on {self.url}")

    def request_message(self, name: str, **kw) -> str:
        """MAV_CMD_REQUEST_MESSAGE for one message by name (e.g. "ODOMETRY"); returns the
        MAV_RESULT name (or "TIMEOUT"). The vehicle sends the message once, after its ACK."""
        msgid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
        if msgid is None:
            raise ValueError(f"unknown MAVLink message {name!r}")
        try:
            return _enum_name("MAV_RESULT", self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (msgid,), **kw))
        except LinkTimeout:
            return "TIMEOUT"

    def request_state(self, **kw) -> dict[str, str]:
        """Ask for one current telemetry set without advancing a lockstep vehicle: requests
        ODOMETRY, LOCAL_POSITION_NED, ATTITUDE_QUATERNION and EXTENDED_SYS_STATE once each;
        follow with wait_state_after(None). Returns {message: MAV_RESULT name or "TIMEOUT"}."""
        return {name: self.request_message(name, **kw)
                for name in ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE")}

    def request_rates(self, hz: float | None = None, **kw) -> dict[str, str]:
        """MAV_CMD_SET_MESSAGE_INTERVAL for the state messages at hz (default link.telemetry_hz)
        and EXTENDED_SYS_STATE/SYS_STATUS at min(hz, 10). Returns {message: MAV_RESULT name or
        "TIMEOUT"}; refusals are reported, not raised (default streams may already suffice)."""
        hz = self.cfg.telemetry_hz if hz is None else float(hz)
        if not hz > 0:
            raise ValueError(f"telemetry rate must be > 0 Hz (got {hz})")
        out = {}
        for name in STATE_MESSAGES + STATUS_MESSAGES:
            rate = hz if name in STATE_MESSAGES else min(hz, STATUS_RATE_MAX_HZ)
            msgid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            try:
                result = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                      (msgid, round(1e6 / rate), 0, 0, 0, 0, 0), **kw)
                out[name] = _enum_name("MAV_RESULT", result)
            except LinkTimeout:
                out[name] = "TIMEOUT"
        return out


class _Writer:
    """The file object our MAVLink encoder writes to: the transport, plus the raw tap."""

    def __init__(self, link: Link, conn):
        self._link, self._conn = link, conn

    def write(self, buf) -> None:
        self._conn.write(buf)
        link = self._link
        link._tx_counts["tx"] += 1
        if link._on_raw is not None:
            link._tap("tx", time.time(), bytes(buf), link._tx_counts)


def _peer_closed(sock) -> bool:
    """True when a TCP peer has closed (readable, yet no byte): pymavlink's tcpin recv() also
    returns nothing for a client just accepted whose first bytes are still on the way."""
    try:
        return sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
    except (BlockingIOError, InterruptedError):
        return False
    except OSError:
        return True


def _quat_to_eta(q) -> tuple[np.ndarray, bool]:
    """NED/FRD quaternion -> paper eta; (nan, False) when the quaternion is not usable."""
    try:
        return frames.attitude_ned_quaternion_to_nwu(q), True
    except ValueError:
        return np.full(3, math.nan), False
