"""One vehicle's MAVLink transport: the URL, the pymavlink connection, the I/O thread, the sends.

    parse_connection(url) -> ConnectionArgs     one strict URL parser (LinkError on anything else)
    Transport(link_cfg, on_raw=None)            what every service of the link (link/*.py) shares

The I/O thread is the only reader of the connection: it parses every datagram with pymavlink's
MAVLink 2 parser in robust mode (garbage becomes a counted BAD_DATA, never an exception), keeps
only what comes from the autopilot (link.system_id, component 1; everything else is counted as
foreign) and hands each message to the handler a service registered for its type, with `cond`
held, then notifies `cond`. Messages in `from_anyone` (goal requests) skip the source filter. The
same thread sends the companion HEARTBEAT at 1 Hz and runs the periodic sends registered with
every(). Sends from any thread go through one lock around the pymavlink write.
"""
from __future__ import annotations

import collections
import contextlib
import re
import socket
import threading
import time
from typing import Callable, NamedTuple

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkError
from ..settings import LinkConfig
from .signing import load_signing_key

AUTOPILOT_COMPONENT = 1                 # MAV_COMP_ID_AUTOPILOT1: the only component we trust
HEARTBEAT_PERIOD = 1.0                  # s
DEFAULT_SERIAL_BAUD = 57600

RawTap = Callable[[str, float, bytes], None]

ACCEPTED_URLS = ("udpin:HOST:PORT (listen), udpout:HOST:PORT (send to the vehicle), "
                 "tcp:HOST:PORT (connect), tcpin:HOST:PORT (listen), "
                 "/dev/ttyACM0:921600 or COM3:115200 (serial; the baud defaults to 57600)")


ONBOARD_CONTROLLER = 18   # MAV_TYPE_ONBOARD_CONTROLLER: what a companion says it is
SETPOINTS = ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET")   # what flies a vehicle

class ConnectionArgs(NamedTuple):
    """What ``mavutil.mavlink_connection`` gets: device string and baud (serial only)."""
    kind: str            # "udpin" | "udpout" | "tcp" | "tcpin" | "serial"
    device: str          # e.g. "udpout:127.0.0.1:14540" or "/dev/ttyACM0"
    baud: int | None     # serial only
    host: str | None
    port: int | None


_NET_RE = re.compile(r"^(udpin|udpout|tcp|tcpin):([A-Za-z0-9_.\-]+):(\d{1,5})$")
# any absolute path: /dev/ttyACM0, a udev link such as /dev/serial/by-id/..., or a link elsewhere
_SERIAL_RE = re.compile(r"^(/[A-Za-z0-9_.\-/]+|COM\d{1,3})(?::(\d{1,8}))?$", re.IGNORECASE)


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


class _Periodic:
    __slots__ = ("period", "send", "due")

    def __init__(self, period: float, send: Callable[[], None]):
        self.period, self.send, self.due = period, send, 0.0


