"""The attitude control law (paper Sec. V-B, Psi^-T corrected per docs/design.md 3).

tau = J Psi (-K_eta e - K_eta_dot e_dot) + Psi^-T C eta_dot, so that with the rotational dynamics
M eta_ddot + C eta_dot = Psi^T tau the closed loop is eta_ddot = -K_eta e - K_eta_dot e_dot.

`predict_attitude`: where a law that runs over a link (output = "torque") should act - the
measured attitude carried forward through the accelerations the law has asked for since (a
Smith predictor). Without it the PD loop meets its delay margin (about 32 ms for 400 / 40) on a
state the link delivered late and pumps energy into the attitude.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .dynamics import coriolis_matrix, matvec, psi_matrix, solve, wrap_angle


@njit(cache=True)
def closed_loop_accel(eta, eta_dot, eta_d, eta_dot_d, k_eta, k_eta_dot):
    """eta_ddot (3,) the law makes: -K_eta e - K_eta_dot e_dot (the yaw error wrapped)."""
    e = eta - eta_d
    e[0] = wrap_angle(e[0])
    return -k_eta * e - k_eta_dot * (eta_dot - eta_dot_d)


@njit(cache=True)
def predict_attitude(eta, eta_dot, t_meas, now, sent_t, sent_a):
    """(eta, eta_dot) at `now` from a measurement at t_meas (the same clock): carried through the
    Euler accelerations sent_a (n, 3) the law asked for at times sent_t (n,), oldest first, each
    held until the next (the one in force at t_meas from before it). Exact for the closed loop's
    double integrator; t_meas >= now returns the measurement."""
    eta, eta_dot = eta.copy(), eta_dot.copy()
    a = np.zeros(3)
    t = t_meas
    for i in range(len(sent_t)):
        if sent_t[i] <= t_meas:
            a = sent_a[i]
            continue
        if sent_t[i] >= now:
            break
        h = sent_t[i] - t
        eta += eta_dot * h + 0.5 * a * h * h
        eta_dot += a * h
        t, a = sent_t[i], sent_a[i]
    h = now - t
    if h > 0.0:
        eta += eta_dot * h + 0.5 * a * h * h
        eta_dot += a * h
    return eta, eta_dot


@njit(cache=True)
def attitude_torque(eta, eta_dot, eta_d, eta_dot_d, J, k_eta, k_eta_dot):
    """Body torque (3,) that drives eta to eta_d. J, k_eta, k_eta_dot are diagonals (3,)."""
    return torque_for_accel(eta, eta_dot, closed_loop_accel(eta, eta_dot, eta_d, eta_dot_d, k_eta, k_eta_dot), J)


@njit(cache=True)
def torque_for_accel(eta, eta_dot, v, J):
    """Body torque (3,) that makes eta_ddot = v: J Psi v + Psi^-T C eta_dot."""
    P = psi_matrix(eta)
    C = coriolis_matrix(eta, eta_dot, J)
    return J * matvec(P, v) + solve(P.T.copy(), matvec(C, eta_dot))
