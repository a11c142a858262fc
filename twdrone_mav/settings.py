"""The typed configuration and its API: `load_config(path, overrides)` -> a validated `Config`.

Every section is a frozen dataclass; loading walks the fields (settings_loader), so an unknown
key, a wrong type or an impossible value is a ``ConfigError`` that names the dotted key and what
is allowed. The companion's sections are here, the SITL's ([sitl], [sitl.px4]) in
sitl/settings.py; both are re-exported here, as is the loader's API.
"""
from __future__ import annotations

import dataclasses
import math
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path

from .planner.temperature import TEMPERATURE_RULES
from .settings_loader import (CONFIG_DIR, DEFAULT_CONFIG, MAX_EXTENDS_DEPTH,  # noqa: F401
                              ConfigError, Vec3, Vec4, all_nonneg, all_positive, apply_override,
                              build, bundled_configs, in_range, nonneg, positive, read_config_data,
                              resolve_config, to_plain)
from .sitl.settings import PROFILES, REALISTIC, Battery, Px4Attitude, Sitl  # noqa: F401

ON_TAKEOVER = ("exit", "wait")       # link.on_takeover (control/loop.py: the companion yields)
FENCE_BREACH = ("hold", "land")      # safety.fence_breach (control/fence.py)
PRECISIONS = ("float64", "float32")   # the rollout lanes' float type (planner.kernels.score_block)


@dataclass(frozen=True)
class VehicleConfig:
    m: float
    J: Vec3
    d: float
    l: float
    e: float
    g: float = 9.81
    alpha: float = 1.5
    thrust_max: float = 18.4
    torque_max: Vec3 = (0.5, 0.5, 0.5)

    def check(self):
        positive(self, "vehicle", "m", "d", "l", "g", "thrust_max")
        all_positive("vehicle.J", self.J)
        all_positive("vehicle.torque_max", self.torque_max)
        in_range("vehicle.e", self.e, 0.0, 1.0)
        if self.alpha < 1.0:
            raise ConfigError(f"vehicle.alpha must be >= 1 (got {self.alpha})")