class Transport:
    """The connection and its I/O thread; `lock` guards every service's received state."""

    def __init__(self, link_cfg: LinkConfig, on_raw: RawTap | None = None):
        self.cfg = link_cfg
        self.url = link_cfg.connection
        self.args = parse_connection(link_cfg.connection)
        self.sysid = link_cfg.system_id
        self.lock = threading.Lock()
        self.cond = threading.Condition(self.lock)
        self.counts: collections.Counter = collections.Counter()      # under lock
        self.handlers: dict[str, Callable] = {}      # type -> handler(msg, t_monotonic), cond held
        self.from_anyone: dict[str, Callable] = {}   # type -> handler(msg, t_wall), any source
        # other onboard controllers heard: (system, component, "HEARTBEAT" | "setpoints") -> the
        # monotonic time last heard (_note_controller)
        self.controllers: dict[tuple, float] = {}
        self.t_open = time.monotonic()
        self.mav = None                               # the encoder/parser while open
        self._on_raw = on_raw
        self._tx_lock = threading.Lock()
        self._tx_counts: collections.Counter = collections.Counter()   # under _tx_lock
        self._periodic: list[_Periodic] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn = None
        self._io_error = ""
        self._last_seq: int | None = None

    def every(self, period: float, send: Callable[[], None]) -> None:
        """Have the I/O thread call send() every period s (its failures are counted as io_errors)."""
        self._periodic.append(_Periodic(period, send))

    # ---------------------------------------------------------------- lifecycle

    def open(self) -> None:
        if self._conn is not None:
            raise LinkError(f"link to {self.url} is already open")
        key = load_signing_key(self.cfg.signing_key_file) if self.cfg.signing_key_file else None
        a = self.args
        try:
            conn = mavutil.mavlink_connection(
                a.device, baud=a.baud or DEFAULT_SERIAL_BAUD, source_system=self.sysid,
                source_component=self.cfg.component_id, autoreconnect=False, retries=0)
        except ImportError as exc:
            raise LinkError(f"cannot open {self.url}: {exc}; serial links need pyserial "
                            f"(`pip install pyserial`)") from None
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open {self.url}: {exc}; is the address free / the vehicle "
                            f"listening / the device present?") from None
        mav = mavlink.MAVLink(_Writer(self, conn), srcSystem=self.sysid,
                              srcComponent=self.cfg.component_id)
        mav.robust_parsing = True
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.allow_unsigned_callback = lambda _mav, _msgid: False   # reject, counted
            mav.signing.link_id = 0
            epoch_2015 = 1420070400
            mav.signing.timestamp = int((max(time.time(), epoch_2015) - epoch_2015) * 100_000)
        self._conn, self.mav = conn, mav
        self.t_open = time.monotonic()
        self._stop.clear()
        self._thread = threading.Thread(target=self._io_loop, name=f"mavlink-link {self.url}",
                                        daemon=True)
        self._thread.start()

    def close(self) -> None:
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
        self.mav = None

    # ---------------------------------------------------------------- for the services

    def send(self, msg) -> None:
        if self.mav is None:
            raise LinkError(f"link to {self.url} is not open; call open() first")
        with self._tx_lock:
            self.mav.send(msg)

    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait (cond held while predicate runs) until predicate() is true; False at timeout."""
        if self.mav is None:
            raise LinkError(f"link to {self.url} is not open; call open() first")
        deadline = time.monotonic() + timeout
        with self.cond:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self.cond.wait(remaining)
            return True

    def diagnosis(self) -> str:
        """What the counters say about a silence, for error messages ("" when nothing)."""
        with self.lock:
            c = dict(self.counts)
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

    def note_io_error(self, exc: Exception) -> None:
        with self.lock:
            self.counts["io_errors"] += 1
            self._io_error = f"{type(exc).__name__}: {exc}"

    def counters(self) -> dict[str, int]:
        with self.lock:
            c = collections.Counter(self.counts)
        with self._tx_lock:
            c.update(self._tx_counts)
        c = dict(c)
        if self.mav is not None and self.mav.signing.secret_key is not None:
            sg = self.mav.signing
            c["bad_signature"] = sg.badsig_count
            c["unsigned_rejected"] = sg.reject_count - sg.badsig_count
        return c

    def local_address(self) -> tuple[str, int] | None:
        sock = getattr(self._conn, "port", None)
        try:
            host, port = sock.getsockname()[:2]
        except (AttributeError, OSError, ValueError):
            return None
        return (host, port) if port else None

    # ---------------------------------------------------------------- I/O thread

    def _io_loop(self) -> None:
        conn, mav = self._conn, self.mav
        rx_guard = self._tx_lock if mav.signing.secret_key is not None else contextlib.nullcontext()
        next_hb = time.monotonic()
        for task in self._periodic:
            task.due = next_hb
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb = next_hb + HEARTBEAT_PERIOD if now - next_hb < HEARTBEAT_PERIOD else now + HEARTBEAT_PERIOD
            for task in self._periodic:
                if now >= task.due:
                    self._try(task.send)
                    task.due = now + task.period
            wake = min([next_hb] + [task.due for task in self._periodic])
            try:
                if not conn.select(min(0.05, max(0.0, wake - now))):
                    continue
                data = conn.recv(4096)
            except Exception as exc:  # noqa: BLE001 - any transport failure is recorded, not fatal
                self.note_io_error(exc)
                self._stop.wait(0.1)
                continue
            if not data:
                if self.args.kind == "tcp":        # EOF: the vehicle closed the connection
                    self.note_io_error(LinkError(f"the vehicle closed the TCP connection {self.url}"))
                    return
                if self.args.kind == "tcpin" and getattr(conn, "port", None) is not None \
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
                with self.lock:
                    self.counts["bad_data"] += 1
                continue
            for msg in msgs:
                self._dispatch(msg, now, t_wall)

    def _try(self, send: Callable[[], None]) -> None:
        try:
            send()
        except Exception as exc:  # noqa: BLE001 - recorded; the next period retries
            self.note_io_error(exc)

    def _send_heartbeat(self) -> None:
        self._try(lambda: self.send(self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink.MAV_STATE_ACTIVE)))

    def _tap(self, direction: str, t_wall: float, raw: bytes, counts) -> None:
        try:
            self._on_raw(direction, t_wall, raw)
        except Exception:  # noqa: BLE001 - a broken logger must not break the link; counted
            counts["tap_errors"] += 1

    def _dispatch(self, msg, now: float, t_wall: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            key = "signature_rejected" if "signature" in str(msg.reason) else "bad_data"
            with self.lock:
                self.counts[key] += 1
            return
        with self.cond:
            if self._on_raw is not None:
                self._tap("rx", t_wall, bytes(msg.get_msgbuf()), self.counts)
            self.counts["rx"] += 1
            anyone = self.from_anyone.get(mtype)
            if anyone is not None:
                anyone(msg, t_wall)
                return
            if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != AUTOPILOT_COMPONENT:
                self.counts["foreign"] += 1
                self._note_controller(msg, mtype, now)
                return
            seq = msg.get_seq()
            if self._last_seq is not None:
                self.counts["lost"] += (seq - self._last_seq - 1) % 256
            self._last_seq = seq
            handler = self.handlers.get(mtype)
            if handler is None:
                self.counts["unknown" if mtype.startswith("UNKNOWN") else "unhandled"] += 1
                return
            try:
                handler(msg, now)
            except (ValueError, TypeError, OverflowError):
                self.counts["bad_data"] += 1
                return
            self.cond.notify_all()

    def _note_controller(self, msg, mtype: str, now: float) -> None:
        """Another onboard controller on this vehicle's network (a router, or the autopilot,
        forwards it here): its HEARTBEAT, or setpoints it sends our vehicle. Never our own: a
        link does not hear what it sends."""
        if mtype == "HEARTBEAT" and msg.type == ONBOARD_CONTROLLER:
            kind = "HEARTBEAT"
        elif mtype in SETPOINTS and getattr(msg, "target_system", None) in (0, self.sysid):
            kind = "setpoints"
        else:
            return
        self.controllers[(msg.get_srcSystem(), msg.get_srcComponent(), kind)] = now

    def _write(self, conn, buf) -> None:
        conn.write(buf)
        self._tx_counts["tx"] += 1
        if self._on_raw is not None:
            self._tap("tx", time.time(), bytes(buf), self._tx_counts)


class _Writer:
    """The file object our MAVLink encoder writes to: the transport, plus the raw tap."""

    def __init__(self, transport: Transport, conn):
        self._transport, self._conn = transport, conn

    def write(self, buf) -> None:
        self._transport._write(self._conn, buf)


def _peer_closed(sock) -> bool:
    """True when a TCP peer has closed (readable, yet no byte): pymavlink's tcpin recv() also
    returns nothing for a client just accepted whose first bytes are still on the way."""
    try:
        return sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
    except (BlockingIOError, InterruptedError):
        return False
    except OSError:
        return True
