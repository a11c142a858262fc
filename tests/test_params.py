import pytest

from twdrone_mav.params import ConfigError, DEFAULT_CONFIG, load_config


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
    from twdrone_mav.params import config_from_dict
    assert config_from_dict(cfg.to_dict()) == cfg
    assert "lambda" in cfg.to_dict()["planner"]
    assert tomllib.loads(DEFAULT_CONFIG.read_text())["planner"]["lambda"] == cfg.planner.lambda_
