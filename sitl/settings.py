"""The SITL's config sections: [sitl] (the bundled vehicle's realism, docs/sitl.md), [sitl.px4]
(PX4's attitude cascade), [sitl.battery] and [[sitl.faults]], with the "realistic" profile's values.

Part of the config the companion loads (settings.Config.sitl); read by the SITL only. The core
config does not import this module: it registers SitlConfig as the [sitl] section at its end
(settings.register_section), imported by name when a Config first needs it (settings.py says why).
"""
from __future__ import annotations

import dataclasses
import ipaddress
from dataclasses import dataclass, field

from twdrone_mav.model.depth_wire import MAX_PIXELS
from twdrone_mav.settings import register_section
from .rangefinder import RangefinderConfig
from .world import WorldObstacle, companion_view
from twdrone_mav.settings_loader import ConfigError, Vec3, all_nonneg, all_positive, in_range, nonneg, positive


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
            all_positive(f"sitl.px4.{name}", getattr(self, name))
        for name in ("rate_i", "rate_d", "rate_ff", "rate_k", "int_lim"):
            all_nonneg(f"sitl.px4.{name}", getattr(self, name))
        in_range("sitl.px4.yaw_weight", self.yaw_weight, 0.0, 1.0)
        positive(self, "sitl.px4", "rate_hz", "attitude_hz")
        for name in ("dgyro_cutoff", "yaw_torque_cutoff"):
            if getattr(self, name) < 0:
                raise ConfigError(f"sitl.px4.{name} must be >= 0 Hz, 0 meaning no filter "
                                  f"(got {getattr(self, name)})")


@dataclass(frozen=True)
class BatteryConfig:
    """The [sitl.battery] section: the SITL's battery (sitl/battery.py's Battery); it reports over
    MAVLink, it never changes the plant. Defaults: a 3S 2200 mAh LiPo and four 5-inch rotors."""
    enabled: bool = True
    capacity_ah: float = 2.2
    cells: int = 3
    r_internal_ohm: float = 0.03       # the pack's, ohm
    figure_of_merit: float = 0.6       # rotor's ideal / actual power
    rotor_radius_m: float = 0.0635     # 5-inch propellers
    rotor_count: int = 4
    avionics_w: float = 5.0            # autopilot, companion, radios
    initial_soc: float = 1.0           # state of charge at start, 0..1

    def check(self):
        positive(self, "sitl.battery", "capacity_ah", "figure_of_merit", "rotor_radius_m")
        in_range("sitl.battery.cells", self.cells, 1, 14)
        in_range("sitl.battery.rotor_count", self.rotor_count, 1, 16)
        in_range("sitl.battery.figure_of_merit", self.figure_of_merit, 0.05, 1.0)
        in_range("sitl.battery.initial_soc", self.initial_soc, 0.0, 1.0)
        nonneg(self, "sitl.battery", "r_internal_ohm", "avionics_w")


# [[sitl.faults]] (sitl/faults.py): what each kind is and which keys it takes besides at and kind
FAULT_KEYS = {
    "mode": ("mode",),                              # a pilot's mode switch (PX4's name, e.g. "Hold")
    "rc_kill": ("duration",),                       # the RC kill switch: motors off (0: for good)
    "battery_sag": ("volts", "remaining", "duration"),
    "telemetry_freeze": ("duration",),              # the state messages stop for duration s
    "telemetry_flap": ("duration", "period", "duty"),
    "estimator_bad": ("duration",),                 # SYS_STATUS: AHRS / position estimate unhealthy
    "disarm": (),                                   # a pilot's disarm (refused in the air)
    "link_cut": ("duration",),                      # every link dead both ways for duration s
}
FAULT_MODES = ("Manual", "Offboard", "Hold", "Takeoff", "Land", "Return")   # sitl/modes.py's names
# sitl.autopilot = "ardupilot": ArduCopter's names of the modes the SITL flies (sitl/ardupilot.py)
FAULT_MODES_ARDUPILOT = ("STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE",
                         "GUIDED_NOGPS")
