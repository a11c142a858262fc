"""The vehicle's range sensors as it sends them (issue 32): OBSTACLE_DISTANCE, the 360-degree
ring of a lidar on the autopilot, and DISTANCE_SENSOR, one reading of a single-beam rangefinder
(a ToF, lidar or sonar: PX4 and ArduPilot send one per rangefinder), kept as received; the
companion's map turns each into world rays (model.frames.obstacle_distance_rays,
distance_sensor_points) with the pose it had then.

Kept under the transport's lock in bounded inboxes (a companion that stops taking them loses
the oldest, counted `range_frames_dropped`, `distance_readings_dropped`); a frame whose fields
cannot be a ring (no increment, a frame other than body FRD or local NED, min above max) is
counted `range_frames_invalid`, a reading with min_distance >= max_distance or an orientation
the companion cannot turn into a beam (model.frames.distance_sensor_ray) `distance_readings_invalid`,
and dropped, never raised on the I/O thread.
"""
from __future__ import annotations

import collections
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..model.frames import distance_sensor_ray
from .transport import Transport

RANGE_INBOX = 32   # frames: 3 s of a 10 Hz ring
DISTANCE_INBOX = 128   # readings: 3 s of two 20 Hz rangefinders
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


class DistanceReading(NamedTuple):
    """One DISTANCE_SENSOR as sent (MAVLink's units: cm)."""
    t_received: float            # time.monotonic() of its arrival
    time_usec: int               # the vehicle's stamp: time_boot_ms * 1000
    sensor_id: int               # the message's id (one per rangefinder)
    orientation: int             # MAV_SENSOR_ORIENTATION (100: CUSTOM, see quaternion)
    min_cm: int
    max_cm: int
    current_cm: int
    quality: int                 # signal_quality: 0 unknown, 1 invalid, 2-100
    quaternion: tuple            # [w, x, y, z] body FRD for CUSTOM (MAVLink 2), else zeros


class RangeSensors:
    def __init__(self, transport: Transport):
        self._t = transport
        self._inbox: collections.deque = collections.deque(maxlen=RANGE_INBOX)
        self._readings: collections.deque = collections.deque(maxlen=DISTANCE_INBOX)
        transport.handlers["OBSTACLE_DISTANCE"] = self._on_obstacle_distance
        transport.handlers["DISTANCE_SENSOR"] = self._on_distance_sensor

    def take(self) -> list:
        """The ring's frames received since the last call, then the rangefinders' readings, each
        oldest first (never blocks on I/O; control/sensing.py inserts them in this order)."""
        with self._t.lock:
            out = list(self._inbox) + list(self._readings)
            self._inbox.clear()
            self._readings.clear()
        return out

    def _on_distance_sensor(self, m, now):   # I/O thread, the transport's cond held
        counts = self._t.counts
        q = tuple(float(v) for v in getattr(m, "quaternion", (0.0, 0.0, 0.0, 0.0)))   # MAVLink 2
        try:
            distance_sensor_ray(m.orientation, q)
            valid = m.min_distance < m.max_distance
        except ValueError:
            valid = False
        if not valid:
            counts["distance_readings_invalid"] += 1
            return
        if len(self._readings) == self._readings.maxlen:
            counts["distance_readings_dropped"] += 1
        self._readings.append(DistanceReading(
            now, int(m.time_boot_ms) * 1000, int(m.id), int(m.orientation), int(m.min_distance),
            int(m.max_distance), int(m.current_distance), int(getattr(m, "signal_quality", 0)), q))
        counts["distance_readings"] += 1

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
