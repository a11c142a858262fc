"""Obstacles, packed for the kernels, and the collision test: cylinders (any axis direction,
optional finite length), spheres and oriented boxes.

The test is on the CoG, against the obstacle inflated by sqrt(d^2 + l^2) / 2 (paper Sec. VI) plus
planner.obstacle_margin, so an obstacle is packed as an array row of OBSTACLE_COLUMNS = 19:
[cx, cy, cz, ax, ay, az, radius, half_length, pad, kind, bx, by, bz, hx, hy, hz, ex, ey, ez]
where kind is KIND_CYLINDER (a unit axis a, half_length = INFINITE_LENGTH for an infinite cylinder: a finite
stand-in, so kernels compiled with fast-math flags never meet an inf), KIND_SPHERE (center and
radius) or KIND_BOX (a the box's unit local z axis, b its unit local x axis, h its half sizes);
pad is the inflation plus the margin; e the half extents of the inflated sphere or box along the
world axes (the kernel's quick test of which shapes a block's lanes can touch). Columns a kind
does not use are 0. A cylinder row's first 9 columns are what they were before the other kinds.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# the columns of a packed obstacle row
OB_CENTER = 0        # cx, cy, cz
OB_AXIS = 3          # ax, ay, az (a unit vector): a cylinder's axis, a box's local z
OB_RADIUS = 6
OB_HALF_LENGTH = 7   # INFINITE_LENGTH for an infinite cylinder
OB_PAD = 8           # inflation + margin: how far outside the CoG must stay
OB_KIND = 9          # KIND_CYLINDER, KIND_SPHERE or KIND_BOX
OB_XAXIS = 10        # bx, by, bz: a box's local x (a unit vector, normal to the local z)
OB_HALF = 13         # hx, hy, hz: a box's half sizes along its local x, y, z
OB_REACH = 16       # ex, ey, ez: a sphere's or box's inflated half extents along x, y, z (+ 1 mm)
OBSTACLE_COLUMNS = 19
REACH_SLACK = 1e-3   # m: the kernel skips a shape no lane is within its reach of; never a near one
INFINITE_LENGTH = 1e30
KIND_CYLINDER, KIND_SPHERE, KIND_BOX = 0.0, 1.0, 2.0


def inflation(d: float, l: float) -> float:
    """Half the drone's diagonal: the CoG must stay this far outside every obstacle."""
    return 0.5 * math.hypot(d, l)


def box_axes(yaw: float, pitch: float = 0.0, roll: float = 0.0):
    """(local z, local x) of a box turned by roll about x, then pitch about y, then yaw about z
    (R = Rz(yaw) Ry(pitch) Rx(roll): the box's columns are R's)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    x = (cy * cp, sy * cp, -sp)
    z = (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)
    return z, x


def pack_obstacles(obstacles, d: float, l: float, margin: float = 0.0) -> np.ndarray:
    """Config obstacles -> (N, OBSTACLE_COLUMNS) float64 rows; margin adds to the inflation."""
    rows = np.zeros((len(obstacles), OBSTACLE_COLUMNS))
    pad = inflation(d, l) + margin
    for i, ob in enumerate(obstacles):
        kind = getattr(ob, "type", "cylinder")
        rows[i, OB_CENTER:OB_CENTER + 3] = ob.center
        rows[i, OB_PAD] = pad
        if kind == "sphere":
            rows[i, OB_KIND] = KIND_SPHERE
            rows[i, OB_RADIUS] = ob.radius
            rows[i, OB_REACH:OB_REACH + 3] = ob.radius + pad + REACH_SLACK
        elif kind == "box":
            z, x = box_axes(ob.yaw, ob.pitch, ob.roll)
            rows[i, OB_KIND] = KIND_BOX
            rows[i, OB_AXIS:OB_AXIS + 3] = z
            rows[i, OB_XAXIS:OB_XAXIS + 3] = x
            rows[i, OB_HALF:OB_HALF + 3] = half = 0.5 * np.asarray(ob.size, dtype=float)
            y = np.cross(z, x)
            rows[i, OB_REACH:OB_REACH + 3] = (np.abs(np.column_stack([x, y, z])) @ half + pad
                                              + REACH_SLACK)
        elif kind == "cylinder":
            axis = np.asarray(ob.axis, dtype=float)
            rows[i, OB_AXIS:OB_AXIS + 3] = axis / np.linalg.norm(axis)
            rows[i, OB_RADIUS] = ob.radius
            rows[i, OB_HALF_LENGTH] = 0.5 * ob.length if ob.length > 0 else INFINITE_LENGTH
        else:
            raise ValueError(f"obstacle {i}: cannot pack a {kind!r} (maps become boxes on load)")
    return rows


def plan_bounds(rows: np.ndarray) -> np.ndarray:
    """(N, 4) [x_min, x_max, y_min, y_max] of each inflated obstacle seen from above (infinite
    where it is: a lying bar of infinite length). A point farther than m outside them in plan
    keeps a clearance above m at every height: the guide's searches skip it there."""
    out = np.empty((rows.shape[0], 4))
    for i, row in enumerate(rows):
        c = row[OB_CENTER:OB_CENTER + 2]
        if row[OB_KIND] != KIND_CYLINDER:
            half = row[OB_REACH:OB_REACH + 2]
        else:
            a, reach = row[OB_AXIS:OB_AXIS + 2], row[OB_RADIUS] + row[OB_PAD] + REACH_SLACK
            length = row[OB_HALF_LENGTH]
            if length >= INFINITE_LENGTH:
                half = np.where(np.abs(a) < 1e-12, reach, np.inf)
            else:
                half = np.abs(a) * length + reach
        out[i] = c[0] - half[0], c[0] + half[0], c[1] - half[1], c[1] + half[1]
    return out


