"""What a preflight check asks of the link and the loop never does: how often each telemetry
message arrives, the vehicle's last SYS_STATUS / AUTOPILOT_VERSION / HEARTBEAT as sent, and a
TIMESYNC round trip.

The probe wraps the handlers the other services registered (it is built last), so it only
watches: what they do with a message is unchanged. Its handlers run in the I/O thread with the
transport's cond held, like theirs.
"""
from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .transport import Transport

WATCHED = ("HEARTBEAT", "ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION",
           "EXTENDED_SYS_STATE", "SYS_STATUS", "AUTOPILOT_VERSION", "TIMESYNC")
ARRIVALS_KEPT = 4096                    # per message type: several seconds at 100 Hz


class TimeSync(NamedTuple):
    """One TIMESYNC exchange: round trip (s) and the vehicle's clock minus ours at its middle."""
    round_trip_s: float
    offset_s: float


class Arrivals:
    """The last ARRIVALS_KEPT arrival times of one message type, in a ring allocated once: a
    deque of floats grew by a float object per message up to its bound (1 MB over 9 types)."""

    def __init__(self):
        self._t = np.full(ARRIVALS_KEPT, np.nan)
        self._n = 0

    def append(self, now: float) -> None:
        self._t[self._n % ARRIVALS_KEPT] = now
        self._n += 1

    def times(self) -> np.ndarray:
        """The kept arrivals, oldest first."""
        if self._n <= ARRIVALS_KEPT:
            return self._t[:self._n]
        return np.roll(self._t, -(self._n % ARRIVALS_KEPT))


class Probe:
    def __init__(self, transport: Transport):
        self._t = transport
        self._arrivals = {name: Arrivals() for name in WATCHED}
        self._last: dict[str, object] = {}
        self._sync: dict[int, int] = {}        # our ts1 (ns) -> the vehicle's tc1 (ns)
        for name in WATCHED:
            inner = transport.handlers.get(name)
            transport.handlers[name] = self._watch(name, inner)

    def _watch(self, name, inner):
        def handler(m, now):
            self._arrivals[name].append(now)
            self._last[name] = m
            if name == "TIMESYNC" and m.tc1 != 0:     # an answer (tc1 = 0 is a request)
                self._sync[int(m.ts1)] = int(m.tc1)
            if inner is not None:
                inner(m, now)
        return handler

    def rate_hz(self, name: str, since: float, until: float) -> float:
        """Arrivals of message `name` per second between two time.monotonic() instants."""
        with self._t.lock:
            t = self._arrivals[name].times()
            n = int(np.count_nonzero((since <= t) & (t < until)))
        return n / (until - since) if until > since else 0.0

    def arrival_times(self, name: str) -> list[float]:
        """time.monotonic() of each kept arrival of message `name`, oldest first."""
        with self._t.lock:
            return self._arrivals[name].times().tolist()

    def last(self, name: str):
        """The last message of that type from the autopilot, or None."""
        with self._t.lock:
            return self._last.get(name)

    def wait_for_message(self, name: str, timeout: float):
        """The next-or-last message of that type within timeout s, or None."""
        self._t.wait_for(lambda: name in self._last, timeout)
        return self.last(name)

    def timesync(self, timeout: float = 0.5) -> TimeSync | None:
        """Send TIMESYNC(tc1 = 0, ts1 = our monotonic ns) and wait for its answer; None if none."""
        t = self._t
        ts1 = time.monotonic_ns()
        t.send(t.mav.timesync_encode(0, ts1))
        if not t.wait_for(lambda: ts1 in self._sync, timeout):
            return None
        back = time.monotonic_ns()
        with t.lock:
            tc1 = self._sync.pop(ts1)
        rtt = (back - ts1) * 1e-9
        return TimeSync(rtt, tc1 * 1e-9 - (ts1 * 1e-9 + rtt / 2))

    def signing(self) -> dict:
        """Whether this end signs (link.signing_key_file) and what the vehicle's side did."""
        t = self._t
        c = t.counters()
        signs = t.mav is not None and t.mav.signing.secret_key is not None
        return {"signs": signs, "key_file": t.cfg.signing_key_file,
                "rejected": c.get("signature_rejected", 0) + c.get("unsigned_rejected", 0)
                + c.get("bad_signature", 0)}


def sensor_names(bits: int) -> list[str]:
    """MAV_SYS_STATUS_SENSOR bit names in a mask, e.g. ['3D_GYRO']."""
    names = []
    for value, entry in sorted(mavlink.enums["MAV_SYS_STATUS_SENSOR"].items()):
        if value and bits & value and value & (value - 1) == 0:
            names.append(entry.name.replace("MAV_SYS_STATUS_SENSOR_", "").replace("MAV_SYS_STATUS_", ""))
    return names
