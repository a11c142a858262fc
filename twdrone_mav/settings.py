"""The typed configuration and its API: `load_config(path, overrides)` -> a validated `Config`.

Every section is a frozen dataclass; loading walks the fields (settings_loader), so an unknown
key, a wrong type or an impossible value is a ``ConfigError`` that names the dotted key and what
is allowed. The companion's sections are here, in settings_planner.py ([planner], [aux]) and in
settings_scenario.py ([scenario], [expect]); all re-exported here, as is the loader's API.

The SITL's sections ([sitl] and its sub-tables [sitl.px4], [sitl.battery], [[sitl.faults]]) are
the SITL's: sitl/settings.py defines them and registers its [sitl] class here
(`register_section`). Why a registry: the core config sits below every layer and the simulator
beside the tools (tests/test_imports.py), so this module imports nothing from sitl/; yet a config
file holds a [sitl] table that every `load_config` caller (the companion's run included) must
validate, and `cfg.sitl` is part of every Config. So Config keeps a `sitl` field whose class is
looked up in the registry, and the registry imports the module that provides it, named in
SECTION_PROVIDERS, the first time a Config needs it (built from a file, or defaulted): no caller
has to import the SITL first, and the dependency reads the way the layers go (sitl -> settings).
"""
from __future__ import annotations

import dataclasses
import math
import importlib
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path

from .settings_loader import (CONFIG_DIR, DEFAULT_CONFIG, MAX_EXTENDS_DEPTH,  # noqa: F401
                              ConfigError, Vec3, Vec4, all_nonneg, all_positive, apply_override,
                              build, bundled_configs, in_range, nonneg, positive,
                              read_config_data, resolve_config, to_plain)
from .settings_planner import PRECISIONS, TEMPERATURE_RULES, Aux, PlannerConfig  # noqa: F401
from .settings_scenario import (EXPECTED_BEHAVIOURS, OBSTACLE_KEYS, Expect,  # noqa: F401
                                Obstacle, Scenario, expand_maps)
from .settings_sensing import SensingConfig  # noqa: F401

# -- sections another package owns ---------------------------------------------------------------
# [section] -> the module that defines its class and registers it (register_section) as it is
# imported; imported by name on first need (registered_section), never when this module loads.
SECTION_PROVIDERS = {"sitl": "twdrone_mav.sitl.settings"}
_REGISTERED: dict[str, type] = {}


def register_section(name: str, cls: type) -> type:
    """Make cls the [name] section's class: a frozen dataclass with check(), and optionally
    resolved(given) -> the section with what the file did not give filled in (config_from_dict;
    given: the table as the file and overrides wrote it). Called by SECTION_PROVIDERS[name]."""
    if name not in SECTION_PROVIDERS:
        raise LookupError(f"[{name}] is not a section a Config holds for another package "
                          f"(SECTION_PROVIDERS: {', '.join(SECTION_PROVIDERS)})")
    _REGISTERED[name] = cls
    return cls


def registered_section(name: str) -> type:
    """The [name] section's class; its provider module is imported if it has not registered yet."""
    if name not in _REGISTERED:
        importlib.import_module(SECTION_PROVIDERS[name])
    if name not in _REGISTERED:
        raise LookupError(f"{SECTION_PROVIDERS[name]} registered no [{name}] section")
    return _REGISTERED[name]


def _provided(name: str):
    """A Config field holding a registered section: its class (for the loader: the "schema") and
    its default both come from the registry."""
    return field(default_factory=lambda: registered_section(name)(),
                 metadata={"schema": lambda: registered_section(name)})


ON_TAKEOVER = ("exit", "wait")       # link.on_takeover (control/loop.py: the companion yields)
FENCE_BREACH = ("hold", "land")      # safety.fence_breach (control/fence.py)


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
class Attitude:
    k_eta: Vec3 = (400.0, 400.0, 400.0)
    k_eta_dot: Vec3 = (40.0, 40.0, 40.0)
    rate_hz: float = 500.0

    def check(self):
        all_positive("attitude.k_eta", self.k_eta)
        all_positive("attitude.k_eta_dot", self.k_eta_dot)
        positive(self, "attitude", "rate_hz")