# sitl.autopilot: whose MAVLink personality the SITL has -> the names of its modes for a `mode` fault
AUTOPILOT_MODES = {"px4": FAULT_MODES, "ardupilot": FAULT_MODES_ARDUPILOT}
AUTOPILOTS = tuple(AUTOPILOT_MODES)
DATAFLASH_AUTOPILOTS = ("ardupilot",)   # the personalities that write a DataFlash log
REALTIME_FAULTS = ("telemetry_freeze", "telemetry_flap", "link_cut")


@dataclass(frozen=True)
class Fault:
    """One timed fault; `at` and `duration` are vehicle (sim) time, s, `at` counted from the
    SITL's start (sim time 0) or, since = "arming", from the vehicle's first arming (in real time
    the start is whenever the SITL was launched). Keys a kind does not take keep their defaults
    (FAULT_KEYS)."""
    at: float
    kind: str
    since: str = "start"        # "start" | "arming"
    duration: float = 0.0       # s; 0: for good (rc_kill, estimator_bad, battery_sag's volts)
    mode: str = ""
    volts: float = 0.0          # V the pack's open-circuit voltage drops by
    remaining: float = -1.0     # the state of charge drops to this fraction (-1: not)
    period: float = 0.0         # s, telemetry_flap: one on-off cycle
    duty: float = 0.0           # telemetry_flap: the fraction of each period telemetry flows

    def check(self, key):
        if self.kind not in FAULT_KEYS:
            raise ConfigError(f"{key}.kind must be one of {', '.join(FAULT_KEYS)} (got {self.kind!r})")
        if not self.at >= 0:
            raise ConfigError(f"{key}.at must be >= 0 s of vehicle time (got {self.at})")
        if self.since not in ("start", "arming"):
            raise ConfigError(f"{key}.since must be \"start\" or \"arming\" (got {self.since!r})")
        if not self.duration >= 0:
            raise ConfigError(f"{key}.duration must be >= 0 s, 0 meaning for good (got {self.duration})")
        defaults = Fault(0.0, self.kind)
        for name in ("duration", "mode", "volts", "remaining", "period", "duty"):
            if name not in FAULT_KEYS[self.kind] and getattr(self, name) != getattr(defaults, name):
                raise ConfigError(f"{key}.{name} does not apply to kind {self.kind!r} (it takes: "
                                  f"{', '.join(('at', 'kind', 'since') + FAULT_KEYS[self.kind])})")
        getattr(self, f"_check_{self.kind}", lambda key: None)(key)

    def _check_mode(self, key):
        if self.mode not in FAULT_MODES + FAULT_MODES_ARDUPILOT:
            raise ConfigError(f"{key}.mode must be a mode the SITL flies: {', '.join(FAULT_MODES)} "
                              f"(sitl.autopilot = \"px4\"), {', '.join(FAULT_MODES_ARDUPILOT)} "
                              f"(\"ardupilot\") (got {self.mode!r}; PX4's Position, Altitude, ... "
                              f"need an RC)")

    def _check_battery_sag(self, key):
        if not self.volts >= 0:
            raise ConfigError(f"{key}.volts must be >= 0 V (got {self.volts})")
        if self.remaining != -1.0:
            in_range(f"{key}.remaining", self.remaining, 0.0, 1.0)
        if self.volts == 0 and self.remaining == -1.0:
            raise ConfigError(f"{key}: battery_sag needs volts (V) or remaining (0..1)")
        if self.duration > 0 and self.remaining != -1.0:
            raise ConfigError(f"{key}: remaining is charge lost for good; duration applies to volts only")

    def _check_telemetry_freeze(self, key):
        if not self.duration > 0:
            raise ConfigError(f"{key}.duration must be > 0 s for {self.kind} (got {self.duration})")

    def _check_link_cut(self, key):
        self._check_telemetry_freeze(key)

    def _check_telemetry_flap(self, key):
        self._check_telemetry_freeze(key)
        if not self.period > 0:
            raise ConfigError(f"{key}.period must be > 0 s (got {self.period})")
        if not 0 < self.duty < 1:
            raise ConfigError(f"{key}.duty must be in (0, 1): the fraction of each period "
                              f"telemetry flows (got {self.duty})")


