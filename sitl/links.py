"""The SITL's MAVLink links and the router between them.

    parse_listen(url) -> ListenSpec         udpin: / udpout: / tcpin: / serial, else LinkError
    open_port(spec, parser_factory) -> Port
    Router(ports)                           receive, route, send to all

Links (`--listen`, repeatable):
- `udpin:HOST:PORT` binds and answers every peer that has talked to it (the most recent always,
  the others until 30 s of silence); port 0 picks a free port.
- `udpout:HOST:PORT` sends to a listener, as PX4 SITL does to QGroundControl (14550) and the
  offboard API (14540), and reads the replies on the same socket.
- `tcpin:HOST:PORT` listens; every accepted client is part of the link.
- `/dev/PATH:BAUD` a serial device (pyserial; the baud defaults to 57600).

Routing, as a MAVLink router does (MAVLink routing rules): the source (system, component) of
every message received on a link is learned as living there. A received message goes to the
other links by its target: a broadcast (no target, or target system 0) to all of them; target
component 0 to every link where that system was seen; otherwise to the link where that exact
(system, component) was seen, and nowhere when it was never seen. It is never sent back where
it came from, and it is forwarded byte for byte (its sender's sequence and signature intact).
The SITL's own messages go out on every link.
"""
from __future__ import annotations

import os
import re
import select
import socket
import time
from typing import NamedTuple

from twdrone_mav.errors import LinkError

DEFAULT_BAUD = 57600
PEER_EXPIRY_S = 30.0
MAX_PEERS = 16
READ_SIZE = 65536
OUTBOX_LIMIT = 65536      # bytes waiting for a slow stream reader before messages are dropped
ACCEPTED_FORMS = ("udpin:HOST:PORT (listen), udpout:HOST:PORT (send to a listener, e.g. "
                  "udpout:127.0.0.1:14550 for QGroundControl), tcpin:HOST:PORT (listen for TCP "
                  "clients), /dev/PATH:BAUD (serial, e.g. /dev/ttyUSB0:921600; baud defaults to 57600)")

_NET = re.compile(r"^(udpin|udpout|tcpin):([A-Za-z0-9_.\-]+):(\d{1,5})$")
_SERIAL = re.compile(r"^(/dev/[A-Za-z0-9_.\-/]+)(?::(\d{1,8}))?$")


class ListenSpec(NamedTuple):
    kind: str        # "udpin" | "udpout" | "tcpin" | "serial"
    host: str        # host, or the device path for serial
    port: int        # port, or the baud rate for serial
    url: str


def parse_listen(url: str) -> ListenSpec:
    """One link URL, or LinkError naming it and the accepted forms (one line, no traceback)."""
    text = str(url).strip()
    m = _NET.match(text)
    if m:
        kind, host, port = m.group(1), m.group(2), int(m.group(3))
        lowest = 1 if kind == "udpout" else 0
        if not lowest <= port <= 65535:
            raise LinkError(f"--listen {url!r}: port {port} is not in {lowest}..65535; use one of: "
                            f"{ACCEPTED_FORMS}")
        return ListenSpec(kind, host, port, text)
    m = _SERIAL.match(text)
    if m:
        baud = int(m.group(2)) if m.group(2) else DEFAULT_BAUD
        if baud <= 0:
            raise LinkError(f"--listen {url!r}: the baud rate must be > 0; use one of: {ACCEPTED_FORMS}")
        return ListenSpec("serial", m.group(1), baud, text)
    hint = " (say udpin: to listen or udpout: to send)" if text.startswith("udp:") else ""
    raise LinkError(f"--listen {url!r} is not a link URL{hint}; use one of: {ACCEPTED_FORMS}")


class Port:
    """One link. Subclasses provide fds(), _read_chunks() -> [(peer key, bytes)], write(buf)."""

    datagrams = False   # a read holds whole messages (a truncated tail is garbage)

    def __init__(self, spec: ListenSpec, parser_factory):
        self.spec = spec
        self._new_parser = parser_factory
        self._parsers = {}
        self.counters = {"garbage": 0}

    @property
    def url(self) -> str:
        return self.spec.url

    def bound_url(self) -> str:
        return self.spec.url

    def parsers(self):
        return list(self._parsers.values())

    def read(self):
        """The messages that arrived (BAD_DATA included), [] if nothing did."""
        out = []
        for key, data in self._read_chunks():
            mav = self._parsers.get(key)
            if mav is None:
                mav = self._parsers[key] = self._new_parser()
            try:
                out.extend(mav.parse_buffer(data) or [])
            except Exception:  # pymavlink raises more than MAVError on hostile input
                self.counters["garbage"] += 1
                _reset(mav)
            if self.datagrams and mav.buf_len() > 0:
                self.counters["garbage"] += 1
                _reset(mav)
        return out

    def close(self):
        pass