@dataclass(frozen=True)
class PlannerConfig:
    K: int = 1500
    k_aux: int = 300
    horizon: int = 100
    dt: float = 0.02
    lambda_: float = 10.0
    sigma: Vec4 = (2.25, 0.03, 0.03, 0.03)
    sigma_flight: Vec4 = (1.0, 0.03, 0.001, 0.001)
    w_xi: Vec3 = (9000.0, 12000.0, 3000.0)
    w_xi_dot: Vec3 = (9000.0, 12000.0, 1500.0)
    w_xi_term: Vec3 = (7500.0, 10000.0, 2750.0)
    w_xi_dot_term: Vec3 = (2500.0, 2500.0, 1250.0)
    w_u: Vec4 = (3.2, 1.6, 1.6, 1.6)
    w_obs: float = 1.0e6
    thrust_min: float = 0.0
    thrust_max: float = 18.4
    angle_max: float = 0.6
    yaw_step_max: float = 0.6
    seed: int = 0
    noise_pool: int = 1 << 22
    attitude_model: str = "second_order"
    obstacle_margin: float = 0.02
    threads: int = 0
    realtime_threads: int = 1
    precision: str = "float64"
    temperature: str = "ess"
    ess_target: float = 0.05
    lambda_min: float = 1.0
    lambda_max: float = 2.0e4
    lambda_spread: float = 0.1
    noise_corr: float = 0.95
    smoothing_window: int = 15
    smoothing_order: int = 2
    w_du: Vec4 = (0.0, 0.0, 0.0, 0.0)
    w_energy: float = 1000.0
    guide: bool = True
    guide_clearance: float = 0.1
    guide_slope: float = 1.0
    guide_max_height: float = 1.0
    guide_fly_cost: float = 2.0
    guide_range: float = 15.0
    guide_ceiling: float = 2.0
    anytime: bool = True
    anytime_reserve: float = 0.002      # s, the least reserve after scoring (control/budget.py)
    realtime_nice: int = -10            # the control thread's nice value in real time (priority.py)
    realtime_fifo: int = 0              # the control thread's SCHED_FIFO priority while it cycles (0: none; priority.py)
    auto_k: bool = True                 # real time: K is a ceiling; score at most what fits (budget.py)
    max_consecutive_overruns: int = 25   # this many overruns in a row end the run (land, disarm)
    resume_on_grid: bool = True         # real time: after a late cycle wait for the next deadline ahead (loop.py)

    def check(self):
        positive(self, "planner", "K", "horizon", "dt", "lambda_", "angle_max", "yaw_step_max",
                  "thrust_max", "max_consecutive_overruns")
        if not 0 <= self.k_aux <= self.K:
            raise ConfigError(f"planner.k_aux must be in [0, planner.K = {self.K}] (got {self.k_aux})")
        all_positive("planner.sigma", self.sigma)
        all_positive("planner.sigma_flight", self.sigma_flight)
        for name in ("w_xi", "w_xi_dot", "w_xi_term", "w_xi_dot_term", "w_u"):
            all_nonneg(f"planner.{name}", getattr(self, name))
        if self.w_obs < 0:
            raise ConfigError(f"planner.w_obs must be >= 0 (got {self.w_obs})")
        if not 0 <= self.thrust_min < self.thrust_max:
            raise ConfigError("planner.thrust_min must be in [0, planner.thrust_max)")
        for name in ("angle_max", "yaw_step_max"):
            if getattr(self, name) >= math.pi / 2:
                raise ConfigError(f"planner.{name} must be < pi/2 (got {getattr(self, name)})")
        if self.seed < 0:
            raise ConfigError(f"planner.seed must be >= 0 (got {self.seed})")
        if self.threads < 0:
            raise ConfigError(f"planner.threads must be >= 0, 0 meaning every core (got {self.threads})")
        if self.realtime_threads < 0:
            raise ConfigError("planner.realtime_threads must be >= 0, 0 meaning planner.threads "
                              f"(got {self.realtime_threads})")
        if not 0.0 <= self.obstacle_margin < 1.0:
            raise ConfigError(f"planner.obstacle_margin must be in [0, 1) m (got {self.obstacle_margin})")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"planner.precision must be one of {', '.join(PRECISIONS)} "
                              f"(got {self.precision!r})")
        if self.attitude_model not in ("second_order", "instant"):
            raise ConfigError("planner.attitude_model must be \"second_order\" or \"instant\" "
                              f"(got {self.attitude_model!r})")
        if self.noise_pool < 4 * self.horizon * 16 + 16:  # a block of 16 lanes' window (planner.kernels)
            raise ConfigError("planner.noise_pool must hold at least 64 * planner.horizon + 16 "
                              "numbers")
        if self.temperature not in TEMPERATURE_RULES:
            raise ConfigError(f"planner.temperature must be one of {', '.join(TEMPERATURE_RULES)} "
                              f"(got {self.temperature!r})")
        if not 0.0 < self.ess_target <= 1.0:
            raise ConfigError(f"planner.ess_target must be in (0, 1], a fraction of planner.K "
                              f"(got {self.ess_target})")
        if not 0.0 < self.lambda_min < self.lambda_max:
            raise ConfigError("planner.lambda_min and lambda_max must satisfy 0 < lambda_min < "
                              f"lambda_max (got {self.lambda_min}, {self.lambda_max})")
        positive(self, "planner", "lambda_spread", "guide_slope", "guide_max_height")
        if not 0.0 <= self.noise_corr < 1.0:
            raise ConfigError(f"planner.noise_corr must be in [0, 1) (got {self.noise_corr})")
        if self.smoothing_window != 0:
            if self.smoothing_window < 3 or self.smoothing_window % 2 == 0 \
                    or self.smoothing_window > self.horizon:
                raise ConfigError("planner.smoothing_window must be 0 (off) or an odd number in "
                                  f"[3, planner.horizon] (got {self.smoothing_window})")
            if not 0 <= self.smoothing_order < self.smoothing_window:
                raise ConfigError("planner.smoothing_order must be in [0, smoothing_window) "
                                  f"(got {self.smoothing_order})")
        all_nonneg("planner.w_du", self.w_du)
        if self.w_energy < 0:
            raise ConfigError(f"planner.w_energy must be >= 0 (got {self.w_energy})")
        in_range("planner.realtime_nice", self.realtime_nice, -20, 19)
        in_range("planner.realtime_fifo", self.realtime_fifo, 0, 99)
        if not 0.0 <= self.anytime_reserve < self.dt:
            raise ConfigError(f"planner.anytime_reserve must be in [0, planner.dt) s "
                              f"(got {self.anytime_reserve})")
        if self.guide_fly_cost < 0:
            raise ConfigError(f"planner.guide_fly_cost must be >= 0 (got {self.guide_fly_cost})")
        if self.guide_clearance < 0:
            raise ConfigError(f"planner.guide_clearance must be >= 0 (got {self.guide_clearance})")
        if not self.guide_ceiling >= self.guide_max_height:
            raise ConfigError(f"planner.guide_ceiling must be >= planner.guide_max_height "
                              f"({self.guide_max_height:g}; got {self.guide_ceiling})")
        if not 1.5 <= self.guide_range <= 100.0:  # 1.5: the guide's first grid (guide.GRID_MARGIN_M)
            raise ConfigError(f"planner.guide_range must be in [1.5, 100] m (got {self.guide_range})")


