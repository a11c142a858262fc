"""The SITL vehicle's crash: tipped over (roll or pitch beyond TIPPED_OVER_RAD) or a simulation that
diverged (a non-finite state). Motors off, the plant still at its last finite state on the ground,
arming refused, and the server says so (STATUSTEXT CRITICAL, HEARTBEAT EMERGENCY, truth) - a
NaN state is never served nor written."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from twdrone_mav.settings import load_config
from twdrone_mav.sitl.modes import Mode
from twdrone_mav.sitl.vehicle import Vehicle
from twdrone_mav.sitl.vehicle_io import TIPPED_OVER_RAD, Result


def _lift(v, z=20.0):
    """The armed vehicle put at altitude z (arming needs the ground), at rest."""
    x = v.plant.x.copy()
    x[2] = z
    v.plant.x, v.plant.on_ground = x, False


def _offboard(v, tau, thrust=0.0):
    v.set_torque_target(tau, thrust, now=0.0)
    assert v.request_mode(Mode.OFFBOARD, 0.0) is Result.ACCEPTED and v.arm(0.0) is Result.ACCEPTED


def test_a_held_pitch_torque_tips_the_vehicle_over_when_the_rigid_body_says():
    cfg = load_config(overrides=["sitl.battery.enabled=false"])
    v = Vehicle(cfg)
    tau_y = 0.5 * cfg.vehicle.torque_max[1]
    _offboard(v, [0.0, tau_y, 0.0])
    _lift(v)
    events, steps = [], 0
    while not v.crashed and steps < 5000:
        events += v.advance(1)
        steps += 1
    # roll 0 and no yaw rate: pitch decouples, theta'' = tau_y / J_y, so 85 deg after
    # sqrt(2 theta / alpha) (the plant's RK4 on its 1 ms steps: within a step or two)
    alpha = tau_y / cfg.vehicle.J[1]
    t_expected = math.sqrt(2.0 * TIPPED_OVER_RAD / alpha)
    assert v.plant.t == pytest.approx(t_expected, abs=2.5 * cfg.sitl.plant_dt)
    assert "tipped over" in v.crashed and "pitch 85" in v.crashed
    assert [e.kind for e in events] == ["crash", "disarmed"]
    assert not v.armed and v.mode is Mode.MANUAL and v.counters["crashes"] == 1
    # where it fell: on the ground below, still, its attitude as it tipped
    x = v.plant.x
    assert v.plant.on_ground and x[2] == 0.0 and np.all(x[6:12] == 0.0)
    assert x[4] > TIPPED_OVER_RAD
    t0, x0 = v.plant.t, x.copy()
    assert v.advance(500) == []
    assert v.plant.t == pytest.approx(t0 + 500 * cfg.sitl.plant_dt)
    assert np.array_equal(v.plant.x, x0)
    assert v.arm(1.0) is Result.TEMPORARILY_REJECTED and v.last_refusal == "Arming denied: vehicle crashed"


def test_a_diverged_simulation_keeps_its_last_finite_state(monkeypatch):
    cfg = load_config(overrides=["sitl.battery.enabled=false"])
    v = Vehicle(cfg)
    _offboard(v, [0.0, 0.0, 0.0], thrust=0.5 * cfg.vehicle.m * cfg.vehicle.g)
    v.advance(10)
    last = v.plant.x.copy()
    real_step = v.plant.step

    def diverging(f, tau):
        out = real_step(f, tau)
        v.plant.x = np.full(12, np.nan)
        return out
    monkeypatch.setattr(v.plant, "step", diverging)
    events = v.advance(3)
    assert v.crashed == "Crash: simulation diverged (non-finite state)"
    assert [e.kind for e in events] == ["crash", "disarmed"]
    assert np.all(np.isfinite(v.plant.x)) and np.allclose(v.plant.x[:6], last[:6])
    assert v.counters["crashes"] == 1 and not v.armed


def test_the_server_says_the_vehicle_crashed():
    from twdrone_mav.sitl.server import SitlServer
    cfg = load_config(overrides=["sitl.battery.enabled=false"])
    server = SitlServer(cfg, "udpin:127.0.0.1:0")
    try:
        sent = {"statustext": [], "heartbeat": []}
        server.mav.statustext_send = lambda *a: sent["statustext"].append(a)
        server.mav.heartbeat_send = lambda *a: sent["heartbeat"].append(a)
        v = server.vehicle
        _offboard(v, [0.0, 0.0, 0.0])
        real_step = v.plant.step

        def diverging(f, tau):
            out = real_step(f, tau)
            v.plant.x = np.full(12, np.nan)
            return out
        v.plant.step = diverging
        events = v.advance(1)
        server._announce(events)
        severity, text = sent["statustext"][0][:2]
        assert severity == mavlink.MAV_SEVERITY_CRITICAL and text.startswith(b"Crash: simulation diverged")
        server.send_heartbeat()
        assert sent["heartbeat"][-1][4] == mavlink.MAV_STATE_EMERGENCY
        truth = json.loads(json.dumps(server.truth(), allow_nan=False))   # strict JSON: finite
        assert truth["crashed"] == v.crashed and truth["counters"]["crashes"] == 1
        assert not truth["armed"] and truth["on_ground"]
    finally:
        server.close()
