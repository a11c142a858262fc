"""A depth frame on the wire and in the log (issue 32): millimetres, as a depth camera gives them.

One UDP datagram per frame (the SITL sends, link/depth_source.py reads), little-endian:

    offset  type        field
    0       4 bytes     magic b"TWDP"
    4       uint8       version (1)
    5       uint8       flags (0; any other is refused: a later version says what they mean)
    6       uint16      width (pixels across)
    8       uint16      height
    10      uint32      seq (the sender's frame counter: a gap is a lost datagram)
    14      uint64      time_usec (the vehicle's time of the frame)
    22      8 float64   hfov, vfov, tilt (rad), mount x, y, z (m, body FLU), min_range, max_range (m)
    86      uint16[]    width * height ranges along each pixel's ray (model/depth_camera.py), mm,
                        row by row; 0: no return

so a 32 x 24 frame is 86 + 1536 bytes. `quantised` is the one rounding: the companion's map
takes a frame's ranges as whole millimetres whatever its source (the SITL over UDP, in process,
a RealSense), the log holds those millimetres, and a replay's map is the live one bit for bit.
"""
from __future__ import annotations

import base64
import math
import struct

import numpy as np

from .depth_camera import DepthFrame

MAGIC, VERSION = b"TWDP", 1
HEADER = struct.Struct("<4sBBHHIQ8d")   # 86 bytes
MAX_DATAGRAM = 65507                    # bytes of one UDP datagram over IPv4
MAX_PIXELS = (MAX_DATAGRAM - HEADER.size) // 2
MAX_RANGE_M = 65.535                    # uint16 mm


def to_mm(ranges) -> np.ndarray:
    """Ranges (m, 0: no return) as uint16 mm, rounded; beyond 65.535 m, 65535."""
    r = np.nan_to_num(np.asarray(ranges, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(r * 1000.0), 0, 65535).astype("<u2")


def from_mm(mm) -> np.ndarray:
    """uint16 mm as float32 m: to_mm(from_mm(mm)) == mm for every uint16."""
    return np.asarray(mm, dtype=np.float32) / np.float32(1000.0)


def quantised(frame: DepthFrame) -> DepthFrame:
    """The frame with its ranges as the map takes them (whole mm); a quantised one is unchanged."""
    return frame._replace(ranges=from_mm(to_mm(frame.ranges)))


def encode(frame: DepthFrame, seq: int) -> bytes:
    """One datagram of the frame (its ranges rounded to mm)."""
    mm = to_mm(frame.ranges)
    if mm.size != frame.width * frame.height or mm.size > MAX_PIXELS:
        raise ValueError(f"a {frame.width} x {frame.height} depth frame with {mm.size} ranges "
                         f"(at most {MAX_PIXELS} pixels fit one datagram)")
    return HEADER.pack(MAGIC, VERSION, 0, frame.width, frame.height, seq & 0xFFFFFFFF,
                       int(frame.time_usec), frame.hfov, frame.vfov, frame.tilt, *frame.mount,
                       frame.min_range, frame.max_range) + mm.tobytes()


def decode(data: bytes) -> tuple[int, DepthFrame]:
    """(seq, frame) of one datagram; ValueError, saying why, for anything that is not a whole,
    sane frame of this version."""
    if len(data) < HEADER.size:
        raise ValueError(f"{len(data)} bytes: shorter than the {HEADER.size}-byte header")
    magic, version, flags, w, h, seq, t_usec, *f = HEADER.unpack_from(data)
    if magic != MAGIC or version != VERSION or flags != 0:
        raise ValueError(f"not a version {VERSION} depth frame (magic {magic!r}, version "
                         f"{version}, flags {flags})")
    if not (w >= 1 and h >= 1 and len(data) == HEADER.size + 2 * w * h):
        raise ValueError(f"{len(data)} bytes for a {w} x {h} frame")
    if not all(math.isfinite(v) for v in f):
        raise ValueError("a non-finite intrinsic")
    hfov, vfov, tilt, mx, my, mz, lo, hi = f
    if not (0 < hfov < math.pi and 0 < vfov < math.pi and abs(tilt) <= math.pi / 2
            and max(abs(mx), abs(my), abs(mz)) <= 10.0 and 0 <= lo < hi <= MAX_RANGE_M):
        raise ValueError(f"intrinsics out of range (fov {hfov:g} x {vfov:g} rad, tilt {tilt:g}, "
                         f"mount ({mx:g}, {my:g}, {mz:g}), range {lo:g}-{hi:g} m)")
    mm = np.frombuffer(data, dtype="<u2", offset=HEADER.size)
    return seq, DepthFrame(t_usec, w, h, hfov, vfov, tilt, (mx, my, mz), from_mm(mm), lo, hi)


def log_row(frame: DepthFrame, x) -> list:
    """One frame as a cycle's record logs it (SensingRecord.depth): [time_usec, width, height,
    hfov, vfov, tilt, mount x, y, z, min_range, max_range, the pose it was placed with (x, y, z,
    psi, theta, phi), its ranges as little-endian uint16 mm in base64]."""
    return [int(frame.time_usec), frame.width, frame.height, float(frame.hfov), float(frame.vfov),
            float(frame.tilt), *(float(v) for v in frame.mount), float(frame.min_range),
            float(frame.max_range), *(float(v) for v in x[0:6]),
            base64.b64encode(to_mm(frame.ranges).tobytes()).decode("ascii")]


def from_log_row(row) -> tuple[DepthFrame, np.ndarray]:
    """(frame, pose (6,)) of a log_row."""
    t_usec, w, h, hfov, vfov, tilt, mx, my, mz, lo, hi = row[0:11]
    mm = np.frombuffer(base64.b64decode(row[17]), dtype="<u2")
    frame = DepthFrame(int(t_usec), int(w), int(h), hfov, vfov, tilt, (mx, my, mz), from_mm(mm), lo, hi)
    return frame, np.asarray(row[11:17], dtype=float)
