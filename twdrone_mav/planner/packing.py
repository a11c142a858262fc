"""The flat arrays the planner's kernels read by index, and the code that packs them.

The kernels take plain float arrays (numba compiles them once for every config); each index
has a name here, next to the packing. Numba compiles module-level ints as constants, so the
names cost the kernels nothing. The attitude rows (att) and the external acceleration (dist) are
laid out in model/dynamics.py and the obstacle rows in model/obstacles.py, next to their packing;
the fence (model/fence.py) is packed here (pack_fence).
"""
from __future__ import annotations

import math

import numpy as np

from ..model.dynamics import DIST_AIR, DIST_GROUND, GROUND_TOLERANCE, N_DIST

# w: the cost weights (running_cost, terminal_cost, the collision term)
W_XI = 0            # w_xi (3): the position error, per step
W_XI_DOT = 3        # w_xi_dot (3): the velocity error, per step
W_XI_TERM = 6       # w_xi_term (3): the position error at the horizon's end
W_XI_DOT_TERM = 9   # w_xi_dot_term (3): the velocity error at the horizon's end
W_U = 12            # w_u (4): the input
W_OBS = 16          # w_obs: per step inside an obstacle
W_ENERGY = 17       # w_energy: the rotor energy where the reference drives
W_DU = 18           # w_du (4): the input's change from the previous step
W_REVERSE = 22      # per step, (m/s)^2 of driving backwards on the ground (Planner.set_forward)
W_UNKNOWN = 23      # per step, (m/s)^2 of speed above W_UNKNOWN_SPEED in unseen space (set_map)
W_UNKNOWN_SPEED = 24  # m/s: the speed unseen space allows for free
N_WEIGHTS = 25

# phys: the model's constants and the control term's weights
PHYS_M = 0          # vehicle.m
PHYS_G = 1          # vehicle.g
PHYS_E = 2          # vehicle.e: the touchdown's restitution
PHYS_DT = 3         # planner.dt
PHYS_REST_SPEED = 4  # a rebound slower than g dt rests instead
PHYS_CONTROL = 5    # lambda / (2 sigma) (4): the control term (lambda/2) u' Sigma^-1 u
PHYS_INV_WEIGHT = 9  # 1 / (m g): the energy term's thrust scale
N_PHYS = 10

# noise: the AR(1) sampling noise eps_j = a eps_{j-1} + b n_j, scaled by std
NOISE_STD = 0       # sqrt(sigma) (4)
NOISE_A = 4         # a = planner.noise_corr
NOISE_B = 5         # b = sqrt(1 - a^2): unit variance at every step
N_NOISE = 6

# ref: the reference at the horizon's steps, one row per step (T+1 rows)
REF_XI = 0          # xi_d (3)
REF_XI_DOT = 3      # xi_dot_d (3)
REF_DRIVE = 6       # 1 where xi_d is on the ground (the energy term applies), else 0
N_REF = 7


def pack_weights(p) -> np.ndarray:
    """w from the [planner] section p."""
    w = np.empty(N_WEIGHTS)
    w[W_XI:W_XI + 3] = p.w_xi
    w[W_XI_DOT:W_XI_DOT + 3] = p.w_xi_dot
    w[W_XI_TERM:W_XI_TERM + 3] = p.w_xi_term
    w[W_XI_DOT_TERM:W_XI_DOT_TERM + 3] = p.w_xi_dot_term
    w[W_U:W_U + 4] = p.w_u
    w[W_OBS] = p.w_obs
    w[W_ENERGY] = p.w_energy
    w[W_DU:W_DU + 4] = p.w_du
    w[W_REVERSE] = 0.0   # reversing costs nothing unless a forward sensor asks (set_forward)
    w[W_UNKNOWN] = w[W_UNKNOWN_SPEED] = 0.0   # nor unseen space, without a map (set_map)
    return w


def pack_phys(v, p, lam, sigma) -> np.ndarray:
    """phys from the [vehicle] and [planner] sections, the temperature lam and sigma (4,)."""
    phys = np.empty(N_PHYS)
    phys[PHYS_M], phys[PHYS_G], phys[PHYS_E], phys[PHYS_DT] = v.m, v.g, v.e, p.dt
    phys[PHYS_REST_SPEED] = v.g * p.dt
    phys[PHYS_CONTROL:PHYS_CONTROL + 4] = lam / (2.0 * sigma)
    phys[PHYS_INV_WEIGHT] = 1.0 / (v.m * v.g)
    return phys


