"""The two-wheeled drone's model (paper Sec. IV) in the paper's z-up world frame.

State x = [xi (3), eta (3), xi_dot (3), eta_dot (3)], eta = [psi, theta, phi] (ZYX Euler angles).
All functions are numba kernels over plain arrays or scalars, so the planner can call them per
sample and the SITL's plant can call them per step. The two typos of the paper (docs/design.md 3)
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

# The external acceleration's layout (world frame, m/s^2; `transition`): on the ground the
# horizontal (x, y) (rolling resistance, a slope: the constraint keeps the part along the
# heading), in the air (x, y, z) (wind, a payload). The planner packs it (planner/packing.py).
DIST_GROUND = 0     # (2)
DIST_AIR = 2        # (3)
N_DIST = 5
NO_DISTURBANCE = (0.0, 0.0, 0.0, 0.0, 0.0)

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


# Fast-math without nnan/ninf (NaN/inf stay well-defined) and without reassoc: contraction
# (FMA) fuses the same multiply-adds whether a loop is vectorised or not, but reassociation lets
# LLVM reorder a sum differently where it inlines a kernel into another (a parallel caller, fresh
# from the compiler or loaded from numba's cache): the bits would depend on the compile.
FAST = {"contract", "arcp", "nsz", "afn"}


@njit(cache=True, fastmath=FAST, inline="always", error_model="numpy")
def sincos_small(a, ft=np.float64):
    """(sin a, cos a) by their Taylor series, accurate to 1e-9 for |a| <= pi/2.

    The planner's angles are clipped well inside that range; a polynomial is several times
    cheaper than two libm calls in the innermost loop.
    ft: the float type of the arithmetic (np.float64, or np.float32 for the planner's float32
    lanes: every constant is cast to it, so no operation widens to double). The lane helpers
    below take it the same way.
    """
    a2 = a * a
    s = a * (ft(1.0) + a2 * (ft(-1.0 / 6) + a2 * (ft(1.0 / 120) + a2 * (ft(-1.0 / 5040) + a2 * (
        ft(1.0 / 362880) + a2 * (ft(-1.0 / 39916800) + a2 * ft(1.0 / 6227020800)))))))
    c = ft(1.0) + a2 * (ft(-0.5) + a2 * (ft(1.0 / 24) + a2 * (ft(-1.0 / 720) + a2 * (
        ft(1.0 / 40320) + a2 * (ft(-1.0 / 3628800) + a2 * (ft(1.0 / 479001600) + a2 * ft(
            -1.0 / 87178291200)))))))
    return s, c


@njit(cache=True, fastmath=FAST, inline="always", error_model="numpy")
def transition(px, py, pz, vx, vy, vz, psi_rate, cps, sps, cth, sth, cph, sph, f,
               dist, m, g, e, dt, rest_speed, ft=np.float64):
    """The translational part of F (eq. 10) for one sample, on scalars, without branches.

    The attitude of step j is given by its sines and cosines; thrust f acts along R(eta_j) e_z.
    Returns (px, py, pz, vx, vy, vz, h, contact): h is the time the step covered (dt, or
    dt_bar = -z / z_dot when F_cnt applies) and contact is True at a touchdown. Both branches
    are computed and selected, so the planner's loop over samples vectorises.
    dist: the external acceleration (DIST_GROUND, DIST_AIR above: on the ground (x, y), in
    the air (x, y, z); world frame, m/s^2), added to the applied force before the ground constraint,
    which removes its lateral and downward parts as it does the thrust's. With dist zero every
    result is the bits it was without it (x + 0 * m = x).
    """
    zero = ft(0.0)
    contact = (pz > zero) & (pz + vz * dt <= zero)
    ground = pz <= zero
    dx = dist[DIST_GROUND] if ground else dist[DIST_AIR]
    dy = dist[DIST_GROUND + 1] if ground else dist[DIST_AIR + 1]
    dz = zero if ground else dist[DIST_AIR + 2]
    # F_eul, with the one-sided ground constraint of eq. (6) when xi_z = 0
    fx = f * (cph * sth * cps + sph * sps) + m * dx
    fy = f * (cph * sth * sps - sph * cps) + m * dy
    fz = f * (cph * cth) - m * g + m * dz
    lam1 = min(fz, zero) if ground else zero
    lam2 = ((-sps * fx + cps * fy) - m * psi_rate * (cps * vx + sps * vy)) if ground else zero
    k = dt / m
    ex, ey, ez = px + vx * dt, py + vy * dt, max(pz + vz * dt, zero)
    evx = vx + (fx + sps * lam2) * k
    evy = vy + (fy - cps * lam2) * k
    evz = vz + (fz - lam1) * k
    # F_cnt: advance exactly to contact; eq. (9) removes the body-lateral velocity (the body y
    # axis of R(T3 eta) is the horizontal n = [-sin psi, cos psi, 0]) and bounces z
    hc = -pz / vz if contact else dt
    lat = -sps * vx + cps * vy
    bounce = -e * vz
    bounce = bounce if bounce >= rest_speed else zero
    return ((px + vx * hc) if contact else ex, (py + vy * hc) if contact else ey,
            zero if contact else ez, (vx + sps * lat) if contact else evx,
            (vy - cps * lat) if contact else evy, bounce if contact else evz, hc, contact)


# The attitude part of F (att, (3, 5)): a row per axis of eta, of coefficients
#   eta+ = eta_d + a00 e + a01 eta_dot,  eta_dot+ = a10 e + a11 eta_dot - instant e / h,
# with e = eta - eta_d and h the step's duration. The paper's eq. (10) is a = 0, instant = 1.
ATT_PSI, ATT_THETA, ATT_PHI = 0, 1, 2                        # the rows: eta's axes
ATT_A00, ATT_A01, ATT_A10, ATT_A11, ATT_INSTANT = 0, 1, 2, 3, 4  # the columns
ATT_COLUMNS = 5
INSTANT_ATTITUDE = np.zeros((3, ATT_COLUMNS))
INSTANT_ATTITUDE[:, ATT_INSTANT] = 1.0


@njit(cache=True, fastmath=FAST, inline="always", error_model="numpy")
def angle_trig(a, ref, c_ref, s_ref, ft=np.float64):
    """(cos a, sin a) from d = a - ref and the trig of ref, for |d| <= 2 pi: the series at d / 4
    and two double-angle steps (no branch, no libm call)."""
    s, c = sincos_small(ft(0.25) * (a - ref), ft)
    s, c = ft(2.0) * s * c, c * c - s * s
    s, c = ft(2.0) * s * c, c * c - s * s
    return c_ref * c - s_ref * s, s_ref * c + c_ref * s


@njit(cache=True, fastmath=FAST, inline="always", error_model="numpy")
def predict(px, py, pz, vx, vy, vz, psi, th, ph, psi_r, th_r, ph_r, f, upsi, uth, uph,
            psi0, c0, s0, att, dist, m, g, e, dt, rest_speed, ft=np.float64):
    """One step of the prediction model F on scalars: the 12 state values after input u.

    Translation by `transition` (F_eul / F_cnt). Attitude by the coefficients att (3, 5) (see
    INSTANT_ATTITUDE): the paper's eta_{j+1} = eta_d, or the exact one-step transition of the
    attitude law's closed loop eta_dd = -K (eta - eta_d) - K_d eta_dot. psi0 with (c0, s0) =
    (cos, sin) psi0 anchors the yaw series. Roll and roll rate vanish at a touchdown (eq. 8).
    No branches: the planner vectorises this over samples. att may be an array or nested tuples
    (att[i][j] reads either; the planner's lane loops pass tuples, values no store can alias).
    dist: the external acceleration (transition), an array or tuple of N_DIST.
    """
    # the yaw's trig in float64 whatever ft: with it in float32 too, LLVM compiles the planner's
    # float32 lane loop ~1.4x slower (docs/results.md, "Planner timing"; not understood)
    cps, sps = angle_trig(psi, psi0, c0, s0, np.float64)
    cps, sps = ft(cps), ft(sps)
    sth, cth = sincos_small(th, ft)
    sph, cph = sincos_small(ph, ft)
    px, py, pz, vx, vy, vz, h, contact = transition(
        px, py, pz, vx, vy, vz, psi_r, cps, sps, cth, sth, cph, sph, f, dist, m, g, e, dt,
        rest_speed, ft)
    ea, eb, ec = psi - upsi, th - uth, ph - uph
    inv_h = ft(1.0) / h
    psi, psi_r = (upsi + att[ATT_PSI][ATT_A00] * ea + att[ATT_PSI][ATT_A01] * psi_r,
                  att[ATT_PSI][ATT_A10] * ea + att[ATT_PSI][ATT_A11] * psi_r
                  - att[ATT_PSI][ATT_INSTANT] * ea * inv_h)
    th, th_r = (uth + att[ATT_THETA][ATT_A00] * eb + att[ATT_THETA][ATT_A01] * th_r,
                att[ATT_THETA][ATT_A10] * eb + att[ATT_THETA][ATT_A11] * th_r
                - att[ATT_THETA][ATT_INSTANT] * eb * inv_h)
    ph, ph_r = (uph + att[ATT_PHI][ATT_A00] * ec + att[ATT_PHI][ATT_A01] * ph_r,
                att[ATT_PHI][ATT_A10] * ec + att[ATT_PHI][ATT_A11] * ph_r
                - att[ATT_PHI][ATT_INSTANT] * ec * inv_h)
    ph = ft(0.0) if contact else ph
    ph_r = ft(0.0) if contact else ph_r
    return px, py, pz, vx, vy, vz, psi, th, ph, psi_r, th_r, ph_r


@njit(cache=True)
def predict_step(x, u, att, m, g, e, dt, rest_speed, out, dist=None):
    """`predict` on (12,) arrays: x -> out under u = [f, psi_d, theta_d, phi_d]; dist (N_DIST,)
    the external acceleration, None for none."""
    d = NO_DISTURBANCE if dist is None else (dist[0], dist[1], dist[2], dist[3], dist[4])
    r = predict(x[0], x[1], x[2], x[6], x[7], x[8], x[3], x[4], x[5], x[9], x[10], x[11],
                u[0], u[1], u[2], u[3], x[3], math.cos(x[3]), math.sin(x[3]), att, d,
                m, g, e, dt, rest_speed)
    out[0], out[1], out[2], out[6], out[7], out[8] = r[0], r[1], r[2], r[3], r[4], r[5]
    out[3], out[4], out[5], out[9], out[10], out[11] = r[6], r[7], r[8], r[9], r[10], r[11]
