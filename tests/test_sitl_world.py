"""The SITL's world apart from the companion's map (sitl/world.py, issue 32): obstacles only the
SITL knows, the scenario's hidden from the companion, obstacles that move."""
from __future__ import annotations

import numpy as np
import pytest

from twdrone_mav.settings import ConfigError, config_from_dict, load_config
from twdrone_mav.sitl.plant import Plant
from twdrone_mav.sitl.world import Motion, WorldMotion, world_obstacles
from twdrone_mav.tools.harness import fly

CROSSING = ('sitl.world=[{type="cylinder", axis=[0, 0, 1], radius=0.25, length=3.6, '
            'waypoints=[[1.0, -2.0, 0.0], [1.0, 2.0, 0.0]], speed=1.0, delay=0.5}]')


def test_hidden_scenario_obstacles_are_the_worlds_and_the_companion_is_told_none():
    told = load_config(None)
    hidden = load_config(None, ["sitl.hide_scenario_obstacles=true"])
    assert hidden.scenario.obstacles == () and len(hidden.sitl.world) == len(told.scenario.obstacles)
    # the SITL simulates the same world either way
    assert world_obstacles(hidden) == world_obstacles(told)
    again = config_from_dict(hidden.to_dict())   # a dumped config loads the same (idempotent)
    assert again.scenario.obstacles == () and world_obstacles(again) == world_obstacles(told)


def test_a_world_obstacle_is_the_sitls_only():
    cfg = load_config(None, [CROSSING])
    assert len(cfg.scenario.obstacles) == 3 and len(world_obstacles(cfg)) == 4
    moving = cfg.sitl.world[0]
    assert moving.moves and moving.shape().center == (1.0, -2.0, 0.0)   # starts at waypoints[0]


@pytest.mark.parametrize("world, words", [
    ('[{type="sphere", radius=0.2, waypoints=[[0, 0, 1]], speed=1.0}]', "two or more points"),
    ('[{type="sphere", radius=0.2, waypoints=[[0, 0, 1], [1, 0, 1]]}]', "speed must be > 0"),
    ('[{type="sphere", radius=0.2, center=[5, 0, 1], waypoints=[[0, 0, 1], [1, 0, 1]], speed=1}]',
     "center must be waypoints[0]"),
    ('[{type="sphere", radius=0.2, waypoints=[[0, 0, 1], [0, 0, 1]], speed=1}]', "all the same"),
    ('[{type="sphere", radius=0.2, waypoints=[[0, 0, 1], [1, 0, 1]], speed=1, delay=-1}]',
     "delay must be >= 0"),
    ('[{type="map", file="x.npy"}]', "a map cannot be a world obstacle yet"),
    ('[{type="sphere", center=[0, 0, 1]}]', "missing key 'sitl.world[0].radius'"),
])
def test_bad_world_obstacles_are_config_errors_that_name_the_key(world, words):
    with pytest.raises(ConfigError) as err:
        load_config(None, [f"sitl.world={world}"])
    assert words in str(err.value) and "sitl.world[0]" in str(err.value)


def test_moving_obstacles_need_the_paper_plant():
    with pytest.raises(ConfigError, match='moving obstacles need sitl.plant = "paper"'):
        load_config(None, [CROSSING, 'sitl.plant="mujoco"'])


def test_back_and_forth_at_its_speed_by_hand():
    m = Motion([(0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (4.0, 2.0, 0.0)], speed=2.0, delay=1.0)
    assert m.length == pytest.approx(6.0)
    for t, want in [(0.0, (0, 0)), (1.0, (0, 0)), (2.0, (2, 0)), (3.0, (4, 0)), (3.5, (4, 1)),
                    (4.0, (4, 2)), (4.5, (4, 1)), (6.0, (2, 0)), (7.0, (0, 0)), (8.0, (2, 0))]:
        assert m.center(t)[0:2] == pytest.approx(want, abs=1e-9), t
    assert np.linalg.norm(m.velocity(2.0)) == pytest.approx(2.0, rel=1e-6)   # its speed, along x
    assert m.velocity(6.0)[0] == pytest.approx(-2.0, rel=1e-6)               # on the way back


def test_a_post_that_walks_into_a_vehicle_at_rest_is_one_collision():
    """The truth plant counts what moves into it, and moves the rows a sensor sees as well."""
    cfg = load_config(None, ["scenario.obstacles=[]", CROSSING])
    plant = Plant(cfg.vehicle, world_obstacles(cfg), 0.001, np.zeros(12), motion=WorldMotion(cfg))
    f_rest = 0.0   # no thrust: it stands on its wheels at the origin; the post crosses x = 1 m
    assert plant.collisions == 0
    for _ in range(6000):
        plant.step(f_rest, np.zeros(3))
    assert plant.collisions == 0   # it passed 1 m in front: 0.25 m post, clear by 0.75 m less inflation
    cfg = load_config(None, ["scenario.obstacles=[]", CROSSING.replace("1.0, -2.0", "0.0, -2.0")
                             .replace("1.0, 2.0", "0.0, 2.0")])
    plant = Plant(cfg.vehicle, world_obstacles(cfg), 0.001, np.zeros(12), motion=WorldMotion(cfg))
    for _ in range(6000):
        plant.step(f_rest, np.zeros(3))
    assert plant.collisions >= 1
    where = WorldMotion(cfg).where(plant.t)[0]["center"]
    assert plant.world_rows[0, 0:3] == pytest.approx(where, abs=1e-6)


def test_a_companion_told_nothing_drives_into_the_paper_bar():
    """Why issue 32 exists: the paper scenario with its obstacles hidden from the companion (no
    sensing yet) collides; told, it does not (same seed, in process on the SITL's plant)."""
    told = fly(load_config(None), seed=1, sitl_profile=False)
    blind = fly(load_config(None, ["sitl.hide_scenario_obstacles=true"]), seed=1, sitl_profile=False)
    assert told.collisions == 0 and told.reached_goal
    assert blind.collisions >= 1


def test_a_goal_inside_a_hidden_obstacle_is_refused_as_a_told_one_is():
    with pytest.raises(ConfigError, match=r"scenario.goal = \[2.0, 0.0, 0.14\] lies inside sitl.world\[0\]"):
        load_config(None, ["sitl.hide_scenario_obstacles=true", "scenario.goal=[2.0, 0.0, 0.14]"])