@njit(cache=True, inline="always")
def near_in_plan(x, y, bounds, margin):
    """Whether (x, y) is within margin of bounds' (4,) box in plan."""
    return (bounds[0] - margin <= x <= bounds[1] + margin) and \
        (bounds[2] - margin <= y <= bounds[3] + margin)


def cylinders_first(rows: np.ndarray) -> np.ndarray:
    """The rows with the cylinders first, each kind in its order (the kernel tests the leading
    cylinders as it did before the other kinds, the rest by kind; a cylinder-only array is
    returned as it is)."""
    return rows[np.argsort(rows[:, OB_KIND] != KIND_CYLINDER, kind="stable")]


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


@njit(cache=True, inline="always")
def sphere_clearance(p0, p1, p2, cx, cy, cz, radius, pad):
    """Signed distance of the point to the inflated sphere's surface (negative = inside)."""
    dx, dy, dz = p0 - cx, p1 - cy, p2 - cz
    return math.sqrt(dx * dx + dy * dy + dz * dz) - radius - pad


@njit(cache=True, inline="always")
def sphere_inside(p0, p1, p2, cx, cy, cz, outer2):
    """sphere_clearance(...) < 0 without a square root: |d|^2 < (radius + pad)^2 = outer2."""
    dx, dy, dz = p0 - cx, p1 - cy, p2 - cz
    return dx * dx + dy * dy + dz * dz < outer2


@njit(cache=True, inline="always")
def box_y_axis(zx, zy, zz, xx, xy, xz):
    """A box's local y = z x x (right-handed)."""
    return zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx


@njit(cache=True, inline="always")
def box_excess(p0, p1, p2, cx, cy, cz, xx, xy, xz, yx, yy, yz, zx, zy, zz, hx, hy, hz):
    """|local coordinates| - half sizes: the point's excess beyond the box's faces (q)."""
    dx, dy, dz = p0 - cx, p1 - cy, p2 - cz
    return (abs(dx * xx + dy * xy + dz * xz) - hx, abs(dx * yx + dy * yy + dz * yz) - hy,
            abs(dx * zx + dy * zy + dz * zz) - hz)


@njit(cache=True, inline="always")
def box_clearance(p0, p1, p2, cx, cy, cz, xx, xy, xz, yx, yy, yz, zx, zy, zz, hx, hy, hz, pad):
    """Signed distance of the point to the inflated box's surface (negative = inside): outside
    the solid box |max(q, 0)|, inside it the largest (least negative) excess; minus the pad."""
    qx, qy, qz = box_excess(p0, p1, p2, cx, cy, cz, xx, xy, xz, yx, yy, yz, zx, zy, zz, hx, hy, hz)
    ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
    return math.sqrt(ox * ox + oy * oy + oz * oz) + min(max(qx, max(qy, qz)), 0.0) - pad


