import pytest

from twdrone_mav.settings import ConfigError, DEFAULT_CONFIG, load_config


def test_paper_config_has_the_papers_values(cfg):
    assert cfg.vehicle.m == 0.938 and cfg.vehicle.J == (0.00933, 0.00285, 0.01130)
    assert cfg.planner.K == 1500 and cfg.planner.k_aux == 300 and cfg.planner.lambda_ == 10.0
    assert cfg.planner.sigma == (2.25, 0.03, 0.03, 0.03)
    assert len(cfg.scenario.obstacles) == 3
    assert cfg.scenario.goal == (3.0, 0.5, 0.0)


@pytest.mark.parametrize("override, key", [
    ("vehicle.m=-1", "vehicle.m"),
    ("planner.k_aux=2000", "planner.k_aux"),
    ("planner.K=1.5", "planner.K"),
    ("planner.bogus=1", "planner.bogus"),
    ("vehicle.J=[1, 2]", "vehicle.J"),
    ('link.output="thrust"', "link.output"),
    ("scenario.obstacles=[{center=[0,0,0], axis=[0,0,1], radius=0}]", "scenario.obstacles[0].radius"),
    ("sitl.plant_dt=0.01", "sitl.plant_dt"),
    ("planner.lambda=0", "planner.lambda"),
])
def test_bad_values_name_the_key(override, key):
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_config(None, [override])


def test_overrides_apply():
    cfg = load_config(None, ["planner.k_aux=0", "planner.lambda=5", 'link.output="torque"', "link.output=torque"])
    assert cfg.planner.k_aux == 0 and cfg.planner.lambda_ == 5.0 and cfg.link.output == "torque"


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\nm = 1")
    with pytest.raises(ConfigError, match="TOML"):
        load_config(bad)


def test_round_trip_to_dict(cfg, tmp_path):
    import tomllib
    from twdrone_mav.settings import config_from_dict
    assert config_from_dict(cfg.to_dict()) == cfg
    assert "lambda" in cfg.to_dict()["planner"]
    assert tomllib.loads(DEFAULT_CONFIG.read_text())["planner"]["lambda"] == cfg.planner.lambda_


