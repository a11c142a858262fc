"""Model pieces against first principles: rotations, kinematics, the mode switch, obstacles."""
import math

import numpy as np
import pytest

from twdrone_mav.model.dynamics import (FLIGHT, N_GROUND, O_GROUND, coriolis_matrix, mass_matrix,
                                        phi_matrix, psi_matrix, psi_dot_matrix, rotation,
                                        select_mode, switch_altitude, touchdown_velocity)
from twdrone_mav.model.obstacles import (OB_PAD, clearance, cylinder_inside, in_collision, inflation,
                                         pack_obstacles)
from twdrone_mav.settings import Obstacle
from twdrone_mav.planner.reference import TrapezoidReference


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


ETAS = [np.array(e) for e in ([0.3, -0.2, 0.5], [-2.0, 0.4, -0.3], [1.0, 0.0, 0.0], [0.0, 0.59, 0.59])]


@pytest.mark.parametrize("eta", ETAS)
def test_rotation_is_zyx_product(eta):
    R = rotation(eta)
    np.testing.assert_allclose(R, rz(eta[0]) @ ry(eta[1]) @ rx(eta[2]), atol=1e-14)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)


@pytest.mark.parametrize("eta", ETAS)
def test_phi_maps_body_rates_to_euler_rates(eta):
    """Finite-difference check: R(eta + Phi Omega dt) ~ R(eta) (I + sk(Omega) dt)."""
    omega = np.array([0.7, -0.4, 0.25])
    dt = 1e-6
    eta2 = eta + phi_matrix(eta) @ omega * dt
    dR = (rotation(eta2) - rotation(eta)) / dt
    W = rotation(eta).T @ dR  # = sk(Omega)
    np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], omega, atol=1e-5)
    np.testing.assert_allclose(psi_matrix(eta) @ phi_matrix(eta), np.eye(3), atol=1e-12)


@pytest.mark.parametrize("eta", ETAS)
def test_psi_dot_and_coriolis_match_euler_equations(eta):
    """M eta_dd + C eta_dot = Psi^T tau must equal J Omega_dot + Omega x J Omega = tau."""
    J = np.array([0.00933, 0.00285, 0.01130])
    eta_dot = np.array([0.3, -0.8, 0.5])
    eta_dd = np.array([1.1, 0.2, -0.7])
    h = 1e-6
    dpsi = (psi_matrix(eta + h * eta_dot) - psi_matrix(eta - h * eta_dot)) / (2 * h)
    np.testing.assert_allclose(psi_dot_matrix(eta, eta_dot), dpsi, atol=1e-8)
    P = psi_matrix(eta)
    omega = P @ eta_dot
    omega_dot = P @ eta_dd + dpsi @ eta_dot
    tau = J * omega_dot + np.cross(omega, J * omega)
    lhs = mass_matrix(eta, J) @ eta_dd + coriolis_matrix(eta, eta_dot, J) @ eta_dot
    np.testing.assert_allclose(lhs, P.T @ tau, atol=1e-12)


def test_switch_altitude_geometry():
    z_sw = switch_altitude(0.28, 0.35)
    assert z_sw == pytest.approx(0.0841, abs=5e-5)
    assert 1.5 * z_sw == pytest.approx(0.1261, abs=1e-4)
    # brute-force the paper's definition
    phis = np.linspace(-math.pi / 2 + 1e-6, math.pi / 2 - 1e-6, 200001)
    brute = np.max(0.14 * np.cos(phis) + np.abs(0.175 * np.sin(phis)) - 0.14)
    assert z_sw == pytest.approx(brute, abs=1e-9)


def test_mode_selector():
    zs = 1.5 * switch_altitude(0.28, 0.35)
    assert select_mode(0.0, zs) == O_GROUND
    assert select_mode(0.05, zs) == N_GROUND
    assert select_mode(zs, zs) == N_GROUND
    assert select_mode(zs + 1e-6, zs) == FLIGHT


def test_touchdown_removes_lateral_and_bounces():
    psi = 0.7
    eta = np.array([psi, 0.2, 0.3])
    h = np.array([math.cos(psi), math.sin(psi), 0.0])
    n = np.array([-math.sin(psi), math.cos(psi), 0.0])
    v = 0.8 * h + 0.5 * n + np.array([0, 0, -2.0])
    v2 = touchdown_velocity(v, eta, 0.1)
    assert v2 @ n == pytest.approx(0.0, abs=1e-12)   # no-skid after contact
    assert v2[2] == pytest.approx(0.2, abs=1e-12)   # rebound e * |v_z|
    assert v2 @ h == pytest.approx(0.8, abs=1e-12)   # forward speed kept


