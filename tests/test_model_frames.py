"""Round trips and cross-checks of the frame conversions (NWU/FLU <-> NED/FRD)."""
import math

import numpy as np
import pytest

from twdrone_mav.model import frames
from twdrone_mav.model.dynamics import rotation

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


# FRD is FLU turned by pi about the body x axis: a vector's FRD components are Rx(pi)^T times its
# FLU components (from the model's own rotation, not from frames.py)
RX_PI = rotation(np.array([0.0, 0.0, math.pi]))


def test_rx_pi_is_the_flip_of_y_and_z():
    np.testing.assert_allclose(RX_PI, np.diag([1.0, -1.0, -1.0]), atol=1e-15)


@pytest.mark.parametrize("omega", [RNG.normal(size=3) for _ in range(5)])
def test_body_rates_between_flu_and_frd_are_rx_pi(omega):
    np.testing.assert_allclose(frames.body_rates_flu_to_frd(omega), RX_PI.T @ omega, atol=1e-15)
    np.testing.assert_allclose(frames.body_rates_frd_to_flu(omega), RX_PI @ omega, atol=1e-15)
    np.testing.assert_allclose(frames.vec_nwu_to_ned(omega), RX_PI.T @ omega, atol=1e-15)


def test_body_rates_example():
    # rolling right, pitching nose up and yawing left (FLU: +x, -y, +z) is, in FRD: +p, +q, -r
    np.testing.assert_array_equal(frames.body_rates_flu_to_frd([0.1, -0.2, 0.3]), [0.1, 0.2, -0.3])
    np.testing.assert_array_equal(frames.body_rates_frd_to_flu([0.1, 0.2, -0.3]), [0.1, -0.2, 0.3])


def test_body_rates_agree_with_the_attitude_they_turn():
    """The FRD rates of a rotation, turned into the NED attitude's derivative, match the NWU
    attitude's derivative under the FLU rates: both describe the same motion."""
    eta = np.array([0.4, -0.3, 0.2])
    omega_flu = np.array([0.3, -0.5, 0.8])
    h = 1e-6
    eta_dot = frames.euler_rates_from_body_rates(eta, omega_flu)
    q0 = frames.attitude_nwu_to_ned_quaternion(eta)
    q1 = frames.attitude_nwu_to_ned_quaternion(eta + h * eta_dot)
    R0, R1 = frames.quaternion_to_rotation(q0), frames.quaternion_to_rotation(q1)
    W = R0.T @ (R1 - R0) / h     # sk(omega_frd) for dR/dt = R sk(omega)
    np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], frames.body_rates_flu_to_frd(omega_flu),
                               atol=1e-5)


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-7, -math.pi / 2 + 1e-9,
                                   math.pi / 2 - 1e-3])
@pytest.mark.parametrize("yaw, roll", [(0.0, 0.0), (0.7, -0.4), (-2.5, 1.1)])
def test_quaternion_to_euler_near_pitch_90(pitch, yaw, roll):
    """At (and near) gimbal lock yaw and roll are not unique, but the angles returned must be
    finite, have the pitch, and give back the same rotation."""
    q = frames.euler_to_quaternion(yaw, pitch, roll)
    for scale in (1.0, 1.0 + 1e-12, 3.0):   # also slightly or clearly not of unit norm
        y, p, r = frames.quaternion_to_euler(q * scale)
        assert all(math.isfinite(v) for v in (y, p, r))
        assert abs(p) <= math.pi / 2
        assert p == pytest.approx(pitch, abs=2e-6)
        np.testing.assert_allclose(rotation(np.array([y, p, r])), rotation(np.array([yaw, pitch, roll])),
                                   atol=1e-6)
    # through the MAVLink NED quaternion and back to the paper's angles as well
    eta = frames.attitude_ned_quaternion_to_nwu(frames.attitude_nwu_to_ned_quaternion([yaw, pitch, roll]))
    np.testing.assert_allclose(rotation(eta), rotation(np.array([yaw, pitch, roll])), atol=1e-6)


def test_quaternion_to_euler_clamps_the_arcsine():
    # w y - z x a hair above 1/2 by rounding: asin would be out of its domain without the clamp
    q = np.array([math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0]) * (1 + 1e-16)
    _, p, _ = frames.quaternion_to_euler(q)
    assert p == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="not a valid quaternion"):
        frames.quaternion_to_euler([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not a valid quaternion"):
        frames.quaternion_to_rotation([math.nan, 0.0, 0.0, 1.0])


def test_thrust_normalisation_clips():
    assert frames.thrust_to_normalized(9.2, 18.4) == 0.5
    assert frames.thrust_to_normalized(-1.0, 18.4) == 0.0 and frames.thrust_to_normalized(30.0, 18.4) == 1.0
    assert frames.normalized_to_thrust(0.5, 18.4) == 9.2
    assert frames.normalized_to_thrust(-0.1, 18.4) == 0.0 and frames.normalized_to_thrust(1.5, 18.4) == 18.4