@pytest.mark.parametrize("override, message", [
    # vehicle
    ("vehicle.d=0", "vehicle.d must be > 0"), ("vehicle.l=-0.1", "vehicle.l must be > 0"),
    ("vehicle.g=0", "vehicle.g must be > 0"), ("vehicle.thrust_max=0", "vehicle.thrust_max must be > 0"),
    ("vehicle.J=[1, 0, 1]", r"vehicle.J\[1\] must be > 0"),
    ("vehicle.torque_max=[0.5, 0.5, -1]", r"vehicle.torque_max\[2\] must be > 0"),
    ("vehicle.e=1.5", r"vehicle.e must be in \[0.0, 1.0\]"), ("vehicle.alpha=0.5", "vehicle.alpha must be >= 1"),
    # planner
    ("planner.K=0", "planner.K must be > 0"), ("planner.horizon=0", "planner.horizon must be > 0"),
    ("planner.dt=0", "planner.dt must be > 0"), ("planner.thrust_max=0", "planner.thrust_max must be > 0"),
    ("planner.k_aux=-1", r"planner.k_aux must be in \[0, planner.K = 1500\]"),
    ("planner.sigma=[0, 0.03, 0.03, 0.03]", r"planner.sigma\[0\] must be > 0"),
    ("planner.w_xi=[1, -1, 1]", r"planner.w_xi\[1\] must be >= 0"),
    ("planner.w_xi_dot_term=[1, 1, -1]", r"planner.w_xi_dot_term\[2\] must be >= 0"),
    ("planner.w_u=[1, 1, 1, -1]", r"planner.w_u\[3\] must be >= 0"),
    ("planner.w_obs=-1", "planner.w_obs must be >= 0"),
    ("planner.thrust_min=20", r"planner.thrust_min must be in \[0, planner.thrust_max\)"),
    ("planner.angle_max=1.6", "planner.angle_max must be < pi/2"),
    ("planner.yaw_step_max=0", "planner.yaw_step_max must be > 0"),
    ("planner.yaw_step_max=2", "planner.yaw_step_max must be < pi/2"),
    ("planner.seed=-1", "planner.seed must be >= 0"),
    ("planner.threads=-1", "planner.threads must be >= 0"),
    ("planner.realtime_threads=-1", "planner.realtime_threads must be >= 0"),
    ('planner.precision="float16"', "planner.precision must be one of float64, float32"),
    ("planner.obstacle_margin=1.0", r"planner.obstacle_margin must be in \[0, 1\) m"),
    ('planner.attitude_model="exact"', 'planner.attitude_model must be "second_order" or "instant"'),
    ("planner.noise_pool=100", "planner.noise_pool must hold at least"),
    # aux, attitude
    ("aux.k_xi=[-1, 1, 1]", r"aux.k_xi\[0\] must be >= 0"), ("aux.k_xi_dot=[1, -1, 1]", r"aux.k_xi_dot\[1\]"),
    ("attitude.k_eta=[0, 1, 1]", r"attitude.k_eta\[0\] must be > 0"),
    ("attitude.k_eta_dot=[1, 1, 0]", r"attitude.k_eta_dot\[2\] must be > 0"),
    ("attitude.rate_hz=0", "attitude.rate_hz must be > 0"),
    # scenario and obstacles
    ("scenario.accel=0", "scenario.accel must be > 0"), ("scenario.vmax=0", "scenario.vmax must be > 0"),
    ("scenario.duration=0", "scenario.duration must be > 0"),
    ('scenario.obstacles=[{center=[0,0,0], axis=[0,0,1], radius=0.1, type="box"}]',
     r'scenario.obstacles\[0\].axis is not a key of a box'),
    ('scenario.obstacles=[{center=[0,0,0], radius=0.1, type="cone"}]',
     r'scenario.obstacles\[0\].type must be one of'),
    ("scenario.obstacles=[{center=[0,0,0], axis=[0,0,1], radius=0.1, length=-1}]",
     r"scenario.obstacles\[0\].length must be >= 0"),
    ("scenario.obstacles=[{center=[0,0,0], axis=[0,0,0], radius=0.1}]",
     r"scenario.obstacles\[0\].axis must be a non-zero vector"),
    ("scenario.obstacles=[1]", r"scenario.obstacles\[0\] must be a table"),
    ("scenario.obstacles=[{axis=[0,0,1], radius=0.1}]", r"missing key 'scenario.obstacles\[0\].center'"),
    # sitl, link, log
    ("sitl.telemetry_hz=0", "sitl.telemetry_hz must be > 0"),
    ("sitl.setpoint_timeout=0", "sitl.setpoint_timeout must be > 0"),
    ("sitl.accept_system_id=256", r"sitl.accept_system_id must be in \[0, 255\]"),
    ("link.system_id=0", r"link.system_id must be in \[1, 255\]"),
    ("link.component_id=256", r"link.component_id must be in \[1, 255\]"),
    ('link.autopilot="apm"', "link.autopilot must be one of sitl, px4, ardupilot"),
    ("link.telemetry_hz=0", "link.telemetry_hz must be > 0"),
    ("link.torque_rate_hz=0", "link.torque_rate_hz must be > 0"),
    ("link.heartbeat_timeout=0", "link.heartbeat_timeout must be > 0"),
    ("link.telemetry_timeout=-1", "link.telemetry_timeout must be > 0"),
    ('link.on_takeover="land"', 'link.on_takeover must be "exit" or "wait"'),
    ("link.bad_window_s=0", "link.bad_window_s must be > 0"),
    ("link.bad_fraction=0", r"link.bad_fraction must be in \[0.01, 1.0\]"),
    ("planner.max_consecutive_overruns=0", "planner.max_consecutive_overruns must be > 0"),
    # the paper's posts: obstacles[1] stands at (0.6, 0.15), 0.294 m around it inflated
    ("scenario.goal=[0.6, 0.0, 0.0]",
     r"scenario.goal = \[0.6, 0.0, 0.0\] lies inside scenario.obstacles\[1\] \(0.144 m inside it"),
    ("scenario.start=[1.6, 0.3, 0.0]", r"scenario.start = \[1.6, 0.3, 0.0\] lies inside scenario.obstacles\[2\]"),
    ("log.queue_size=0", "log.queue_size must be > 0"), ("log.chunk_size=0", "log.chunk_size must be > 0"),
    ("log.flush_interval=2", r"log.flush_interval must be in \[0.01, 1.0\]"),
    # types
    ("planner.K=true", "planner.K must be an integer"), ('vehicle.m="heavy"', "vehicle.m must be a number"),
    ("vehicle.m=true", "vehicle.m must be a number"), ("vehicle.m=nan", "vehicle.m must be finite"),
    ("vehicle.m=inf", "vehicle.m must be finite"),
    ("link.latency_compensation=1", "link.latency_compensation must be true or false"),
    ("link.connection=5", "link.connection must be a string"),
    ("vehicle.J=5", "vehicle.J must be a list"), ("scenario.obstacles=5", "scenario.obstacles must be a list"),
    ("planner=3", "planner must be a table"),
    ("bogus.x=1", r"unknown key 'bogus' \(allowed here: attitude, aux, .*planner, safety, scenario, sensing, sitl, vehicle\)"),
    ("--set", r"--set expects key=value"), ("=1", r"--set expects key=value"),
    ("vehicle.m.x=1", "--set vehicle.m.x: m is not a section"),
])
def test_every_validation_names_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(None, [override])