@dataclass(frozen=True)
class Aux:
    k_xi: Vec3 = (1.0, 1.0, 1.0)
    k_xi_dot: Vec3 = (1.0, 1.0, 1.0)

    def check(self):
        all_nonneg("aux.k_xi", self.k_xi)
        all_nonneg("aux.k_xi_dot", self.k_xi_dot)


@dataclass(frozen=True)
class Attitude:
    k_eta: Vec3 = (400.0, 400.0, 400.0)
    k_eta_dot: Vec3 = (40.0, 40.0, 40.0)
    rate_hz: float = 500.0

    def check(self):
        all_positive("attitude.k_eta", self.k_eta)
        all_positive("attitude.k_eta_dot", self.k_eta_dot)
        positive(self, "attitude", "rate_hz")


# the keys of each obstacle type: (required, optional), besides type
OBSTACLE_KEYS = {
    "cylinder": (("center", "axis", "radius"), ("length", "name")),
    "sphere": (("center", "radius"), ("name",)),
    "box": (("center", "size"), ("yaw", "pitch", "roll", "name")),
    "map": (("file",), ("voxel", "origin", "name")),
}


@dataclass(frozen=True)
class Obstacle:
    """One [[scenario.obstacles]] entry; which keys it takes depends on its type (OBSTACLE_KEYS).
    A map is turned into boxes when the config loads (model.maps), so a loaded config's
    obstacles are cylinders, spheres and boxes only."""
    center: Vec3 = None          # cylinder, sphere, box (required)
    axis: Vec3 = None            # cylinder (required)
    radius: float = None         # cylinder, sphere (required)
    type: str = "cylinder"
    length: float = 0.0          # cylinder: 0 = infinite
    size: Vec3 = None            # box: the full sizes along its local x, y, z (required)
    yaw: float = 0.0             # box: rad about z, after pitch about y, after roll about x
    pitch: float = 0.0
    roll: float = 0.0
    file: str = ""               # map: a mesh (.stl .obj .ply) or an occupancy/height grid (.npy)
    voxel: float = 0.05          # map: m, the voxel size it is turned into boxes at
    origin: Vec3 = (0.0, 0.0, 0.0)   # map: where its (0, 0, 0) (a grid's corner) lies
    name: str = ""               # shown in messages and views (a map's boxes: "room.stl box 3")

    def plain_keys(self) -> tuple[str, ...]:
        """The keys written out for this type (to_plain): its own, the unset ones left out."""
        required, optional = OBSTACLE_KEYS.get(self.type, ((), ()))
        return ("type",) + tuple(k for k in required + optional
                                 if getattr(self, k) is not None and (k != "name" or self.name))

    def check(self, key="scenario.obstacles[]"):
        if self.type not in OBSTACLE_KEYS:
            raise ConfigError(f"{key}.type must be one of {', '.join(map(repr, OBSTACLE_KEYS))} "
                              f"(got {self.type!r})")
        required, optional = OBSTACLE_KEYS[self.type]
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in required and value in (None, ""):
                raise ConfigError(f"missing key '{key}.{f.name}' (a {self.type} needs "
                                  f"{', '.join(required)})")
            if f.name != "type" and f.name not in required + optional and value != f.default:
                raise ConfigError(f"{key}.{f.name} is not a key of a {self.type} (its keys: "
                                  f"{', '.join(required + optional)})")
        if self.radius is not None and not self.radius > 0:
            raise ConfigError(f"{key}.radius must be > 0 (got {self.radius})")
        if self.length < 0:
            raise ConfigError(f"{key}.length must be >= 0, 0 meaning infinite (got {self.length})")
        if self.axis is not None and math.hypot(*self.axis) < 1e-9:
            raise ConfigError(f"{key}.axis must be a non-zero vector")
        if self.size is not None:
            all_positive(f"{key}.size", self.size)
        if not self.voxel > 0:
            raise ConfigError(f"{key}.voxel must be > 0 (got {self.voxel})")


