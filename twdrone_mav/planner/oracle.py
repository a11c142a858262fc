"""A slow, obvious NumPy version of one planning step: the test oracle and the benchmark baseline.

Vectorised over the K samples, a Python loop over the horizon, exact trig (np.sin/np.cos), no
numba. It shares only the noise offsets (a hash) and the planner's settled arrays (their layouts
in packing.py and model/) with the kernels; dynamics, aux controller, coloured noise, costs,
temperature, the update and the smoothing are written again from their definitions.
"""
from __future__ import annotations

import numpy as np

from ..model.dynamics import (ATT_A00, ATT_A01, ATT_A10, ATT_A11, ATT_INSTANT, ATT_PSI,
                              GROUND_TOLERANCE)
from ..model.obstacles import (KIND_BOX, KIND_SPHERE, OB_AXIS, OB_CENTER, OB_HALF,
                               OB_HALF_LENGTH, OB_KIND, OB_PAD, OB_RADIUS, OB_XAXIS)
from .prior import FLIGHT_SPACE, STEER_DEADBAND
from .kernels import COLLISION_TERM, LANES, N_TERMS, TERMINAL_TERM, noise_offsets
from .packing import (NOISE_STD, PHYS_CONTROL, PHYS_DT, PHYS_E, PHYS_G, PHYS_M, PHYS_REST_SPEED, REF_DRIVE,
                      REF_XI, REF_XI_DOT, W_DU, W_ENERGY, W_OBS, W_U, W_XI, W_XI_DOT,
                      W_XI_DOT_TERM, W_XI_TERM)
from .temperature import LOG_RESOLUTION, MAX_SEARCH_STEPS


def reference_step(planner, x, t, step):
    """(u_star (T, 4), costs (K,), terms (K, N_TERMS), lambda) for the planner's current memory."""
    p = planner
    x = np.asarray(x, dtype=float).copy()
    mode, space = p.input_space(x)
    if mode == 0:
        x[2] = 0.0
        x[8] = max(x[8], 0.0)
    lo, hi = p.limits(x, space)
    ref = p.horizon_reference(t)
    u_prev = np.clip(wrap_yaw(p.u_prev, x[3]), lo, hi)
    u_last = wrap_yaw(p.u_last, x[3])
    u_aux = reference_aux(p, x, ref, space, lo, hi)
    offsets = noise_offsets(p.seed, step, p.K, p.span)
    airborne = space == FLIGHT_SPACE or ref[0, REF_XI + 2] > p.z_switch
    noise = coloured_noise(p, offsets, airborne)
    prior = np.where((np.arange(p.K) < p.k_aux)[:, None, None], u_aux[None], u_prev[None])
    U = np.clip(prior + noise, lo, hi)
    costs, terms = reference_costs(p, x, U, ref, u_last)
    lam = reference_temperature(p, costs)

    def finish(u_seq):   # the plan as flown: smoothed after the last commands
        if p.smoother is None:
            return u_seq
        return np.clip(reference_smooth(np.concatenate([wrap_yaw(p.past, x[3]), u_seq]),
                                        p.cfg.planner.smoothing_window,
                                        p.cfg.planner.smoothing_order)[len(p.past):], lo, hi)
    u_star, lam = reference_keep_contact(p, x, U, costs, lam, finish)
    return u_star, costs, terms, lam


def reference_contact(p, x, u_seq):
    """(leaves the ground, touches it) in the horizon under u_seq (T, 4)."""
    X, z = x[None, :].copy(), []
    for j in range(p.T):
        X = reference_predict(p, X, u_seq[j][None, :])
        z.append(X[0, 2])
    z = np.array(z)
    return bool((z > GROUND_TOLERANCE).any()), bool((z <= GROUND_TOLERANCE).any())


