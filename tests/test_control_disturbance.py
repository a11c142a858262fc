"""The online disturbance estimate (control/disturbance.py) and the model's external term, from
first principles: a constant force on the plant is estimated as F / m with the filter's time
constant, none as none, the touchdown's impulse does not kick it, and the planner with it
reaches a goal it misses without it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from twdrone_mav.control.disturbance import (BAD_TELEMETRY, FIRST, INTERVAL, SETTLING, TOUCHDOWN,
                                             DisturbanceEstimator)
from twdrone_mav.evidence.record import CycleRecord
from twdrone_mav.model.attitude import attitude_torque
from twdrone_mav.model.dynamics import INSTANT_ATTITUDE, predict_step
from twdrone_mav.planner.packing import pack_disturbance
from twdrone_mav.settings import ConfigError, load_config
from twdrone_mav.sitl.plant import Plant
from twdrone_mav.tools.harness import run_sitl_closed_loop


class ConstantForce:
    """A plant effect: the same world-frame force every step, exact telemetry."""

    def __init__(self, force):
        self.force = np.asarray(force, dtype=float)

    def start(self, plant):
        pass

    def forces(self, plant, f, tau):
        return f, tau, self.force.copy()

    def record(self, plant):
        pass

    def telemetry(self, plant):
        return plant.x.copy(), plant.body_rates()


def fly(cfg, x0, force, command, seconds):
    """Hold command [f, eta_d] on the paper's plant with a constant force; the estimator runs as
    in the loop. Returns (times, records, ground (n, 2), air (n, 3), states)."""
    v, dt = cfg.vehicle, cfg.planner.dt
    plant = Plant(v, (), cfg.sitl.plant_dt, np.asarray(x0, dtype=float),
                  effects=ConstantForce(force))
    est = DisturbanceEstimator(cfg)
    J, k, kd = (np.asarray(a, dtype=float) for a in (v.J, cfg.attitude.k_eta, cfg.attitude.k_eta_dot))
    steps = int(round(dt / cfg.sitl.plant_dt))
    u = np.asarray(command, dtype=float)
    times, recs, states = [], [], []
    for c in range(int(round(seconds / dt))):
        x = plant.telemetry()[0]
        recs.append(est.update(x, c * dt))
        times.append(c * dt)
        states.append(x)
        est.sent(u)
        for _ in range(steps):
            tau = attitude_torque(plant.x[3:6].copy(), plant.x[9:12].copy(), u[1:4], np.zeros(3),
                                  J, k, kd)
            plant.step(u[0], tau)
    ground = np.array([r.ground for r in recs])
    air = np.array([r.air for r in recs])
    return np.array(times), recs, ground, air, np.array(states)


def config(*overrides):
    return load_config(None, ["disturbance.enabled=true", *overrides])


def first_order(a, t, tau):
    """The filter's response to a constant residual a from t = 0 on (the first update, at dt,
    folds in the interval [0, dt])."""
    return a * (1.0 - np.exp(-t / tau))


# -- the model's term -------------------------------------------------------------------------

def test_the_models_external_term_is_an_acceleration_and_the_ground_keeps_its_heading_part():
    cfg = config()
    v = cfg.vehicle
    dt = 0.02
    a_air, a_ground = (0.3, -0.2, 0.5), (0.4, 0.3)
    dist = pack_disturbance(a_ground, a_air)
    x = np.zeros(12)
    x[2], x[6:9] = 1.0, (0.1, 0.2, 0.0)   # in the air, thrust 0: free fall plus the term
    out = np.empty(12)
    predict_step(x, np.zeros(4), INSTANT_ATTITUDE, v.m, v.g, v.e, dt, v.g * dt, out, dist)
    np.testing.assert_allclose(out[6:9], [0.1 + 0.3 * dt, 0.2 - 0.2 * dt, (-v.g + 0.5) * dt],
                               rtol=1e-12, atol=1e-15)
    x = np.zeros(12)
    x[3] = psi = 0.5   # on the ground, heading psi: only the part along it moves the vehicle
    predict_step(x, np.array([0.0, psi, 0.0, 0.0]), INSTANT_ATTITUDE, v.m, v.g, v.e, dt,
                 v.g * dt, out, dist)
    along = math.cos(psi) * 0.4 + math.sin(psi) * 0.3
    np.testing.assert_allclose(out[6:9], [along * dt * math.cos(psi), along * dt * math.sin(psi),
                                          0.0], atol=1e-15)
    zero = np.empty(12)
    predict_step(x, np.array([0.0, psi, 0.0, 0.0]), INSTANT_ATTITUDE, v.m, v.g, v.e, dt,
                 v.g * dt, zero, pack_disturbance())
    none = np.empty(12)
    predict_step(x, np.array([0.0, psi, 0.0, 0.0]), INSTANT_ATTITUDE, v.m, v.g, v.e, dt,
                 v.g * dt, none)
    assert np.array_equal(zero.view(np.uint64), none.view(np.uint64))   # zero: the same bits


# -- the estimate on the plant ------------------------------------------------------------------

def test_a_constant_force_in_the_air_is_estimated_as_f_over_m_with_the_time_constant():
    cfg = config("disturbance.tau=0.5")
    m, g = cfg.vehicle.m, cfg.vehicle.g
    force = np.array([0.3, -0.2, 0.4])
    x0 = np.zeros(12)
    x0[2] = 1.0
    t, recs, ground, air, _ = fly(cfg, x0, force, [m * g, 0.0, 0.0, 0.0], 3.0)
    expected = first_order(force / m, t[:, None], 0.5)
    np.testing.assert_allclose(air, expected, atol=0.01 * np.abs(force / m).max())
    np.testing.assert_allclose(air[-1], force / m, rtol=0.01)   # 6 tau: within 1 %
    i = int(round(0.5 / cfg.planner.dt))    # one time constant in
    np.testing.assert_allclose(air[i], (1 - math.exp(-1)) * force / m, rtol=0.02)
    assert np.all(ground == 0.0)   # the ground's estimate is not touched in the air
    assert recs[0].frozen == FIRST and all(r.frozen is None for r in recs[1:])


def test_a_constant_force_on_the_ground_is_estimated_along_the_heading():
    cfg = config("disturbance.tau=0.5")
    m = cfg.vehicle.m
    psi = 0.5
    force = np.array([0.4, 0.3, 0.0])
    x0 = np.zeros(12)
    x0[3] = psi
    t, _, ground, air, states = fly(cfg, x0, force, [0.0, psi, 0.0, 0.0], 3.0)
    assert np.all(states[:, 2] <= 1e-9)   # it stayed on its wheels
    heading = np.array([math.cos(psi), math.sin(psi)])
    a = (heading @ force[:2]) / m * heading   # the constraint holds the lateral part
    np.testing.assert_allclose(ground, first_order(a, t[:, None], 0.5),
                               atol=0.01 * np.abs(a).max())
    assert np.all(air == 0.0)


def test_no_force_is_estimated_as_almost_none():
    cfg = config()
    m, g = cfg.vehicle.m, cfg.vehicle.g
    x0 = np.zeros(12)
    x0[2] = 1.0
    _, _, _, air, _ = fly(cfg, x0, [0.0, 0.0, 0.0], [m * g, 0.0, 0.0, 0.0], 2.0)
    assert np.abs(air).max() < 1e-6
    # driving: a pitched push from rest (the attitude settles towards theta_d meanwhile)
    _, _, ground, _, _ = fly(cfg, np.zeros(12), [0.0, 0.0, 0.0], [0.3 * m * g, 0.0, 0.15, 0.0], 2.0)
    assert np.abs(ground[-1]).max() < 0.02


def test_the_touchdown_impulse_does_not_kick_the_estimate():
    """Dropped with a lateral velocity: the touchdown removes it in one step (eq. 9), a residual
    of ~25 m/s^2 were it not frozen; and the bounces after it."""
    cfg = config()
    x0 = np.zeros(12)
    x0[2], x0[7] = 0.4, 0.5
    _, recs, ground, air, states = fly(cfg, x0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], 2.0)
    frozen = {r.frozen for r in recs}
    assert TOUCHDOWN in frozen and SETTLING in frozen
    assert states[-1, 2] <= cfg.disturbance.ground_band and abs(states[-1, 7]) < 1e-9  # landed
    assert np.abs(ground).max() < 1e-3 and np.abs(air).max() < 1e-3


def test_bad_telemetry_and_an_odd_interval_freeze_it():
    cfg = config()
    est = DisturbanceEstimator(cfg)
    x = np.zeros(12)
    x[2] = 1.0
    assert est.update(x, 0.0).frozen == FIRST
    est.sent([0.0, 0.0, 0.0, 0.0])
    x2 = x.copy()
    x2[8] = -cfg.vehicle.g * 0.02 + 0.02   # 1 m/s^2 up beyond free fall
    assert est.update(x2, 0.02).frozen is None and est.air[2] > 0.0
    kept = est.air.copy()
    est.invalidate()   # a safe-action cycle
    assert est.update(x2, 0.04).frozen == BAD_TELEMETRY and np.array_equal(est.air, kept)
    assert est.update(x2, 0.2).frozen == INTERVAL and np.array_equal(est.air, kept)  # 8 cycles


def test_the_estimate_is_clamped():
    cfg = config("disturbance.clamp=0.5", "disturbance.tau=0.05")
    m, g = cfg.vehicle.m, cfg.vehicle.g
    x0 = np.zeros(12)
    x0[2] = 1.0
    _, recs, _, air, _ = fly(cfg, x0, [3.0 * m, 0.0, 0.0], [m * g, 0.0, 0.0, 0.0], 1.0)
    assert np.abs(air).max() <= 0.5 and air[-1, 0] == pytest.approx(0.5)
    assert max(abs(r.residual[0]) for r in recs if r.residual) <= 0.5


# -- config and records -------------------------------------------------------------------------

@pytest.mark.parametrize("key, value", [("tau", "0"), ("clamp", "-1"), ("clamp", "50"),
                                        ("hold_s", "-0.1"), ("ground_band", "2")])
def test_bad_disturbance_keys_are_refused_by_name(key, value):
    with pytest.raises(ConfigError, match=f"disturbance.{key}"):
        load_config(None, [f"disturbance.{key}={value}"])


def test_the_estimate_is_on_by_default():
    assert load_config(None, []).disturbance.enabled


def test_the_record_field_is_optional_and_omitted_when_off():
    rec = CycleRecord.from_dict({"cycle": 0, "t_sim": 0.0, "t_wall": 0.0, "state": {
        "xi": [0, 0, 0], "eta": [0, 0, 0], "xi_dot": [0, 0, 0], "eta_dot": [0, 0, 0]},
        "command": None})
    assert rec.disturbance is None and "disturbance" not in rec.to_dict()


# -- the planner with it ------------------------------------------------------------------------

def test_with_the_estimate_the_planner_reaches_a_goal_it_misses_without():
    """The realistic profile on carpet-like ground (rolling resistance 0.06): without the
    estimate the planner stops short (docs/results.md), with it it creeps the last centimetres."""
    over = ["sitl.profile=realistic", "sitl.rolling_resistance=0.06"]
    off = run_sitl_closed_loop(load_config(None, [*over, "disturbance.enabled=false"]), seed=0)
    on = run_sitl_closed_loop(load_config(None, [*over, "disturbance.enabled=true"]), seed=0)
    assert not off.reached_goal and off.final_distance > 0.12
    assert on.reached_goal and on.final_distance < 0.08
    assert on.disturbance[-1, 0] < -0.2   # it resists along +x, towards the goal
