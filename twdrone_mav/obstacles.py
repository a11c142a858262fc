"""Cylinder obstacles (any axis direction, optional finite length) and the collision test.

The test is on the CoG, against the cylinder inflated by sqrt(d^2 + l^2) / 2 (paper Sec. VI), so a
cylinder is packed as an array row: [cx, cy, cz, ax, ay, az, radius + inflation, half_length]
(half_length = inf for an infinite cylinder).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

OBSTACLE_COLUMNS = 9


def inflation(d: float, l: float) -> float:
    """Half the drone's diagonal: the CoG must stay this far outside every obstacle."""
    return 0.5 * math.hypot(d, l)


def pack_obstacles(obstacles, d: float, l: float) -> np.ndarray:
    """Config obstacles -> (N, 9) float64 array with unit axes."""
    rows = np.zeros((len(obstacles), OBSTACLE_COLUMNS))
    pad = inflation(d, l)
    for i, ob in enumerate(obstacles):
        axis = np.asarray(ob.axis, dtype=float)
        rows[i, 0:3] = ob.center
        rows[i, 3:6] = axis / np.linalg.norm(axis)
        rows[i, 6] = ob.radius
        rows[i, 7] = 0.5 * ob.length if ob.length > 0 else np.inf
        rows[i, 8] = pad
    return rows


@njit(cache=True)
def clearance(p0, p1, p2, ob):
    """Signed distance of the point to the inflated cylinder's surface (negative = inside).

    Distance to the solid cylinder from the radial excess q and the axial excess h: past the rim
    sqrt(q^2 + h^2), else the larger of the two (negative inside); minus the inflation.
    """
    dx, dy, dz = p0 - ob[0], p1 - ob[1], p2 - ob[2]
    s = dx * ob[3] + dy * ob[4] + dz * ob[5]
    rx, ry, rz = dx - s * ob[3], dy - s * ob[4], dz - s * ob[5]
    q = math.sqrt(rx * rx + ry * ry + rz * rz) - ob[6]
    h = abs(s) - ob[7]
    if q > 0.0 and h > 0.0:
        return math.sqrt(q * q + h * h) - ob[8]
    return max(q, h) - ob[8]


@njit(cache=True)
def in_collision(p0, p1, p2, obstacles):
    """True when the CoG lies inside any inflated obstacle (the paper's indicator 1_obs)."""
    for i in range(obstacles.shape[0]):
        if clearance(p0, p1, p2, obstacles[i]) < 0.0:
            return True
    return False
