"""The SITL's full plant against first principles (docs/design.md 3, issue: physics tests)."""
import math

import numpy as np
import pytest

from twdrone_mav.sitl.plant import Plant
from twdrone_mav.model.attitude import attitude_torque

Z3 = np.zeros(3)


def make(cfg, **state):
    x0 = np.zeros(12)
    idx = {"z": 2, "psi": 3, "theta": 4, "phi": 5, "vx": 6, "vy": 7, "vz": 8,
           "psi_dot": 9, "theta_dot": 10, "phi_dot": 11}
    for k, v in state.items():
        x0[idx[k]] = v
    return Plant(cfg.vehicle, (), dt=0.001, x0=x0)


def test_free_fall_and_bounce(cfg):
    g, z0 = cfg.vehicle.g, 1.0
    p = make(cfg, z=z0)
    t_hit = math.sqrt(2 * z0 / g)
    while p.t < t_hit - 0.01:
        p.step(0.0, Z3)
        assert p.x[2] == pytest.approx(z0 - 0.5 * g * p.t ** 2, abs=1e-9)
    while p.touchdowns == 0:
        p.step(0.0, Z3)
    # the impact happened inside the last step, at the exact contact time
    t_c = p.t - p.dt
    v_in = g * t_hit
    tau = p.t - t_hit  # time since contact
    assert 0 <= tau <= p.dt
    assert p.x[8] == pytest.approx(cfg.vehicle.e * v_in - g * tau, abs=1e-6)
    assert p.x[2] == pytest.approx(cfg.vehicle.e * v_in * tau - 0.5 * g * tau ** 2, abs=1e-9)
    # the rebound peaks at (e v)^2 / 2g and the drone comes to rest after a few bounces
    peak = 0.0
    while p.touchdowns == 1:
        p.step(0.0, Z3)
        peak = max(peak, p.x[2])
    assert peak == pytest.approx((cfg.vehicle.e * v_in) ** 2 / (2 * g), rel=1e-3)
    for _ in range(500):
        p.step(0.0, Z3)
    assert p.on_ground and p.x[2] == 0.0 and p.x[8] == 0.0
    assert t_c > 0


def test_level_hover(cfg):
    m, g = cfg.vehicle.m, cfg.vehicle.g
    p = make(cfg, z=1.0)
    for _ in range(2000):
        p.step(m * g, Z3)
    np.testing.assert_allclose(p.x, make(cfg, z=1.0).x, atol=1e-12)


@pytest.mark.parametrize("theta, f", [(0.2, 5.0), (-0.35, 3.0), (0.5, 1.0)])
def test_driving_with_pitch(cfg, theta, f):
    """z stays 0, lateral velocity stays 0, lambda_1 <= 0, forward speed = f sin(theta) t / m."""
    m = cfg.vehicle.m
    psi = 0.4
    p = make(cfg, psi=psi, theta=theta)
    n = np.array([-math.sin(psi), math.cos(psi), 0])
    h = np.array([math.cos(psi), math.sin(psi), 0])
    for _ in range(1000):
        p.step(f, Z3)
        lam1, _ = p.ground_lambda(f)
        assert lam1 <= 0.0
        assert p.on_ground and p.x[2] == 0.0
        assert abs(p.x[6:9] @ n) < 1e-12
    assert p.x[6:9] @ h == pytest.approx(f * math.sin(theta) * p.t / m, rel=1e-9)


def test_turning_on_the_ground_keeps_velocity_along_heading(cfg):
    """A yaw torque turns the velocity with the heading; constraint forces do no work."""
    p = make(cfg, vx=1.0)
    speeds = []
    for _ in range(1500):
        p.step(0.0, np.array([0.0, 0.0, 0.006]))
        psi = p.x[3]
        n = np.array([-math.sin(psi), math.cos(psi), 0])
        assert abs(p.x[6:9] @ n) < 1e-9
        speeds.append(np.linalg.norm(p.x[6:9]))
    assert p.x[3] > 0.5  # it really turned
    assert max(speeds) - min(speeds) < 1e-3  # kinetic energy conserved (to the projection's O(dt^2))
    assert p.x[5] == 0.0 and p.x[11] == 0.0  # roll held at 0


