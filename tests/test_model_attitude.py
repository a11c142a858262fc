"""The attitude law's yaw error takes the short way round across +-pi (attitude.py)."""
import math

import numpy as np
import pytest

from twdrone_mav.model.attitude import attitude_torque
from twdrone_mav.model.dynamics import wrap_angle

J = np.array([0.00933, 0.00285, 0.0113])
K = np.array([400.0, 400.0, 400.0])
KD = np.array([40.0, 40.0, 40.0])
Z3 = np.zeros(3)


def torque(eta, eta_d, eta_dot=Z3):
    return attitude_torque(np.array(eta, dtype=float), np.array(eta_dot, dtype=float),
                           np.array(eta_d, dtype=float), Z3.copy(), J, K, KD)


@pytest.mark.parametrize("psi, psi_d, error", [
    (math.pi - 0.1, -math.pi + 0.1, -0.2),     # across +pi: 0.2 rad further on, not 2 pi - 0.2 back
    (-math.pi + 0.1, math.pi - 0.1, 0.2),      # across -pi
    (3 * math.pi - 0.05, 0.05, math.pi - 0.1),  # several turns wound up
    (0.3, -0.2, 0.5),                          # no wrap
])
def test_yaw_error_is_wrapped(psi, psi_d, error):
    """Level and at rest, Psi maps the yaw axis to body z and the Coriolis term vanishes, so
    tau = (0, 0, -J_z k e) with e the wrapped yaw error."""
    tau = torque([psi, 0.0, 0.0], [psi_d, 0.0, 0.0])
    np.testing.assert_allclose(tau, [0.0, 0.0, -J[2] * K[2] * error], atol=1e-12)
    # the same torque as for the same error away from the wrap
    np.testing.assert_allclose(tau, torque([error, 0.0, 0.0], [0.0, 0.0, 0.0]), atol=1e-12)


def test_the_wrap_does_not_touch_pitch_and_roll_or_the_rates():
    eta, eta_d = [math.pi - 0.05, 0.2, -0.1], [-math.pi + 0.05, 0.1, 0.1]
    eta_dot = [0.3, -0.2, 0.1]
    unwrapped = [eta_d[0] - 0.1, 0.2, -0.1]   # the same yaw error (-0.1) without the wrap
    np.testing.assert_allclose(torque(eta, eta_d, eta_dot), torque(unwrapped, eta_d, eta_dot), atol=1e-9)


def test_wrap_angle_range():
    for a in np.linspace(-10, 10, 101):
        w = wrap_angle(a)
        assert -math.pi <= w < math.pi and math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)
