"""The attitude law's one-step transition (the planner's and the companion's predictions): the
closed loop eta_dd = -k e - kd eta_dot over dt as a matrix exponential, per axis."""
from __future__ import annotations

import functools

import numpy as np

from ..model.dynamics import ATT_A00, ATT_A11, INSTANT_ATTITUDE


def attitude_transition(k_eta, k_eta_dot, dt):
    """(3, 5) rows [a00, a01, a10, a11, 0] with [[a00, a01], [a10, a11]] = expm([[0, 1], [-k, -kd]] dt).

    For a constant target eta_d, e = eta - eta_d and eta_dot evolve as [e, eta_dot]' = A [e, eta_dot]
    under the attitude law's closed loop eta_dd = -k e - kd eta_dot. The companion asks for it in
    every real-time cycle (the latency prediction's pieces, the estimate's interval), mostly at
    the same dt: the last few are kept (a copy each time: a read-only array would be another
    numba signature).
    """
    return _attitude_transition(tuple(map(float, k_eta)), tuple(map(float, k_eta_dot)),
                                float(dt)).copy()


@functools.lru_cache(maxsize=16)
def _attitude_transition(k_eta, k_eta_dot, dt):
    out = np.zeros_like(INSTANT_ATTITUDE)
    rows = {}   # axes with the same gains share one exponential (the default: all three)
    for i, (k, kd) in enumerate(zip(k_eta, k_eta_dot)):   # the rows: eta's axes
        if (k, kd) not in rows:
            rows[k, kd] = expm2(np.array([[0.0, 1.0], [-k, -kd]]) * dt).ravel()
        out[i, ATT_A00:ATT_A11 + 1] = rows[k, kd]
    return out


def expm2(A):
    """Matrix exponential of a small matrix: scaling and squaring with a Taylor series."""
    s = max(0, int(np.ceil(np.log2(max(np.abs(A).sum(), 1e-300)))) + 1)
    B = A / 2.0 ** s
    E = np.eye(len(A))
    term = np.eye(len(A))
    for n in range(1, 20):
        term = term @ B / n
        E = E + term
    for _ in range(s):
        E = E @ E
    return E
