"""The two-wheeled drone's model (paper Sec. IV) in the paper's z-up world frame.

State x = [xi (3), eta (3), xi_dot (3), eta_dot (3)], eta = [psi, theta, phi] (ZYX Euler angles).
All functions are numba kernels over plain arrays or scalars, so the planner can call them per
sample and the SITL's plant can call them per step. The two typos of the paper (DESIGN.md 3)
are corrected here: R[0, 0] = cos(theta) cos(psi), and Phi's rows 1-2 signs.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# Modes of eq. (4).
O_GROUND = 0
N_GROUND = 1
FLIGHT = 2
MODE_NAMES = ("O-Ground", "N-Ground", "Flight")

# Altitude below which telemetry counts as "on the ground" (xi_z = 0 of eq. 4 on a real sensor).
GROUND_TOLERANCE = 1e-3


@njit(cache=True)
def rotation(eta):
    """R(eta) = Rz(psi) Ry(theta) Rx(phi): body FLU -> world NWU."""
    cps, sps = math.cos(eta[0]), math.sin(eta[0])
    cth, sth = math.cos(eta[1]), math.sin(eta[1])
    cph, sph = math.cos(eta[2]), math.sin(eta[2])
    R = np.empty((3, 3))
    R[0, 0] = cth * cps
    R[0, 1] = sph * sth * cps - cph * sps
    R[0, 2] = cph * sth * cps + sph * sps
    R[1, 0] = cth * sps
    R[1, 1] = sph * sth * sps + cph * cps
    R[1, 2] = cph * sth * sps - sph * cps
    R[2, 0] = -sth
    R[2, 1] = sph * cth
    R[2, 2] = cph * cth
    return R


@njit(cache=True)
def phi_matrix(eta):
    """Phi(eta): eta_dot = Phi Omega (Omega = body rates)."""
    cth, sth = math.cos(eta[1]), math.sin(eta[1])
    cph, sph = math.cos(eta[2]), math.sin(eta[2])
    P = np.zeros((3, 3))
    P[0, 1] = sph / cth
    P[0, 2] = cph / cth
    P[1, 1] = cph
    P[1, 2] = -sph
    P[2, 0] = 1.0
    P[2, 1] = sph * sth / cth
    P[2, 2] = cph * sth / cth
    return P


@njit(cache=True)
def psi_matrix(eta):
    """Psi(eta) = Phi^-1: Omega = Psi eta_dot."""
    cth, sth = math.cos(eta[1]), math.sin(eta[1])
    cph, sph = math.cos(eta[2]), math.sin(eta[2])
    P = np.zeros((3, 3))
    P[0, 0] = -sth
    P[0, 2] = 1.0
    P[1, 0] = sph * cth
    P[1, 1] = cph
    P[2, 0] = cph * cth
    P[2, 1] = -sph
    return P


@njit(cache=True)
def psi_dot_matrix(eta, eta_dot):
    """d/dt Psi(eta) along eta_dot."""
    cth, sth = math.cos(eta[1]), math.sin(eta[1])
    cph, sph = math.cos(eta[2]), math.sin(eta[2])
    thd, phd = eta_dot[1], eta_dot[2]
    D = np.zeros((3, 3))
    D[0, 0] = -cth * thd
    D[1, 0] = cph * cth * phd - sph * sth * thd
    D[1, 1] = -sph * phd
    D[2, 0] = -sph * cth * phd - cph * sth * thd
    D[2, 1] = -cph * phd
    return D


@njit(cache=True)
def skew(w):
    S = np.zeros((3, 3))
    S[0, 1], S[0, 2] = -w[2], w[1]
    S[1, 0], S[1, 2] = w[2], -w[0]
    S[2, 0], S[2, 1] = -w[1], w[0]
    return S


@njit(cache=True)
def matmul(A, B):
    """A @ B for small dense matrices (numba's @ needs scipy's BLAS)."""
    n, k = A.shape
    p = B.shape[1]
    out = np.zeros((n, p))
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for r in range(k):
                acc += A[i, r] * B[r, j]
            out[i, j] = acc
    return out


@njit(cache=True)
def matvec(A, v):
    out = np.zeros(A.shape[0])
    for i in range(A.shape[0]):
        acc = 0.0
        for r in range(A.shape[1]):
            acc += A[i, r] * v[r]
        out[i] = acc
    return out


@njit(cache=True)
def solve(A, b):
    """Solve A x = b (n <= 3) by Gaussian elimination with partial pivoting."""
    n = b.shape[0]
    M = A.copy()
    x = b.copy()
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if p != c:
            for k in range(n):
                M[c, k], M[p, k] = M[p, k], M[c, k]
            x[c], x[p] = x[p], x[c]
        for r in range(c + 1, n):
            fct = M[r, c] / M[c, c]
            for k in range(c, n):
                M[r, k] -= fct * M[c, k]
            x[r] -= fct * x[c]
    for c in range(n - 1, -1, -1):
        acc = x[c]
        for k in range(c + 1, n):
            acc -= M[c, k] * x[k]
        x[c] = acc / M[c, c]
    return x


@njit(cache=True)
def mass_matrix(eta, J):
    """M(eta) = Psi^T J Psi (J given as its diagonal)."""
    P = psi_matrix(eta)
    return matmul(P.T.copy(), _diag_mul(J, P))


@njit(cache=True)
def _diag_mul(J, A):
    """diag(J) @ A."""
    out = A.copy()
    for i in range(3):
        out[i, :] *= J[i]
    return out


@njit(cache=True)
def coriolis_matrix(eta, eta_dot, J):
    """C(eta, eta_dot) = Psi^T J Psi_dot + Psi^T sk(Psi eta_dot) J Psi."""
    P = psi_matrix(eta)
    Pt = P.T.copy()
    JP = _diag_mul(J, P)
    return (matmul(Pt, _diag_mul(J, psi_dot_matrix(eta, eta_dot)))
            + matmul(Pt, matmul(skew(matvec(P, eta_dot)), JP)))


@njit(cache=True)
def switch_altitude(d, l):
    """xi_z,sw = max_phi [d/2 cos phi + |l/2 sin phi| - d/2] = sqrt((d/2)^2 + (l/2)^2) - d/2."""
    return math.sqrt((0.5 * d) ** 2 + (0.5 * l) ** 2) - 0.5 * d


@njit(cache=True)
def select_mode(z, z_switch):
    """Eq. (4) with z_switch = alpha * xi_z,sw; 'xi_z = 0' read with GROUND_TOLERANCE."""
    if z <= GROUND_TOLERANCE:
        return O_GROUND
    if z <= z_switch:
        return N_GROUND
    return FLIGHT


@njit(cache=True)
def wrap_angle(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def touchdown_velocity(xi_dot, eta, e):
    """Eq. (9): xi_dot+ = T1 R(T3 eta) T2 R^T(T3 eta) xi_dot- (roll zeroed, lateral removed, bounce)."""
    eta3 = np.array([eta[0], eta[1], 0.0])
    R = rotation(eta3)
    vb = matvec(R.T.copy(), xi_dot)
    vb[1] = 0.0
    out = matvec(R, vb)
    out[2] = -e * out[2]
    return out


@njit(cache=True)
def ground_forces(psi, psi_dot, xi_dot, force, m):
    """Constraint multipliers [lambda_1, lambda_2] of eq. (6) for the wheels on the ground.

    force is the applied force f R e_z - m g e_z. lambda_1 is one-sided: when it would be > 0
    (the net vertical force lifts the drone) it is 0 and the drone leaves the ground.
    """
    sps, cps = math.sin(psi), math.cos(psi)
    lam1 = force[2]
    if lam1 > 0.0:
        lam1 = 0.0
    # A_xi row 2 = [-sin psi, cos psi, 0]; its time derivative is -psi_dot [cos psi, sin psi, 0].
    lam2 = (-sps * force[0] + cps * force[1]) + m * (-psi_dot) * (cps * xi_dot[0] + sps * xi_dot[1])
    return lam1, lam2


@njit(cache=True)
def predict_step(x, u, m, g, e, dt, rest_speed, out):
    """One step of the planner's prediction model F (eq. 10): F_eul, or F_cnt at touchdown.

    x: (12,) state; u: (4,) input [f, psi_d, theta_d, phi_d]; out: (12,) next state.
    The thrust acts along R(eta_j) (the attitude reaches eta_d one step later); on the ground
    (xi_z = 0) the one-sided constraint forces apply. A touchdown whose rebound speed is below
    rest_speed comes to rest (no discrete-time chatter on the ground).
    """
    z, vz = x[2], x[8]
    if z > 0.0 and z + vz * dt <= 0.0:
        # F_cnt: advance exactly to contact, apply the impulse of eqs. (8)-(9).
        dtb = -z / vz
        for i in range(3):
            out[i] = x[i] + x[6 + i] * dtb
        out[2] = 0.0
        v = touchdown_velocity(x[6:9].copy(), x[3:6], e)
        if v[2] < rest_speed:
            v[2] = 0.0
        out[6], out[7], out[8] = v[0], v[1], v[2]
        out[3], out[4], out[5] = u[1], u[2], 0.0
        out[9] = (u[1] - x[3]) / dtb
        out[10] = (u[2] - x[4]) / dtb
        out[11] = 0.0
        return
    eta = x[3:6]
    R = rotation(eta)
    f = u[0]
    force = np.empty(3)
    for i in range(3):
        force[i] = f * R[i, 2]
    force[2] -= m * g
    acc = force / m
    if z <= 0.0:
        lam1, lam2 = ground_forces(eta[0], x[9], x[6:9], force, m)
        sps, cps = math.sin(eta[0]), math.cos(eta[0])
        # -A_xi^T lambda / m
        acc[0] -= -sps * lam2 / m
        acc[1] -= cps * lam2 / m
        acc[2] -= lam1 / m
    for i in range(3):
        out[i] = x[i] + x[6 + i] * dt
        out[6 + i] = x[6 + i] + acc[i] * dt
    if out[2] < 0.0:  # resting on the ground with a downward net force
        out[2] = 0.0
    for i in range(3):
        out[3 + i] = u[1 + i]
        out[9 + i] = (u[1 + i] - x[3 + i]) / dt
