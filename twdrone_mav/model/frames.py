"""Frame conversions between the paper's world (NWU, body FLU) and MAVLink (local NED, body FRD).

NED is NWU rotated by pi about x, i.e. S = diag(1, -1, -1) on vectors; the rotation matrix maps as
R_ned = S R_nwu S and the quaternion as [w, x, y, z] -> [w, x, -y, -z]. This is the only module
that knows about MAVLink's frames; the link and the SITL convert here and nowhere else.
"""
from __future__ import annotations

import math

import numpy as np

from .dynamics import phi_matrix, psi_matrix, rotation

_S = np.array([1.0, -1.0, -1.0])


def vec_nwu_to_ned(v):
    """Position, velocity, force or torque: NWU/FLU <-> NED/FRD (the map is its own inverse)."""
    return np.asarray(v, dtype=float) * _S


vec_ned_to_nwu = vec_nwu_to_ned


def euler_nwu_to_ned(eta):
    """[psi, theta, phi] in NWU/FLU -> (yaw, pitch, roll) in NED/FRD."""
    psi, theta, phi = eta
    return -psi, -theta, phi


def euler_ned_to_nwu(yaw, pitch, roll):
    return np.array([-yaw, -pitch, roll])


def euler_rates_ned_to_nwu(yaw_rate, pitch_rate, roll_rate):
    return np.array([-yaw_rate, -pitch_rate, roll_rate])


def euler_to_quaternion(yaw, pitch, roll):
    """ZYX Euler angles -> unit quaternion [w, x, y, z] (same frame convention in and out)."""
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def quaternion_to_euler(q):
    """Unit quaternion [w, x, y, z] -> ZYX (yaw, pitch, roll); at pitch +-pi/2, roll 0."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0 or not math.isfinite(n):
        raise ValueError(f"not a valid quaternion: {q!r}")
    w, x, y, z = w / n, x / n, y / n, z / n
    sin_pitch = 2 * (w * y - z * x)
    if abs(sin_pitch) > 1.0 - 1e-14:
        # gimbal lock: only yaw -+ roll is defined, and the general formulas below take it from
        # atan2 of two rounding errors; report roll 0 and the yaw that gives the same rotation
        return (math.atan2(2 * (w * z - x * y), 1 - 2 * (x * x + z * z)),
                math.copysign(math.pi / 2, sin_pitch), 0.0)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(sin_pitch)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return yaw, pitch, roll


def quat_nwu_to_ned(q):
    """Attitude quaternion of FLU in NWU -> of FRD in NED (conjugation by Rx(pi)); self-inverse."""
    w, x, y, z = q
    return np.array([w, x, -y, -z])


quat_ned_to_nwu = quat_nwu_to_ned


def attitude_nwu_to_ned_quaternion(eta):
    """Paper-frame Euler angles -> the NED/FRD quaternion MAVLink carries."""
    return quat_nwu_to_ned(euler_to_quaternion(eta[0], eta[1], eta[2]))


def attitude_ned_quaternion_to_nwu(q):
    """MAVLink's NED/FRD quaternion -> paper-frame Euler angles [psi, theta, phi]."""
    qn = quat_ned_to_nwu(np.asarray(q, dtype=float))
    yaw, pitch, roll = quaternion_to_euler(qn)
    return np.array([yaw, pitch, roll])


def thrust_to_normalized(f, thrust_max):
    return min(max(f / thrust_max, 0.0), 1.0)


def normalized_to_thrust(t, thrust_max):
    return min(max(t, 0.0), 1.0) * thrust_max


def body_rates_frd_to_flu(pqr):
    """Body rates (p, q, r) about FRD axes -> Omega about FLU axes: (p, -q, -r); self-inverse."""
    return np.asarray(pqr, dtype=float) * _S


body_rates_flu_to_frd = body_rates_frd_to_flu


def euler_rates_from_body_rates(eta, omega):
    """eta_dot = Phi(eta) Omega (ZYX; any right-handed pair of frames, e.g. NWU/FLU or NED/FRD).

    Singular at theta = +-pi/2, where the result is not finite.
    """
    return phi_matrix(np.asarray(eta, dtype=float)) @ np.asarray(omega, dtype=float)


def body_rates_from_euler_rates(eta, eta_dot):
    """Omega = Psi(eta) eta_dot, the inverse of euler_rates_from_body_rates."""
    return psi_matrix(np.asarray(eta, dtype=float)) @ np.asarray(eta_dot, dtype=float)