def test_lift_off_threshold(cfg):
    m, g = cfg.vehicle.m, cfg.vehicle.g
    theta = 0.3
    below = make(cfg, theta=theta)
    above = make(cfg, theta=theta)
    f_lift = m * g / math.cos(theta)
    for _ in range(200):
        below.step(0.99 * f_lift, Z3)
        above.step(1.01 * f_lift, Z3)
    assert below.on_ground and below.x[2] == 0.0
    assert not above.on_ground and above.x[2] > 0.0
    az = (1.01 * f_lift * math.cos(theta) - m * g) / m
    assert above.x[8] == pytest.approx(az * above.t, rel=1e-3)


def test_touchdown_with_yaw_and_lateral_velocity(cfg):
    psi = 0.8
    p = make(cfg, z=0.05, psi=psi, phi=0.2, vx=0.3, vy=0.4, vz=-1.0, phi_dot=0.5)
    n = np.array([-math.sin(psi), math.cos(psi), 0])
    while p.touchdowns == 0:
        p.step(0.0, Z3)
    assert abs(p.x[6:9] @ n) < 1e-9   # the body-lateral component is gone
    assert p.x[5] == 0.0 and p.x[11] == 0.0  # roll and roll rate zeroed (eq. 8)
    assert p.x[8] > 0  # bounced


def test_torque_free_rotation_conserves_energy(cfg):
    J = np.array(cfg.vehicle.J)
    p = make(cfg, z=1000.0, psi_dot=0.5, theta_dot=1.5, phi_dot=-2.0, theta=0.2)
    e0 = 0.5 * p.body_rates() @ (J * p.body_rates())
    L0 = np.linalg.norm(J * p.body_rates())
    for _ in range(3000):
        p.step(cfg.vehicle.m * cfg.vehicle.g, Z3)
    e1 = 0.5 * p.body_rates() @ (J * p.body_rates())
    assert e1 == pytest.approx(e0, rel=1e-7)
    assert np.linalg.norm(J * p.body_rates()) == pytest.approx(L0, rel=1e-7)  # |L| in body frame


def analytic_step(e0, kp, kd, t):
    """e(t) of e_dd = -kp e - kd e_dot with e(0) = e0, e_dot(0) = 0."""
    disc = kd * kd - 4 * kp
    if abs(disc) < 1e-12:
        w = kd / 2
        return e0 * (1 + w * t) * np.exp(-w * t)
    r1 = (-kd + math.sqrt(disc)) / 2
    r2 = (-kd - math.sqrt(disc)) / 2
    a = e0 * r2 / (r2 - r1)
    return a * np.exp(r1 * t) + (e0 - a) * np.exp(r2 * t)


@pytest.mark.parametrize("kp, kd", [(400.0, 40.0), (20.0, 10.0)])
def test_attitude_law_step_response(cfg, kp, kd):
    """Closed loop eta_dd = -K e - K_d e_dot on all three axes at once (Coriolis cancelled)."""
    J = np.array(cfg.vehicle.J)
    p = make(cfg, z=1000.0)
    eta_d = np.array([0.3, -0.2, 0.25])
    K, Kd = np.full(3, kp), np.full(3, kd)
    ts, es = [], []
    for _ in range(1500):
        tau = attitude_torque(p.x[3:6].copy(), p.x[9:12].copy(), eta_d, Z3, J, K, Kd)
        p.step(cfg.vehicle.m * cfg.vehicle.g, tau)
        ts.append(p.t)
        es.append(p.x[3:6] - eta_d)
    ts, es = np.array(ts), np.array(es)
    for axis in range(3):
        expect = analytic_step(-eta_d[axis], kp, kd, ts)
        # the law is held for one 1 ms step: the error is O(dt) of the step size
        np.testing.assert_allclose(es[:, axis], expect, atol=5e-3 * abs(eta_d[axis]) + 1e-4)
