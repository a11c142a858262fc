"""The companion side of [model] (control/decisions.predict_through): the latency prediction through the
commands already sent."""
from __future__ import annotations

import numpy as np
import pytest

from twdrone_mav.control.decisions import predict_through
from twdrone_mav.model.dynamics import predict_step
from twdrone_mav.planner.planner import attitude_transition


def one_step(cfg, x, u, h):
    att = attitude_transition(cfg.attitude.k_eta, cfg.attitude.k_eta_dot, h)
    out = np.empty(12)
    v = cfg.vehicle
    predict_step(np.asarray(x, float), np.asarray(u, float), att, v.m, v.g, v.e, h, v.g * cfg.planner.dt, out)
    return out


def flying_state():
    x = np.zeros(12)
    x[2], x[6], x[8] = 1.0, 0.4, 0.1
    return x


def test_within_one_cycle_it_is_the_newest_command(cfg):
    x = flying_state()
    hist = [np.array([5.0, 0.0, 0.1, 0.0]), np.array([11.0, 0.0, -0.2, 0.05])]
    assert np.array_equal(predict_through(x, hist, 0.013, cfg), one_step(cfg, x, hist[-1], 0.013))


def test_longer_delays_replay_the_commands_in_order(cfg):
    dt = cfg.planner.dt
    x = flying_state()
    hist = [np.array([9.0, 0.0, 0.0, 0.0]), np.array([5.0, 0.0, 0.1, 0.0]),
            np.array([11.0, 0.0, -0.2, 0.05])]
    d = 2.5 * dt  # half a cycle of the oldest, then a whole one of each newer command
    expected = one_step(cfg, one_step(cfg, one_step(cfg, x, hist[0], 0.5 * dt), hist[1], dt), hist[2], dt)
    assert np.allclose(predict_through(x, hist, d, cfg), expected, rtol=0, atol=1e-12)
    # beyond the history the oldest command is assumed
    far = predict_through(x, hist[1:], d, cfg)
    expected = one_step(cfg, one_step(cfg, one_step(cfg, x, hist[1], 0.5 * dt), hist[1], dt), hist[2], dt)
    assert np.allclose(far, expected, rtol=0, atol=1e-12)


def test_hover_command_holds_a_hovering_state(cfg):
    x = np.zeros(12)
    x[2] = 1.0
    hover = np.array([cfg.vehicle.m * cfg.vehicle.g, 0.0, 0.0, 0.0])
    out = predict_through(x, [hover] * 4, 0.07, cfg)
    assert out[2] == pytest.approx(1.0, abs=1e-12) and np.allclose(out[6:9], 0.0, atol=1e-12)
