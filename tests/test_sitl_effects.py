"""The realistic profile's effects, each alone, against first principles (sitl/effects.py,
sitl/cascade.py), and the ideal profile bit for bit as before."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from helpers.ideal_reference import fly
from twdrone_mav.sitl.cascade import Px4Cascade, attitude_rate_setpoint
from twdrone_mav.sitl.effects import Actuators, Estimator, Wind, make_effects, true_vehicle
from twdrone_mav.sitl.plant import Plant
from twdrone_mav.sitl.vehicle_io import TIPPED_OVER_RAD
from twdrone_mav.settings import ConfigError, load_config
from twdrone_mav.sitl.settings import REALISTIC

DATA = Path(__file__).resolve().parent / "data"
Z3 = np.zeros(3)


def with_sitl(cfg, **kw):
    return cfg.replace(sitl=dataclasses.replace(cfg.sitl, **kw))


def plant_for(cfg, x0):
    return Plant(true_vehicle(cfg), (), cfg.sitl.plant_dt, x0, effects=make_effects(cfg))


def flying(z=1.0):
    x0 = np.zeros(12)
    x0[2] = z
    return x0


# -- the profile --------------------------------------------------------------------------------
def test_ideal_profile_is_bit_identical_to_main():
    """Bit for bit until the reference's torque setpoints tip the vehicle over (recorded before
    the SITL knew a crash: there it rolled on through pitch 90 deg); from then on it lies still."""
    ref = np.load(DATA / "ideal_reference.npz")["states"]
    got = fly(load_config())
    upright = np.all(np.abs(ref[:, 4:6]) <= TIPPED_OVER_RAD, axis=1)
    tipped = int(np.argmin(upright))
    assert 150 < tipped < len(ref) - 1   # the torque part (from 3 s) tips it over
    assert np.array_equal(got[:tipped], ref[:tipped])
    assert np.all(got[tipped:, 6:15] == 0.0) and np.all(got[tipped:, 16] == 1.0)   # still, on the ground
    assert np.all(got[tipped:, :6] == got[tipped, :6]) and abs(got[tipped, 4]) > TIPPED_OVER_RAD


def test_ideal_has_no_effects(cfg):
    assert cfg.sitl.profile == "ideal" and make_effects(cfg) is None
    assert cfg.sitl.attitude_control == "paper"


def test_realistic_turns_every_effect_on_and_a_key_still_overrides():
    cfg = load_config(overrides=['sitl.profile="realistic"', "sitl.motor_tau=0.0"])
    for key, value in REALISTIC.items():
        if key == "motor_tau":
            continue
        got = getattr(cfg.sitl, key)
        if isinstance(value, dict):   # a sub-section (battery): the profile sets these of its keys
            for sub, v in value.items():
                assert getattr(got, sub) == v, f"{key}.{sub}"
        else:
            assert got == value, key
    assert cfg.sitl.motor_tau == 0.0
    # the resolved config rebuilds to itself (what a log stores)
    from twdrone_mav.settings import config_from_dict
    assert config_from_dict(cfg.to_dict()) == cfg


def test_bad_profile_names_the_key():
    with pytest.raises(ConfigError, match="sitl.profile"):
        load_config(overrides=['sitl.profile="windy"'])
    with pytest.raises(ConfigError, match="sitl.px4.rate_p"):
        load_config(overrides=["sitl.px4.rate_p=[0.1, -0.1, 0.2]"])


def test_realistic_is_reproducible_and_seeded():
    sets = ['sitl.profile="realistic"']
    a = fly(load_config(overrides=sets))
    b = fly(load_config(overrides=sets))
    c = fly(load_config(overrides=sets + ["sitl.seed=1"]))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


# -- actuators ----------------------------------------------------------------------------------
def test_lag_step_response_and_time_constant():
    tau, dt = 0.02, 0.001
    act = Actuators(18.4, (2.0, 2.0, 2.0), tau, 1.0, dt)
    state, mean = [], []
    for _ in range(200):
        mean.append(act.apply(10.0, np.array([1.0, -0.5, 0.0]))[0])
        state.append(act.f)
    t = dt * np.arange(1, 201)
    response = 10.0 * (1.0 - np.exp(-t / tau))  # the step response of a first-order lag
    assert np.allclose(state, response, rtol=1e-12, atol=1e-12)
    assert state[19] == pytest.approx(10.0 * (1 - math.exp(-1.0)))  # 63.2 % at t = tau
    # what the plant holds over each step is the response's mean over that step
    integral = 10.0 * (t - tau * (1.0 - np.exp(-t / tau)))
    assert np.allclose(np.cumsum(mean) * dt, integral, rtol=1e-9, atol=1e-12)
    assert act.tau[0] == pytest.approx(1.0 * (1 - math.exp(-0.2 / tau)))


def test_saturation_then_thrust_scale():
    act = Actuators(18.4, (2.0, 2.0, 2.0), 0.0, 0.9, 0.001)
    f, tau = act.apply(30.0, np.array([5.0, -5.0, 1.0]))
    assert f == pytest.approx(0.9 * 18.4)
    assert np.allclose(tau, [2.0, -2.0, 1.0])


def test_lagged_thrust_through_the_plant(cfg):
    # thrust step 0 -> 1.8 m g in flight: a_z = 1.8 g (1 - exp(-t / tau)) - g, so
    # v_z(t) = 1.8 g (t - tau (1 - exp(-t / tau))) - g t
    tau = 0.03
    c = with_sitl(cfg, motor_tau=tau)
    p = plant_for(c, flying())
    f = 1.8 * c.vehicle.m * c.vehicle.g
    while p.t < 0.1 - 1e-9:
        p.step(f, Z3)
    t, g = p.t, c.vehicle.g
    expected = 1.8 * g * (t - tau * (1 - math.exp(-t / tau))) - g * t
    assert p.x[8] == pytest.approx(expected, rel=1e-6)


def test_mass_and_thrust_scale(cfg):
    m, g = cfg.vehicle.m, cfg.vehicle.g
    for kw, accel in (({"thrust_scale": 0.9}, -0.1 * g), ({"mass_scale": 1.25}, g / 1.25 - g)):
        c = with_sitl(cfg, **kw)
        p = plant_for(c, flying())
        for _ in range(100):
            p.step(m * g, Z3)
        assert p.x[8] == pytest.approx(accel * p.t, rel=1e-9)
    c = with_sitl(cfg, inertia_scale=2.0)
    assert np.allclose(true_vehicle(c).J, 2.0 * np.array(cfg.vehicle.J))


# -- ground -------------------------------------------------------------------------------------
def coasting(cfg, v0, **kw):
    c = with_sitl(cfg, **kw)
    x0 = np.zeros(12)
    x0[3] = 0.7  # heading
    x0[6], x0[7] = v0 * math.cos(0.7), v0 * math.sin(0.7)
    return c, plant_for(c, x0)


def speed(p):
    return math.cos(p.x[3]) * p.x[6] + math.sin(p.x[3]) * p.x[7]


def test_rolling_resistance_decelerates_a_coasting_vehicle_at_c_g(cfg):
    c_rr, v0 = 0.05, 0.6
    c, p = coasting(cfg, v0, rolling_resistance=c_rr)
    g = c.vehicle.g
    t_stop = v0 / (c_rr * g)
    while p.t < 0.5 * t_stop:
        p.step(0.0, Z3)
    assert speed(p) == pytest.approx(v0 - c_rr * g * p.t, abs=1e-9)
    while p.t < t_stop + 0.5:
        p.step(0.0, Z3)
    assert abs(speed(p)) < 1e-12 and p.on_ground
    # the distance rolled is v0^2 / (2 c g)
    assert math.hypot(p.x[0], p.x[1]) == pytest.approx(v0 ** 2 / (2 * c_rr * g), rel=1e-3)


def test_rolling_resistance_holds_a_small_push_and_yields_to_a_large_one(cfg):
    # pitched forward by 0.3 rad, thrust f pushes f sin(0.3) along the heading and carries
    # f cos(0.3) of the weight: the cap is c (m g - f cos(0.3))
    c_rr, pitch = 0.05, 0.3
    c, p = coasting(cfg, 0.0, rolling_resistance=c_rr)
    m, g = c.vehicle.m, c.vehicle.g
    p.x[4] = pitch
    for _ in range(200):
        p.step(0.05 * m * g, Z3)  # push 0.015 m g < cap 0.048 m g
    assert abs(speed(p)) < 1e-12 and p.x[4] == pitch
    f = 0.4 * m * g               # push 0.118 m g > cap 0.031 m g
    for _ in range(200):
        p.step(f, Z3)
    net = f * math.sin(pitch) - c_rr * (m * g - f * math.cos(pitch))
    assert speed(p) == pytest.approx(net / m * 0.2, rel=1e-6)


def test_wheel_drag_decays_exponentially(cfg):
    b, v0 = 0.3, 0.8
    c, p = coasting(cfg, v0, wheel_drag=b)
    while p.t < 1.0 - 1e-9:
        p.step(0.0, Z3)
    assert speed(p) == pytest.approx(v0 * math.exp(-b * p.t / c.vehicle.m), rel=1e-3)


def spinning(cfg, v0, yaw_rate, **kw):
    c, p = coasting(cfg, v0, **kw)
    p.x[9] = yaw_rate
    return c, p


def test_rolling_resistance_stops_a_turn_in_place_at_c_n_l_over_2_jz(cfg):
    # the wheels roll opposite ways at (l / 2) psi_dot: each one's c N / 2 at l / 2 is a yaw
    # torque c m g l / 2 against the turn, and no force (the vehicle stays where it is)
    c_rr, r0 = 0.05, 2.0
    c, p = spinning(cfg, 0.0, r0, rolling_resistance=c_rr)
    v = c.vehicle
    decel = c_rr * v.m * v.g * v.l / 2 / v.J[2]   # upright: the yaw inertia is Jz
    t_stop = r0 / decel
    while p.t < 0.5 * t_stop:
        p.step(0.0, Z3)
    assert p.x[9] == pytest.approx(r0 - decel * p.t, abs=1e-6)
    while p.t < t_stop + 0.5:
        p.step(0.0, Z3)
    assert abs(p.x[9]) < 1e-9 and math.hypot(p.x[0], p.x[1]) < 1e-12 and p.on_ground
    assert p.x[3] == pytest.approx(0.7 + r0 ** 2 / (2 * decel), rel=1e-3)   # the angle turned


def test_a_turn_while_both_wheels_roll_forwards_keeps_its_rate(cfg):
    # v 0.5 m/s, psi_dot 1 rad/s: the wheels roll at 0.5 -+ 0.175 m/s, both forwards, both
    # braked by c N / 2: no torque, the speed falls at c g as when driving straight
    c_rr, v0, r0 = 0.05, 0.5, 1.0
    c, p = spinning(cfg, v0, r0, rolling_resistance=c_rr)
    while p.t < 0.3:
        p.step(0.0, Z3)
    assert p.x[9] == pytest.approx(r0, abs=1e-12)
    assert speed(p) == pytest.approx(v0 - c_rr * c.vehicle.g * p.t, abs=1e-7)   # RK4 on a turn


def test_wheel_drag_damps_a_turn_in_place_at_b_l2_over_4_jz(cfg):
    b, r0 = 0.3, 1.5
    c, p = spinning(cfg, 0.0, r0, wheel_drag=b)
    v = c.vehicle
    while p.t < 1.0 - 1e-9:
        p.step(0.0, Z3)
    assert p.x[9] == pytest.approx(r0 * math.exp(-b * v.l ** 2 / 4 / v.J[2] * p.t), rel=1e-3)


def test_rolling_resistance_holds_a_small_yaw_torque_and_yields_to_a_large_one(cfg):
    c_rr = 0.05
    c, p = spinning(cfg, 0.0, 0.0, rolling_resistance=c_rr)
    v = c.vehicle
    cap = c_rr * v.m * v.g * v.l / 2
    for _ in range(200):
        p.step(0.0, np.array([0.0, 0.0, 0.5 * cap]))
    assert abs(p.x[9]) < 1e-12 and p.x[3] == 0.7
    for _ in range(200):
        p.step(0.0, np.array([0.0, 0.0, 3.0 * cap]))
    assert p.x[9] == pytest.approx(2.0 * cap / v.J[2] * 0.2, rel=1e-6)


# -- wind ---------------------------------------------------------------------------------------
def test_gust_process_mean_variance_and_correlation():
    std, tau, dt = np.array([0.5, 0.3, 0.1]), 0.05, 0.001
    w = Wind((1.0, -2.0, 0.0), std, tau, dt, seed=4)
    n = 200_000
    v = np.empty((n, 3))
    for i in range(n):
        v[i] = w.velocity()
        w.advance()
    gust = v - np.array([1.0, -2.0, 0.0])
    assert np.allclose(gust.mean(axis=0), 0.0, atol=0.06 * std.max())
    assert np.allclose(gust.std(axis=0), std, rtol=0.05)
    lag = int(round(tau / dt))
    rho = np.mean(gust[:-lag] * gust[lag:], axis=0) / gust.var(axis=0)
    assert np.allclose(rho, math.exp(-1.0), atol=0.05)


def test_steady_wind_pushes_a_hovering_body_with_quadratic_drag(cfg):
    c = with_sitl(cfg, drag_area=0.05, wind=(0.0, 3.0, 0.0))
    p = plant_for(c, flying())
    m, g = c.vehicle.m, c.vehicle.g
    for _ in range(10):
        p.step(m * g, Z3)
    f = 0.5 * c.sitl.air_density * 0.05 * 9.0
    assert p.x[7] == pytest.approx(f / m * p.t, rel=1e-2)
    assert p.x[8] == pytest.approx(0.0, abs=1e-12)


def test_wind_on_the_ground_pushes_along_the_heading_only(cfg):
    c = with_sitl(cfg, drag_area=0.05, wind=(2.0, 2.0, 0.0))
    p = plant_for(c, np.zeros(12))  # heading 0 (x): the y part is taken by the wheels
    for _ in range(100):
        p.step(0.0, Z3)
    f_x = 0.5 * c.sitl.air_density * 0.05 * math.hypot(2.0, 2.0) * 2.0
    assert p.x[6] == pytest.approx(f_x / c.vehicle.m * p.t, rel=2e-2)
    assert p.x[7] == 0.0 and p.on_ground


# -- estimator ----------------------------------------------------------------------------------
def test_telemetry_delay_in_samples(cfg):
    c = with_sitl(cfg, telemetry_delay=0.03)
    p = plant_for(c, flying())
    truth = [p.x.copy()]
    for k in range(100):
        p.step(1.2 * c.vehicle.m * c.vehicle.g, np.array([0.001, 0.002, 0.0]))
        truth.append(p.x.copy())
        x, _ = p.telemetry()
        assert np.array_equal(x[:9], truth[max(k + 1 - 30, 0)][:9])


def test_telemetry_noise_std(cfg):
    est = Estimator(0, 0.01, 0.03, 0.0087, 0.005, seed=2)
    x = flying()
    rates = np.zeros(3)
    est.record(x, rates)
    samples = np.array([np.concatenate(est.read(step)) for step in range(4000)])
    err = samples - np.concatenate([x, rates])
    std = err.std(axis=0)
    assert np.allclose(std[0:3], 0.01, rtol=0.06)
    assert np.allclose(std[3:6], 0.0087, rtol=0.06)
    assert np.allclose(std[6:9], 0.03, rtol=0.06)
    assert np.allclose(std[12:15], 0.005, rtol=0.06)
    assert np.allclose(err.mean(axis=0)[:9], 0.0, atol=3 * 0.03 / math.sqrt(4000))
    # one draw per step: the messages of one telemetry set agree
    assert np.array_equal(np.concatenate(est.read(4000)), np.concatenate(est.read(4000)))


# -- PX4 cascade --------------------------------------------------------------------------------
def test_attitude_loop_rate_setpoint(cfg):
    p4 = cfg.sitl.px4
    gain = np.array(p4.att_p)
    rmax = np.radians(np.array(p4.rate_max))
    for axis, eta_d in ((2, [0.0, 0.0, 0.2]), (1, [0.0, -0.15, 0.0])):
        w = attitude_rate_setpoint(np.zeros(3), np.array(eta_d), gain, p4.yaw_weight, rmax)
        body = {2: 0, 1: 1}[axis]  # phi -> roll (x), theta -> pitch (y)
        e = eta_d[axis]
        assert w[body] == pytest.approx(2 * math.sin(e / 2) * gain[body], rel=1e-9)
        assert np.allclose(np.delete(w, body), 0.0, atol=1e-12)
    # yaw: the yaw weight deprioritises, the gain compensates: 2 sin(w e / 2) P / w ~ P e
    w = attitude_rate_setpoint(np.zeros(3), np.array([0.1, 0.0, 0.0]), gain, p4.yaw_weight, rmax)
    assert w[2] == pytest.approx(2 * math.sin(p4.yaw_weight * 0.05) * gain[2] / p4.yaw_weight, rel=1e-9)
    # a large error saturates at MC_ROLLRATE_MAX
    w = attitude_rate_setpoint(np.zeros(3), np.array([0.0, 0.0, 1.2]), gain, p4.yaw_weight, rmax)
    assert w[0] == pytest.approx(rmax[0])


def simple_cascade_cfg(cfg, **px4):
    base = dict(rate_i=(0.0, 0.0, 0.0), rate_d=(0.0, 0.0, 0.0), yaw_torque_cutoff=0.0)
    base.update(px4)
    s = dataclasses.replace(cfg.sitl, attitude_control="px4",
                            px4=dataclasses.replace(cfg.sitl.px4, **base))
    return cfg.replace(sitl=s)


def test_rate_loop_is_first_order_with_time_constant_1_over_alpha_kp(cfg):
    # attitude loop out of the way: hold a body-rate setpoint and watch the roll rate
    c = simple_cascade_cfg(cfg)
    p = plant_for(c, flying(5.0))
    casc = Px4Cascade(c)
    casc.next_att = math.inf
    casc.rate_sp = np.array([0.5, 0.0, 0.0])
    alpha = c.sitl.px4.accel_per_unit[0] * c.sitl.px4.rate_p[0]
    err = []
    while p.t < 0.1 - 1e-9:
        p.step(c.vehicle.m * c.vehicle.g, casc.torque(p, np.zeros(3)))
        err.append(p.body_rates()[0] - 0.5 * (1 - math.exp(-alpha * p.t)))
    # within 3 % of the setpoint all along (the 400 Hz loop on 1 ms steps lags a little)
    assert np.max(np.abs(err)) < 0.03 * 0.5


def test_cascade_step_is_the_second_order_k_alpha_P_kd_alpha(cfg):
    # without I, D and filters: phi_dd = a (P (phi_d - phi) - phi_dot), a = accel_per_unit * rate_p
    c = simple_cascade_cfg(cfg)
    p4 = c.sitl.px4
    a, P = p4.accel_per_unit[0] * p4.rate_p[0], p4.att_p[0]
    k, kd = a * P, a
    p = plant_for(c, flying(5.0))
    casc = Px4Cascade(c)
    step = 0.1
    phi, phi_dot = [], []
    while p.t < 1.5 - 1e-9:
        p.step(c.vehicle.m * c.vehicle.g, casc.torque(p, np.array([0.0, 0.0, step])))
        phi.append(p.x[5])
        phi_dot.append(p.x[11])
    # the analytic step response of eta_dd = -k (eta - step) - kd eta_dot (overdamped here)
    r1, r2 = np.roots([1.0, kd, k])
    t = 0.001 * np.arange(1, len(phi) + 1)
    analytic = step * (1 + (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r1 - r2))
    analytic_rate = step * r1 * r2 * (np.exp(r1 * t) - np.exp(r2 * t)) / (r1 - r2)
    assert np.max(np.abs(np.array(phi) - analytic)) < 0.04 * step
    # the rate's rise and peak are set by the fast pole, i.e. by the rate loop's gain a
    assert np.max(np.abs(np.array(phi_dot) - analytic_rate)) < 0.05 * analytic_rate.max()
    assert phi[-1] == pytest.approx(step, rel=2e-3)


def test_cascade_with_px4_defaults_settles_without_error(cfg):
    c = with_sitl(cfg, attitude_control="px4")
    p = plant_for(c, flying(5.0))
    casc = Px4Cascade(c)
    target = np.array([0.2, -0.1, 0.15])
    while p.t < 6.0:  # the yaw loop is slow (PX4's x500 yaw authority): it settles last
        p.step(c.vehicle.m * c.vehicle.g, casc.torque(p, target))
    assert np.allclose(p.x[3:6], target, atol=1e-3)
    assert np.allclose(p.x[9:12], 0.0, atol=1e-2)
