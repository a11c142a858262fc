"""Closed loop in process against the SITL's vehicle model, with its [sitl] profile.

Like harness.run_closed_loop, but the vehicle is the one the SITL simulates: the true vehicle
(sitl.mass_scale, inertia_scale), the effects of sitl/effects.py, the autopilot's attitude
control (the paper's law or PX4's cascade, sitl.attitude_control) and the estimator's telemetry.
The companion side is what the loop does in lockstep: plan on the telemetry, predicted through
the commands sent by model.delay_s (loop.predict_through), and send f / model.thrust_scale. What
is missing against MAVLink lockstep is only the wire (float32 rounding): the robustness sweeps
use this, the done-when runs go over MAVLink (benchmarks/robustness.py).
"""
from __future__ import annotations

import numpy as np

from ..sitl.cascade import Px4Cascade
from ..sitl.effects import make_effects, true_vehicle
from ..sitl.plant import Plant

from ..model.attitude import attitude_torque
from .harness import RunResult, run_result
from ..control.loop import HISTORY, predict_through
from ..planner.planner import Planner


def run_sitl_closed_loop(cfg, seed: int | None = None, duration: float | None = None) -> RunResult:
    """Fly cfg's scenario against the SITL's vehicle model; the outcome is measured on the plant."""
    planner = Planner(cfg, seed=seed)
    x0 = np.zeros(12)
    x0[0:3] = cfg.scenario.start
    dt = cfg.sitl.plant_dt
    plant = Plant(true_vehicle(cfg), cfg.scenario.obstacles, dt, x0, effects=make_effects(cfg))
    cascade = Px4Cascade(cfg) if cfg.sitl.attitude_control == "px4" else None
    J = np.asarray(cfg.vehicle.J, dtype=float)
    k_eta = np.asarray(cfg.attitude.k_eta, dtype=float)
    k_eta_dot = np.asarray(cfg.attitude.k_eta_dot, dtype=float)
    steps_per_cycle = max(1, int(round(cfg.planner.dt / dt)))
    att_div = max(1, int(round(1.0 / (cfg.attitude.rate_hz * dt))))
    n_cycles = int(round((cfg.scenario.duration if duration is None else duration) / cfg.planner.dt))
    delay = cfg.model.delay_s if cfg.link.latency_compensation else 0.0
    history = [np.zeros(4)]
    states, commands, modes, plan_ms, ess = [], [], [], [], []
    zero = np.zeros(3)
    tau = np.zeros(3)
    for c in range(n_cycles):
        x_meas = plant.telemetry()[0]
        x = predict_through(x_meas, history, delay, cfg) if delay > 0.0 else x_meas
        res = planner.plan(x, c * cfg.planner.dt + delay, c)
        states.append(x_meas)
        commands.append(res.u)
        modes.append(res.mode)
        plan_ms.append(res.stats["plan_ms"])
        ess.append(res.stats["ess"])
        history = (history + [res.u.copy()])[-HISTORY:]
        f_wire = min(max(res.f / cfg.model.thrust_scale, 0.0), cfg.vehicle.thrust_max)
        for _ in range(steps_per_cycle):
            if cascade is not None:
                tau = cascade.torque(plant, res.eta_d)
            elif plant.steps % att_div == 0:
                tau = attitude_torque(plant.x[3:6].copy(), plant.x[9:12].copy(), res.eta_d, zero,
                                      J, k_eta, k_eta_dot)
            plant.step(f_wire, tau)
    return run_result(cfg, plant, n_cycles, states, commands, modes, plan_ms, ess)
