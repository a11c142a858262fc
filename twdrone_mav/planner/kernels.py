"""MPPI with the mode-switched input space and the auxiliary-controller prior (paper Sec. V-A).

`Planner.plan(x, t, step)` reads as the paper's cycle:
    select mode -> input space -> aux rollout -> sample around the priors -> roll out and score
    -> temperature -> softmax weights -> weighted update -> smooth -> shift (warm start).

Noise: a pool of standard normals drawn once from the seed; the samples of planning step s come
in blocks of LANES, and block n reads a window of the pool at an offset given by a counter-based
hash of (seed, s, n), its lanes interleaved (lane b's normal i of step j at offset + b +
LANES (4 j + i), so the kernel loads all lanes of a step with one contiguous read), coloured
along the horizon by an AR(1) filter (`planner.noise_corr`: eps_j = a eps_{j-1} + sqrt(1 - a^2)
n_j, unit variance, autocorrelation a^lag). No generator state lives in a thread, so a step is
bit-identical for any thread count, and a replay only needs (seed, s). Reductions run in a fixed
order: the softmax serially over k, the weighted sum lane by lane over fixed slices of blocks,
then over slices and lanes (weighted_update); none runs under reassociating fast-math.
"""
from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit, prange

from ..model.dynamics import FAST, angle_trig, predict
from ..model.obstacles import (KIND_BOX, KIND_CYLINDER, KIND_SPHERE, OB_AXIS, OB_CENTER, OB_HALF,
                               OB_HALF_LENGTH, OB_KIND, OB_PAD, OB_RADIUS, OB_REACH, OB_XAXIS,
                               OBSTACLE_COLUMNS, box_inside, box_y_axis, cylinder_inside,
                               in_collision, sphere_inside)
from ..model.occupancy_kernels import FLAG_BLOCKED, FLAG_UNKNOWN, flags_at
from .packing import (BOUND_CENTER, BOUND_CEILING, BOUND_MARGIN2, BOUND_ON, BOUND_RADIUS2,
                      FE_D, FE_INV_DY, FE_INV_LEN2, FE_X, FENCE_COLUMNS, N_BOUNDS, NO_LIMIT,
                      N_REF, N_WEIGHTS, NOISE_A, NOISE_B, NOISE_STD, PHYS_CONTROL, PHYS_DT,
                      PHYS_E, PHYS_G, PHYS_INV_WEIGHT, PHYS_M, PHYS_REST_SPEED, REF_DRIVE,
                      REF_XI, REF_XI_DOT, W_DU, W_ENERGY, W_OBS, W_REVERSE, W_U, W_UNKNOWN,
                      W_UNKNOWN_SPEED, W_XI, W_XI_DOT, W_XI_DOT_TERM, W_XI_TERM)

# no sensed map (score_samples' grid and grid_geom): nothing is blocked
NO_MAP = np.zeros((0, 0, 0), dtype=np.uint8)
NO_MAP_GEOM = np.array([0.0, 0.0, 0.0, 1.0])
# grid_geom past the map's corner and voxel size: MOVER_COLUMNS per tracked mover (x, y at the
# plan's start, vx, vy, radius with the vehicle's inflation), a vertical column swept at
# constant velocity over the horizon (model/tracks.py)
MAP_GEOM = 4
MOVER_COLUMNS = 5

N_TERMS = 8
TERM_NAMES = ("tracking", "velocity", "input", "control", "energy", "rate", "collision",
              "terminal")
RUNNING_TERMS = 6   # running_cost's terms: the first six of TERM_NAMES
COLLISION_TERM = TERM_NAMES.index("collision")
TERMINAL_TERM = TERM_NAMES.index("terminal")
SPACE_NAMES = ("ground", "flight")
LANES = 16  # samples advanced together: the loops over lanes are what the compiler vectorises