def reference_keep_contact(p, x, U, costs, lam, finish, cooling=0.25, tries=4):
    """(plan, lambda): the softmax mean of U, finished; where its contact differs from the best
    sample's, lambda x cooling until they agree, the best sample after `tries`."""
    best = U[int(np.argmin(costs))]
    want = reference_contact(p, x, best)
    for _ in range(tries + 1):
        w = np.exp(-(costs - costs.min()) / lam)
        plan = finish(np.einsum("k,kji->ji", w / w.sum(), U))
        if reference_contact(p, x, plan) == want:
            return plan, lam
        lam *= cooling
    return best.copy(), lam / cooling


def wrap_yaw(u, psi):
    u = np.array(u, dtype=float)
    u[..., 1] = psi + np.angle(np.exp(1j * (u[..., 1] - psi)))
    return u


def coloured_noise(p, offsets, airborne):
    """(K, T, 4): std x the AR(1) process e_0 = n_0, e_j = a e_{j-1} + sqrt(1 - a^2) n_j, with
    planner.sigma_flight's std where the vehicle or the reference flies, else planner.sigma's."""
    idx = offsets[:, None] + LANES * np.arange(4 * p.T)[None, :]   # lanes interleaved
    n = p.pool[idx].astype(float).reshape(len(offsets), p.T, 4)
    a = p.cfg.planner.noise_corr
    e = np.empty_like(n)
    e[:, 0] = n[:, 0]
    for j in range(1, p.T):
        e[:, j] = a * e[:, j - 1] + np.sqrt(1.0 - a * a) * n[:, j]
    noise = p.noise_flight if airborne else p.noise_ground
    return e * noise[NOISE_STD:NOISE_STD + 4]


def reference_temperature(p, costs):
    """The planner's temperature rule in NumPy: the same Newton search on log lambda (np.exp and
    pairwise sums instead of the planner's SIMD exp and serial sums)."""
    cfg = p.cfg.planner
    lo, hi = cfg.lambda_min, cfg.lambda_max
    d = costs - costs.min()
    if cfg.temperature == "fixed":
        return cfg.lambda_
    if cfg.temperature == "spread":
        return float(np.clip(cfg.lambda_spread * np.median(d), lo, hi))

    def g(u):   # log ESS(e^u) - log target and its slope, as in the planner's search
        w = np.exp(-d / np.exp(u))
        s1, s2 = w.sum(), (w ** 2).sum()
        slope = 2.0 * (np.dot(d, w) / s1 - np.dot(d, w ** 2) / s2) / np.exp(u)
        return 2.0 * np.log(s1) - np.log(s2) - np.log(target), slope

    target = cfg.ess_target * len(costs)
    a, b = np.log(lo), np.log(hi)
    ga, gb = g(a)[0], g(b)[0]
    if ga >= 0.0:
        return lo
    if gb <= 0.0:
        return hi
    u = a - ga * (b - a) / (gb - ga)   # the planner's rule: secant start, Newton in the bracket
    for _ in range(MAX_SEARCH_STEPS):
        gu, slope = g(u)
        if gu == 0.0:
            return float(np.exp(u))
        a, b = (u, b) if gu < 0.0 else (a, u)
        nxt = u - gu / slope if slope > 0.0 else np.inf
        if not a < nxt < b:
            nxt = 0.5 * (a + b)
        if abs(nxt - u) < LOG_RESOLUTION or b - a < LOG_RESOLUTION:
            return float(np.exp(nxt))
        u = nxt
    return float(np.exp(u))


def reference_smooth(seq, window, order):
    """Savitzky-Golay by a least-squares polynomial fit per point (np.polyfit), ends held inside."""
    n, half = len(seq), window // 2
    out = np.empty_like(seq)
    for r in range(n):
        start = min(max(r - half, 0), n - window)
        t = np.arange(start, start + window) - r
        for i in range(seq.shape[1]):
            out[r, i] = np.polyval(np.polyfit(t, seq[start:start + window, i], order), 0.0)
    return out