@dataclass(frozen=True)
class RangeRingConfig:
    """[sitl.range_ring]: a 360-degree 2-D lidar on the body, in its x-y plane (it tilts with
    the body), sent as OBSTACLE_DISTANCE (sitl/sensors.py). Off in the ideal profile."""
    enabled: bool = False
    sectors: int = 72            # over 360 degrees, clockwise from forward (at most 72)
    rays_per_sector: int = 5     # rays across a sector, the nearest sent (a 1-degree scan, binned)
    rate_hz: float = 10.0        # frames per second of vehicle time
    min_range: float = 0.2       # m
    max_range: float = 12.0      # m: farther is "nothing within range"
    height: float = 0.1          # m above the CoG along the body z
    noise: float = 0.0           # range noise std, per m of range
    dropout: float = 0.0         # fraction of sectors that return nothing in a frame

    def check(self):
        in_range("sitl.range_ring.sectors", self.sectors, 4, 72)
        in_range("sitl.range_ring.rays_per_sector", self.rays_per_sector, 1, 64)
        positive(self, "sitl.range_ring", "rate_hz", "min_range", "max_range")
        if not self.max_range > self.min_range:
            raise ConfigError(f"sitl.range_ring.max_range ({self.max_range:g}) must be above "
                              f"min_range ({self.min_range:g})")
        in_range("sitl.range_ring.max_range", self.max_range, 0.1, 600.0)   # uint16 cm
        in_range("sitl.range_ring.noise", self.noise, 0.0, 0.5)
        in_range("sitl.range_ring.dropout", self.dropout, 0.0, 1.0)


@dataclass(frozen=True)
class DepthCameraConfig:
    """[sitl.depth_camera]: a forward depth camera on the body, RealSense D435-like by default
    (87 x 58 deg, 0.2-6 m, 15 Hz), ray cast at width x height pixels (sitl/sensors.py); off by
    default. Served as a MAVLink vehicle, each frame goes as one UDP datagram to address:port
    (port 0: not sent; model/depth_wire.py), where the companion's [sensing.depth] listens."""
    enabled: bool = False
    width: int = 32              # pixels (rays) across
    height: int = 24
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    rate_hz: float = 15.0
    min_range: float = 0.2       # m
    max_range: float = 6.0       # m: farther gives no return
    mount: Vec3 = (0.1, 0.0, 0.05)   # m, body FLU
    tilt_deg: float = 0.0        # down from the body's x
    noise: float = 0.005         # range std per m^2 of range (a stereo camera's grows as r^2)
    dropout: float = 0.0         # fraction of pixels without a return
    address: str = "127.0.0.1"   # where its frames go (the companion's sensing.depth.address)
    port: int = 14600            # UDP; 0: not sent (`twdrone sim` sets its companion's)

    def check(self):
        in_range("sitl.depth_camera.width", self.width, 2, 640)
        in_range("sitl.depth_camera.height", self.height, 2, 480)
        in_range("sitl.depth_camera.hfov_deg", self.hfov_deg, 1.0, 170.0)
        in_range("sitl.depth_camera.vfov_deg", self.vfov_deg, 1.0, 170.0)
        positive(self, "sitl.depth_camera", "rate_hz", "min_range", "max_range")
        if not self.max_range > self.min_range:
            raise ConfigError(f"sitl.depth_camera.max_range ({self.max_range:g}) must be above "
                              f"min_range ({self.min_range:g})")
        in_range("sitl.depth_camera.tilt_deg", self.tilt_deg, -90.0, 90.0)
        in_range("sitl.depth_camera.noise", self.noise, 0.0, 0.5)
        in_range("sitl.depth_camera.dropout", self.dropout, 0.0, 1.0)
        in_range("sitl.depth_camera.max_range", self.max_range, 0.1, 65.0)   # uint16 mm on the wire
        in_range("sitl.depth_camera.port", self.port, 0, 65535)
        try:
            ipaddress.IPv4Address(self.address)
        except ValueError:
            raise ConfigError(f"sitl.depth_camera.address must be an IPv4 address such as "
                              f"127.0.0.1 (got {self.address!r})") from None
        if self.port and self.width * self.height > MAX_PIXELS:
            raise ConfigError(f"sitl.depth_camera: {self.width} x {self.height} pixels do not fit "
                              f"one UDP datagram (at most {MAX_PIXELS}; or port = 0)")


