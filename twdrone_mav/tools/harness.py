"""Closed loop without MAVLink: planner + attitude control + the SITL's plant in one process.

Used by tests, benchmarks and sweeps to verify the method before (and independently of) the
link. The loop is the companion's in lockstep: every planner.dt the planner sees the vehicle's
telemetry, and the cycle is the loop's own (control/cycle.py: disturbance estimate, latency
prediction, plan, the command sent), and the command (output.wire_thrust) is flown until the next cycle, the
torque held between updates of the attitude control (plant steps 0, att_div, 2 att_div, ...).

- `run_sitl_closed_loop`: the vehicle the SITL simulates, with its [sitl] profile: the true
  vehicle (sitl.mass_scale, inertia_scale), the effects of sitl/effects.py, the autopilot's
  attitude control (the paper's law or PX4's cascade, sitl.attitude_control) and the
  estimator's telemetry; the companion's [model] (thrust_scale, delay_s) applies. What is missing
  against MAVLink lockstep is only the wire (float32 rounding): the robustness sweeps use this,
  the done-when runs go over MAVLink (benchmarks/robustness.py).
- `run_closed_loop`: the special case of the paper's vehicle exactly: no [sitl] profile and no
  [model] (the paper's law at attitude.rate_hz, exact telemetry, no delay, f as planned).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..control.cycle import ControlCycle
from ..control.decisions import latency_delay
from ..control.disturbance import DisturbanceEstimator
from ..control.goals import unplannable
from ..control.output import wire_thrust
from ..errors import GuideRefused
from ..evidence.quality import control_quality
from ..model.attitude import attitude_torque
from ..planner.planner import Planner
from ..planner.reference import goal_reached
from ..sitl.cascade import Px4Cascade
from ..sitl.plant import Plant
from ..sitl.vehicle import make_plant
from ..sitl.world import WorldMotion, world_obstacles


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
    states: np.ndarray | None = None   # (cycles, 12) the telemetry each cycle planned from
    commands: np.ndarray | None = None  # (cycles, 4) [f, psi_d, theta_d, phi_d]
    modes: list = field(default_factory=list)
    ess: list = field(default_factory=list)
    quality: dict = field(default_factory=dict)  # quality.control_quality of the run
    disturbance: np.ndarray | None = None   # (cycles, N_DIST) the estimate used (disturbance.enabled)

    @property
    def success(self) -> bool:
        return self.reached_goal and self.collisions == 0


def run_closed_loop(cfg, seed: int | None = None, duration: float | None = None,
                    planner: Planner | None = None) -> RunResult:
    """Fly the config's scenario in process on the paper's vehicle; the outcome is measured on
    the plant."""
    return fly(cfg, seed, duration, planner, sitl_profile=False)


def run_sitl_closed_loop(cfg, seed: int | None = None, duration: float | None = None,
                         planner: Planner | None = None) -> RunResult:
    """Fly cfg's scenario against the SITL's vehicle model; the outcome is measured on the plant."""
    return fly(cfg, seed, duration, planner, sitl_profile=True)


def fly(cfg, seed=None, duration=None, planner=None, *, sitl_profile: bool) -> RunResult:
    planner = planner or Planner(cfg, seed=seed)
    refused = unplannable(planner.reference)
    if refused is not None:   # as the companion does: a goal with no path is not flown
        raise GuideRefused(f"the scenario's goal is refused: {refused}")
    dt = cfg.sitl.plant_dt
    x0 = np.zeros(12)
    x0[0:3] = cfg.scenario.start
    if sitl_profile:
        plant = make_plant(cfg, x0)   # sitl.plant: the paper's or MuJoCo
        cascade = Px4Cascade(cfg) if cfg.sitl.attitude_control == "px4" else None
        delay = latency_delay(cfg, lockstep=True)
        thrust_scale = cfg.model.thrust_scale
    else:
        plant = Plant(cfg.vehicle, world_obstacles(cfg), dt, x0, motion=WorldMotion(cfg))
        cascade, delay, thrust_scale = None, 0.0, 1.0
    J = np.asarray(cfg.vehicle.J, dtype=float)
    k_eta = np.asarray(cfg.attitude.k_eta, dtype=float)
    k_eta_dot = np.asarray(cfg.attitude.k_eta_dot, dtype=float)
    steps_per_cycle = max(1, int(round(cfg.planner.dt / dt)))
    att_div = max(1, int(round(1.0 / (cfg.attitude.rate_hz * dt))))
    n_cycles = int(round((cfg.scenario.duration if duration is None else duration) / cfg.planner.dt))
    states, commands, modes, plan_ms, ess = [], [], [], [], []
    zero = np.zeros(3)
    tau = np.zeros(3)
    # the companion's own cycle (control/cycle.py), in lockstep: the cycle's clock is c * dt
    cycle = ControlCycle(planner, cfg,
                         DisturbanceEstimator(cfg) if cfg.disturbance.enabled else None)
    estimates = []
    ring = sensors_in_process(cfg)   # [sensing] on: the SITL's sensors on this plant
    for c in range(n_cycles):
        x_meas = plant.telemetry()[0]
        t = c * cfg.planner.dt
        _, dist = cycle.estimate(x_meas, t)
        if dist is not None:
            estimates.append(dist)
        frames = ring(plant) if ring is not None else ()
        res = cycle.plan(cycle.predicted(x_meas, delay, dist), t + delay, c, dist=dist,
                         frames=frames, measured=x_meas, t_measured=t).plan
        states.append(x_meas)
        commands.append(res.u)
        modes.append(res.mode)
        plan_ms.append(res.stats["plan_ms"])
        ess.append(res.stats["ess"])
        f_wire = wire_thrust(res.f, thrust_scale, cfg.vehicle.thrust_max)
        for _ in range(steps_per_cycle):
            if cascade is not None:
                tau = cascade.torque(plant, res.eta_d)
            elif plant.steps % att_div == 0:
                tau = attitude_torque(plant.x[3:6].copy(), plant.x[9:12].copy(), res.eta_d, zero,
                                      J, k_eta, k_eta_dot)
            plant.step(f_wire, tau)
    out = run_result(cfg, plant, n_cycles, states, commands, modes, plan_ms, ess)
    out.disturbance = np.array(estimates) if cycle.disturbance is not None else None
    return out


def sensors_in_process(cfg):
    """With [sensing] on: frames(plant) -> what the SITL's sensors would have sent since the
    last call: the ring's RangeFrames ([sitl.range_ring], turned on if the config has it off),
    as the link receives them, and with [sitl.depth_camera] on its DepthFrames, with
    [sitl.rangefinder] on its DistanceReadings; None with sensing off."""
    if not cfg.sensing.enabled:
        return None
    from ..link.ranges import DistanceReading, RangeFrame
    from ..sitl.rangefinder import rangefinder_on
    from ..sitl.sensors import DepthCamera, RangeRing
    ring = RangeRing(dataclasses.replace(cfg.sitl.range_ring, enabled=True), cfg.vehicle, cfg.sitl.seed)
    camera = DepthCamera(cfg.sitl.depth_camera, cfg.vehicle, cfg.sitl.seed)
    rangefinder = rangefinder_on(cfg)

    def frames(plant):
        out = []
        if ring.due(plant.t):
            f = ring.frame(plant.x, plant.world_rows, plant.t)
            out.append(RangeFrame(0.0, int(round(plant.t * 1e6)), tuple(f["distances"]),
                                  f["increment_f"], f["angle_offset"], f["min_distance"],
                                  f["max_distance"], f["frame"]))
        if camera.due(plant.t):
            out.append(camera.frame(plant.x, plant.world_rows, plant.t))
        if rangefinder is not None and rangefinder.due(plant.t):
            r = rangefinder.reading(plant.x, plant.world_rows, plant.t)   # the link's reading of it
            out.append(DistanceReading(0.0, r[0] * 1000, *r[5:7], *r[1:4], r[11], r[10]))
        return out
    return frames


def run_result(cfg, plant, n_cycles, states, commands, modes, plan_ms, ess) -> RunResult:
    """The outcome on the plant and the control-quality figures of the planned cycles."""
    ok, dist, speed = goal_reached(plant.x, cfg.scenario.goal)
    states, commands = np.array(states), np.array(commands)
    quality = control_quality(commands, states[:, 2], ess, cfg.vehicle.m, cfg.vehicle.g,
                              cfg.planner.angle_max)
    return RunResult(ok, dist, speed, plant.collisions, plant.min_clearance.tolist(),
                     plant.max_altitude, plant.flight_time, n_cycles, plan_ms,
                     states, commands, modes, ess, quality)