def pack_noise(std, a) -> np.ndarray:
    """noise from the std (4,) and the AR(1) coefficient a."""
    noise = np.empty(N_NOISE)
    noise[NOISE_STD:NOISE_STD + 4] = std
    noise[NOISE_A] = a
    noise[NOISE_B] = math.sqrt(1.0 - a * a)
    return noise


def pack_reference(ref) -> np.ndarray:
    """ref (T+1, N_REF) from the reference's samples (T+1, 6) [xi_d, xi_dot_d]."""
    out = np.empty((len(ref), N_REF))
    out[:, REF_XI:REF_XI + 3] = ref[:, 0:3]
    out[:, REF_XI_DOT:REF_XI_DOT + 3] = ref[:, 3:6]
    out[:, REF_DRIVE] = ref[:, 2] <= GROUND_TOLERANCE
    return out


# fence: one row per edge of the polygon (none: no polygon), the edge from (x, y) to (x + dx, y + dy)
FE_X = 0            # x, y (2): the edge's first vertex
FE_D = 2            # dx, dy (2): to the next vertex
FE_INV_LEN2 = 4     # 1 / (dx^2 + dy^2): the projection onto the edge (distance)
FE_INV_DY = 5       # 1 / dy, or 0 for an edge along x (never crossed: the inside test)
FENCE_COLUMNS = 6

# bounds: the fence's margin and the limits beside the polygon
BOUND_ON = 0        # 1 when the circle or the ceiling is set, else 0 (the kernel skips them)
BOUND_CEILING = 1   # the ceiling less the margin (NO_LIMIT: none)
BOUND_CENTER = 2    # cx, cy (2): the circle's centre
BOUND_RADIUS2 = 4   # (r - margin)^2 (NO_LIMIT: none)
BOUND_MARGIN2 = 5   # margin^2: the least squared distance to the polygon's edges
N_BOUNDS = 6
NO_LIMIT = 1e30     # a finite stand-in for no limit (fast-math kernels never meet an inf)


def pack_fence(fence) -> tuple[np.ndarray, np.ndarray]:
    """(edges (N, FENCE_COLUMNS), bounds (N_BOUNDS,)) of a model.fence.Fence; the plan keeps
    fence.margin inside every limit."""
    poly = np.asarray(fence.polygon, dtype=float).reshape(-1, 2)
    edges = np.zeros((len(poly), FENCE_COLUMNS))
    if len(poly):
        d = np.roll(poly, -1, axis=0) - poly
        edges[:, FE_X:FE_X + 2] = poly
        edges[:, FE_D:FE_D + 2] = d
        edges[:, FE_INV_LEN2] = 1.0 / np.sum(d * d, axis=1)
        nonzero = d[:, 1] != 0.0
        edges[nonzero, FE_INV_DY] = 1.0 / d[nonzero, 1]
    m = fence.margin
    bounds = np.zeros(N_BOUNDS)
    bounds[BOUND_CEILING] = fence.ceiling - m if math.isfinite(fence.ceiling) else NO_LIMIT
    bounds[BOUND_RADIUS2] = NO_LIMIT
    if fence.circle is not None:
        cx, cy, r = fence.circle
        bounds[BOUND_CENTER:BOUND_CENTER + 2] = cx, cy
        bounds[BOUND_RADIUS2] = max(r - m, 0.0) ** 2
    bounds[BOUND_ON] = float(fence.circle is not None or math.isfinite(fence.ceiling))
    bounds[BOUND_MARGIN2] = m * m
    return edges, bounds


def pack_disturbance(ground=(0.0, 0.0), air=(0.0, 0.0, 0.0)) -> np.ndarray:
    """dist (N_DIST,): the external acceleration (m/s^2, world frame) on the ground (x, y) and
    in the air (x, y, z) (model.dynamics.transition)."""
    dist = np.zeros(N_DIST)
    dist[DIST_GROUND:DIST_GROUND + 2] = ground
    dist[DIST_AIR:DIST_AIR + 3] = air
    return dist