@dataclass(frozen=True)
class Scenario:
    start: Vec3 = (0.0, 0.0, 0.0)
    goal: Vec3 = (3.0, 0.5, 0.0)
    accel: float = 0.5
    vmax: float = 0.5
    duration: float = 10.0
    obstacles: tuple[Obstacle, ...] = ()

    def check(self):
        positive(self, "scenario", "accel", "vmax", "duration")
        for i, ob in enumerate(self.obstacles):
            ob.check(f"scenario.obstacles[{i}]")


@dataclass(frozen=True)
class Model:
    """What the companion assumes about the vehicle beyond [vehicle] and [attitude], as
    `twdrone identify` reports it."""
    thrust_scale: float = 1.0   # thrust the vehicle makes per unit commanded: it is sent f / thrust_scale
    delay_s: float = 0.0        # s from command to response beyond the measured telemetry age

    def check(self):
        in_range("model.thrust_scale", self.thrust_scale, 0.2, 5.0)
        in_range("model.delay_s", self.delay_s, 0.0, 0.5)


@dataclass(frozen=True)
class LinkConfig:
    connection: str = "udpin:127.0.0.1:14540"
    system_id: int = 1
    component_id: int = 191
    autopilot: str = "sitl"
    output: str = "attitude"
    telemetry_hz: float = 100.0
    torque_rate_hz: float = 250.0
    heartbeat_timeout: float = 5.0
    telemetry_timeout: float = 0.2
    signing_key_file: str = ""
    latency_compensation: bool = True
    configure_autopilot: bool | str = "auto"
    on_takeover: str = "exit"      # the pilot took the vehicle: "exit" the run, or "wait" for it back
    bad_window_s: float = 3.0      # bad telemetry over more than bad_fraction of the last
    bad_fraction: float = 0.34     # bad_window_s ends the run (a flapping link)

    def check(self):
        if self.configure_autopilot not in (True, False, "auto"):
            raise ConfigError(f"link.configure_autopilot must be true, false or \"auto\" "
                              f"(got {self.configure_autopilot!r})")
        in_range("link.system_id", self.system_id, 1, 255)
        in_range("link.component_id", self.component_id, 1, 255)
        if self.autopilot not in ("sitl", "px4", "ardupilot"):
            raise ConfigError(f"link.autopilot must be one of sitl, px4, ardupilot (got {self.autopilot!r})")
        if self.output not in ("attitude", "torque"):
            raise ConfigError(f"link.output must be \"attitude\" or \"torque\" (got {self.output!r})")
        positive(self, "link", "telemetry_hz", "torque_rate_hz", "heartbeat_timeout",
                  "telemetry_timeout", "bad_window_s")
        if self.on_takeover not in ON_TAKEOVER:
            raise ConfigError(f"link.on_takeover must be \"exit\" or \"wait\" (got {self.on_takeover!r})")
        in_range("link.bad_fraction", self.bad_fraction, 0.01, 1.0)


@dataclass(frozen=True)
class Log:
    dir: str = "runs/latest"
    queue_size: int = 4096
    flush_interval: float = 0.5
    chunk_size: int = 262144
    raw_mavlink: bool = True
    keep_mb: float = 0.0      # with "{time}" in dir: older runs beside it are deleted down to this (0: keep all)

    def check(self):
        positive(self, "log", "queue_size", "chunk_size")
        in_range("log.flush_interval", self.flush_interval, 0.01, 1.0)
        nonneg(self, "log", "keep_mb")
        if self.keep_mb > 0 and "{time}" not in self.dir:
            raise ConfigError(f"log.keep_mb = {self.keep_mb:g} needs a log.dir with {{time}} in its last "
                              f"part (one folder per run, e.g. \"/var/lib/twdrone/runs/{{time}}\"); got {self.dir!r}")
        if "{time}" in self.dir and "{time}" in os.path.dirname(self.dir):
            raise ConfigError(f"log.dir: {{time}} may only be in the last part of the path (got {self.dir!r})")


EXPECTED_BEHAVIOURS = ("", "drive", "fly")


@dataclass(frozen=True)
class Expect:
    """What a scenario is for (config/scenarios/*.toml, `twdrone courses`): the run ignores it;
    every sweep row is judged against it (evidence/expectations.py: expect_met, expect_why).

    behaviour: "drive" (the ground path is open), "fly" (something must be flown over), or ""
    (no expectation).
    """
    behaviour: str = ""
    description: str = ""

    def check(self):
        if self.behaviour not in EXPECTED_BEHAVIOURS:
            raise ConfigError(f"expect.behaviour must be \"drive\", \"fly\" or \"\" "
                              f"(got {self.behaviour!r})")