def reference_costs(p, x0, U, ref, u_last):
    K, T, _ = U.shape
    W = p.w
    m, g = p.phys[PHYS_M], p.phys[PHYS_G]
    S = np.zeros((K, N_TERMS))   # the columns of kernels.TERM_NAMES
    X = np.repeat(x0[None, :], K, axis=0)
    prev = np.repeat(np.asarray(u_last, dtype=float)[None, :], K, axis=0)
    for j in range(T):
        u = U[:, j, :]
        ep = X[:, 0:3] - ref[j, REF_XI:REF_XI + 3]
        ev = X[:, 6:9] - ref[j, REF_XI_DOT:REF_XI_DOT + 3]
        S[:, 0] += ep ** 2 @ W[W_XI:W_XI + 3]
        S[:, 1] += ev ** 2 @ W[W_XI_DOT:W_XI_DOT + 3]
        effort = u.copy()   # the thrust from hover where the reference flies
        effort[:, 0] -= (1.0 - ref[j, REF_DRIVE]) * m * g
        S[:, 2] += effort ** 2 @ W[W_U:W_U + 4]
        S[:, 3] += effort ** 2 @ p.phys[PHYS_CONTROL:PHYS_CONTROL + 4]
        S[:, 4] += W[W_ENERGY] * ref[j, REF_DRIVE] * (np.maximum(u[:, 0], 0.0) / (m * g)) ** 1.5
        S[:, 5] += (u - prev) ** 2 @ W[W_DU:W_DU + 4]
        S[:, COLLISION_TERM] += W[W_OBS] * collides(p.obstacles, X[:, 0:3])
        prev = u
        X = reference_predict(p, X, u)
    ep = X[:, 0:3] - ref[T, REF_XI:REF_XI + 3]
    ev = X[:, 6:9] - ref[T, REF_XI_DOT:REF_XI_DOT + 3]
    S[:, TERMINAL_TERM] = (ep ** 2 @ W[W_XI_TERM:W_XI_TERM + 3]
                           + ev ** 2 @ W[W_XI_DOT_TERM:W_XI_DOT_TERM + 3])
    return S.sum(axis=1), S


def collides(obstacles, P):
    """(K,) bool: CoG inside any inflated obstacle (Minkowski sum with a ball)."""
    hit = np.zeros(len(P), dtype=bool)
    for ob in obstacles:
        if ob[OB_KIND] == KIND_SPHERE:
            dist = np.linalg.norm(P - ob[OB_CENTER:OB_CENTER + 3], axis=1) - ob[OB_RADIUS]
            hit |= dist - ob[OB_PAD] < 0
            continue
        if ob[OB_KIND] == KIND_BOX:
            z, x = ob[OB_AXIS:OB_AXIS + 3], ob[OB_XAXIS:OB_XAXIS + 3]
            q = np.abs((P - ob[OB_CENTER:OB_CENTER + 3]) @ np.stack([x, np.cross(z, x), z]).T)
            q -= ob[OB_HALF:OB_HALF + 3]
            dist = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
            hit |= dist - ob[OB_PAD] < 0
            continue
        axis = ob[OB_AXIS:OB_AXIS + 3]
        d = P - ob[OB_CENTER:OB_CENTER + 3]
        s = d @ axis
        radial = np.linalg.norm(d - s[:, None] * axis, axis=1) - ob[OB_RADIUS]
        axial = np.abs(s) - ob[OB_HALF_LENGTH]
        rim = (radial > 0) & (axial > 0)
        dist = np.where(rim, np.hypot(np.maximum(radial, 0), np.maximum(axial, 0)),
                        np.maximum(radial, axial))
        hit |= dist - ob[OB_PAD] < 0
    return hit


