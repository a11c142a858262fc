"""The vehicle's range sensors as it sends them (issue 32): OBSTACLE_DISTANCE, the 360-degree
ring of a lidar on the autopilot, kept as received; the companion's map turns each frame into
world points (model.frames.obstacle_distance_points) with the pose it had then.

Kept under the transport's lock in a bounded inbox (a companion that stops taking them loses
the oldest, counted `range_frames_dropped`); a frame whose fields cannot be a ring (no
increment, a frame other than body FRD or local NED, min above max) is counted
`range_frames_invalid` and dropped, never raised on the I/O thread.
"""
from __future__ import annotations

import collections
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .transport import Transport

RANGE_INBOX = 32   # frames: 3 s of a 10 Hz ring
RING_FRAMES = (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_LOCAL_NED)


class RangeFrame(NamedTuple):
    """One OBSTACLE_DISTANCE as sent (MAVLink's units: cm, degrees)."""
    t_received: float            # time.monotonic() of its arrival
    time_usec: int               # the vehicle's stamp
    distances: tuple             # 72 uint16 cm (UINT16_MAX unknown, max_distance + 1 nothing)
    increment_deg: float         # increment_f where set, else increment
    angle_offset_deg: float
    min_cm: int
    max_cm: int
    frame: int                   # MAV_FRAME_BODY_FRD or MAV_FRAME_LOCAL_NED


class RangeSensors:
    def __init__(self, transport: Transport):
        self._t = transport
        self._inbox: collections.deque = collections.deque(maxlen=RANGE_INBOX)
        transport.handlers["OBSTACLE_DISTANCE"] = self._on_obstacle_distance

    def take(self) -> list[RangeFrame]:
        """The frames received since the last call, oldest first (never blocks on I/O)."""
        with self._t.lock:
            out = list(self._inbox)
            self._inbox.clear()
        return out

    def _on_obstacle_distance(self, m, now):   # I/O thread, the transport's cond held
        counts = self._t.counts
        # increment_f wins where set (negative: counter-clockwise), else the whole degrees
        increment = float(m.increment_f) if m.increment_f != 0 else float(m.increment)
        frame = getattr(m, "frame", mavlink.MAV_FRAME_GLOBAL)
        # MAVLink: frame 0 (GLOBAL) on an old sender means body FRD
        frame = mavlink.MAV_FRAME_BODY_FRD if frame == mavlink.MAV_FRAME_GLOBAL else frame
        if not (increment != 0 and abs(increment) < 360) or frame not in RING_FRAMES \
                or m.min_distance >= m.max_distance:
            counts["range_frames_invalid"] += 1
            return
        if len(self._inbox) == self._inbox.maxlen:
            counts["range_frames_dropped"] += 1
        self._inbox.append(RangeFrame(now, int(m.time_usec), tuple(int(d) for d in m.distances),
                                      increment, float(getattr(m, "angle_offset", 0.0)),
                                      int(m.min_distance), int(m.max_distance), int(frame)))
        counts["range_frames"] += 1