def _reset(mav):
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = 8   # HEADER_LEN_V1 + 2: start looking for a header again


class _Outbox:
    """Non-blocking writes to a stream (TCP client, serial device): what the kernel does not take
    now waits here, whole messages only, up to OUTBOX_LIMIT bytes; beyond that new messages are
    dropped (counted), so a slow or absent reader never stalls the SITL's loop."""

    def __init__(self, send):
        self.send = send          # bytes -> bytes written (BlockingIOError when none)
        self.pending = bytearray()
        self.dropped = 0

    def write(self, buf) -> None:
        if len(self.pending) + len(buf) > OUTBOX_LIMIT:
            self.dropped += 1
        else:
            self.pending += buf
        self.flush()

    def flush(self) -> None:
        while self.pending:
            try:
                n = self.send(bytes(self.pending))
            except (BlockingIOError, InterruptedError):
                return
            if not n:
                return
            del self.pending[:n]


class UdpIn(Port):
    datagrams = True

    def __init__(self, spec, parser_factory):
        super().__init__(spec, parser_factory)
        self.port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.port.bind((spec.host, spec.port))
        self.port.setblocking(False)
        self.peers: dict[tuple, float] = {}   # address -> last heard (monotonic)

    def bound_url(self):
        host, number = self.port.getsockname()[:2]
        return f"udpin:{host}:{number}"

    def fds(self):
        return [self.port.fileno()]

    def _read_chunks(self):
        chunks = []
        while True:
            try:
                data, addr = self.port.recvfrom(READ_SIZE)
            except (BlockingIOError, InterruptedError):
                return chunks
            except OSError:      # e.g. an ICMP refusal from a peer that left
                return chunks
            self.peers[addr] = time.monotonic()
            chunks.append((addr, data))
            if len(chunks) >= 64:
                return chunks

    def write(self, buf):
        now = time.monotonic()
        newest = max(self.peers, key=self.peers.get) if self.peers else None
        for addr, seen in list(self.peers.items()):
            if addr != newest and (now - seen > PEER_EXPIRY_S or len(self.peers) > MAX_PEERS):
                del self.peers[addr]
                continue
            try:
                self.port.sendto(buf, addr)
            except OSError:
                pass

    def close(self):
        self.port.close()