def reference_predict(p, X, u):
    """The prediction model F (eq. 10) for all samples at once; X (K, 12), u (K, 4)."""
    phys = p.phys
    m, g, e, dt, rest = (phys[PHYS_M], phys[PHYS_G], phys[PHYS_E], phys[PHYS_DT],
                         phys[PHYS_REST_SPEED])
    psi, th, ph = X[:, 3], X[:, 4], X[:, 5]
    f = u[:, 0]
    thrust_dir = np.stack([np.cos(ph) * np.sin(th) * np.cos(psi) + np.sin(ph) * np.sin(psi),
                           np.cos(ph) * np.sin(th) * np.sin(psi) - np.sin(ph) * np.cos(psi),
                           np.cos(ph) * np.cos(th)], axis=1)
    F = f[:, None] * thrust_dir
    F[:, 2] -= m * g
    pos, vel = X[:, 0:3], X[:, 6:9]
    ground = pos[:, 2] <= 0.0
    n = np.stack([-np.sin(psi), np.cos(psi), np.zeros_like(psi)], axis=1)
    hd = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1)
    lam1 = np.minimum(F[:, 2], 0.0)
    lam2 = np.sum(n * F, axis=1) - m * X[:, 9] * np.sum(hd * vel, axis=1)
    Fc = F.copy()
    Fc[:, 2] -= lam1
    Fc -= lam2[:, None] * n
    F = np.where(ground[:, None], Fc, F)
    new = np.empty_like(X)
    new[:, 0:3] = pos + vel * dt
    new[:, 2] = np.maximum(new[:, 2], 0.0)
    new[:, 6:9] = vel + F / m * dt
    h = np.full(len(X), dt)
    contact = (pos[:, 2] > 0) & (pos[:, 2] + vel[:, 2] * dt <= 0)
    if contact.any():
        c = contact
        hc = -pos[c, 2] / vel[c, 2]
        h[c] = hc
        new[c, 0:3] = pos[c] + vel[c] * hc[:, None]
        new[c, 2] = 0.0
        lat = np.sum(n[c] * vel[c], axis=1)
        v2 = vel[c] - lat[:, None] * n[c]
        v2[:, 2] = -e * vel[c, 2]
        v2[v2[:, 2] < rest, 2] = 0.0
        new[c, 6:9] = v2
    eta, eta_dot, eta_d = X[:, 3:6], X[:, 9:12], u[:, 1:4]
    if p.att[ATT_PSI, ATT_INSTANT] == 1.0:
        new[:, 3:6] = eta_d
        new[:, 9:12] = (eta_d - eta) / h[:, None]
    else:
        err = eta - eta_d
        a = p.att
        new[:, 3:6] = eta_d + a[:, ATT_A00] * err + a[:, ATT_A01] * eta_dot
        new[:, 9:12] = a[:, ATT_A10] * err + a[:, ATT_A11] * eta_dot
    new[contact, 5] = 0.0
    new[contact, 11] = 0.0
    return new


def reference_aux(p, x0, ref, space, lo, hi):
    """The auxiliary controller of Sec. V-A-4 rolled out with reference_predict (one sample)."""
    x = x0[None, :].copy()
    out = np.empty((p.T, 4))
    g, m = p.g, p.m
    for j in range(p.T):
        xj = x[0]
        mu = (-p.k_xi * (xj[0:3] - ref[j, REF_XI:REF_XI + 3])
              - p.k_xi_dot * (xj[6:9] - ref[j, REF_XI_DOT:REF_XI_DOT + 3]))
        if space == FLIGHT_SPACE:
            n = np.sqrt(mu[0] ** 2 + mu[1] ** 2 + (mu[2] + g) ** 2)
            u = [m * n, 0.0, np.arctan(mu[0] / (mu[2] + g)), np.arcsin(np.clip(-mu[1] / n, -1, 1))]
        else:
            # heading along the horizontal demand (reverse when it lies behind), pitch along it
            psi = xj[3]
            turn = 0.0
            if np.hypot(mu[0], mu[1]) > STEER_DEADBAND:
                turn = np.angle(np.exp(1j * (np.arctan2(mu[1], mu[0]) - psi)))
                turn = turn - np.pi if turn > np.pi / 2 else (turn + np.pi if turn < -np.pi / 2 else turn)
            fwd = np.cos(psi) * mu[0] + np.sin(psi) * mu[1]
            n = np.sqrt(mu[0] ** 2 + mu[1] ** 2 + (mu[2] + g) ** 2)
            u = [m * n, psi + turn, np.arctan(fwd / (mu[2] + g)), 0.0]
        out[j] = np.clip(u, lo, hi)
        x = reference_predict(p, x, out[j][None, :])
    return out
