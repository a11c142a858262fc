"""A slow, obvious NumPy version of one planning step: the test oracle and the benchmark baseline.

Vectorised over the K samples, a Python loop over the horizon, exact trig (np.sin/np.cos), no
numba. It shares only the noise offsets (a hash) and the planner's settled arrays with mppi.py;
dynamics, aux controller, costs and the update are written again from the paper.
"""
from __future__ import annotations

import numpy as np

from .aux import FLIGHT_SPACE, STEER_DEADBAND
from .mppi import noise_offsets


def reference_step(planner, x, t, step):
    """(u_star (T, 4), costs (K,), terms (K, 6)) for the planner's current warm start."""
    p = planner
    x = np.asarray(x, dtype=float).copy()
    mode, space = p.input_space(x)
    if mode == 0:
        x[2] = 0.0
        x[8] = max(x[8], 0.0)
    lo, hi = p.limits(x, space)
    ref = p.horizon_reference(t)
    u_prev = np.clip(p.u_prev, lo, hi)
    u_aux = reference_aux(p, x, ref, space, lo, hi)
    offsets = noise_offsets(p.seed, step, p.K, p.span)
    idx = offsets[:, None] + np.arange(4 * p.T)[None, :]
    noise = p.pool[idx].astype(float).reshape(p.K, p.T, 4) * p.std
    prior = np.where((np.arange(p.K) < p.k_aux)[:, None, None], u_aux[None], u_prev[None])
    U = np.clip(prior + noise, lo, hi)
    costs, terms = reference_costs(p, x, U, ref)
    w = np.exp(-(costs - costs.min()) / p.lam)
    w /= w.sum()
    return np.einsum("k,kji->ji", w, U), costs, terms


def reference_costs(p, x0, U, ref):
    K, T, _ = U.shape
    W = p.w
    S = np.zeros((K, 6))
    X = np.repeat(x0[None, :], K, axis=0)
    for j in range(T):
        u = U[:, j, :]
        ep = X[:, 0:3] - ref[j, 0:3]
        ev = X[:, 6:9] - ref[j, 3:6]
        S[:, 0] += ep ** 2 @ W[0:3]
        S[:, 1] += ev ** 2 @ W[3:6]
        S[:, 2] += u ** 2 @ W[12:16]
        S[:, 3] += u ** 2 @ p.phys[5:9]
        S[:, 4] += W[16] * collides(p.obstacles, X[:, 0:3])
        X = reference_predict(p, X, u)
    ep = X[:, 0:3] - ref[T, 0:3]
    ev = X[:, 6:9] - ref[T, 3:6]
    S[:, 5] = ep ** 2 @ W[6:9] + ev ** 2 @ W[9:12]
    return S.sum(axis=1), S


def collides(obstacles, P):
    """(K,) bool: CoG inside any inflated cylinder (Minkowski sum with a ball)."""
    hit = np.zeros(len(P), dtype=bool)
    for ob in obstacles:
        d = P - ob[0:3]
        s = d @ ob[3:6]
        radial = np.linalg.norm(d - s[:, None] * ob[3:6], axis=1) - ob[6]
        axial = np.abs(s) - ob[7]
        rim = (radial > 0) & (axial > 0)
        dist = np.where(rim, np.hypot(np.maximum(radial, 0), np.maximum(axial, 0)),
                        np.maximum(radial, axial))
        hit |= dist - ob[8] < 0
    return hit


def reference_predict(p, X, u):
    """The prediction model F (eq. 10) for all samples at once; X (K, 12), u (K, 4)."""
    m, g, e, dt, rest = p.phys[0:5]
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
    if p.att[0, 4] == 1.0:
        new[:, 3:6] = eta_d
        new[:, 9:12] = (eta_d - eta) / h[:, None]
    else:
        err = eta - eta_d
        a = p.att
        new[:, 3:6] = eta_d + a[:, 0] * err + a[:, 1] * eta_dot
        new[:, 9:12] = a[:, 2] * err + a[:, 3] * eta_dot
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
        mu = -p.k_xi * (xj[0:3] - ref[j, 0:3]) - p.k_xi_dot * (xj[6:9] - ref[j, 3:6])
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
