"""A logged sensor row (control/sensing.py's frame_row and distance_row, model/depth_wire's
log_row) as the rays the map takes: one home for the planner's map (control/sensing.py: live
and in a replay) and the drawn ones (evidence/foxglove_sensing.py: the log's and the live
view's mirror, the plots), so what is drawn is what the map took.

Each returns (pose (6,) [x, y, z, psi, theta, phi] that placed the row, origin (3,), ends
(N, 3), hit (N,), t s of vehicle time), in world NWU.
"""
from __future__ import annotations

import numpy as np

from . import depth_wire, frames
from .depth_camera import frame_points


def ring_rays(row, ring_height: float, floor_z: float = -np.inf):
    """One ring frame (frame_row: [time_usec, increment, offset, min_cm, max_cm, frame, pose,
    distances]), the ring ring_height above the CoG; a hit its sector may have met below floor_z
    (the map's min_hit_z) is the floor's: a free ray (frames.obstacle_distance_rays)."""
    t_usec, inc, offset, min_cm, max_cm, frame = row[0:6]
    pose, distances = np.asarray(row[6:12], dtype=float), row[12:]
    origin, ends, hit = frames.obstacle_distance_rays(
        distances, inc, offset, min_cm, max_cm, int(frame), pose[3:6], pose[0:3],
        (0.0, 0.0, ring_height), floor_z)
    return pose, origin, ends, hit, t_usec * 1e-6


def depth_rays(row):
    """One depth image (depth_wire.log_row); pixels without a return give no ray."""
    f, pose = depth_wire.from_log_row(row)
    return (np.asarray(pose, dtype=float), *frame_points(f, pose[3:6], pose[0:3]),
            f.time_usec * 1e-6)


def distance_rays(row, mount):
    """One DISTANCE_SENSOR reading (distance_row), its sensor at mount (body FLU, m): one ray,
    or none (ends (0, 3)) for a reading that says nothing (below min, signal_quality 1)."""
    t_usec, _, orientation, min_cm, max_cm, current_cm, quality = row[0:7]
    pose, q = np.asarray(row[7:13], dtype=float), row[13:17]
    origin, ends, hit = frames.distance_sensor_points(
        current_cm, min_cm, max_cm, quality, frames.distance_sensor_ray(orientation, q),
        pose[3:6], pose[0:3], mount)
    return pose, origin, ends, hit, t_usec * 1e-6