@dataclass(frozen=True)
class Goals:
    """Goals sent at run time to the companion (SET_POSITION_TARGET_LOCAL_NED); see control/goals.py."""
    accept: bool = True
    max_distance: float = 20.0   # m, horizontal, from scenario.start
    max_altitude: float = 1.5    # m above the ground

    def check(self):
        positive(self, "goals", "max_distance", "max_altitude")


@dataclass(frozen=True)
class Safety:
    """What the companion checks of the vehicle before and while it flies (control/loop.py)."""
    min_battery_start: float = 0.2   # remaining fraction below which it refuses to arm
    # mid-run (control/battery_levels.py), 0 = off: at or below battery_return it turns back to
    # the run's start, at or below battery_land it lands where it is. Below min_battery_start
    # (a run must not arm at a charge it would turn back at) and above PX4's own failsafe levels
    # (BAT_CRIT_THR 0.07, BAT_EMERGEN_THR 0.05), so the companion acts first: it drives home
    # where it can, PX4's return flies
    battery_return: float = 0.15
    battery_land: float = 0.08

    # the fence (model/fence.py): a polygon of [x, y] world vertices (() = none), a ceiling (m
    # above the ground, 0 = none), the margin the plan keeps inside, what a breach does
    fence: tuple[tuple[float, float], ...] = ()
    ceiling: float = 0.0
    fence_margin: float = 0.1
    fence_breach: str = "hold"

    def check(self):
        for key in ("min_battery_start", "battery_return", "battery_land"):
            in_range(f"safety.{key}", getattr(self, key), 0.0, 1.0)
        on = [(k, getattr(self, k)) for k in ("min_battery_start", "battery_return", "battery_land")
              if getattr(self, k) > 0.0]
        for (high, a), (low, b) in zip(on, on[1:]):   # each level set must lie below the one before
            if not b < a:
                raise ConfigError(f"safety.{low} ({b:g}) must be below safety.{high} ({a:g}), or 0 "
                                  f"(off)")
        for key in ("battery_return", "battery_land"):
            if getattr(self, key) >= 1.0:
                raise ConfigError(f"safety.{key} must be below 1 (got {getattr(self, key):g}): a "
                                  f"full battery would act on it at once")
        self._check_fence()
    def _check_fence(self):
        from .model.fence import polygon_problem
        if self.fence and (why := polygon_problem(self.fence)):
            raise ConfigError(f"safety.fence {why}: a list of [x, y] vertices of a simple polygon")
        if self.fence_breach not in FENCE_BREACH:
            raise ConfigError(f"safety.fence_breach must be \"hold\" or \"land\" "
                              f"(got {self.fence_breach!r})")
        in_range("safety.fence_margin", self.fence_margin, 0.0, 5.0)
        if self.ceiling < 0 or 0 < self.ceiling <= self.fence_margin:
            raise ConfigError(f"safety.ceiling must be 0 (none) or above safety.fence_margin = "
                              f"{self.fence_margin:g} m (got {self.ceiling})")


@dataclass(frozen=True)
class Disturbance:
    """The online disturbance estimate (control/disturbance.py): the unmodelled acceleration the
    planner's model adds, on the ground and in the air apart (on by default: docs/design.md 8.1
    gives the measurements)."""
    enabled: bool = True
    tau: float = 1.0      # s: the low-pass filter's time constant
    clamp: float = 3.0    # m/s^2: the most of each component (and of any one cycle's residual)
    hold_s: float = 0.3   # s after a touchdown or take-off during which the estimate is frozen
    ground_band: float = 0.03   # m: telemetry this low counts as on the ground (its z noise)

    def check(self):
        positive(self, "disturbance", "tau", "clamp")
        in_range("disturbance.ground_band", self.ground_band, 0.0, 0.5)
        in_range("disturbance.clamp", self.clamp, 0.0, 20.0)
        in_range("disturbance.hold_s", self.hold_s, 0.0, 10.0)