class UdpOut(Port):
    datagrams = True

    def __init__(self, spec, parser_factory):
        super().__init__(spec, parser_factory)
        self.port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port.setblocking(False)
        try:
            self.dest = socket.getaddrinfo(spec.host, spec.port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
        except socket.gaierror as exc:
            self.port.close()
            raise LinkError(f"--listen {spec.url!r}: cannot resolve {spec.host!r} ({exc})") from None
        self.port.bind(("0.0.0.0", 0))

    def fds(self):
        return [self.port.fileno()]

    def _read_chunks(self):
        chunks = []
        while len(chunks) < 64:
            try:
                data, _ = self.port.recvfrom(READ_SIZE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:      # ECONNREFUSED: nobody listens there yet
                break
            chunks.append(("dest", data))
        return chunks

    def write(self, buf):
        try:
            self.port.sendto(buf, self.dest)
        except OSError:
            pass

    def close(self):
        self.port.close()


class TcpIn(Port):
    def __init__(self, spec, parser_factory):
        super().__init__(spec, parser_factory)
        self.listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listen.bind((spec.host, spec.port))
        self.listen.listen(4)
        self.listen.setblocking(False)
        self.clients: list[socket.socket] = []
        self.outboxes: dict[socket.socket, _Outbox] = {}

    def bound_url(self):
        host, number = self.listen.getsockname()[:2]
        return f"tcpin:{host}:{number}"

    def fds(self):
        return [self.listen.fileno()] + [c.fileno() for c in self.clients]

    def _read_chunks(self):
        while True:
            try:
                client, _ = self.listen.accept()
            except (BlockingIOError, InterruptedError, OSError):
                break
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients.append(client)
            self.outboxes[client] = _Outbox(client.send)
        chunks = []
        for client in list(self.clients):
            try:
                data = client.recv(READ_SIZE)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:       # the client left
                self._drop(client)
                continue
            chunks.append((client.fileno(), data))
        return chunks

    def _drop(self, client):
        self.clients.remove(client)
        self.outboxes.pop(client, None)
        self._parsers.pop(client.fileno(), None)
        client.close()

    def write(self, buf):
        for client in list(self.clients):
            try:
                self.outboxes[client].write(buf)
            except OSError:        # the client is gone (EPIPE, ECONNRESET)
                self._drop(client)

    def close(self):
        for client in list(self.clients):
            client.close()
        self.listen.close()


class Serial(Port):
    def __init__(self, spec, parser_factory):
        super().__init__(spec, parser_factory)
        try:
            import serial
        except ImportError:
            raise LinkError(f"--listen {spec.url!r}: serial links need pyserial (`pip install pyserial`)") from None
        try:
            self.dev = serial.Serial(spec.host, spec.port, timeout=0, dsrdtr=False, rtscts=False,
                                     xonxoff=False)
        except (OSError, ValueError, serial.SerialException) as exc:
            raise LinkError(f"--listen {spec.url!r}: cannot open the serial device ({exc})") from None
        os.set_blocking(self.dev.fileno(), False)
        self.outbox = _Outbox(lambda b: os.write(self.dev.fileno(), b))

    def fds(self):
        return [self.dev.fileno()]

    def _read_chunks(self):
        try:
            data = self.dev.read(READ_SIZE)
        except Exception:  # noqa: BLE001 - a device that went away reads as nothing
            return []
        return [("serial", data)] if data else []

    def write(self, buf):
        try:
            self.outbox.write(buf)
        except OSError:    # a vanished device: this message is lost
            self.counters["write_errors"] = self.counters.get("write_errors", 0) + 1

    def close(self):
        self.dev.close()


_KINDS = {"udpin": UdpIn, "udpout": UdpOut, "tcpin": TcpIn, "serial": Serial}


def open_port(spec: ListenSpec, parser_factory) -> Port:
    try:
        return _KINDS[spec.kind](spec, parser_factory)
    except OSError as exc:
        raise LinkError(f"--listen {spec.url!r}: {exc.strerror or exc}") from None


class Router:
    """The links of one SITL: read them all, route between them, send to all."""

    def __init__(self, ports: list[Port], own: tuple[int, int]):
        self.ports = ports
        self.own = own
        self.routes: dict[tuple[int, int], Port] = {}
        self.counters = {"forwarded": 0, "unroutable": 0, "cut": 0}
        self.cut = lambda: False   # a link_cut fault (faults.py): nothing in or out while it holds

    def fds(self):
        return [fd for p in self.ports for fd in p.fds()]

    def wait(self, timeout: float) -> None:
        try:
            select.select(self.fds(), [], [], timeout)
        except (OSError, ValueError):
            time.sleep(timeout)

    def receive(self):
        """[(port, msg)] of everything that arrived on any link (read and dropped while cut)."""
        got = [(p, m) for p in self.ports for m in p.read()]
        if got and self.cut():
            self.counters["cut"] += len(got)
            return []
        return got

    def write(self, buf) -> None:
        """The SITL's own messages: every link (the file object of the SITL's encoder)."""
        for p in (() if self.cut() else self.ports):   # a link_cut fault: nothing goes out
            p.write(buf)

    def route(self, port: Port, msg) -> None:
        """Learn where msg's sender lives and forward msg to the other links it is meant for."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src != self.own:
            self.routes[src] = port
        if len(self.ports) < 2:
            return
        ts = getattr(msg, "target_system", 0) or 0
        tc = getattr(msg, "target_component", 0) or 0
        if (ts, tc) == self.own:
            return
        sent = False
        for other in self.ports:
            if other is port:
                continue
            if ts == 0 or (tc == 0 and any(s == ts and p is other for (s, _), p in self.routes.items())) \
                    or self.routes.get((ts, tc)) is other:
                other.write(bytes(msg.get_msgbuf()))
                sent = True
        if sent:
            self.counters["forwarded"] += 1
        elif ts != 0 and ts != self.own[0]:
            self.counters["unroutable"] += 1