def test_cylinder_clearance_any_axis_and_finite_length():
    pad = inflation(0.28, 0.35)
    assert pad == pytest.approx(0.2241, abs=1e-4)
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    obs = pack_obstacles([Obstacle(center=(1, 2, 0.5), axis=(1, 1, 0), radius=0.1, length=2.0)], 0.28, 0.35)
    ob = obs[0]
    side = np.cross(axis, [0, 0, 1])
    p = np.array([1, 2, 0.5]) + 0.5 * axis + 0.4 * side
    assert clearance(*p, ob) == pytest.approx(0.4 - 0.1 - pad, abs=1e-12)
    p = np.array([1, 2, 0.5]) + 1.5 * axis     # beyond the cap, on the axis
    assert clearance(*p, ob) == pytest.approx(0.5 - pad, abs=1e-12)
    p = np.array([1, 2, 0.5]) + 1.3 * axis + 0.5 * side  # past the rim: distance to the rim
    assert clearance(*p, ob) == pytest.approx(math.hypot(0.4, 0.3) - pad, abs=1e-12)
    assert in_collision(1.0, 2.0, 0.5, obs)
    inf = pack_obstacles([Obstacle(center=(0, 0, 0), axis=(0, 0, 1), radius=0.05)], 0.28, 0.35)
    assert in_collision(0.0, 0.2, 100.0, inf)       # infinite: no flying over a vertical one
    assert not in_collision(0.0, 0.28, 0.0, inf)


@pytest.mark.parametrize("radius, length", [(0.1, 2.0), (0.05, 0.0), (0.3, 0.2), (0.0, 1.0)])
def test_the_planners_inside_test_is_clearance_below_zero(radius, length):
    """cylinder_inside (no square root: the planner's indicator) agrees with the distance
    clearance < 0 around finite and infinite cylinders, oblique axes, the rim included; points
    within 1e-9 of the surface, where rounding may decide either way, are left out."""
    rng = np.random.default_rng(7)
    obs = pack_obstacles([Obstacle(center=(1, 2, 0.5), axis=(1, 2, 0.5), radius=radius,
                                   length=length)], 0.28, 0.35)
    ob = obs[0]
    pts = np.array([1, 2, 0.5]) + rng.uniform(-1.5, 1.5, (20000, 3))
    c = np.array([clearance(*p, ob) for p in pts])
    inside = np.array([cylinder_inside(*p, *ob[:OB_PAD + 1]) for p in pts])   # the cylinder columns
    far = np.abs(c) > 1e-9
    assert np.array_equal(inside[far], c[far] < 0.0)
    assert 100 < inside.sum() < len(pts) - 100            # both sides were sampled
    rim = far & (np.abs(np.array([p - ob[:3] for p in pts]) @ ob[3:6]) > ob[7])
    if length > 0:
        assert inside[rim].any() and not inside[rim].all()   # the rounded caps were met


def test_trapezoid_reference():
    ref = TrapezoidReference([0, 0, 0], [3, 0.5, 0], 0.5, 0.5)
    L = math.hypot(3, 0.5)
    assert ref.t_ramp == pytest.approx(1.0)
    assert ref.t_end == pytest.approx(2 + (L - 0.5) / 0.5)
    s = ref.sample(np.array([0.0, 0.5, 1.0, 3.0, ref.t_end, ref.t_end + 5]))
    np.testing.assert_allclose(s[0, :3], 0)
    speeds = np.linalg.norm(s[:, 3:], axis=1)
    np.testing.assert_allclose(speeds, [0, 0.25, 0.5, 0.5, 0, 0], atol=1e-12)
    np.testing.assert_allclose(s[-1, :3], [3, 0.5, 0], atol=1e-12)
    # velocity is the derivative of position
    t = np.linspace(0, ref.t_end, 1001)
    p = ref.sample(t)
    fd = np.gradient(p[:, 0], t)
    np.testing.assert_allclose(fd[2:-2], p[2:-2, 3], atol=2e-3)
    short = TrapezoidReference([0, 0, 0], [0.2, 0, 0], 0.5, 0.5)
    assert short.vpeak < 0.5 and short.t_cruise == pytest.approx(0.0, abs=1e-12)