@dataclass(frozen=True)
class Config:
    vehicle: VehicleConfig
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    aux: Aux = field(default_factory=Aux)
    attitude: Attitude = field(default_factory=Attitude)
    scenario: Scenario = field(default_factory=Scenario)
    sitl: Sitl = field(default_factory=Sitl)
    link: LinkConfig = field(default_factory=LinkConfig)
    model: Model = field(default_factory=Model)
    log: Log = field(default_factory=Log)
    expect: Expect = field(default_factory=Expect)
    goals: Goals = field(default_factory=Goals)
    safety: Safety = field(default_factory=Safety)
    disturbance: Disturbance = field(default_factory=Disturbance)

    def check(self):
        for f in dataclasses.fields(self):
            getattr(self, f.name).check()
        self._check_scenario_clear()
        self._check_scenario_fenced()

    def _check_scenario_fenced(self):
        """The scenario's start lies inside the fence, its goal at least safety.fence_margin
        inside (where the plan may end)."""
        from .model.fence import Fence
        fence = Fence.from_config(self.safety)
        for name, least in (("start", 0.0), ("goal", fence.margin)):
            p = [float(c) for c in getattr(self.scenario, name)]
            if fence.clearance(p)[0] < least:
                raise ConfigError(
                    f"scenario.{name} = {p} lies outside the fence (safety.fence, safety.ceiling"
                    + (", less than safety.fence_margin inside" if least else "")
                    + f"); move the {name} or the fence")

    def _check_scenario_clear(self):
        """The scenario's start and goal lie outside every obstacle as the planner inflates it
        (half the drone's diagonal + planner.obstacle_margin): else no plan can reach the goal,
        or every plan starts in collision."""
        from .model.obstacles import clearance, pack_obstacles   # numba: only when there are obstacles
        if not self.scenario.obstacles:
            return
        v = self.vehicle
        rows = pack_obstacles(self.scenario.obstacles, v.d, v.l, self.planner.obstacle_margin)
        for name in ("start", "goal"):
            p = [float(c) for c in getattr(self.scenario, name)]
            for i, row in enumerate(rows):
                c = clearance(p[0], p[1], p[2], row)
                if c < 0.0:
                    label = self.scenario.obstacles[i].name
                    raise ConfigError(
                        f"scenario.{name} = {p} lies inside scenario.obstacles[{i}]"
                        f"{f' ({label})' if label else ''} ({-c:.3f} m "
                        f"inside it, inflated by half the drone's diagonal + planner.obstacle_margin)"
                        f"; move the {name} or the obstacle")

    def to_dict(self) -> dict:
        """The resolved config as plain TOML-style data (``lambda_`` written as ``lambda``)."""
        return to_plain(self)

    def replace(self, **sections) -> "Config":
        return dataclasses.replace(self, **sections)


def load_config(path: str | Path | None = None, overrides: typing.Iterable[str] = ()) -> Config:
    """Load a TOML config (a path or a bundled name, see resolve_config), apply ``key.path=value``
    overrides, build and validate it."""
    data = read_config_data(resolve_config(path))
    for item in overrides:
        apply_override(data, item)
    return config_from_dict(data)


def config_from_dict(data: dict) -> Config:
    cfg = build(Config, data, "")
    cfg = cfg.replace(scenario=expand_maps(cfg.scenario))
    sitl_given = data.get("sitl", {})
    cfg = cfg.replace(sitl=cfg.sitl.resolved(sitl_given if isinstance(sitl_given, dict) else {}))
    cfg.check()
    return cfg


def expand_maps(scenario: Scenario) -> Scenario:
    """The scenario with each type = "map" obstacle replaced by the boxes its voxels merge into
    (model.maps), named after the map; the other obstacles as they are."""
    if not any(ob.type == "map" for ob in scenario.obstacles):
        return scenario
    from .model.maps import map_boxes   # numpy (and trimesh for a mesh): only for a map
    out = []
    for i, ob in enumerate(scenario.obstacles):
        if ob.type != "map":
            out.append(ob)
            continue
        key = f"scenario.obstacles[{i}]"
        ob.check(key)
        label = ob.name or Path(ob.file).name
        for n, (center, size) in enumerate(map_boxes(ob.file, ob.voxel, ob.origin, key)):
            out.append(Obstacle(type="box", center=center, size=size, name=f"{label} box {n}"))
    return dataclasses.replace(scenario, obstacles=tuple(out))


def add_config_arguments(parser) -> None:
    """``--config`` and ``--set`` on an argparse parser (every command that takes a config)."""
    parser.add_argument("--config", default=None,
                        help="TOML config: a path, or the name of a bundled one (paper_literal, "
                             "scenarios/NAME); default: the bundled paper.toml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value by dotted path, e.g. planner.k_aux=0 (repeatable)")