@njit(cache=True, inline="always")
def box_inside(p0, p1, p2, cx, cy, cz, xx, xy, xz, yx, yy, yz, zx, zy, zz, hx, hy, hz, pad2,
               ft=np.float64):
    """box_clearance(...) < 0 without a square root: |max(q, 0)|^2 < pad^2 = pad2 (inside the
    solid box every excess is negative, so the sum is 0). Scalars and selects only."""
    qx, qy, qz = box_excess(p0, p1, p2, cx, cy, cz, xx, xy, xz, yx, yy, yz, zx, zy, zz, hx, hy, hz)
    zero = ft(0.0)
    ox, oy, oz = max(qx, zero), max(qy, zero), max(qz, zero)
    return ox * ox + oy * oy + oz * oz < pad2


@njit(cache=True)
def clearance(p0, p1, p2, ob):
    """The signed distance of the point to a packed obstacle row's inflated surface, by its kind."""
    kind = ob[OB_KIND]
    if kind == KIND_BOX:
        yx, yy, yz = box_y_axis(ob[OB_AXIS], ob[OB_AXIS + 1], ob[OB_AXIS + 2], ob[OB_XAXIS],
                                ob[OB_XAXIS + 1], ob[OB_XAXIS + 2])
        return box_clearance(p0, p1, p2, ob[OB_CENTER], ob[OB_CENTER + 1], ob[OB_CENTER + 2],
                             ob[OB_XAXIS], ob[OB_XAXIS + 1], ob[OB_XAXIS + 2], yx, yy, yz,
                             ob[OB_AXIS], ob[OB_AXIS + 1], ob[OB_AXIS + 2], ob[OB_HALF],
                             ob[OB_HALF + 1], ob[OB_HALF + 2], ob[OB_PAD])
    if kind == KIND_SPHERE:
        return sphere_clearance(p0, p1, p2, ob[OB_CENTER], ob[OB_CENTER + 1], ob[OB_CENTER + 2],
                                ob[OB_RADIUS], ob[OB_PAD])
    return cylinder_clearance(p0, p1, p2, ob[OB_CENTER], ob[OB_CENTER + 1], ob[OB_CENTER + 2],
                              ob[OB_AXIS], ob[OB_AXIS + 1], ob[OB_AXIS + 2], ob[OB_RADIUS],
                              ob[OB_HALF_LENGTH], ob[OB_PAD])


@njit(cache=True)
def clearances(p0, p1, p2, obstacles, out):
    """out[i] = clearance(p0, p1, p2, obstacles[i]) for every packed row: one call where a
    loop of calls from Python paid numba's dispatch per obstacle (the SITL checks every step)."""
    for i in range(obstacles.shape[0]):
        out[i] = clearance(p0, p1, p2, obstacles[i])


@njit(cache=True)
def inside(p0, p1, p2, ob):
    """The square-root-free inside test of a packed obstacle row, by its kind (what the
    planner's kernel computes lane by lane)."""
    kind = ob[OB_KIND]
    if kind == KIND_BOX:
        yx, yy, yz = box_y_axis(ob[OB_AXIS], ob[OB_AXIS + 1], ob[OB_AXIS + 2], ob[OB_XAXIS],
                                ob[OB_XAXIS + 1], ob[OB_XAXIS + 2])
        return box_inside(p0, p1, p2, ob[OB_CENTER], ob[OB_CENTER + 1], ob[OB_CENTER + 2],
                          ob[OB_XAXIS], ob[OB_XAXIS + 1], ob[OB_XAXIS + 2], yx, yy, yz,
                          ob[OB_AXIS], ob[OB_AXIS + 1], ob[OB_AXIS + 2], ob[OB_HALF],
                          ob[OB_HALF + 1], ob[OB_HALF + 2], ob[OB_PAD] * ob[OB_PAD])
    if kind == KIND_SPHERE:
        outer = ob[OB_RADIUS] + ob[OB_PAD]
        return sphere_inside(p0, p1, p2, ob[OB_CENTER], ob[OB_CENTER + 1], ob[OB_CENTER + 2],
                             outer * outer)
    return cylinder_inside(p0, p1, p2, ob[OB_CENTER], ob[OB_CENTER + 1], ob[OB_CENTER + 2],
                           ob[OB_AXIS], ob[OB_AXIS + 1], ob[OB_AXIS + 2], ob[OB_RADIUS],
                           ob[OB_HALF_LENGTH], ob[OB_PAD])


@njit(cache=True)
def in_collision(p0, p1, p2, obstacles):
    """True when the CoG lies inside any inflated obstacle (the paper's indicator 1_obs)."""
    for i in range(obstacles.shape[0]):
        if inside(p0, p1, p2, obstacles[i]):
            return True
    return False