@dataclass(frozen=True)
class SitlConfig:
    """The [sitl] section: the bundled SITL's loop rates, link, realism (profile) and faults."""
    plant_dt: float = 0.001
    telemetry_hz: float = 100.0
    setpoint_timeout: float = 0.5
    # whose MAVLink personality the vehicle has: "px4" (PX4 1.14, sitl/modes.py ...) or
    # "ardupilot" (ArduCopter 4.5: its modes, parameters, wording and streams, sitl/ardupilot.py)
    autopilot: str = "px4"
    accept_system_id: int = 0  # 0: commands and setpoints from any system id; else only this one
    dataflash: bool | str = False   # ArduPilot's .bin log: true (sitl.bin beside --truth), a path, false
    lockstep_stall_timeout: float = 5.0  # s of wall time without a setpoint before a lockstep failsafe
    sim_nice: bool = False     # `twdrone sim --realtime`: the SITL at planner.realtime_nice (false: at 0)
    # The vehicle's realism (docs/sitl.md). "ideal": the paper's plant and attitude law, exact
    # telemetry. "realistic": every effect below at REALISTIC's value unless set explicitly.
    profile: str = "ideal"
    seed: int = 0                              # wind gusts and telemetry noise
    plant: str = "paper"                       # "paper" (sitl/plant.py) or "mujoco" (the [mujoco] extra)
    attitude_control: str = "paper"            # "paper" (attitude.* gains) or "px4" (sitl.px4)
    px4: Px4Attitude = field(default_factory=Px4Attitude)
    battery: BatteryConfig = field(default_factory=BatteryConfig)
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
    faults: tuple[Fault, ...] = ()             # [[sitl.faults]]: timed faults (sitl/faults.py)
    # the world (sitl/world.py): obstacles the companion is not told about, which may move; true:
    # the scenario's obstacles are the world's and the companion is told none
    world: tuple[WorldObstacle, ...] = ()
    hide_scenario_obstacles: bool = False
    range_ring: RangeRingConfig = field(default_factory=RangeRingConfig)
    depth_camera: DepthCameraConfig = field(default_factory=DepthCameraConfig)
    rangefinder: RangefinderConfig = field(default_factory=RangefinderConfig)   # sitl/rangefinder.py

    def check(self):
        positive(self, "sitl", "plant_dt", "telemetry_hz", "setpoint_timeout",
                  "lockstep_stall_timeout", "gust_tau", "air_density", "mass_scale",
                  "inertia_scale", "thrust_scale")
        in_range("sitl.accept_system_id", self.accept_system_id, 0, 255)
        if self.plant_dt > 0.001:
            raise ConfigError(f"sitl.plant_dt must be <= 0.001 s (1 kHz or finer; got {self.plant_dt})")
        if self.autopilot not in AUTOPILOTS:
            raise ConfigError(f"sitl.autopilot must be \"px4\" or \"ardupilot\" (the personality "
                              f"the bundled SITL plays; got {self.autopilot!r})")
        if self.dataflash is not False and self.autopilot not in DATAFLASH_AUTOPILOTS:
            raise ConfigError(f"sitl.dataflash: a DataFlash log is ArduPilot's; it needs "
                              f"sitl.autopilot = \"ardupilot\" (got {self.autopilot!r})")
        if isinstance(self.dataflash, str) and not self.dataflash.lower().endswith(".bin"):
            raise ConfigError(f"sitl.dataflash must be false, true or a path ending in .bin (got "
                              f"{self.dataflash!r})")
        if self.profile not in PROFILES:
            raise ConfigError(f"sitl.profile must be \"ideal\" or \"realistic\" (got {self.profile!r})")
        if self.attitude_control not in ("paper", "px4"):
            raise ConfigError("sitl.attitude_control must be \"paper\" or \"px4\" "
                              f"(got {self.attitude_control!r})")
        if self.plant not in PLANTS:
            raise ConfigError(f"sitl.plant must be \"paper\" or \"mujoco\" (got {self.plant!r})")
        if self.seed < 0:
            raise ConfigError(f"sitl.seed must be >= 0 (got {self.seed})")
        for name in ("motor_tau", "rolling_resistance", "wheel_drag", "drag_area", "position_noise",
                     "velocity_noise", "attitude_noise", "rate_noise"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"sitl.{name} must be >= 0 (got {getattr(self, name)})")
        all_nonneg("sitl.gust_std", self.gust_std)
        in_range("sitl.telemetry_delay", self.telemetry_delay, 0.0, 1.0)
        in_range("sitl.rolling_resistance", self.rolling_resistance, 0.0, 1.0)
        self.px4.check()
        self.battery.check()
        for sensor in (self.range_ring, self.depth_camera, self.rangefinder):
            sensor.check()
        for i, fault in enumerate(self.faults):
            fault.check(f"sitl.faults[{i}]")
            names = AUTOPILOT_MODES[self.autopilot]
            if fault.kind == "mode" and fault.mode not in names:
                raise ConfigError(f"sitl.faults[{i}].mode: {fault.mode!r} is not a mode of "
                                  f"sitl.autopilot = \"{self.autopilot}\" ({', '.join(names)})")
            if fault.kind == "battery_sag" and not self.battery.enabled:
                raise ConfigError(f"sitl.faults[{i}]: battery_sag needs sitl.battery.enabled = true")
        for i, ob in enumerate(self.world):
            ob.check(f"sitl.world[{i}]")
            if ob.moves and self.plant != "paper":
                raise ConfigError(f"sitl.world[{i}] moves: moving obstacles need sitl.plant = "
                                  f"\"paper\" (the MuJoCo model's bodies are fixed)")

    def check_with(self, cfg):
        """The scenario's start and goal outside the world's fixed obstacles, inflated as the
        planner would (a hidden obstacle is still there: a goal inside it cannot be reached)."""
        fixed = [(i, ob.shape()) for i, ob in enumerate(self.world) if not ob.moves]
        if not fixed:
            return
        from twdrone_mav.model.obstacles import clearance, pack_obstacles   # numba: only then
        v = cfg.vehicle
        rows = pack_obstacles([ob for _, ob in fixed], v.d, v.l, cfg.planner.obstacle_margin)
        for name in ("start", "goal"):
            p = [float(c) for c in getattr(cfg.scenario, name)]
            for (i, _), row in zip(fixed, rows):
                if (c := clearance(p[0], p[1], p[2], row)) < 0.0:
                    raise ConfigError(f"scenario.{name} = {p} lies inside sitl.world[{i}] ({-c:.3f} m "
                                      f"inside it, inflated as the planner would); move the {name} "
                                      f"or the obstacle")

    def companion_view(self, cfg):
        """The config as the companion sees it (settings.config_from_dict): sitl/world.py."""
        return companion_view(cfg)

    def resolved(self, given) -> "SitlConfig":
        """The profile's values for every effect key not in `given` (the keys set explicitly)."""
        values = PROFILES.get(self.profile)
        if not values:
            return self
        out = dataclasses.replace(self, **{k: v for k, v in values.items()
                                           if k not in given and k not in SECTIONS})
        # a profile's sub-section values apply key by key too ([sitl.battery])
        for section in SECTIONS:
            sub_given = given.get(section, {}) if isinstance(given.get(section), dict) else {}
            sub_values = {k: v for k, v in values.get(section, {}).items() if k not in sub_given}
            if sub_values:
                out = dataclasses.replace(out, **{
                    section: dataclasses.replace(getattr(out, section), **sub_values)})
        return out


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
    # a pack some cycles old: more internal resistance, not quite full at take-off
    "battery": {"r_internal_ohm": 0.05, "initial_soc": 0.95},
    # a 2-D lidar (RPLIDAR A2-like: 1 % range noise, a few sectors lost per scan)
    "range_ring": {"enabled": True, "noise": 0.01, "dropout": 0.02},
}
PLANTS = ("paper", "mujoco")
SECTIONS = ("battery", "range_ring")   # sub-sections a profile sets key by key
PROFILES = {"ideal": {}, "realistic": REALISTIC}

register_section("sitl", SitlConfig)
