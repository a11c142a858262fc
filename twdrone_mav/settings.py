"""Typed configuration: TOML loading, ``--set`` overrides and validation.

Every section is a frozen dataclass; loading walks the fields, so an unknown key, a wrong type or
an impossible value is a ``ConfigError`` that names the dotted key and what is allowed.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from .planner.temperature import TEMPERATURE_RULES

PRECISIONS = ("float64", "float32")   # the rollout lanes' float type (mppi.score_block)


def _bundled_config_dir() -> Path:
    """The configs that ship with the package: twdrone_mav/config/ in an installed wheel (package
    data mapped from the checkout's config/ in pyproject.toml), the checkout's config/ itself in an
    editable install (setuptools' editable finder cannot map a data-only folder)."""
    here = Path(__file__).resolve().parent
    return here / "config" if (here / "config").is_dir() else here.parent / "config"


CONFIG_DIR = _bundled_config_dir()
DEFAULT_CONFIG = CONFIG_DIR / "paper.toml"


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class Vehicle:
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
        _positive(self, "vehicle", "m", "d", "l", "g", "thrust_max")
        _all_positive("vehicle.J", self.J)
        _all_positive("vehicle.torque_max", self.torque_max)
        _in_range("vehicle.e", self.e, 0.0, 1.0)
        if self.alpha < 1.0:
            raise ConfigError(f"vehicle.alpha must be >= 1 (got {self.alpha})")


@dataclass(frozen=True)
class Planner:
    K: int = 1500
    k_aux: int = 300
    horizon: int = 100
    dt: float = 0.02
    lambda_: float = 10.0
    sigma: Vec4 = (2.25, 0.03, 0.03, 0.03)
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
    anytime: bool = True
    anytime_reserve: float = 0.003

    def check(self):
        _positive(self, "planner", "K", "horizon", "dt", "lambda_", "angle_max", "yaw_step_max",
                  "thrust_max")
        if not 0 <= self.k_aux <= self.K:
            raise ConfigError(f"planner.k_aux must be in [0, planner.K = {self.K}] (got {self.k_aux})")
        _all_positive("planner.sigma", self.sigma)
        for name in ("w_xi", "w_xi_dot", "w_xi_term", "w_xi_dot_term", "w_u"):
            _all_nonneg(f"planner.{name}", getattr(self, name))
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
        if self.noise_pool < 4 * self.horizon * 16 + 16:  # a block of 16 lanes' window (mppi)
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
        _positive(self, "planner", "lambda_spread", "guide_slope", "guide_max_height")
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
        _all_nonneg("planner.w_du", self.w_du)
        if self.w_energy < 0:
            raise ConfigError(f"planner.w_energy must be >= 0 (got {self.w_energy})")
        if not 0.0 <= self.anytime_reserve < self.dt:
            raise ConfigError(f"planner.anytime_reserve must be in [0, planner.dt) s "
                              f"(got {self.anytime_reserve})")
        if self.guide_fly_cost < 0:
            raise ConfigError(f"planner.guide_fly_cost must be >= 0 (got {self.guide_fly_cost})")
        if self.guide_clearance < 0:
            raise ConfigError(f"planner.guide_clearance must be >= 0 (got {self.guide_clearance})")


@dataclass(frozen=True)
class Aux:
    k_xi: Vec3 = (1.0, 1.0, 1.0)
    k_xi_dot: Vec3 = (1.0, 1.0, 1.0)

    def check(self):
        _all_nonneg("aux.k_xi", self.k_xi)
        _all_nonneg("aux.k_xi_dot", self.k_xi_dot)


@dataclass(frozen=True)
class Attitude:
    k_eta: Vec3 = (400.0, 400.0, 400.0)
    k_eta_dot: Vec3 = (40.0, 40.0, 40.0)
    rate_hz: float = 500.0

    def check(self):
        _all_positive("attitude.k_eta", self.k_eta)
        _all_positive("attitude.k_eta_dot", self.k_eta_dot)
        _positive(self, "attitude", "rate_hz")


@dataclass(frozen=True)
class Obstacle:
    center: Vec3
    axis: Vec3
    radius: float
    type: str = "cylinder"
    length: float = 0.0  # 0 = infinite

    def check(self, key="scenario.obstacles[]"):
        if self.type != "cylinder":
            raise ConfigError(f"{key}.type must be \"cylinder\" (got {self.type!r})")
        if not self.radius > 0:
            raise ConfigError(f"{key}.radius must be > 0 (got {self.radius})")
        if self.length < 0:
            raise ConfigError(f"{key}.length must be >= 0, 0 meaning infinite (got {self.length})")
        if math.hypot(*self.axis) < 1e-9:
            raise ConfigError(f"{key}.axis must be a non-zero vector")


@dataclass(frozen=True)
class Scenario:
    start: Vec3 = (0.0, 0.0, 0.0)
    goal: Vec3 = (3.0, 0.5, 0.0)
    accel: float = 0.5
    vmax: float = 0.5
    duration: float = 10.0
    obstacles: tuple[Obstacle, ...] = ()

    def check(self):
        _positive(self, "scenario", "accel", "vmax", "duration")
        for i, ob in enumerate(self.obstacles):
            ob.check(f"scenario.obstacles[{i}]")


@dataclass(frozen=True)
class Px4Attitude:
    """PX4's multicopter attitude cascade as the SITL runs it for sitl.attitude_control = "px4".

    Gains in PX4's units and axis order [roll, pitch, yaw] (defaults: PX4's MC_* parameters,
    docs/sitl.md). `accel_per_unit` maps PX4's normalised torque (-1..1) to angular acceleration
    (rad/s^2) on the reference airframe the defaults were tuned for; the SITL applies
    torque = u * accel_per_unit * vehicle.J, so the loops behave in rad/s as they do there.
    """
    att_p: Vec3 = (4.0, 4.0, 2.8)              # MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    yaw_weight: float = 0.4                    # MC_YAW_WEIGHT
    rate_max: Vec3 = (220.0, 220.0, 200.0)     # deg/s: MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX
    rate_p: Vec3 = (0.15, 0.15, 0.2)           # MC_*RATE_P
    rate_i: Vec3 = (0.2, 0.2, 0.1)             # MC_*RATE_I
    rate_d: Vec3 = (0.003, 0.003, 0.0)         # MC_*RATE_D
    rate_ff: Vec3 = (0.0, 0.0, 0.0)            # MC_*RATE_FF
    rate_k: Vec3 = (1.0, 1.0, 1.0)             # MC_*RATE_K
    int_lim: Vec3 = (0.3, 0.3, 0.3)            # MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM
    dgyro_cutoff: float = 20.0                 # Hz, IMU_DGYRO_CUTOFF (D-term low-pass)
    yaw_torque_cutoff: float = 2.0             # Hz, MC_YAW_TQ_CUTOFF (0 = off)
    rate_hz: float = 400.0                     # IMU_GYRO_RATEMAX: the rate loop
    attitude_hz: float = 200.0                 # IMU_INTEG_RATE: the attitude loop
    accel_per_unit: Vec3 = (250.0, 250.0, 17.6)  # rad/s^2 per unit torque on PX4's gz x500

    def check(self):
        for name in ("att_p", "rate_max", "rate_p", "accel_per_unit"):
            _all_positive(f"sitl.px4.{name}", getattr(self, name))
        for name in ("rate_i", "rate_d", "rate_ff", "rate_k", "int_lim"):
            _all_nonneg(f"sitl.px4.{name}", getattr(self, name))
        _in_range("sitl.px4.yaw_weight", self.yaw_weight, 0.0, 1.0)
        _positive(self, "sitl.px4", "rate_hz", "attitude_hz")
        for name in ("dgyro_cutoff", "yaw_torque_cutoff"):
            if getattr(self, name) < 0:
                raise ConfigError(f"sitl.px4.{name} must be >= 0 Hz, 0 meaning no filter "
                                  f"(got {getattr(self, name)})")


@dataclass(frozen=True)
class Sitl:
    plant_dt: float = 0.001
    telemetry_hz: float = 100.0
    setpoint_timeout: float = 0.5
    accept_system_id: int = 0  # 0: commands and setpoints from any system id; else only this one
    lockstep_stall_timeout: float = 5.0  # s of wall time without a setpoint before a lockstep failsafe
    # The vehicle's realism (docs/sitl.md). "ideal": the paper's plant and attitude law, exact
    # telemetry. "realistic": every effect below at REALISTIC's value unless set explicitly.
    profile: str = "ideal"
    seed: int = 0                              # wind gusts and telemetry noise
    attitude_control: str = "paper"            # "paper" (attitude.* gains) or "px4" (sitl.px4)
    px4: Px4Attitude = field(default_factory=Px4Attitude)
    motor_tau: float = 0.0                     # s, first-order lag of thrust and torque
    mass_scale: float = 1.0                    # true mass / vehicle.m
    inertia_scale: float = 1.0                 # true inertia / vehicle.J
    thrust_scale: float = 1.0                  # thrust made per unit commanded
    rolling_resistance: float = 0.0            # rolling-resistance coefficient (force / normal load)
    wheel_drag: float = 0.0                    # N s/m, viscous drag of the wheels on the ground
    drag_area: float = 0.0                     # m^2, Cd * A of the body in the air stream
    air_density: float = 1.225                 # kg/m^3
    wind: Vec3 = (0.0, 0.0, 0.0)               # m/s, steady air velocity (world NWU)
    gust_std: Vec3 = (0.0, 0.0, 0.0)           # m/s, standard deviation of the gusts per axis
    gust_tau: float = 2.0                      # s, correlation time of the gusts (Ornstein-Uhlenbeck)
    position_noise: float = 0.0                # m, std of the telemetry position per axis
    velocity_noise: float = 0.0                # m/s
    attitude_noise: float = 0.0                # rad
    rate_noise: float = 0.0                    # rad/s
    telemetry_delay: float = 0.0               # s, age of the telemetry when it is sent


    def check(self):
        _positive(self, "sitl", "plant_dt", "telemetry_hz", "setpoint_timeout",
                  "lockstep_stall_timeout", "gust_tau", "air_density", "mass_scale",
                  "inertia_scale", "thrust_scale")
        _in_range("sitl.accept_system_id", self.accept_system_id, 0, 255)
        if self.plant_dt > 0.001:
            raise ConfigError(f"sitl.plant_dt must be <= 0.001 s (1 kHz or finer; got {self.plant_dt})")
        if self.profile not in PROFILES:
            raise ConfigError(f"sitl.profile must be \"ideal\" or \"realistic\" (got {self.profile!r})")
        if self.attitude_control not in ("paper", "px4"):
            raise ConfigError("sitl.attitude_control must be \"paper\" or \"px4\" "
                              f"(got {self.attitude_control!r})")
        if self.seed < 0:
            raise ConfigError(f"sitl.seed must be >= 0 (got {self.seed})")
        for name in ("motor_tau", "rolling_resistance", "wheel_drag", "drag_area", "position_noise",
                     "velocity_noise", "attitude_noise", "rate_noise"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"sitl.{name} must be >= 0 (got {getattr(self, name)})")
        _all_nonneg("sitl.gust_std", self.gust_std)
        _in_range("sitl.telemetry_delay", self.telemetry_delay, 0.0, 1.0)
        _in_range("sitl.rolling_resistance", self.rolling_resistance, 0.0, 1.0)
        self.px4.check()

    def resolved(self, given) -> "Sitl":
        """The profile's values for every effect key not in `given` (the keys set explicitly)."""
        values = PROFILES.get(self.profile)
        if not values:
            return self
        return dataclasses.replace(self, **{k: v for k, v in values.items() if k not in given})


# sitl.profile = "realistic": the value of each effect (docs/sitl.md gives the source of each).
REALISTIC = {
    "attitude_control": "px4",
    "motor_tau": 0.02,             # gz x500 motors: timeConstantUp 0.0125 s, Down 0.025 s
    "mass_scale": 1.1,             # a 10 % payload the config does not know about
    "inertia_scale": 1.15,
    "thrust_scale": 0.95,          # e.g. a sagging battery
    "rolling_resistance": 0.01,    # tyres on a hard floor: 0.01 .. 0.03 (0.02 stops the controller short)
    "wheel_drag": 0.1,             # N s/m
    "drag_area": 0.05,             # Cd ~ 1 x ~0.05 m^2 of frame, wheels and rotors
    "wind": (0.0, 1.0, 0.0),       # a light breeze from the side
    "gust_std": (0.3, 0.3, 0.15),
    "gust_tau": 2.0,
    "position_noise": 0.01,
    "velocity_noise": 0.03,
    "attitude_noise": 0.0087,      # 0.5 deg
    "rate_noise": 0.005,
    "telemetry_delay": 0.02,
}
PROFILES = {"ideal": {}, "realistic": REALISTIC}


@dataclass(frozen=True)
class Model:
    """What the companion assumes about the vehicle beyond [vehicle] and [attitude], as
    `twdrone identify` reports it."""
    thrust_scale: float = 1.0   # thrust the vehicle makes per unit commanded: it is sent f / thrust_scale
    delay_s: float = 0.0        # s from command to response beyond the measured telemetry age

    def check(self):
        _in_range("model.thrust_scale", self.thrust_scale, 0.2, 5.0)
        _in_range("model.delay_s", self.delay_s, 0.0, 0.5)


@dataclass(frozen=True)
class Link:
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

    def check(self):
        if self.configure_autopilot not in (True, False, "auto"):
            raise ConfigError(f"link.configure_autopilot must be true, false or \"auto\" "
                              f"(got {self.configure_autopilot!r})")
        _in_range("link.system_id", self.system_id, 1, 255)
        _in_range("link.component_id", self.component_id, 1, 255)
        if self.autopilot not in ("sitl", "px4", "ardupilot"):
            raise ConfigError(f"link.autopilot must be one of sitl, px4, ardupilot (got {self.autopilot!r})")
        if self.output not in ("attitude", "torque"):
            raise ConfigError(f"link.output must be \"attitude\" or \"torque\" (got {self.output!r})")
        _positive(self, "link", "telemetry_hz", "torque_rate_hz", "heartbeat_timeout",
                  "telemetry_timeout")


@dataclass(frozen=True)
class Log:
    dir: str = "runs/latest"
    queue_size: int = 4096
    flush_interval: float = 0.5
    chunk_size: int = 262144
    raw_mavlink: bool = True

    def check(self):
        _positive(self, "log", "queue_size", "chunk_size")
        _in_range("log.flush_interval", self.flush_interval, 0.01, 1.0)


EXPECTED_BEHAVIOURS = ("", "drive", "fly")


@dataclass(frozen=True)
class Expect:
    """What a scenario is for (config/scenarios/*.toml); benchmarks check it, the run ignores it.

    behaviour: "drive" (the ground path is open: at most EXPECT_DRIVE_MAX_FLIGHT_S in the air),
    "fly" (something must be flown over), or "" (no expectation).
    """
    behaviour: str = ""
    description: str = ""

    def check(self):
        if self.behaviour not in EXPECTED_BEHAVIOURS:
            raise ConfigError(f"expect.behaviour must be \"drive\", \"fly\" or \"\" "
                              f"(got {self.behaviour!r})")


@dataclass(frozen=True)
class Goals:
    """Goals sent at run time to the companion (SET_POSITION_TARGET_LOCAL_NED); see goals.py."""
    accept: bool = True
    max_distance: float = 20.0   # m, horizontal, from scenario.start
    max_altitude: float = 1.5    # m above the ground

    def check(self):
        _positive(self, "goals", "max_distance", "max_altitude")


@dataclass(frozen=True)
class Config:
    vehicle: Vehicle
    planner: Planner = field(default_factory=Planner)
    aux: Aux = field(default_factory=Aux)
    attitude: Attitude = field(default_factory=Attitude)
    scenario: Scenario = field(default_factory=Scenario)
    sitl: Sitl = field(default_factory=Sitl)
    link: Link = field(default_factory=Link)
    model: Model = field(default_factory=Model)
    log: Log = field(default_factory=Log)
    expect: Expect = field(default_factory=Expect)
    goals: Goals = field(default_factory=Goals)

    def check(self):
        for f in dataclasses.fields(self):
            getattr(self, f.name).check()

    def to_dict(self) -> dict:
        """The resolved config as plain TOML-style data (``lambda_`` written as ``lambda``)."""
        return _to_plain(self)

    def replace(self, **sections) -> "Config":
        return dataclasses.replace(self, **sections)


# TOML keys that are not Python identifiers.
_KEY_TO_FIELD = {"lambda": "lambda_"}
_FIELD_TO_KEY = {v: k for k, v in _KEY_TO_FIELD.items()}


def bundled_configs() -> list[str]:
    """Names of the bundled configs (``paper``, ``paper_literal``, ``scenarios/<name>``, ...)."""
    return sorted(p.relative_to(CONFIG_DIR).with_suffix("").as_posix() for p in CONFIG_DIR.rglob("*.toml"))


def resolve_config(value: str | Path | None) -> Path:
    """The config file a ``--config`` value means, as an absolute path.

    A path to an existing file (relative to the working directory) wins; otherwise the name of a
    bundled config: ``paper_literal``, ``scenarios/NAME`` or just ``NAME`` (with or without
    ``.toml``). None is the default, the bundled ``paper.toml``.
    """
    if value is None or value == "":
        return DEFAULT_CONFIG
    path = Path(value).expanduser()
    if path.is_file():
        return path.resolve()
    name = Path(value).as_posix().removesuffix(".toml")
    for candidate in (CONFIG_DIR / f"{name}.toml", CONFIG_DIR / "scenarios" / f"{name}.toml"):
        if candidate.is_file():
            return candidate
    raise ConfigError(f"config file not found: {path.resolve()} (nor a bundled config of that "
                      f"name; bundled: {', '.join(bundled_configs())})")


def load_config(path: str | Path | None = None, overrides: typing.Iterable[str] = ()) -> Config:
    """Load a TOML config (a path or a bundled name, see resolve_config), apply ``key.path=value``
    overrides, build and validate it."""
    data = read_config_data(resolve_config(path))
    for item in overrides:
        apply_override(data, item)
    return config_from_dict(data)


MAX_EXTENDS_DEPTH = 8


def read_config_data(path: Path, depth: int = 0) -> dict:
    """A config file's tables; `extends = "FILE"` (relative to this file) names a base config
    whose tables this file's override key by key (a list, e.g. scenario.obstacles, is replaced
    whole)."""
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: extends must be a file name (got {base!r})")
    if depth >= MAX_EXTENDS_DEPTH:
        raise ConfigError(f"{path}: extends nests deeper than {MAX_EXTENDS_DEPTH} (a cycle?)")
    return _merge(read_config_data(path.parent / base, depth + 1), data)


def _merge(base: dict, top: dict) -> dict:
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def config_from_dict(data: dict) -> Config:
    cfg = _build(Config, data, "")
    sitl_given = data.get("sitl", {})
    cfg = cfg.replace(sitl=cfg.sitl.resolved(sitl_given if isinstance(sitl_given, dict) else {}))
    cfg.check()
    return cfg


def apply_override(data: dict, item: str) -> None:
    """Apply one ``a.b=value`` override in place; the value is parsed as TOML, else as a string."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set expects key=value (got {item!r})")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {key}: {part} is not a section")
    node[parts[-1]] = value


def _build(cls, data, prefix):
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a table (got {data!r})")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        name = _KEY_TO_FIELD.get(key, key)
        dotted = f"{prefix}{key}"
        if name not in names:
            allowed = ", ".join(sorted(_FIELD_TO_KEY.get(n, n) for n in names))
            raise ConfigError(f"unknown key {dotted!r} (allowed here: {allowed})")
        kwargs[name] = _coerce(hints[name], value, dotted)
    for f in dataclasses.fields(cls):
        if f.name not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"missing key {prefix + _FIELD_TO_KEY.get(f.name, f.name)!r}")
    return cls(**kwargs)


def _coerce(hint, value, key):
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, key + ".")
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise ConfigError(f"{key} must be a list (got {type(value).__name__})")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key} must have {len(args)} elements (got {len(value)})")
        return tuple(_coerce(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if hint == (bool | str):
        if not isinstance(value, (bool, str)):
            raise ConfigError(f"{key} must be true, false or a string (got {value!r})")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false (got {value!r})")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer (got {value!r})")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number (got {value!r})")
        if not math.isfinite(value):
            raise ConfigError(f"{key} must be finite (got {value!r})")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string (got {value!r})")
        return value
    raise TypeError(f"unsupported config type {hint} for {key}")


def _to_plain(obj):
    if dataclasses.is_dataclass(obj):
        return {_FIELD_TO_KEY.get(f.name, f.name): _to_plain(getattr(obj, f.name))
                for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [_to_plain(v) for v in obj]
    return obj


def _positive(section, prefix, *names):
    for name in names:
        value = getattr(section, name)
        if not value > 0:
            raise ConfigError(f"{prefix}.{_FIELD_TO_KEY.get(name, name)} must be > 0 (got {value})")


def _all_positive(key, values):
    for i, v in enumerate(values):
        if not v > 0:
            raise ConfigError(f"{key}[{i}] must be > 0 (got {v})")


def _all_nonneg(key, values):
    for i, v in enumerate(values):
        if not v >= 0:
            raise ConfigError(f"{key}[{i}] must be >= 0 (got {v})")


def _in_range(key, value, lo, hi):
    if not lo <= value <= hi:
        raise ConfigError(f"{key} must be in [{lo}, {hi}] (got {value})")


def add_config_arguments(parser) -> None:
    """``--config`` and ``--set`` on an argparse parser (every command that takes a config)."""
    parser.add_argument("--config", default=None,
                        help="TOML config: a path, or the name of a bundled one (paper_literal, "
                             "scenarios/NAME); default: the bundled paper.toml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value by dotted path, e.g. planner.k_aux=0 (repeatable)")
