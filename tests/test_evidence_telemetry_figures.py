"""`twdrone run`'s outcome figures from telemetry (telemetry_figures.py), on hand-made cycles."""
from __future__ import annotations

import io
import math
import re

import numpy as np
import pytest

from helpers.inprocess import cycle_record
from twdrone_mav.control.loop import LoopResult
from twdrone_mav.control.session import print_summary
from twdrone_mav.control.summary import RunTally, make_summary
from twdrone_mav.model.obstacles import inflation
from twdrone_mav.settings import load_config
from twdrone_mav.evidence.telemetry_figures import ESTIMATED_KEYS, TelemetryFigures

POST = "scenario.obstacles=[{center=[1.0, 0.0, 0.0], axis=[0.0, 0.0, 1.0], radius=0.1}]"


def record(x, y, z, f, t=0.0):
    s = np.zeros(12)
    s[0:3] = x, y, z
    return cycle_record(0, t, s, f=f)


@pytest.fixture
def cfg():
    return load_config(None, [POST])


def test_figures_of_a_drive_through_a_post_and_a_hop(cfg):
    v = cfg.vehicle
    mg, pad = v.m * v.g, inflation(v.d, v.l)  # the thrust is not used: energy comes from quality.py
    fig = TelemetryFigures(cfg)
    # drive along y = 0 through the post's centre (one entry), then hop to 0.3 m and back
    for i in range(21):
        fig.add(record(0.1 * i, 0.0, 0.0, mg))      # 21 ground cycles at hover thrust
    fig.add(record(2.0, 0.0, 0.3, 2.0 * mg))         # 1 flight cycle at twice hover
    fig.add(cycle_record(0, None, None, safety="nan state"))  # a safe action
    fig.add(record(2.0, 1.0, 0.0, 0.0))              # ground, no thrust, 0.9 m beside the post
    s = fig.summary()
    assert s["collisions"] == 1 and s["collided"] is True
    assert s["min_clearance_m"] == [pytest.approx(-0.1 - pad)]   # at the centre: -(r + inflation)
    assert s["max_altitude_m"] == pytest.approx(0.3)
    assert s["ground_time_s"] == pytest.approx(22 * cfg.planner.dt)
    assert s["flight_time_s"] == pytest.approx(1 * cfg.planner.dt)


def test_a_second_entry_counts_again_and_nothing_seen_is_none(cfg):
    fig = TelemetryFigures(cfg)
    assert all(v is None for v in fig.summary().values())
    for x in (0.0, 1.0, 0.0, 1.0, 0.0):  # in, out, in, out
        fig.add(record(x, 0.0, 0.0, math.nan))
    s = fig.summary()
    assert s["collisions"] == 2


def test_run_summary_is_marked_estimated(cfg):
    result = LoopResult(t_vehicle_start=0.0)
    summary = make_summary(cfg, RunTally.of(cfg, [record(0.0, 0.0, 0.0, 9.0, t=1.0)]), result, None,
                           {}, {})
    assert summary["source"] == "vehicle telemetry"
    assert summary["estimated"] == list(ESTIMATED_KEYS)
    assert summary["min_clearance_m"] == [pytest.approx(0.9 - inflation(cfg.vehicle.d, cfg.vehicle.l))]
    out = io.StringIO()
    print_summary(summary, "runs/x", file=out)
    pad = inflation(cfg.vehicle.d, cfg.vehicle.l)
    assert "estimates from the planner's states" in out.getvalue()
    assert re.search(r"min clearance +" + re.escape(f"{0.9 - pad:+.3f}\n"), out.getvalue()), out.getvalue()
