"""sensing.inflation = "cells": the sensed map blocks every place where the vehicle's body would
reach what was seen (issue 32, the beam: docs/sensing.md "The beam"). An occupied cell says a
surface lies somewhere in it; the planner's kernels look up the cell of the CoG, which lies
anywhere in its own cell. So a CoG within the vehicle's inflation of a seen surface point must be
blocked whatever the two points' places in their cells. Measured centre to centre (the default,
"centres"), a beam's underside three cells above the CoG's cell is not blocked although the
vehicle's top reaches it (asserted below: what the default leaves to its margin)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from twdrone_mav.control.sensing import Sensing
from twdrone_mav.model.obstacles import clearance, inflation, pack_obstacles
from twdrone_mav.model.occupancy_kernels import FLAG_BLOCKED, flags_at
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import Obstacle, load_config
from twdrone_mav.settings_loader import ConfigError

SENSED = ["sensing.enabled=true", "scenario.obstacles=[]", "sensing.replan=false",
          "sensing.track=false", 'sensing.inflation="cells"']
# config/scenarios/beam.toml's beam: axis along y, 0.35 m above the CoG's ground height
BEAM = Obstacle(type="cylinder", center=(1.6, 0.0, 0.35), axis=(0.0, 1.0, 0.0), radius=0.15)


def _sensed(cfg):
    planner = Planner(cfg)
    s = Sensing(cfg, planner)
    assert planner.map_grid is s.map.flags
    return planner, s


def _kernel_blocked(planner, q) -> bool:
    """What the planner's kernels read at the CoG q: its sensed grid, as score_block does."""
    g = planner.map_geom
    return bool(flags_at(planner.map_grid, g[0:3], g[3], q[0], q[1], q[2]) & FLAG_BLOCKED)


@pytest.mark.parametrize("mode", ["cells", "centres"])
def test_a_beam_the_vehicles_top_reaches_is_blocked_at_the_cogs_height(mode):
    cfg = load_config(None, [*SENSED, f'sensing.inflation="{mode}"'])
    planner, s = _sensed(cfg)
    v = cfg.vehicle
    # the camera (0.05 m above a CoG on the ground) sees the beam's lower front arc 0.30 m up
    z = 0.301
    p = np.array([1.6 - math.sqrt(0.15 ** 2 - (0.35 - z) ** 2), 0.0, z])
    s.map.insert(np.array([0.3, 0.0, 0.05]), p[None, :], np.array([True]), 0.0)
    assert s.map.occupied[tuple(((p - s.map.origin) / s.map.resolution).astype(int))]
    # a CoG 0.09 m up (a hop over the ground), just short of the beam: its top reaches the beam
    q = np.array([p[0] + 0.01, 0.0, 0.09])
    truth = clearance(*q, pack_obstacles([BEAM], v.d, v.l)[0])
    assert truth < -0.05, truth                       # in collision, by the SITL's own rule
    assert np.linalg.norm(q - p) < inflation(v.d, v.l)   # within the body's reach of what was seen
    if mode == "centres":   # the default: its cells' centres lie 0.3 m apart, beyond the pad
        assert not _kernel_blocked(planner, q)
        return
    assert _kernel_blocked(planner, q)
    # ... and the ring's plane (0.1 m above the CoG) is no part of the rule: so is its top
    assert _kernel_blocked(planner, q + [0.0, 0.0, 0.2])


def test_an_unknown_inflation_is_refused():
    with pytest.raises(ConfigError, match="sensing.inflation"):
        load_config(None, ['sensing.inflation="corners"'])


def test_every_cog_within_the_vehicles_reach_of_a_seen_point_is_blocked():
    cfg = load_config(None, SENSED)
    planner, s = _sensed(cfg)
    reach = s.pad                       # the inflation the sensed map keeps (the body + margins)
    rng = np.random.default_rng(32)
    sensor = np.array([0.0, 0.0, 0.2])
    a, r = rng.uniform(-math.pi, math.pi, 60), rng.uniform(1.0, 3.0, 60)
    # within the window and above what the map calls the floor
    pts = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(0.0, 1.5, 60)])
    s.map.insert(sensor, pts, np.ones(len(pts), bool), 0.0)   # one frame: a hit wins over a miss
    for p in pts:
        assert s.map.occupied[tuple(((p - s.map.origin) / s.map.resolution).astype(int))]
        for _ in range(20):
            e = rng.normal(size=3)
            q = p + rng.uniform(0.0, 0.999) * reach * e / np.linalg.norm(e)
            assert _kernel_blocked(planner, q), (p, q, np.linalg.norm(q - p))