@njit(cache=True)
def mix64(z):
    """splitmix64 finaliser: a counter-based hash (uint64 -> uint64)."""
    z = (z + np.uint64(0x9E3779B97F4A7C15))
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True)
def noise_offsets(seed, step, K, span):
    """Where each sample of one planning step starts in the noise pool: its block's hashed
    offset (in [0, span)) plus its lane; its normals then follow LANES apart (sample_noise)."""
    out = np.empty(K, dtype=np.int64)
    base = mix64(np.uint64(seed) * np.uint64(0x100000001B3) + np.uint64(step))
    for n in range((K + LANES - 1) // LANES):   # one hash per block
        block = np.int64(mix64(base ^ np.uint64(n + 1)) % np.uint64(span))
        for b in range(min(LANES, K - n * LANES)):
            out[n * LANES + b] = block + b
    return out


@njit(cache=True, inline="always")
def colour(eps, n, a, b, j):
    """The AR(1) noise of step j from the previous step's eps and a fresh N(0, 1) n: n at j = 0,
    then a eps + b n with b = sqrt(1 - a^2), so every step has unit variance."""
    return n if j == 0 else a * eps + b * n


@njit(cache=True, inline="always")
def colour_coefficients(noise, j, ft=np.float64):
    """colour() as the multipliers (a, b) of eps_j = a eps_{j-1} + b n_j: (0, 1) at j = 0
    (eps_0 = n_0), then noise's a and b (packing.pack_noise); the form the lane loops use, in
    their float type ft."""
    return (ft(0.0), ft(1.0)) if j == 0 else (ft(noise[NOISE_A]), ft(noise[NOISE_B]))


@njit(cache=True, inline="always")
def clip(v, lo, hi):
    return min(max(v, lo), hi)


@njit(cache=True)
def sample_noise(pool, off, noise, T, out):
    """out (T, 4): one sample's coloured noise, eps scaled by the std (packing.pack_noise), from
    its normals at off + LANES (4 j + i)."""
    for i in range(4):
        eps = 0.0
        for j in range(T):
            eps = colour(eps, pool[off + LANES * (4 * j + i)], noise[NOISE_A], noise[NOISE_B], j)
            out[j, i] = noise[NOISE_STD + i] * eps


@njit(cache=True, fastmath=FAST, inline="always")
def running_cost(w, phys, e0, e1, e2, d0, d1, d2, uf, up, ut, ur, qf, qp, qt, qr, drive,
                 ft=np.float64):
    """The running cost terms of one step (one home for the kernel and the readable form).

    e: position error, d: velocity error, u: the input, q: the previous step's input, drive: 1
    where the reference is on the ground at this step, else 0.
    Returns (tracking, velocity, input, control, energy, rate): the paper's w-weighted errors
    and input, its control term (lambda/2) u' Sigma^-1 u, the rotor energy w_energy (f/mg)^1.5
    (momentum theory: power ~ thrust^1.5, so hovering costs w_energy per step and driving,
    with f << m g, almost nothing) where the reference drives, and the rate term
    sum w_du (u - q)^2. Where the reference flies (the guide's climb over a bar, a goal in the
    air) the flight is needed, and charging its energy there would only argue against the
    climb; so there the thrust's input and control terms are measured from hover, m g (as
    f itself, i.e. from zero, they cost ~460 per step of hover against 3000 dz^2 for staying
    dz below the reference: any goal less than ~0.4 m up was cheaper to wait under, on the
    ground; measured: 0/3 dev air goals reached).
    """
    # >= 0 visibly: LLVM emits sqrt as an instruction
    x = max(uf * phys[PHYS_INV_WEIGHT] * drive, ft(0.0))
    fe = uf - (ft(1.0) - drive) * phys[PHYS_M] * phys[PHYS_G]   # the thrust's effort
    rf, rp, rt, rr = uf - qf, up - qp, ut - qt, ur - qr
    return (w[W_XI] * e0 * e0 + w[W_XI + 1] * e1 * e1 + w[W_XI + 2] * e2 * e2,
            w[W_XI_DOT] * d0 * d0 + w[W_XI_DOT + 1] * d1 * d1 + w[W_XI_DOT + 2] * d2 * d2,
            w[W_U] * fe * fe + w[W_U + 1] * up * up + w[W_U + 2] * ut * ut + w[W_U + 3] * ur * ur,
            phys[PHYS_CONTROL] * fe * fe + phys[PHYS_CONTROL + 1] * up * up
            + phys[PHYS_CONTROL + 2] * ut * ut + phys[PHYS_CONTROL + 3] * ur * ur,
            w[W_ENERGY] * x * math.sqrt(x),
            w[W_DU] * rf * rf + w[W_DU + 1] * rp * rp + w[W_DU + 2] * rt * rt + w[W_DU + 3] * rr * rr)


@njit(cache=True, fastmath=FAST, inline="always")
def reverse_cost(w, vx, vy, psi, psi0, c0, s0, ft=np.float64):
    """w_reverse (the speed backwards along the heading)^2: driving where a forward camera does
    not look (sensing on: Planner.set_forward; 0 otherwise). Part of the velocity term."""
    c, s = angle_trig(psi, psi0, c0, s0, np.float64)
    back = max(-(vx * ft(c) + vy * ft(s)), ft(0.0))
    return w[W_REVERSE] * back * back


@njit(cache=True, fastmath=FAST, inline="always")
def unknown_cost(w, vx, vy, vz, ft=np.float64):
    """w_unknown (the speed above w_unknown_speed)^2, for a step in a cell of the sensed map
    neither seen free nor occupied (Planner.set_unknown; 0 otherwise): unseen
    space is allowed, slowly. Part of the velocity term."""
    over = max(math.sqrt(vx * vx + vy * vy + vz * vz) - w[W_UNKNOWN_SPEED], ft(0.0))
    return w[W_UNKNOWN] * over * over


@njit(cache=True, fastmath=FAST, inline="always")
def terminal_cost(w, e0, e1, e2, d0, d1, d2):
    return (w[W_XI_TERM] * e0 * e0 + w[W_XI_TERM + 1] * e1 * e1 + w[W_XI_TERM + 2] * e2 * e2
            + w[W_XI_DOT_TERM] * d0 * d0 + w[W_XI_DOT_TERM + 1] * d1 * d1
            + w[W_XI_DOT_TERM + 2] * d2 * d2)


@njit(cache=True, inline="always")
def crosses(px, py, ax, ay, dx, dy, inv_dy):
    """Whether the ray from (px, py) towards +x crosses the edge (ax, ay) -> (ax + dx, ay + dy),
    the edge half-open in y (crossing number: inside iff an odd count). inv_dy = 1 / dy, 0 for
    an edge along x, which never straddles."""
    return ((ay > py) != (ay + dy > py)) & (px < ax + (py - ay) * inv_dy * dx)


@njit(cache=True, inline="always")
def edge_d2(px, py, ax, ay, dx, dy, inv_len2, zero, one):
    """Squared distance from (px, py) to the edge (segment) (ax, ay) -> (ax + dx, ay + dy)."""
    s = min(max(((px - ax) * dx + (py - ay) * dy) * inv_len2, zero), one)
    ex, ey = px - ax - s * dx, py - ay - s * dy
    return ex * ex + ey * ey


@njit(cache=True, inline="always")
def beyond_bounds(px, py, pz, ceiling, cx, cy, r2):
    """Above the ceiling, or outside the circle (r2: its squared radius)."""
    rx, ry = px - cx, py - cy
    return (pz > ceiling) | (rx * rx + ry * ry > r2)


@njit(cache=True, inline="always")
def outside_fence(px, py, pz, fence, bounds):
    """True when the CoG lies outside the fence less its margin (packing.pack_fence): outside
    the polygon or within the margin of an edge, outside the circle or above the ceiling; the
    one-sample form of score_block's fence test."""
    if bounds[BOUND_ON] > 0.5 and beyond_bounds(px, py, pz, bounds[BOUND_CEILING],
                                                bounds[BOUND_CENTER], bounds[BOUND_CENTER + 1],
                                                bounds[BOUND_RADIUS2]):
        return True
    if fence.shape[0] == 0:
        return False
    odd, d2 = False, NO_LIMIT
    for q in range(fence.shape[0]):
        ax, ay, dx, dy = fence[q, FE_X], fence[q, FE_X + 1], fence[q, FE_D], fence[q, FE_D + 1]
        odd = odd != crosses(px, py, ax, ay, dx, dy, fence[q, FE_INV_DY])
        d2 = min(d2, edge_d2(px, py, ax, ay, dx, dy, fence[q, FE_INV_LEN2], 0.0, 1.0))
    return (not odd) or d2 < bounds[BOUND_MARGIN2]


@njit(cache=True, inline="always")
def near_mover(px, py, t, grid_geom):
    """Within a tracked mover's radius of where it will be t s after the plan's start."""
    for q in range((grid_geom.shape[0] - MAP_GEOM) // MOVER_COLUMNS):
        c = MAP_GEOM + q * MOVER_COLUMNS
        dx = px - (grid_geom[c] + grid_geom[c + 2] * t)
        dy = py - (grid_geom[c + 1] + grid_geom[c + 3] * t)
        if dx * dx + dy * dy < grid_geom[c + 4] * grid_geom[c + 4]:
            return True
    return False


@njit(cache=True, fastmath=FAST)
def rollout_cost(x0, prior, eps, u_last, lo, hi, ref, w, obstacles, grid, grid_geom, fence,
                 bounds, phys, att, dist, terms, positions):
    """Roll one sample out with F and return its cost; the cost terms go into terms (N_TERMS,).

    The readable one-sample form (predict_trajectory uses it); score_block computes the same over
    LANES samples at once, and the tests check that the two agree. Running cost L(x_j, u_j) for
    j < T on the state the input is applied to, terminal cost on x_T.
    prior: (T, 4) the sequence sampled around; eps: (T, 4) its noise (sample_noise), so the
    sample is u_j = clip(prior_j + eps_j); u_last: (4,) the input before u_0 (rate term);
    ref: (T+1, N_REF) [xi_d, xi_dot_d, drive] (packing.pack_reference); w: (N_WEIGHTS,) the
    weights, phys: (N_PHYS,) the model's constants (packing.pack_weights, pack_phys).
    fence, bounds: the fence (packing.pack_fence); a step outside it costs w_obs, as one in an
    obstacle does (the collision term, once per step), and so does one in a blocked cell of the
    sensed map: grid (nx, ny, nz) uint8 (model.occupancy's `flags`; shape (0, 0, 0): no map),
    grid_geom (MAP_GEOM + MOVER_COLUMNS M,) [origin x, y, z, resolution, then the M tracked
    movers]; a step within a mover's radius of where it will be then counts likewise. A step in
    the map's unknown space adds unknown_cost to the velocity term.
    att: (3, 5) the attitude part of F (model.dynamics.INSTANT_ATTITUDE, attitude_transition).
    dist: (N_DIST,) the external acceleration (model.dynamics DIST_*; packing.pack_disturbance).
    positions: (T+1, 3) to record the trajectory into, or (0, 3) not to.
    """
    T = prior.shape[0]
    m, g, e, dt, rest = phys[PHYS_M], phys[PHYS_G], phys[PHYS_E], phys[PHYS_DT], phys[PHYS_REST_SPEED]
    px, py, pz, vx, vy, vz = x0[0], x0[1], x0[2], x0[6], x0[7], x0[8]
    psi0 = x0[3]
    c0, s0 = math.cos(psi0), math.sin(psi0)
    psi, th, ph = x0[3], x0[4], x0[5]
    psi_r, th_r, ph_r = x0[9], x0[10], x0[11]
    record = positions.shape[0] > 0
    qf, qp, qt, qr = u_last[0], u_last[1], u_last[2], u_last[3]
    for t in range(N_TERMS):
        terms[t] = 0.0
    for j in range(T):
        if record:
            positions[j, 0], positions[j, 1], positions[j, 2] = px, py, pz
        f = clip(prior[j, 0] + eps[j, 0], lo[0], hi[0])
        upsi = clip(prior[j, 1] + eps[j, 1], lo[1], hi[1])
        uth = clip(prior[j, 2] + eps[j, 2], lo[2], hi[2])
        uph = clip(prior[j, 3] + eps[j, 3], lo[3], hi[3])
        c = running_cost(w, phys, px - ref[j, REF_XI], py - ref[j, REF_XI + 1],
                         pz - ref[j, REF_XI + 2], vx - ref[j, REF_XI_DOT],
                         vy - ref[j, REF_XI_DOT + 1], vz - ref[j, REF_XI_DOT + 2], f, upsi, uth,
                         uph, qf, qp, qt, qr, ref[j, REF_DRIVE])
        for t in range(RUNNING_TERMS):
            terms[t] += c[t]
        if w[W_REVERSE] > 0.0:
            terms[1] += reverse_cost(w, vx, vy, psi, psi0, c0, s0)
        flags = flags_at(grid, grid_geom[0:3], grid_geom[3], px, py, pz) if grid.shape[0] > 0 else 0
        if w[W_UNKNOWN] > 0.0 and (flags & FLAG_UNKNOWN) != 0:
            terms[1] += unknown_cost(w, vx, vy, vz)
        if in_collision(px, py, pz, obstacles) or outside_fence(px, py, pz, fence, bounds) or (
                (flags & FLAG_BLOCKED) != 0) or near_mover(px, py, j * dt, grid_geom):
            terms[COLLISION_TERM] += w[W_OBS]
        qf, qp, qt, qr = f, upsi, uth, uph
        px, py, pz, vx, vy, vz, psi, th, ph, psi_r, th_r, ph_r = predict(
            px, py, pz, vx, vy, vz, psi, th, ph, psi_r, th_r, ph_r, f, upsi, uth, uph,
            psi0, c0, s0, att, dist, m, g, e, dt, rest)
    if record:
        positions[T, 0], positions[T, 1], positions[T, 2] = px, py, pz
    terms[TERMINAL_TERM] = terminal_cost(
        w, px - ref[T, REF_XI], py - ref[T, REF_XI + 1], pz - ref[T, REF_XI + 2],
        vx - ref[T, REF_XI_DOT], vy - ref[T, REF_XI_DOT + 1], vz - ref[T, REF_XI_DOT + 2])
    total = 0.0
    for t in range(N_TERMS):
        total += terms[t]
    return total


ANYTIME_CHUNK = 8           # blocks scored between two looks at the deadline (anytime planning)
ANYTIME_MIN_FRACTION = 0.25  # of the blocks, always scored whatever the deadline
# x0 = [xi, eta, xi_dot, eta_dot] in the order of score_block's state rows (px py pz vx vy vz psi
# th ph psi_r th_r ph_r)
STATE_ORDER = (0, 1, 2, 6, 7, 8, 3, 4, 5, 9, 10, 11)


# scratch rows of score_block: one flat array, row r of lane b at r * LANES + b
ROW_STATE, ROW_U, ROW_N, ROW_C, ROW_HIT, ROW_AUX, ROW_ODD, ROW_D2 = 0, 12, 16, 20, 28, 29, 30, 31
ROW_UNKNOWN = 32
SCRATCH_ROWS = 33


@njit(cache=True, fastmath=FAST, error_model="numpy")
def score_block(x0, u_aux, u_prev, k_aux, pool, offsets, base, noise, u_last, lo, hi, ref, w,
                obstacles, grid, grid_geom, fence, bounds, phys, att, dist, costs, terms,
                ft=np.float64):
    """rollout_cost for the LANES samples base .. base + LANES - 1, as structure-of-arrays.

    Each horizon step runs two branch-free loops over the lanes (the collision test; sample,
    running cost and model step) that LLVM compiles to SIMD code, every lane through the same
    instructions, so a sample's result does not depend on its block or thread. They stay
    vectorised only while they write no array but the scratch X and read none but X and the pool:
    docs/kernels.md says why, and what breaks it.
    noise: the AR(1) noise (packing.pack_noise, colour); u_last: (4,) the input before u_0.
    ft: the lanes' float type (planner.precision): np.float64, or np.float32 (twice the lanes
    per SIMD register); every input is cast to it on the way in, the costs leave as float64.
    The inputs are not stored: the weighted update draws them again (add_block_inputs).
    """
    L = LANES
    T = u_prev.shape[0]
    m, g, e = ft(phys[PHYS_M]), ft(phys[PHYS_G]), ft(phys[PHYS_E])
    dt, rest = ft(phys[PHYS_DT]), ft(phys[PHYS_REST_SPEED])
    psi0 = ft(x0[3])
    c0, s0 = ft(math.cos(x0[3])), ft(math.sin(x0[3]))
    sd0, sd1 = ft(noise[NOISE_STD]), ft(noise[NOISE_STD + 1])
    sd2, sd3 = ft(noise[NOISE_STD + 2]), ft(noise[NOISE_STD + 3])
    lo0, lo1, lo2, lo3 = ft(lo[0]), ft(lo[1]), ft(lo[2]), ft(lo[3])
    hi0, hi1, hi2, hi3 = ft(hi[0]), ft(hi[1]), ft(hi[2]), ft(hi[3])
    # the weights and constants as tuples: values in registers, which the lane loops read with
    # no possible alias to the scratch they write (arrays there need runtime overlap checks,
    # and past LLVM's limit of 8 the loop stays scalar); each tuple has its array's layout
    w = (ft(w[0]), ft(w[1]), ft(w[2]), ft(w[3]), ft(w[4]), ft(w[5]), ft(w[6]), ft(w[7]),
         ft(w[8]), ft(w[9]), ft(w[10]), ft(w[11]), ft(w[12]), ft(w[13]), ft(w[14]), ft(w[15]),
         ft(w[16]), ft(w[17]), ft(w[18]), ft(w[19]), ft(w[20]), ft(w[21]), ft(w[22]), ft(w[23]),
         ft(w[24]))
    phys = (m, g, e, dt, rest, ft(phys[PHYS_CONTROL]), ft(phys[PHYS_CONTROL + 1]),
            ft(phys[PHYS_CONTROL + 2]), ft(phys[PHYS_CONTROL + 3]), ft(phys[PHYS_INV_WEIGHT]))
    att = ((ft(att[0, 0]), ft(att[0, 1]), ft(att[0, 2]), ft(att[0, 3]), ft(att[0, 4])),
           (ft(att[1, 0]), ft(att[1, 1]), ft(att[1, 2]), ft(att[1, 3]), ft(att[1, 4])),
           (ft(att[2, 0]), ft(att[2, 1]), ft(att[2, 2]), ft(att[2, 3]), ft(att[2, 4])))
    dist = (ft(dist[0]), ft(dist[1]), ft(dist[2]), ft(dist[3]), ft(dist[4]))
    w_obs = w[W_OBS]
    reverse = w[W_REVERSE] > ft(0.0)
    one, zero = ft(1.0), ft(0.0)
    n_edges, bounded = fence.shape[0], bounds[BOUND_ON] > 0.5
    ceiling, fr2 = ft(bounds[BOUND_CEILING]), ft(bounds[BOUND_RADIUS2])
    fcx, fcy = ft(bounds[BOUND_CENTER]), ft(bounds[BOUND_CENTER + 1])
    margin2, far = ft(bounds[BOUND_MARGIN2]), ft(NO_LIMIT)
    X = np.zeros(SCRATCH_ROWS * L, dtype=ft)
    has_map, map_origin, map_res = grid.shape[0] > 0, grid_geom[0:3], grid_geom[3]
    unknown = has_map and w[W_UNKNOWN] > ft(0.0)
    n_movers = (grid_geom.shape[0] - MAP_GEOM) // MOVER_COLUMNS
    # the leading cylinders are tested as before the other kinds; the rest (the planner puts
    # spheres and boxes last: obstacles.cylinders_first) by kind, skipped when out of reach
    n_cylinders = 0
    while n_cylinders < obstacles.shape[0] and obstacles[n_cylinders, OB_KIND] == KIND_CYLINDER:
        n_cylinders += 1
    o = offsets[base]   # the block's window: lane b's normal i of step j at o + b + L (4 j + i)
    for b in range(L):
        for t in range(12):
            X[(ROW_STATE + t) * L + b] = ft(x0[STATE_ORDER[t]])
        for i in range(4):
            X[(ROW_U + i) * L + b] = ft(u_last[i])
        X[ROW_AUX * L + b] = one if base + b < k_aux else zero
    for j in range(T):
        r0, r1, r2 = ft(ref[j, REF_XI]), ft(ref[j, REF_XI + 1]), ft(ref[j, REF_XI + 2])
        r3, r4, r5 = ft(ref[j, REF_XI_DOT]), ft(ref[j, REF_XI_DOT + 1]), ft(ref[j, REF_XI_DOT + 2])
        drive = ft(ref[j, REF_DRIVE])
        pa0, pa1, pa2, pa3 = ft(u_aux[j, 0]), ft(u_aux[j, 1]), ft(u_aux[j, 2]), ft(u_aux[j, 3])
        pp0, pp1, pp2, pp3 = ft(u_prev[j, 0]), ft(u_prev[j, 1]), ft(u_prev[j, 2]), ft(u_prev[j, 3])
        ca, cb = colour_coefficients(noise, j, ft)
        # this step's normals of all lanes, a view: indices b >= 0 need no wraparound select
        nj = pool[o + 4 * j * L:o + 4 * (j + 1) * L]
        # the collision test on the state the input is applied to
        for b in range(L):
            X[ROW_HIT * L + b] = zero
        for q in range(n_cylinders):
            cx = ft(obstacles[q, OB_CENTER])
            cy, cz = ft(obstacles[q, OB_CENTER + 1]), ft(obstacles[q, OB_CENTER + 2])
            ax = ft(obstacles[q, OB_AXIS])
            ay, az = ft(obstacles[q, OB_AXIS + 1]), ft(obstacles[q, OB_AXIS + 2])
            rad, half = ft(obstacles[q, OB_RADIUS]), ft(obstacles[q, OB_HALF_LENGTH])
            pad = ft(obstacles[q, OB_PAD])
            for b in range(L):
                inside = cylinder_inside(X[b], X[L + b], X[2 * L + b], cx, cy, cz, ax, ay, az, rad,
                                         half, pad, ft)
                X[ROW_HIT * L + b] = one if inside else X[ROW_HIT * L + b]
        if n_cylinders < obstacles.shape[0]:
            # spheres and boxes: the lanes' bounding box, so a shape out of every lane's reach
            # is skipped (min and max are exact: no order or compile changes them)
            x_lo, x_hi, y_lo, y_hi, z_lo, z_hi = X[0], X[0], X[L], X[L], X[2 * L], X[2 * L]
            for b in range(1, L):
                x_lo, x_hi = min(x_lo, X[b]), max(x_hi, X[b])
                y_lo, y_hi = min(y_lo, X[L + b]), max(y_hi, X[L + b])
                z_lo, z_hi = min(z_lo, X[2 * L + b]), max(z_hi, X[2 * L + b])
            for q in range(n_cylinders, obstacles.shape[0]):
                cx = ft(obstacles[q, OB_CENTER])
                cy, cz = ft(obstacles[q, OB_CENTER + 1]), ft(obstacles[q, OB_CENTER + 2])
                ex = ft(obstacles[q, OB_REACH])
                ey, ez = ft(obstacles[q, OB_REACH + 1]), ft(obstacles[q, OB_REACH + 2])
                kind = obstacles[q, OB_KIND]
                if (kind != KIND_CYLINDER) & (
                        (x_hi < cx - ex) | (x_lo > cx + ex) | (y_hi < cy - ey) | (y_lo > cy + ey)
                        | (z_hi < cz - ez) | (z_lo > cz + ez)):
                    continue
                pad, rad = ft(obstacles[q, OB_PAD]), ft(obstacles[q, OB_RADIUS])
                ax = ft(obstacles[q, OB_AXIS])
                ay, az = ft(obstacles[q, OB_AXIS + 1]), ft(obstacles[q, OB_AXIS + 2])
                # the kind is chosen here, once per obstacle: each lane loop stays branch-free
                if kind == KIND_BOX:
                    bx = ft(obstacles[q, OB_XAXIS])
                    by, bz = ft(obstacles[q, OB_XAXIS + 1]), ft(obstacles[q, OB_XAXIS + 2])
                    yx, yy, yz = box_y_axis(ax, ay, az, bx, by, bz)
                    hx = ft(obstacles[q, OB_HALF])
                    hy, hz = ft(obstacles[q, OB_HALF + 1]), ft(obstacles[q, OB_HALF + 2])
                    pad2 = pad * pad
                    for b in range(L):
                        inside = box_inside(X[b], X[L + b], X[2 * L + b], cx, cy, cz, bx, by, bz,
                                            yx, yy, yz, ax, ay, az, hx, hy, hz, pad2, ft)
                        X[ROW_HIT * L + b] = one if inside else X[ROW_HIT * L + b]
                elif kind == KIND_SPHERE:
                    outer2 = (rad + pad) * (rad + pad)
                    for b in range(L):
                        inside = sphere_inside(X[b], X[L + b], X[2 * L + b], cx, cy, cz, outer2)
                        X[ROW_HIT * L + b] = one if inside else X[ROW_HIT * L + b]
                else:   # a cylinder after a shape (the planner puts them first: cylinders_first)
                    half = ft(obstacles[q, OB_HALF_LENGTH])
                    for b in range(L):
                        inside = cylinder_inside(X[b], X[L + b], X[2 * L + b], cx, cy, cz, ax, ay,
                                                 az, rad, half, pad, ft)
                        X[ROW_HIT * L + b] = one if inside else X[ROW_HIT * L + b]
        # the sensed map (rollout_cost's grid): a gather per lane, so this loop stays scalar
        # (unknown space read only with its cost on: the map's loop is the kernel's costliest)
        if unknown:
            for b in range(L):
                flags = flags_at(grid, map_origin, map_res, X[b], X[L + b], X[2 * L + b])
                X[ROW_HIT * L + b] = one if (flags & FLAG_BLOCKED) != 0 else X[ROW_HIT * L + b]
                X[ROW_UNKNOWN * L + b] = one if (flags & FLAG_UNKNOWN) != 0 else zero
        elif has_map:
            for b in range(L):
                flags = flags_at(grid, map_origin, map_res, X[b], X[L + b], X[2 * L + b])
                X[ROW_HIT * L + b] = one if (flags & FLAG_BLOCKED) != 0 else X[ROW_HIT * L + b]
        # the tracked movers where they will be at this step (near_mover), lane loops on X only
        tj = ft(j) * dt
        for q in range(n_movers):
            c = MAP_GEOM + q * MOVER_COLUMNS
            mx = ft(grid_geom[c]) + ft(grid_geom[c + 2]) * tj
            my = ft(grid_geom[c + 1]) + ft(grid_geom[c + 3]) * tj
            mr2 = ft(grid_geom[c + 4]) * ft(grid_geom[c + 4])
            for b in range(L):
                dx, dy = X[b] - mx, X[L + b] - my
                X[ROW_HIT * L + b] = one if dx * dx + dy * dy < mr2 else X[ROW_HIT * L + b]
        # the fence: outside it (less its margin) counts as a collision (outside_fence)
        if bounded:
            for b in range(L):
                out = beyond_bounds(X[b], X[L + b], X[2 * L + b], ceiling, fcx, fcy, fr2)
                X[ROW_HIT * L + b] = one if out else X[ROW_HIT * L + b]
        if n_edges > 0:
            for b in range(L):
                X[ROW_ODD * L + b], X[ROW_D2 * L + b] = zero, far
            for q in range(n_edges):
                ax, ay = ft(fence[q, FE_X]), ft(fence[q, FE_X + 1])
                dx, dy = ft(fence[q, FE_D]), ft(fence[q, FE_D + 1])
                inv_len2, inv_dy = ft(fence[q, FE_INV_LEN2]), ft(fence[q, FE_INV_DY])
                for b in range(L):
                    px, py = X[b], X[L + b]
                    odd = X[ROW_ODD * L + b]
                    X[ROW_ODD * L + b] = one - odd if crosses(px, py, ax, ay, dx, dy, inv_dy) else odd
                    X[ROW_D2 * L + b] = min(X[ROW_D2 * L + b],
                                            edge_d2(px, py, ax, ay, dx, dy, inv_len2, zero, one))
            for b in range(L):
                out = (X[ROW_ODD * L + b] < ft(0.5)) | (X[ROW_D2 * L + b] < margin2)
                X[ROW_HIT * L + b] = one if out else X[ROW_HIT * L + b]
        # driving backwards (reverse_cost), on the state the input is applied to; a loop of its
        # own, run only with a weight: the main loop's roundings stay those of before it existed
        # (fast-math contracts c[1] + w v^2 otherwise: sensing off would not plan the same bits)
        if reverse:
            for b in range(L):
                X[(ROW_C + 1) * L + b] += reverse_cost(w, X[3 * L + b], X[4 * L + b], X[6 * L + b],
                                                      psi0, c0, s0, ft)
        # unseen space (unknown_cost), on the same state; its own loop, as the reverse cost's
        if unknown:
            for b in range(L):
                X[(ROW_C + 1) * L + b] += X[ROW_UNKNOWN * L + b] * unknown_cost(
                    w, X[3 * L + b], X[4 * L + b], X[5 * L + b], ft)
        for b in range(L):
            n0 = ca * X[ROW_N * L + b] + cb * ft(nj[b])
            n1 = ca * X[(ROW_N + 1) * L + b] + cb * ft(nj[L + b])
            n2 = ca * X[(ROW_N + 2) * L + b] + cb * ft(nj[2 * L + b])
            n3 = ca * X[(ROW_N + 3) * L + b] + cb * ft(nj[3 * L + b])
            X[ROW_N * L + b], X[(ROW_N + 1) * L + b] = n0, n1
            X[(ROW_N + 2) * L + b], X[(ROW_N + 3) * L + b] = n2, n3
            a = X[ROW_AUX * L + b] > ft(0.5)
            uf = min(max((pa0 if a else pp0) + sd0 * n0, lo0), hi0)
            up = min(max((pa1 if a else pp1) + sd1 * n1, lo1), hi1)
            ut = min(max((pa2 if a else pp2) + sd2 * n2, lo2), hi2)
            ur = min(max((pa3 if a else pp3) + sd3 * n3, lo3), hi3)
            px, py, pz = X[b], X[L + b], X[2 * L + b]
            vx, vy, vz = X[3 * L + b], X[4 * L + b], X[5 * L + b]
            c = running_cost(w, phys, px - r0, py - r1, pz - r2, vx - r3, vy - r4, vz - r5,
                             uf, up, ut, ur, X[ROW_U * L + b], X[(ROW_U + 1) * L + b],
                             X[(ROW_U + 2) * L + b], X[(ROW_U + 3) * L + b], drive, ft)
            X[ROW_C * L + b] += c[0]
            X[(ROW_C + 1) * L + b] += c[1]
            X[(ROW_C + 2) * L + b] += c[2]
            X[(ROW_C + 3) * L + b] += c[3]
            X[(ROW_C + 4) * L + b] += c[4]
            X[(ROW_C + 5) * L + b] += c[5]
            X[(ROW_C + COLLISION_TERM) * L + b] += w_obs * X[ROW_HIT * L + b]
            X[ROW_U * L + b], X[(ROW_U + 1) * L + b] = uf, up
            X[(ROW_U + 2) * L + b], X[(ROW_U + 3) * L + b] = ut, ur
            (X[b], X[L + b], X[2 * L + b], X[3 * L + b], X[4 * L + b], X[5 * L + b],
             X[6 * L + b], X[7 * L + b], X[8 * L + b], X[9 * L + b], X[10 * L + b],
             X[11 * L + b]) = predict(
                px, py, pz, vx, vy, vz, X[6 * L + b], X[7 * L + b], X[8 * L + b], X[9 * L + b],
                X[10 * L + b], X[11 * L + b], uf, up, ut, ur, psi0, c0, s0, att, dist, m, g, e, dt,
                rest, ft)
    for b in range(L):
        X[(ROW_C + TERMINAL_TERM) * L + b] = terminal_cost(
            w, X[b] - ft(ref[T, REF_XI]), X[L + b] - ft(ref[T, REF_XI + 1]),
            X[2 * L + b] - ft(ref[T, REF_XI + 2]), X[3 * L + b] - ft(ref[T, REF_XI_DOT]),
            X[4 * L + b] - ft(ref[T, REF_XI_DOT + 1]), X[5 * L + b] - ft(ref[T, REF_XI_DOT + 2]))
    for b in range(L):
        total = 0.0
        for t in range(N_TERMS):
            terms[base + b, t] = X[(ROW_C + t) * L + b]
            total += terms[base + b, t]
        costs[base + b] = total


@njit(cache=True, parallel=True, nogil=True)
def score_samples(x0, u_aux, u_prev, k_aux, pool, offsets, noise, u_last, lo, hi, ref, w, obstacles,
                  grid, grid_geom, fence, bounds, phys, att, dist, costs, terms, blocks,
                  ft=np.float64):
    """Costs and cost terms of the samples of the given blocks (LANES samples each; the arrays
    are padded to a multiple of LANES), on lanes of float type ft."""
    for n in prange(blocks.shape[0]):
        score_block(x0, u_aux, u_prev, k_aux, pool, offsets, blocks[n] * LANES, noise, u_last, lo,
                    hi, ref, w, obstacles, grid, grid_geom, fence, bounds, phys, att, dist, costs,
                    terms, ft)


@functools.lru_cache(maxsize=4)
def noise_pool(seed: int, size: int) -> np.ndarray:
    """The seed's pool of standard normals (float32), drawn once per process and shared by the
    planners of that seed (the kernels only read it): planners side by side (the bench's grid,
    a replay beside a run) then share 16 MB instead of competing for the cache with copies."""
    return np.random.default_rng(seed).standard_normal(size, dtype=np.float32)


def interleaved_blocks(K_pad: int, k_aux: int) -> np.ndarray:
    """The order in which anytime planning scores the blocks: the aux prior's blocks and the warm
    start's blocks interleaved, so that every prefix draws from both in proportion."""
    n = K_pad // LANES
    n_aux = min(n, -(-k_aux // LANES))
    rank = [((i + 0.5) / n_aux, i) for i in range(n_aux)]
    rank += [((i + 0.5) / (n - n_aux), n_aux + i) for i in range(n - n_aux)]
    return np.array([b for _, b in sorted(rank)], dtype=np.int64)


@njit(cache=True, fastmath=FAST, nogil=True)
def sample_inputs(u_aux, u_prev, k_aux, pool, offsets, noise, lo, hi, k, out, ft=np.float64):
    """Sample k's inputs (T, 4) into out, as score_block draws them (the same expressions, in
    its float type ft): u_j = clip(prior_j + std AR(1) noise), the readable one-sample form of
    add_block_inputs."""
    T = u_prev.shape[0]
    prior = u_aux if k < k_aux else u_prev
    for i in range(4):
        n = ft(0.0)
        for j in range(T):
            ca, cb = colour_coefficients(noise, j, ft)
            n = ca * n + cb * ft(pool[offsets[k] + LANES * (4 * j + i)])
            out[j, i] = min(max(ft(prior[j, i]) + ft(noise[NOISE_STD + i]) * n, ft(lo[i])),
                            ft(hi[i]))


@njit(cache=True, fastmath=FAST, nogil=True, error_model="numpy")
def add_block_inputs(u_aux, u_prev, k_aux, pool, offsets, noise, lo, hi, base, weights, out,
                     ft=np.float64):
    """out[j, i, b] += w_{base+b} u_{base+b, j, i}: the block's inputs drawn again as score_block
    draws them (the same expressions, in its float type ft; the sums in float64), the lanes side
    by side (SIMD). Nothing is summed across lanes here: a sum over lanes is a reduction, which
    LLVM may vectorise (and so order or fuse) differently in different compiles;
    weighted_update sums the lanes once, in a fixed order."""
    L = LANES
    T = u_prev.shape[0]
    K = weights.shape[0]
    o = offsets[base]
    S = np.zeros(5 * L, dtype=ft)   # rows: the AR(1) state of the 4 inputs, aux (1) or not
    wb = np.zeros(L)                # the lanes' weights (float64: the sums are)
    weighed = False
    for b in range(L):
        wb[b] = weights[base + b] if base + b < K else 0.0   # padding weighs nothing
        S[4 * L + b] = ft(1.0) if base + b < k_aux else ft(0.0)
        weighed |= wb[b] != 0.0
    if not weighed:   # every weight exactly zero: the block adds exactly nothing
        return
    for j in range(T):
        ca, cb = colour_coefficients(noise, j, ft)
        for i in range(4):
            pa, pp, sd = ft(u_aux[j, i]), ft(u_prev[j, i]), ft(noise[NOISE_STD + i])
            lo_i, hi_i = ft(lo[i]), ft(hi[i])
            q = o + L * (4 * j + i)
            nji = pool[q:q + L]   # views: indices b >= 0 need no wraparound select
            acc = out[j, i]
            for b in range(L):
                n = ca * S[i * L + b] + cb * ft(nji[b])
                S[i * L + b] = n
                u = min(max((pa if S[4 * L + b] > ft(0.5) else pp) + sd * n, lo_i), hi_i)
                acc[b] += wb[b] * u


UPDATE_CHUNKS = 8  # fixed slices of the blocks, summed apart and then in order


@njit(cache=True, parallel=True, nogil=True)
def weighted_update(weights, u_aux, u_prev, k_aux, pool, offsets, noise, lo, hi, out,
                    ft=np.float64):
    """u*_j = sum_k w_k u_{j,k}, the inputs drawn again block by block (add_block_inputs)
    rather than stored while scoring (K x T x 4 doubles, 4.8 MB at K = 1500: writing and
    reading them back cost more). Blocks whose weights are all exactly zero add exactly nothing
    and are skipped. The blocks are cut into UPDATE_CHUNKS fixed slices, each summed lane by
    lane in block order (in parallel), then the slices and lanes in a fixed order (no fast-math
    here), so the result does not depend on the thread count or on the compile. ft: the float
    type the samples were drawn in (score_samples).
    """
    T = out.shape[0]
    K = weights.shape[0]
    n_blocks = -(-K // LANES)
    part = np.zeros((UPDATE_CHUNKS, T, 4, LANES))
    for c in prange(UPDATE_CHUNKS):
        for blk in range(c * n_blocks // UPDATE_CHUNKS, (c + 1) * n_blocks // UPDATE_CHUNKS):
            add_block_inputs(u_aux, u_prev, k_aux, pool, offsets, noise, lo, hi, blk * LANES,
                             weights, part[c], ft)
    out[:] = 0.0
    for c in range(UPDATE_CHUNKS):
        for b in range(LANES):
            for j in range(T):
                for i in range(4):
                    out[j, i] += part[c, j, i, b]


@njit(cache=True, nogil=True)
def predict_trajectory(x0, u_seq, phys, att, dist):
    """Positions (T+1, 3) the planner expects under u_seq: rollout_cost's model without noise."""
    T = u_seq.shape[0]
    out = np.empty((T + 1, 3))
    terms = np.zeros(N_TERMS)
    rollout_cost(x0, u_seq, np.zeros((T, 4)), np.zeros(4), np.full(4, -1e30),
                 np.full(4, 1e30), np.zeros((T + 1, N_REF)), np.zeros(N_WEIGHTS),
                 np.zeros((0, OBSTACLE_COLUMNS)), NO_MAP, NO_MAP_GEOM, np.zeros((0, FENCE_COLUMNS)),
                 np.zeros(N_BOUNDS), phys, att, dist, terms, out)
    return out
