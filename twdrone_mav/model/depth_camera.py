"""A depth camera's geometry (issue 32): which way each pixel looks, in the body frame.

A pinhole camera on the body looking along its +x (FLU), turned down by `tilt` (rad) about the
body y axis, with `hfov` x `vfov` (rad) over width x height pixels: pixel (row r, column c) looks
at azimuth +hfov/2 at column 0 to -hfov/2 at the last (left to right, as an image is read) and
elevation +vfov/2 at row 0 to -vfov/2 at the last. Its depth is the range along that ray (a
camera's z-depth divided by the cosines: the SITL casts rays, so it gives ranges directly).
The SITL's camera (sitl/sensors.py) and the companion's map (control/sensing.py) both read the
pixels' rays here, so what one sends the other places the same way.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .dynamics import rotation


class DepthFrame(NamedTuple):
    """One depth image as the companion receives it: its intrinsics travel with it."""
    time_usec: int
    width: int
    height: int
    hfov: float               # rad
    vfov: float               # rad
    tilt: float               # rad, down from the body's x
    mount: tuple              # (3,) m, the camera in body FLU
    ranges: np.ndarray        # (height * width,) float32 m along each pixel's ray; 0: no return
    min_range: float
    max_range: float


def pixel_rays(width: int, height: int, hfov: float, vfov: float, tilt: float) -> np.ndarray:
    """(height * width, 3) unit rays in body FLU, row by row."""
    az = (0.5 - (np.arange(width) + 0.5) / width) * hfov
    el = (0.5 - (np.arange(height) + 0.5) / height) * vfov
    a, e = np.meshgrid(az, el)   # (height, width)
    cam = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
    c, s = math.cos(tilt), math.sin(tilt)
    # turned down by tilt about body y (a positive pitch in FLU takes +x toward -z)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return cam @ R.T


def frame_points(frame: DepthFrame, eta, position):
    """(origin, ends (N, 3), hit (N,)) in world NWU for the map, the camera placed with the
    body's pose (eta = [psi, theta, phi], position NWU); pixels without a return give no ray
    (a depth camera's 0 says nothing about the space in front of it)."""
    R = rotation(np.asarray(eta, dtype=float))
    origin = np.asarray(position, dtype=float).reshape(3) + R @ np.asarray(frame.mount, dtype=float)
    r = np.asarray(frame.ranges, dtype=float)
    keep = r > 0
    rays = pixel_rays(frame.width, frame.height, frame.hfov, frame.vfov, frame.tilt)[keep] @ R.T
    return origin, origin + rays * r[keep, None], np.ones(int(keep.sum()), dtype=bool)
