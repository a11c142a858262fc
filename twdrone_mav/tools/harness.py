"""Closed loop without MAVLink: planner + attitude law + the SITL's plant in one process.

Used by tests and benchmarks to verify the method before (and independently of) the link. The
loop is the same as over MAVLink in lockstep: every planner.dt the planner sees the plant's state,
then the attitude law runs at attitude.rate_hz on the plant's state until the next cycle.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.attitude import attitude_torque
from ..planner.planner import Planner
from ..evidence.quality import control_quality
from ..planner.reference import goal_reached
from ..sitl.plant import Plant


@dataclass
class RunResult:
    reached_goal: bool
    final_distance: float
    final_speed: float
    collisions: int
    min_clearance: list
    max_altitude: float
    flight_time: float
    cycles: int
    plan_ms: list = field(default_factory=list)
    states: np.ndarray | None = None   # (cycles, 12) states seen by the planner
    commands: np.ndarray | None = None  # (cycles, 4) [f, psi_d, theta_d, phi_d]
    modes: list = field(default_factory=list)
    ess: list = field(default_factory=list)
    quality: dict = field(default_factory=dict)  # quality.control_quality of the run

    @property
    def success(self) -> bool:
        return self.reached_goal and self.collisions == 0


def run_closed_loop(cfg, seed: int | None = None, duration: float | None = None,
                    planner: Planner | None = None) -> RunResult:
    """Fly the config's scenario in process; returns the outcome measured on the plant."""
    planner = planner or Planner(cfg, seed=seed)
    plant = Plant(cfg.vehicle, cfg.scenario.obstacles, dt=cfg.sitl.plant_dt,
                  x0=_start_state(cfg))
    J = np.asarray(cfg.vehicle.J, dtype=float)
    k_eta = np.asarray(cfg.attitude.k_eta, dtype=float)
    k_eta_dot = np.asarray(cfg.attitude.k_eta_dot, dtype=float)
    steps_per_cycle = int(round(cfg.planner.dt / cfg.sitl.plant_dt))
    steps_per_att = max(1, int(round(1.0 / (cfg.attitude.rate_hz * cfg.sitl.plant_dt))))
    duration = cfg.scenario.duration if duration is None else duration
    n_cycles = int(round(duration / cfg.planner.dt))
    states, commands, modes, plan_ms, ess = [], [], [], [], []
    zero = np.zeros(3)
    tau = np.zeros(3)
    for c in range(n_cycles):
        x = plant.x.copy()
        res = planner.plan(x, c * cfg.planner.dt, c)
        states.append(x)
        commands.append(res.u)
        modes.append(res.mode)
        plan_ms.append(res.stats["plan_ms"])
        ess.append(res.stats["ess"])
        for s in range(steps_per_cycle):
            if s % steps_per_att == 0:
                tau = attitude_torque(plant.x[3:6].copy(), plant.x[9:12].copy(), res.eta_d, zero,
                                      J, k_eta, k_eta_dot)
            plant.step(res.f, tau)
    return run_result(cfg, plant, n_cycles, states, commands, modes, plan_ms, ess)


def run_result(cfg, plant, n_cycles, states, commands, modes, plan_ms, ess) -> RunResult:
    """The outcome on the plant and the control-quality figures of the planned cycles."""
    ok, dist, speed = goal_reached(plant.x, cfg.scenario.goal)
    states, commands = np.array(states), np.array(commands)
    quality = control_quality(commands, states[:, 2], ess, cfg.vehicle.m, cfg.vehicle.g,
                              cfg.planner.angle_max)
    return RunResult(ok, dist, speed, plant.collisions, plant.min_clearance.tolist(),
                     plant.max_altitude, plant.flight_time, n_cycles, plan_ms,
                     states, commands, modes, ess, quality)


def _start_state(cfg):
    x0 = np.zeros(12)
    x0[0:3] = cfg.scenario.start
    return x0