def quaternion_to_rotation(q):
    """Unit quaternion [w, x, y, z] -> rotation matrix (body -> world, same frames as q)."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0 or not math.isfinite(n):
        raise ValueError(f"not a valid quaternion: {q!r}")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def velocity_nwu_to_body_frd(eta, v_nwu):
    """World velocity (NWU) -> the same velocity in body FRD axes: S R(eta)^T v (ODOMETRY's vx..vz)."""
    return rotation(np.asarray(eta, dtype=float)).T @ np.asarray(v_nwu, dtype=float) * _S


def velocity_body_frd_to_nwu(eta, v_frd):
    """Inverse of velocity_nwu_to_body_frd: R(eta) S v_frd."""
    return rotation(np.asarray(eta, dtype=float)) @ (np.asarray(v_frd, dtype=float) * _S)


# -- OBSTACLE_DISTANCE (MAVLink message 330) -> rays for the occupancy map ----------------------
# MAV_FRAME values its `frame` field takes (common.xml): GLOBAL (the field's default) and
# LOCAL_NED north aligned, BODY_FRD front aligned, as PX4 reads them (ArduPilot reads every ring
# as body-relative; link/ranges.py maps an old sender's 0 to BODY_FRD before this is called).
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
OBSTACLE_UNKNOWN = 65535   # UINT16_MAX in a sector: unknown / not used


def obstacle_distance_points(distances, increment, increment_f, angle_offset, min_distance,
                             max_distance, frame, psi, position, mount=(0.0, 0.0, 0.0)):
    """An OBSTACLE_DISTANCE message's fields -> (origin (3,), ends (N, 3), hit (N,) bool), world
    NWU, for OccupancyMap.insert; one ray per sector that says something, in sector order.

    distances: the message's uint16 cm per sector (72). Sector j points angle_offset + j inc
    degrees clockwise from the vehicle's front (frame MAV_FRAME_BODY_FRD) or from North
    (MAV_FRAME_LOCAL_NED, MAV_FRAME_GLOBAL), inc = increment_f where it is non-zero (negative:
    counter-clockwise), else increment (uint8 degrees). A sector's value:
        UINT16_MAX                          unknown: no ray
        above max_distance (max + 1 by the  nothing within range: a free ray to max_distance
        message's convention)
        min_distance .. max_distance, > 0   an obstacle at that distance: a hit
        below min_distance, or 0            no ray: the sensor cannot measure there (ArduPilot
                                            drops these too; the spec's "0: practically
                                            touching" is nowhere a map can put it)
    min_distance, max_distance in cm as the message carries them. The ring is horizontal at the
    sensor's height: position (NWU, the vehicle) plus mount (the sensor's offset in body FLU,
    turned by the yaw psi only: the ring ignores roll and pitch, as PX4 does); psi is the NWU yaw
    (rad, counter-clockwise from North). ValueError for another frame, no increment, or
    min_distance above max_distance (link/ranges.py drops such frames before they get here).
    """
    inc = float(increment_f) if increment_f else float(increment)
    if inc == 0.0 or not math.isfinite(inc):
        raise ValueError(f"OBSTACLE_DISTANCE without an increment (increment {increment}, "
                         f"increment_f {increment_f})")
    if min_distance > max_distance:
        raise ValueError(f"OBSTACLE_DISTANCE min_distance {min_distance} cm is above "
                         f"max_distance {max_distance} cm")
    d = np.asarray(distances, dtype=np.int64).reshape(-1)
    cw = np.radians(float(angle_offset) + inc * np.arange(len(d)))   # clockwise from the reference
    if frame == MAV_FRAME_BODY_FRD:
        heading = psi - cw                                            # NWU: counter-clockwise
    elif frame in (MAV_FRAME_LOCAL_NED, MAV_FRAME_GLOBAL):
        heading = -cw
    else:
        raise ValueError(f"OBSTACLE_DISTANCE in frame {frame}: only MAV_FRAME_BODY_FRD (12), "
                         f"MAV_FRAME_LOCAL_NED (1) and MAV_FRAME_GLOBAL (0) are known")
    beyond = (d > max_distance) & (d != OBSTACLE_UNKNOWN)
    hit = (d >= min_distance) & (d <= max_distance) & (d > 0)
    keep = beyond | hit
    r = np.where(beyond, max_distance, d)[keep] * 0.01
    h = heading[keep]
    c, s = math.cos(psi), math.sin(psi)
    mx, my, mz = (float(v) for v in mount)
    origin = np.asarray(position, dtype=float).reshape(3) + np.array([c * mx - s * my,
                                                                       s * mx + c * my, mz])
    ends = origin + np.column_stack([r * np.cos(h), r * np.sin(h), np.zeros(len(r))])
    return origin, ends, hit[keep]


def obstacle_distance_rays(distances, increment_deg, angle_offset, min_distance, max_distance,
                           frame, eta, position, mount=(0.0, 0.0, 0.0), floor_z=-math.inf):
    """obstacle_distance_points with the body's whole attitude eta = [psi, theta, phi] (NWU):
    a ring fixed to the body (MAV_FRAME_BODY_FRD) turns with its roll and pitch too, so a ring
    pitched to drive sees the floor ahead where the floor is, not as a wall at the ring's
    height; mount (body FLU, m) turns likewise. A north-aligned ring (LOCAL_NED, GLOBAL) stays
    level. Returns (origin, ends (N, 3), hit (N,)) in world NWU.

    A sector's distance is the nearest return of all the lidar's rays across it (its driver
    bins its scan so), placed along the sector's centre, and every ray of the sector is free up
    to it. A tilted ring's rays across a sector lie at different heights: a hit that some ray of
    its sector would meet below floor_z (world z) at its distance, its centre above, may be the
    floor's, and is returned as a free ray to that distance along the centre (hit False), which
    the centre ray was: at 5 m off a side sector of a ring pitched 0.4 rad an edge ray lies 8 cm
    below the centre, and the floor it met would be marked as a wall at the centre's end. It is
    not moved down to the floor: a ray there would clear cells no ray of the sector crossed, a
    low bar's among them."""
    _, ends, hit = obstacle_distance_points(distances, increment_deg, increment_deg, angle_offset,
                                            min_distance, max_distance, frame, 0.0, (0.0, 0.0, 0.0))
    R = rotation(np.asarray(eta, dtype=float))
    origin = np.asarray(position, dtype=float).reshape(3) + R @ np.asarray(mount, dtype=float)
    if frame != MAV_FRAME_BODY_FRD:
        return origin, origin + ends, hit
    world = ends @ R.T                # (psi 0 above: the rays as the body sees them, FLU)
    lowest = world[:, 2].copy()
    half = 0.5 * math.radians(abs(float(increment_deg)))
    for a in (half, -half):           # the sector's edges: turned about the body's z
        lowest = np.minimum(lowest, (ends @ (R @ rotation((a, 0.0, 0.0))).T)[:, 2])
    centre = origin[2] + world[:, 2]   # below floor_z: the map takes it as floor already
    return origin, origin + world, hit & ~((origin[2] + lowest < floor_z) & (centre >= floor_z))


# -- a camera's optical frame (OpenCV, RealSense: x right, y down, z forward) --------------------
def camera_flu_to_optical(v) -> np.ndarray:
    """(..., 3) vectors in a camera's FLU (x forward, y left, z up) -> its optical frame."""
    v = np.asarray(v, dtype=float)
    return np.stack([-v[..., 1], -v[..., 2], v[..., 0]], axis=-1)


# -- DISTANCE_SENSOR (MAVLink message 132): one rangefinder's beam ------------------------------
# MAV_SENSOR_ORIENTATION: the sensor's rotation from the body's forward axis, (roll, pitch, yaw)
# in degrees as common.xml describes each value, applied as R = Rz(yaw) Ry(pitch) Rx(roll) in
# body FRD (PX4's src/lib/conversion/rotation.h rot_lookup table through get_rot_matrix, and
# ArduPilot's Vector3::rotate in libraries/AP_Math/vector3.cpp, which rotates (1, 0, 0) by
# PITCH_90 to (0, 0, -1): up, by PITCH_270 to (0, 0, 1): down, by YAW_90 to (0, 1, 0): right).
# The beam is the sensor's x axis, R (1, 0, 0) = (cos p cos y, cos p sin y, -sin p): its roll
# does not turn it. ROLL_90_PITCH_68_YAW_293 (38) is left out: common.xml's rounded angles and
# ArduPilot's matrix for it differ by half a degree; it reads as an unknown orientation.
MAV_SENSOR_ROTATION_CUSTOM = 100
SENSOR_ORIENTATIONS = {
    0: (0, 0, 0), 1: (0, 0, 45), 2: (0, 0, 90), 3: (0, 0, 135), 4: (0, 0, 180), 5: (0, 0, 225),
    6: (0, 0, 270), 7: (0, 0, 315), 8: (180, 0, 0), 9: (180, 0, 45), 10: (180, 0, 90),
    11: (180, 0, 135), 12: (0, 180, 0), 13: (180, 0, 225), 14: (180, 0, 270), 15: (180, 0, 315),
    16: (90, 0, 0), 17: (90, 0, 45), 18: (90, 0, 90), 19: (90, 0, 135), 20: (270, 0, 0),
    21: (270, 0, 45), 22: (270, 0, 90), 23: (270, 0, 135), 24: (0, 90, 0), 25: (0, 270, 0),
    26: (0, 180, 90), 27: (0, 180, 270), 28: (90, 90, 0), 29: (180, 90, 0), 30: (270, 90, 0),
    31: (90, 180, 0), 32: (270, 180, 0), 33: (90, 270, 0), 34: (180, 270, 0), 35: (270, 270, 0),
    36: (90, 180, 90), 37: (90, 0, 270), 39: (0, 315, 0), 40: (90, 315, 0),
}


def distance_sensor_ray(orientation, quaternion=None) -> np.ndarray:
    """A DISTANCE_SENSOR's orientation -> its beam, a unit vector in body FLU. orientation: a
    MAV_SENSOR_ORIENTATION of SENSOR_ORIENTATIONS, or MAV_SENSOR_ROTATION_CUSTOM (100) with
    quaternion [w, x, y, z], the sensor's rotation in body FRD (common.xml: zero rotation along
    the body's x axis; all zeros when invalid). ValueError for another orientation, or CUSTOM
    without a unit quaternion (a norm off 1 by more than 0.1, or not finite)."""
    orientation = int(orientation)
    if orientation == MAV_SENSOR_ROTATION_CUSTOM:
        q = np.asarray(quaternion if quaternion is not None else (0.0, 0.0, 0.0, 0.0), dtype=float)
        n = float(np.linalg.norm(q)) if q.shape == (4,) else math.nan
        if not abs(n - 1.0) <= 0.1:
            raise ValueError(f"DISTANCE_SENSOR orientation CUSTOM without a unit quaternion "
                             f"(got {quaternion!r})")
        frd = quaternion_to_rotation(q)[:, 0]
    elif orientation in SENSOR_ORIENTATIONS:
        _, pitch, yaw = (math.radians(a) for a in SENSOR_ORIENTATIONS[orientation])
        frd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw),
                        -math.sin(pitch)])
        frd[np.abs(frd) < 1e-12] = 0.0   # cos(90 deg) is 6e-17 in floats: the axes exactly
    else:
        raise ValueError(f"DISTANCE_SENSOR orientation {orientation} is not one this companion "
                         f"knows (MAV_SENSOR_ORIENTATION 0-37, 39, 40, or 100 with a quaternion)")
    return frd * _S + 0.0   # + 0.0: no -0.0 in the log