@dataclass(frozen=True)
class IdentifiedModel:
    """The [model] section: what the companion assumes about the vehicle beyond [vehicle] and [attitude], as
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
    # a run that ends with the link lost waits this long (s) for it to come back, to put the
    # autopilot's parameters back (auto-disarm); 0: not (the next twdrone run restores them)
    restore_wait: float = 20.0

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
        in_range("link.restore_wait", self.restore_wait, 0.0, 600.0)


@dataclass(frozen=True)
class Log:
    dir: str = "runs/latest"
    queue_size: int = 4096
    flush_interval: float = 0.5
    chunk_size: int = 262144
    raw_mavlink: bool = True
    keep_mb: float = 0.0      # with "{time}" in dir: older runs beside it are deleted down to this (0: keep all)
    # the log rolls to a new file (log.0002.mcap ...) after this long (s) or this size (MB); 0:
    # never. Each file is complete; the writer's index of the open one grows with it (~5 MB/h)
    segment_s: float = 600.0
    segment_mb: float = 0.0
    segment_on_goal: bool = False   # a goal taken at run time (a mission's next leg) starts a file

    def check(self):
        positive(self, "log", "queue_size", "chunk_size")
        in_range("log.flush_interval", self.flush_interval, 0.01, 1.0)
        nonneg(self, "log", "keep_mb", "segment_s", "segment_mb")
        if 0 < self.segment_s < 1.0 or 0 < self.segment_mb < 1.0:
            raise ConfigError(f"log.segment_s must be 0 (off) or >= 1 s, log.segment_mb 0 or >= 1 MB "
                              f"(got {self.segment_s:g} s, {self.segment_mb:g} MB): every segment "
                              f"repeats the config and schemas (~80 kB)")
        if self.keep_mb > 0 and "{time}" not in self.dir:
            raise ConfigError(f"log.keep_mb = {self.keep_mb:g} needs a log.dir with {{time}} in its last "
                              f"part (one folder per run, e.g. \"/var/lib/twdrone/runs/{{time}}\"); got {self.dir!r}")
        if "{time}" in self.dir and "{time}" in os.path.dirname(self.dir):
            raise ConfigError(f"log.dir: {{time}} may only be in the last part of the path (got {self.dir!r})")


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
    # at the end of a run in the companion's hands, with its link and planner alive: set the
    # vehicle down itself on a clear spot and wait until it is still before disarming
    # (control/ending.py); false: the autopilot lands it where it is (MAV_CMD_NAV_LAND). Given
    # up after set_down_timeout s (the autopilot lands it then, and the summary says so)
    set_down: bool = True
    set_down_timeout: float = 15.0
    # after the run (real time), whoever holds the vehicle: watch it up to this long (s) until
    # it is at rest, so that the summary says how it ended (a vehicle disarmed rolling coasts
    # or tips over); 0: not
    end_watch: float = 10.0

    def check(self):
        in_range("safety.set_down_timeout", self.set_down_timeout, 1.0, 120.0)
        in_range("safety.end_watch", self.end_watch, 0.0, 120.0)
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
    sitl: typing.Any = _provided("sitl")   # sitl/settings.py's SitlConfig
    link: LinkConfig = field(default_factory=LinkConfig)
    model: IdentifiedModel = field(default_factory=IdentifiedModel)
    log: Log = field(default_factory=Log)
    expect: Expect = field(default_factory=Expect)
    goals: Goals = field(default_factory=Goals)
    safety: Safety = field(default_factory=Safety)
    disturbance: Disturbance = field(default_factory=Disturbance)
    sensing: SensingConfig = field(default_factory=SensingConfig)

    def check(self):
        for f in dataclasses.fields(self):
            getattr(self, f.name).check()
        for f in dataclasses.fields(self):   # a registered section's checks against the rest
            if hasattr(getattr(self, f.name), "check_with"):
                getattr(self, f.name).check_with(self)
        self._check_scenario_clear()
        self._check_scenario_fenced()
        self._check_scenario_reach()

    def _check_scenario_reach(self):
        """The scenario's goal within goals.max_distance of its start, as a run-time goal must be
        (a goal 500 m away searched for 30 s, then flew and ended 495 m short)."""
        (x0, y0, _), (x1, y1, _) = self.scenario.start, self.scenario.goal
        far = math.hypot(x1 - x0, y1 - y0)
        if far > self.goals.max_distance:
            raise ConfigError(f"scenario.goal is {far:g} m from scenario.start, over goals.max_distance "
                              f"= {self.goals.max_distance:g} m; move it, or raise goals.max_distance")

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
    for f in dataclasses.fields(Config):   # a registered section fills in what was not given
        section = getattr(cfg, f.name)
        if "schema" in f.metadata and hasattr(section, "resolved"):   # (sitl.profile's values)
            given = data.get(f.name, {})
            cfg = cfg.replace(**{f.name: section.resolved(given if isinstance(given, dict) else {})})
        # and may take from the companion what it must not know (sitl.hide_scenario_obstacles)
        if "schema" in f.metadata and hasattr(getattr(cfg, f.name), "companion_view"):
            cfg = getattr(cfg, f.name).companion_view(cfg)
    cfg.check()
    return cfg


def add_config_arguments(parser) -> None:
    """``--config`` and ``--set`` on an argparse parser (every command that takes a config)."""
    parser.add_argument("--config", default=None,
                        help="TOML config: a path, or the name of a bundled one (paper_literal, "
                             "scenarios/NAME); default: the bundled paper.toml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value by dotted path, e.g. planner.k_aux=0 (repeatable)")
