"""Round trips and cross-checks of the frame conversions (NWU/FLU <-> NED/FRD)."""
import math

import numpy as np
import pytest

from twdrone_mav import frames
from twdrone_mav.model import rotation

RNG = np.random.default_rng(7)
ETAS = [np.array([RNG.uniform(-3, 3), RNG.uniform(-1.2, 1.2), RNG.uniform(-3, 3)]) for _ in range(20)]


def test_vector_round_trip_and_example():
    v = np.array([1.0, 2.0, -3.0])
    np.testing.assert_allclose(frames.vec_ned_to_nwu(v), [1.0, -2.0, 3.0])
    np.testing.assert_allclose(frames.vec_nwu_to_ned(frames.vec_ned_to_nwu(v)), v)


@pytest.mark.parametrize("eta", ETAS)
def test_attitude_quaternion_round_trip(eta):
    q = frames.attitude_nwu_to_ned_quaternion(eta)
    np.testing.assert_allclose(frames.attitude_ned_quaternion_to_nwu(q), eta, atol=1e-12)


@pytest.mark.parametrize("eta", ETAS)
def test_quaternion_rotation_matches_model_and_ned_is_conjugate(eta):
    R_nwu = rotation(eta)
    np.testing.assert_allclose(frames.quaternion_to_rotation(frames.euler_to_quaternion(*eta)), R_nwu,
                               atol=1e-12)
    S = np.diag([1.0, -1.0, -1.0])
    R_ned = frames.quaternion_to_rotation(frames.attitude_nwu_to_ned_quaternion(eta))
    np.testing.assert_allclose(R_ned, S @ R_nwu @ S, atol=1e-12)


@pytest.mark.parametrize("eta", ETAS)
def test_body_rates_euler_rates_round_trip(eta):
    omega = RNG.normal(size=3)
    eta_dot = frames.euler_rates_from_body_rates(eta, omega)
    np.testing.assert_allclose(frames.body_rates_from_euler_rates(eta, eta_dot), omega, atol=1e-9)
    pqr = frames.body_rates_flu_to_frd(omega)
    np.testing.assert_allclose(frames.body_rates_frd_to_flu(pqr), omega)


@pytest.mark.parametrize("eta", ETAS)
def test_rates_through_ned_agree_with_rates_through_nwu(eta):
    """FRD body rates -> NED Euler rates -> NWU equals FRD -> FLU Omega -> Phi(eta) Omega."""
    pqr = RNG.normal(size=3)
    via_nwu = frames.euler_rates_from_body_rates(eta, frames.body_rates_frd_to_flu(pqr))
    yaw, pitch, roll = frames.euler_nwu_to_ned(eta)
    rates_ned = frames.euler_rates_from_body_rates(np.array([yaw, pitch, roll]), pqr)
    via_ned = frames.euler_rates_ned_to_nwu(*rates_ned)
    np.testing.assert_allclose(via_nwu, via_ned, atol=1e-9)


@pytest.mark.parametrize("eta", ETAS)
def test_euler_rates_are_finite_difference_of_rotation(eta):
    """Phi(eta) Omega is the Euler-angle rate of R(eta) under dR/dt = R sk(Omega)."""
    omega = RNG.normal(size=3)
    h = 1e-6
    eta_dot = frames.euler_rates_from_body_rates(eta, omega)
    dR = (rotation(eta + h * eta_dot) - rotation(eta - h * eta_dot)) / (2 * h)
    W = rotation(eta).T @ dR
    np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], omega, atol=1e-6)


def test_yaw_90_ned_is_minus_90_paper():
    q = frames.euler_to_quaternion(math.pi / 2, 0.0, 0.0)
    np.testing.assert_allclose(frames.attitude_ned_quaternion_to_nwu(q), [-math.pi / 2, 0, 0], atol=1e-12)