def distance_sensor_points(current, min_distance, max_distance, quality, ray, eta, position,
                           mount=(0.0, 0.0, 0.0)):
    """One DISTANCE_SENSOR reading -> (origin (3,), ends (N, 3), hit (N,)) in world NWU for
    OccupancyMap.insert, N 0 or 1. current, min_distance, max_distance: the message's cm; ray:
    distance_sensor_ray's beam (body FLU), from mount (body FLU, m), both turned by the body's
    attitude eta = [psi, theta, phi] (NWU) at position. What a reading says:
        current >= max_distance      nothing within range (ArduPilot's drivers report no return
                                     as max + 1 m, PX4's as out of range): free to max_distance
        min .. below max, > 0        a surface at current: a hit (unless quality is 1, MAVLink's
                                     "invalid signal", which PX4 sends for a bad return: nothing)
        below min_distance, or 0     nothing: the sensor cannot measure there
    quality: signal_quality (0 unknown, 1 invalid, 2-100 the signal's quality)."""
    R = rotation(np.asarray(eta, dtype=float))
    origin = np.asarray(position, dtype=float).reshape(3) + R @ np.asarray(mount, dtype=float)
    if current >= max_distance:
        r, hit = max_distance, False
    elif current >= min_distance and current > 0 and quality != 1:
        r, hit = current, True
    else:
        return origin, np.zeros((0, 3)), np.zeros(0, dtype=bool)
    end = origin + (R @ np.asarray(ray, dtype=float)) * (r * 0.01)
    return origin, end.reshape(1, 3), np.array([hit])
