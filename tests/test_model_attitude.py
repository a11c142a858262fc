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


# -- the law over a late link: predict_attitude (output = "torque" in real time) -----------------
def _fly_sparse_states(period_s, predict, seconds=2.0):
    """The SITL's plant in the air (hover thrust), its attitude law run by the companion's Output
    at link.torque_rate_hz on states that arrive, at once, only every period_s (a slow or lossy
    telemetry stream: between two, the law flies on a state that grows old since its receipt);
    the largest |roll, pitch| over the last half second (inf: it tipped over)."""
    from twdrone_mav.control.output import Output
    from twdrone_mav.settings import load_config
    from twdrone_mav.sitl.plant import Plant
    cfg = load_config(overrides=['link.output="torque"', f"link.latency_compensation={str(predict).lower()}"])
    out = Output(cfg, link=None, lockstep=False, stop=None, silent=None)
    x0 = np.zeros(12)
    x0[2], x0[4], x0[5] = 50.0, 0.15, -0.2       # high up, pitched and rolled
    plant = Plant(cfg.vehicle, (), 0.001, x0)
    tick_steps = round(1.0 / cfg.link.torque_rate_hz / plant.dt)
    hover = cfg.vehicle.m * cfg.vehicle.g
    received, tau, worst = None, np.zeros(3), 0.0
    while plant.t < seconds - 1e-9:
        t = plant.t
        if received is None or t - received[0] >= period_s - 1e-9:
            received = (t, plant.x.copy())
        if plant.steps % tick_steps == 0:
            tau = out.torque_now(received[1], np.zeros(3), received[0], t)
        plant.step(hover, tau)
        if not np.all(np.abs(plant.x[4:6]) < 1.4):
            return math.inf
        if plant.t > seconds - 0.5:
            worst = max(worst, float(np.abs(plant.x[4:6]).max()))
    return worst


def test_predicted_states_keep_the_law_stable_on_a_sparse_stream():
    # 400 / 40: |L(jw)| = 1 at w = 41.2 rad/s, phase margin atan(40 w / 400) = 1.33 rad: a delay
    # of 32 ms destabilises the PD loop; a state held for a period P is on average P / 2 old
    assert _fly_sparse_states(0.01, predict=False) < 1e-3     # 100 Hz (the default): it levels
    assert _fly_sparse_states(0.06, predict=False) > 0.1      # 60 ms between states: it does not
    assert _fly_sparse_states(0.06, predict=True) < 1e-3      # carried forward: it levels
    assert _fly_sparse_states(0.15, predict=True) < 1e-3      # also at 150 ms
