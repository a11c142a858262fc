"""The attitude control law (paper Sec. V-B, Psi^-T corrected per docs/design.md 3).

tau = J Psi (-K_eta e - K_eta_dot e_dot) + Psi^-T C eta_dot, so that with the rotational dynamics
M eta_ddot + C eta_dot = Psi^T tau the closed loop is eta_ddot = -K_eta e - K_eta_dot e_dot.
"""
from __future__ import annotations

from numba import njit

from .dynamics import coriolis_matrix, matvec, psi_matrix, solve, wrap_angle


@njit(cache=True)
def attitude_torque(eta, eta_dot, eta_d, eta_dot_d, J, k_eta, k_eta_dot):
    """Body torque (3,) that drives eta to eta_d. J, k_eta, k_eta_dot are diagonals (3,)."""
    e = eta - eta_d
    e[0] = wrap_angle(e[0])
    e_dot = eta_dot - eta_dot_d
    v = -k_eta * e - k_eta_dot * e_dot
    P = psi_matrix(eta)
    C = coriolis_matrix(eta, eta_dot, J)
    return J * matvec(P, v) + solve(P.T.copy(), matvec(C, eta_dot))
