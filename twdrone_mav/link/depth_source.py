"""Where the companion's depth frames come from (issue 32, [sensing.depth]): a camera's stream,
as model.depth_camera.DepthFrames, beside the autopilot's MAVLink link.

    DepthSource      the interface: take_frames() (never blocks on I/O), counters(), close()
    UdpDepthSource   the SITL's camera over loopback UDP (source = "sitl"; the framing:
                     model/depth_wire.py)
    link/realsense.py  an Intel RealSense on this computer (source = "realsense", the
                     `realsense` extra)

A receive thread fills a bounded inbox (a companion that stops taking loses the oldest,
counted `depth_frames_dropped`); a datagram that is not a whole, sane frame is counted
`depth_frames_invalid` and dropped, never raised; a gap in the sender's sequence is counted
`depth_frames_lost`. A source configured but silent for NO_FRAMES_S after the first take is
said once on stderr. control/session.py opens the one [sensing.depth] names and attaches it to
the Link, whose take_range_frames() hands its frames to the loop after the ring's.
"""
from __future__ import annotations

import collections
import logging
import select
import socket
import threading
import time

from ..model import depth_wire

log = logging.getLogger(__name__)

DEPTH_INBOX = 8      # frames: half a second of a 15 Hz camera (older ones are stale at their cycle)
NO_FRAMES_S = 2.0    # s of wall time from the first take without a frame: said once
POLL_S = 0.1         # s: the receive thread's longest wait, so close() is prompt
RECV_BUFFER = 1 << 20
POLL_MAX = 64        # datagrams read under the lock at once: a flood never holds the loop up


class DepthSource:
    """The interface, with the inbox and counters every source shares. A source's thread calls
    _put(frame) with self.lock held; take_frames() calls _poll() with it held first (a source
    that can read what has already arrived without waiting does, so a lockstep companion has
    every frame sent before the telemetry it planned on)."""

    describe = "a depth source"

    def __init__(self, inbox: int = DEPTH_INBOX):
        self.lock = threading.Lock()
        self._inbox: collections.deque = collections.deque(maxlen=inbox)
        self.counts = collections.Counter({"depth_frames": 0, "depth_frames_dropped": 0,
                                           "depth_frames_invalid": 0, "depth_frames_lost": 0})
        self._stop = threading.Event()
        self._thread = None
        self.clock = None   # t_monotonic -> the vehicle's time_usec (Link.attach_depth sets it)
        self._first_take = None
        self._said_silent = False

    def start(self) -> "DepthSource":
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def take_frames(self) -> list:
        """The frames received since the last call, oldest first (never blocks on I/O)."""
        with self.lock:
            self._poll()
            out = list(self._inbox)
            self._inbox.clear()
        self._say_if_silent()
        return out

    def counters(self) -> dict[str, int]:
        with self.lock:
            return dict(self.counts)

    def close(self) -> None:
        """Stop the thread (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _put(self, frame) -> None:   # self.lock held
        if len(self._inbox) == self._inbox.maxlen:
            self.counts["depth_frames_dropped"] += 1
        self._inbox.append(frame)
        self.counts["depth_frames"] += 1

    def _poll(self) -> None:   # self.lock held
        pass

    def _run(self) -> None:
        raise NotImplementedError

    def _say_if_silent(self) -> None:
        now = time.monotonic()
        self._first_take = now if self._first_take is None else self._first_take
        if (not self._said_silent and not self.counts["depth_frames"]
                and now - self._first_take > NO_FRAMES_S):
            self._said_silent = True
            log.warning("twdrone: sensing.depth.source is set, but no depth frame from %s in %g s: "
                        "planning without the camera", self.describe, NO_FRAMES_S)


class UdpDepthSource(DepthSource):
    """The SITL's depth camera (sitl/depth_link.py sends each frame as one datagram here).
    Bound at construction (port 0: a free one, in .port), so a sender started after it never
    sends into nothing; start() starts the receive thread."""

    def __init__(self, address: str = "127.0.0.1", port: int = 0, inbox: int = DEPTH_INBOX):
        super().__init__(inbox)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER)
            self.sock.bind((address, port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.address, self.port = self.sock.getsockname()[0:2]
        self.describe = f"udp {self.address}:{self.port}"
        self._seq = None

    def _run(self):
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.sock], [], [], POLL_S)
            except (OSError, ValueError):   # closed under it
                return
            if ready:
                with self.lock:
                    self._poll()

    def _poll(self):   # self.lock held: the datagrams already here, in order
        for _ in range(POLL_MAX):
            try:
                data = self.sock.recv(depth_wire.MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:   # closed, or an ICMP error of an earlier send: nothing to read
                return
            try:
                seq, frame = depth_wire.decode(data)
            except ValueError:
                self.counts["depth_frames_invalid"] += 1
                continue
            gap = (seq - self._seq - 1) & 0xFFFFFFFF if self._seq is not None else 0
            if gap < 1 << 31:   # else a repeat, or the sender started again: nothing lost
                self.counts["depth_frames_lost"] += gap
            self._seq = seq
            self._put(frame)

    def close(self):
        super().close()
        self.sock.close()
