"""Cylinder obstacles (any axis direction, optional finite length) and the collision test.

The test is on the CoG, against the cylinder inflated by sqrt(d^2 + l^2) / 2 (paper Sec. VI) plus
planner.obstacle_margin, so a cylinder is packed as an array row of OBSTACLE_COLUMNS = 9:
[cx, cy, cz, ax, ay, az, radius, half_length, pad] with a unit axis, half_length =
INFINITE_LENGTH for an infinite cylinder (a finite stand-in, so kernels compiled with fast-math
flags never meet an inf) and pad the inflation plus the margin.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# the columns of a packed obstacle row
OB_CENTER = 0        # cx, cy, cz
OB_AXIS = 3          # ax, ay, az (a unit vector)
OB_RADIUS = 6
OB_HALF_LENGTH = 7   # INFINITE_LENGTH for an infinite cylinder
OB_PAD = 8           # inflation + margin: how far outside the CoG must stay
OBSTACLE_COLUMNS = 9
INFINITE_LENGTH = 1e30


def inflation(d: float, l: float) -> float:
    """Half the drone's diagonal: the CoG must stay this far outside every obstacle."""
    return 0.5 * math.hypot(d, l)


def pack_obstacles(obstacles, d: float, l: float, margin: float = 0.0) -> np.ndarray:
    """Config obstacles -> (N, OBSTACLE_COLUMNS) float64 rows; margin adds to the inflation."""
    rows = np.zeros((len(obstacles), OBSTACLE_COLUMNS))
    pad = inflation(d, l) + margin
    for i, ob in enumerate(obstacles):
        axis = np.asarray(ob.axis, dtype=float)
        rows[i, OB_CENTER:OB_CENTER + 3] = ob.center
        rows[i, OB_AXIS:OB_AXIS + 3] = axis / np.linalg.norm(axis)
        rows[i, OB_RADIUS] = ob.radius
        rows[i, OB_HALF_LENGTH] = 0.5 * ob.length if ob.length > 0 else INFINITE_LENGTH
        rows[i, OB_PAD] = pad
    return rows


@njit(cache=True, inline="always")
def radial_axial(p0, p1, p2, cx, cy, cz, ax, ay, az, half_length):
    """(squared distance of the point from the cylinder's axis, its axial excess |s| - half
    length): what both the clearance and the inside test are made of."""
    dx, dy, dz = p0 - cx, p1 - cy, p2 - cz
    s = dx * ax + dy * ay + dz * az
    rx, ry, rz = dx - s * ax, dy - s * ay, dz - s * az
    return rx * rx + ry * ry + rz * rz, abs(s) - half_length


@njit(cache=True, inline="always")
def cylinder_clearance(p0, p1, p2, cx, cy, cz, ax, ay, az, radius, half_length, pad):
    """Signed distance of the point to the inflated cylinder's surface (negative = inside).

    Distance to the solid cylinder from the radial excess q and the axial excess h: past the rim
    sqrt(q^2 + h^2), else the larger of the two (negative inside); minus the inflation. Scalars
    only, so the planner's loop over samples can vectorise it.
    """
    rr, h = radial_axial(p0, p1, p2, cx, cy, cz, ax, ay, az, half_length)
    q = math.sqrt(rr) - radius
    rim = math.sqrt(max(q, 0.0) ** 2 + max(h, 0.0) ** 2)
    return (rim if (q > 0.0) & (h > 0.0) else max(q, h)) - pad


@njit(cache=True, inline="always")
def cylinder_inside(p0, p1, p2, cx, cy, cz, ax, ay, az, radius, half_length, pad, ft=np.float64):
    """cylinder_clearance(...) < 0 without a square root (the planner's collision indicator).

    With rr the squared radial distance and h the axial excess: off the rim (rr <= radius^2 or
    h <= 0) the point is inside when rr < (radius + pad)^2 and h < pad; on the rim when
    (sqrt(rr) - radius)^2 + h^2 < pad^2, i.e. A = rr + radius^2 + h^2 - pad^2 < 2 radius sqrt(rr):
    A < 0, or A^2 < 4 radius^2 rr. Scalars and selects only, so the lane loops vectorise it.
    ft: the float type of the arithmetic (dynamics.sincos_small).
    """
    rr, h = radial_axial(p0, p1, p2, cx, cy, cz, ax, ay, az, half_length)
    r2 = radius * radius
    outer = radius + pad
    a = rr + r2 + h * h - pad * pad
    zero = ft(0.0)
    rim = (rr > r2) & (h > zero)
    on_rim = (a < zero) | (a * a < ft(4.0) * r2 * rr)
    return on_rim if rim else (rr < outer * outer) & (h < pad)


@njit(cache=True)
def clearance(p0, p1, p2, ob):
    """cylinder_clearance for a packed obstacle row."""
    return cylinder_clearance(p0, p1, p2, ob[OB_CENTER], ob[OB_CENTER + 1], ob[OB_CENTER + 2],
                              ob[OB_AXIS], ob[OB_AXIS + 1], ob[OB_AXIS + 2], ob[OB_RADIUS],
                              ob[OB_HALF_LENGTH], ob[OB_PAD])


@njit(cache=True)
def in_collision(p0, p1, p2, obstacles):
    """True when the CoG lies inside any inflated obstacle (the paper's indicator 1_obs)."""
    for i in range(obstacles.shape[0]):
        ob = obstacles[i]
        if cylinder_inside(p0, p1, p2, ob[OB_CENTER], ob[OB_CENTER + 1], ob[OB_CENTER + 2],
                           ob[OB_AXIS], ob[OB_AXIS + 1], ob[OB_AXIS + 2], ob[OB_RADIUS],
                           ob[OB_HALF_LENGTH], ob[OB_PAD]):
            return True
    return False