def test_a_missing_required_key_is_named(tmp_path):
    text = DEFAULT_CONFIG.read_text()
    path = tmp_path / "no_mass.toml"
    path.write_text("\n".join(line for line in text.splitlines() if not line.startswith("m =")))
    with pytest.raises(ConfigError, match="missing key 'vehicle.m'"):
        load_config(path)


def test_the_boundaries_themselves_are_allowed():
    cfg = load_config(None, ["vehicle.e=0", "vehicle.e=1", "vehicle.alpha=1", "planner.k_aux=1500",
                             "planner.seed=0", "planner.threads=0", "planner.obstacle_margin=0",
                             "sitl.accept_system_id=255", "link.system_id=255", "log.flush_interval=1",
                             "planner.w_obs=0", 'planner.attitude_model="instant"'])
    assert cfg.vehicle.e == 1.0 and cfg.planner.k_aux == 1500 and cfg.log.flush_interval == 1.0


def test_the_cli_turns_a_config_error_into_one_line_and_exit_1(capsys):
    from twdrone_mav.cli import main
    assert main(["sim", "--set", "vehicle.m=-1", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.strip() == "ConfigError: vehicle.m must be > 0 (got -1.0)"


def test_a_start_or_goal_just_outside_the_inflated_obstacle_is_allowed():
    cfg = load_config(None)
    pad = 0.5 * (cfg.vehicle.d ** 2 + cfg.vehicle.l ** 2) ** 0.5 + cfg.planner.obstacle_margin
    edge = 0.15 - (0.05 + pad)   # obstacles[1]: a post of radius 0.05 at (0.6, 0.15)
    load_config(None, [f"scenario.goal=[0.6, {edge - 1e-6}, 0.0]"])
    with pytest.raises(ConfigError, match=r"scenario.goal .* inside scenario.obstacles\[1\]"):
        load_config(None, [f"scenario.goal=[0.6, {edge + 1e-6}, 0.0]"])


# -- the SITL's sections register themselves; ConfigError in the error tree ----------------------

def test_load_config_needs_no_sitl_import_first_and_gets_the_sitls_sections():
    """In a fresh interpreter: importing settings imports no sitl module; the first config
    loaded (or defaulted) imports the provider, which registers [sitl] (settings.SECTION_PROVIDERS)."""
    import subprocess
    import sys
    code = ("import sys\n"
            "from twdrone_mav.settings import Config, VehicleConfig, load_config\n"
            "assert not [m for m in sys.modules if m.startswith('twdrone_mav.sitl')], 'imported early'\n"
            "c = Config(vehicle=VehicleConfig(m=1.0, J=(1.0, 1.0, 1.0), d=0.1, l=0.1, e=0.5))\n"
            "assert type(c.sitl).__name__ == 'SitlConfig'\n"
            "cfg = load_config(None, ['sitl.battery.cells=4'])\n"
            "print(type(cfg.sitl).__module__, type(cfg.sitl.battery).__name__, cfg.sitl.battery.cells)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["twdrone_mav.sitl.settings", "BatteryConfig", "4"]


def test_every_section_provider_registers_its_section():
    import importlib
    from twdrone_mav import settings
    for name, module in settings.SECTION_PROVIDERS.items():
        mod = importlib.import_module(module)
        cls = settings.registered_section(name)
        assert cls.__module__ == mod.__name__
        assert isinstance(getattr(load_config(), name), cls)
    with pytest.raises(LookupError, match=r"\[bogus\] is not a section"):
        settings.register_section("bogus", object)


def test_sitl_profile_fills_only_what_the_file_did_not_give():
    """The registered section's resolved(given) hook, as config_from_dict calls it."""
    from twdrone_mav.sitl.settings import REALISTIC
    cfg = load_config(None, ['sitl.profile="realistic"', "sitl.motor_tau=0.5",
                             "sitl.battery.initial_soc=0.5"])
    assert cfg.sitl.motor_tau == 0.5 and cfg.sitl.mass_scale == REALISTIC["mass_scale"]
    assert cfg.sitl.battery.initial_soc == 0.5
    assert cfg.sitl.battery.r_internal_ohm == REALISTIC["battery"]["r_internal_ohm"]


def test_config_error_is_a_twdrone_error_and_still_a_value_error():
    from twdrone_mav import errors, settings_loader
    assert ConfigError is errors.ConfigError is settings_loader.ConfigError
    assert issubclass(ConfigError, errors.TwdroneError) and issubclass(ConfigError, ValueError)
    with pytest.raises(ValueError, match="vehicle.m must be > 0"):
        load_config(None, ["vehicle.m=-1"])


def test_a_scenario_goal_beyond_goals_max_distance_is_refused_with_the_way_to_raise_it():
    """Issue 31: a goal 500 m away searched for 30 s, then flew and ended 495 m short."""
    with pytest.raises(ConfigError, match=r"scenario.goal is 500 m from scenario.start, over "
                                          r"goals.max_distance = 20 m; move it, or raise goals.max_distance"):
        load_config(None, ["scenario.goal=[500.0, 0.0, 0.0]"])
    assert load_config(None, ["scenario.goal=[500.0, 0.0, 0.0]", "goals.max_distance=600",
                              "planner.guide=false"]).scenario.goal[0] == 500.0


def test_an_unseen_lift_cost_is_off_or_at_least_one():
    """sensing.unseen_lift_cost: 0 is off (the default), a factor below 1 would make a flight
    through unseen space cheaper than one seen free: refused, as a cap below the ground is."""
    assert load_config(None).sensing.unseen_lift_cost == 0.0
    assert load_config(None, ["sensing.unseen_lift_cost=2"]).sensing.unseen_lift_cost == 2.0
    for bad in ("sensing.unseen_lift_cost=0.5", "sensing.unseen_lift_cost=-1",
                "sensing.unseen_lift_top=-0.1"):
        with pytest.raises(ConfigError, match=bad.split("=")[0]):
            load_config(None, [bad])
