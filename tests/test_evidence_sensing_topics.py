"""What was seen and the map, as evidence (issue 32): the /sensing/points and /sensing/map
topics in the MCAP log and the live view (foxglove_sensing.py), and sensing.png (sensing_plot.py).
"""
from __future__ import annotations

import copy
import json
import logging
import math
import time
from pathlib import Path
from types import SimpleNamespace

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from helpers.log_synthetic import make_record
from twdrone_mav.control.sensing import Sensing
from twdrone_mav.evidence import foxglove as fg
from twdrone_mav.evidence.foxglove_sensing import (SensingTopics, cell_centres, cloud_points,
                                                   map_cloud, point_cloud, seen_points)
from twdrone_mav.evidence.plots import write_plots
from twdrone_mav.evidence.reader import read_log
from twdrone_mav.evidence.writer import McapLogger
from twdrone_mav.link.ranges import DistanceReading, RangeFrame
from twdrone_mav.model import depth_wire
from twdrone_mav.model.depth_camera import DepthFrame
from twdrone_mav.model.obstacles import pack_obstacles
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import Obstacle, load_config
from twdrone_mav.sitl.sensors import RangeRing

OFFICIAL = Path(fg.__file__).resolve().parent / "foxglove_schemas"
POINT_CLOUD_SCHEMA = json.loads((OFFICIAL / "PointCloud.json").read_text())
WALL = Obstacle(type="box", center=(2.0, 0.0, 0.5), size=(0.2, 4.0, 3.0))
SENSED = ["sensing.enabled=true", "scenario.obstacles=[]"]
BODY_FRD = 12
T0 = 1.7e9


def _ring_row(pose, distances, inc=90.0, min_cm=20, max_cm=1000):
    return [100_000, inc, 0.0, min_cm, max_cm, BODY_FRD, *pose, *distances]


def _frame(x, t):
    """What the SITL's ring on a vehicle at state x sends of the wall (as test_control_sensing)."""
    cfg = load_config(None)
    f = RangeRing(cfg.sitl.range_ring, cfg.vehicle, 0).frame(np.asarray(x, dtype=float),
                                                             pack_obstacles([WALL], 0.0, 0.0), t)
    return RangeFrame(0.0, int(round(t * 1e6)), tuple(f["distances"]), f["increment_f"],
                      f["angle_offset"], f["min_distance"], f["max_distance"], f["frame"])


def _sensed_records(cfg, n=40, dt_wall=1.0):
    """n logged cycle records of a drive towards the wall, with the frames the map took; and
    the Sensing whose map took them."""
    sensing = Sensing(cfg, Planner(cfg))
    records = []
    for i in range(n):
        rec = make_record(i, n, t_wall=T0 + dt_wall * i)
        x = np.concatenate([rec["state"][k] for k in ("xi", "eta", "xi_dot", "eta_dot")])
        got = sensing.update([_frame(x, 0.1 * (i + 1))], x)
        rec["sensing"] = json.loads(json.dumps(got.to_dict()))   # as the log holds it
        records.append(rec)
    return records, sensing


def test_a_ring_return_lands_at_its_range_and_bearing():
    """Yawed to face +y (NWU), level, at (1, 2, 0.3): the front sector's 1.5 m return is 1.5 m
    along +y, the right one's (90 deg clockwise, FRD) 2 m along +x, both at the ring's height;
    a sector beyond max_distance (a free ray) and an unknown one are not points."""
    pose = [1.0, 2.0, 0.3, math.pi / 2, 0.0, 0.0]
    row = _ring_row(pose, [150, 200, 1001, 65535])
    p = seen_points({"frames": [row]}, ring_height=0.1)
    np.testing.assert_allclose(p, [[1.0, 3.5, 0.4], [3.0, 2.0, 0.4]], atol=1e-9)


def test_a_depth_pixel_on_the_optical_axis_lands_at_its_range_ahead_of_the_camera():
    """A 3 x 3 image, untilted, mounted 0.1 m ahead and 0.05 m above the CoG: its centre pixel
    looks along the body's x; at 2 m, from a vehicle yawed to +y at (1, 2, 0.3), the point is
    at (1, 2 + 0.1 + 2, 0.35). Pixels without a return (0) give no point."""
    ranges = np.zeros(9, dtype=np.float32)
    ranges[4] = 2.0
    f = DepthFrame(100_000, 3, 3, 1.0, 0.8, 0.0, (0.1, 0.0, 0.05), ranges, 0.2, 6.0)
    x = np.zeros(12)
    x[0:4] = [1.0, 2.0, 0.3, math.pi / 2]
    row = json.loads(json.dumps(depth_wire.log_row(f, x)))
    p = seen_points({"frames": [], "depth": [row]}, ring_height=0.1)
    np.testing.assert_allclose(p, [[1.0, 4.1, 0.35]], atol=1e-6)


def test_a_point_cloud_follows_the_official_schema_and_decodes():
    assert POINT_CLOUD_SCHEMA["title"] == fg.schema_title("foxglove.PointCloud") == "foxglove.PointCloud"
    pts = np.array([[1.0, -2.0, 0.5], [3.25, 0.0, 1.5]])
    msg = point_cloud(pts, 1_700_000_000_123_456_789)
    jsonschema.validate(msg, POINT_CLOUD_SCHEMA)
    assert msg["frame_id"] == "world" and msg["point_stride"] == 12
    assert [(f["name"], f["offset"], f["type"]) for f in msg["fields"]] == [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)]
    assert msg["timestamp"] == {"sec": 1_700_000_000, "nsec": 123_456_789}
    np.testing.assert_array_equal(cloud_points(msg), pts.astype(np.float32))
    np.testing.assert_array_equal(cloud_points(point_cloud([[0.12345, 0, 0]], 0)), [[np.float32(0.123), 0, 0]])
    assert cloud_points(point_cloud(np.zeros((0, 3)), 0)).shape == (0, 3)


def test_the_map_builder_gives_the_occupied_cell_centres():
    """A small map with two known occupied cells: their centres, corner + (index + 0.5) res."""
    occupied = np.zeros((4, 5, 3), dtype=np.uint8)
    occupied[1, 2, 0] = occupied[3, 4, 2] = 1
    small = SimpleNamespace(occupied=occupied, origin=np.array([-1.0, 2.0, 0.0]), resolution=0.5)
    got = cloud_points(map_cloud(small, 0))
    np.testing.assert_allclose(sorted(got.tolist()), [[-0.25, 3.25, 0.25], [0.75, 4.25, 1.25]])
    assert len(cell_centres(np.zeros((2, 2, 2)), (0, 0, 0), 0.1)) == 0


def test_the_mirror_holds_the_very_map_the_run_built():
    """Fed the logged records in order, SensingTopics' map has the run's occupied cells."""
    cfg = load_config(None, SENSED)
    records, sensing = _sensed_records(cfg, n=25)
    topics = SensingTopics(cfg.to_dict())
    for rec in records:
        topics.take(rec)
    assert sensing.map.occupied.sum() > 10
    np.testing.assert_array_equal(topics.map.occupied, sensing.map.occupied)
    np.testing.assert_array_equal(topics.map.origin, sensing.map.origin)
    assert topics.errors == 0
    # without [sensing] nothing is made
    off = SensingTopics(load_config(None).to_dict())
    assert off.map is None and list(off.messages(records[0], 0)) == []


def test_the_mirror_takes_the_rangefinders_readings_too():
    """A forward rangefinder mounted 0.3 m above the ring sees the wall in cells the ring does
    not: the mirror, fed the logged records, holds them as the run's map does."""
    cfg = load_config(None, SENSED + ["sensing.rangefinder_mount=[0.0, 0.0, 0.4]"])
    sensing = Sensing(cfg, Planner(cfg))
    topics, records = SensingTopics(cfg.to_dict()), []
    for i in range(20):
        rec = make_record(i, 20, t_wall=T0 + i)
        x = np.concatenate([rec["state"][k] for k in ("xi", "eta", "xi_dot", "eta_dot")])
        t = 0.1 * (i + 1)
        reading = DistanceReading(0.0, int(round(t * 1e6)), 0, 0, 5, 800, 150, 0, (0.0,) * 4)
        got = sensing.update([_frame(x, t), reading], x)
        rec["sensing"] = json.loads(json.dumps(got.to_dict()))
        records.append(rec)
    assert all(r["sensing"]["distances"] for r in records)
    for rec in records:
        topics.take(rec)
    np.testing.assert_array_equal(topics.map.occupied, sensing.map.occupied)
    ring_only = SensingTopics(cfg.to_dict())
    for rec in records:
        ring_only.take({**rec, "sensing": {**rec["sensing"], "distances": None}})
    assert ring_only.map.occupied.sum() < sensing.map.occupied.sum()   # the readings count


def _channels(path):
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}


def test_the_log_has_what_was_seen_and_the_map(tmp_path):
    cfg = load_config(None, SENSED)
    records, sensing = _sensed_records(cfg)
    path = tmp_path / "log.mcap"
    logger = McapLogger.from_config(path, cfg, {"command": "pytest"}).start()
    for rec in records:
        assert logger.log_cycle(rec)
    stats = logger.close()
    assert stats["cycles_written"] == len(records)
    schemas = _channels(path)
    for topic in ("/sensing/points", "/sensing/map"):
        assert schemas[topic].name == "foxglove.PointCloud" and schemas[topic].encoding == "jsonschema"
        assert schemas[topic].data == (OFFICIAL / "PointCloud.json").read_bytes()
    _, messages = read_log(path)
    got = {"/sensing/points": [], "/sensing/map": []}
    for topic, t, msg in messages:
        if topic in got:
            jsonschema.validate(msg, POINT_CLOUD_SCHEMA)
            got[topic].append((t, msg))
    # each cycle's points, where the map took them (to 1 mm, as float32, in the message)
    assert len(got["/sensing/points"]) == len(records)
    for (t, msg), rec in zip(got["/sensing/points"], records):
        assert t == int(round(rec["t_wall"] * 1e9))
        np.testing.assert_allclose(cloud_points(msg), seen_points(rec["sensing"], 0.1), atol=6e-4)
    # the map, once a second of the log's clock (here: every record); the last is the run's map
    assert len(got["/sensing/map"]) == len(records)
    last = cloud_points(got["/sensing/map"][-1][1])
    expected = cell_centres(sensing.map.occupied, sensing.map.origin, sensing.map.resolution)
    assert len(expected) > 10
    np.testing.assert_allclose(last, expected, atol=1e-5)


def test_a_sensing_row_the_drawn_map_cannot_take_is_counted_and_said(tmp_path, caplog):
    """A record whose sensing rows cannot be rebuilt (here a ring row cut short) is still logged,
    left out of the drawn map, counted in the writer's stats and said on close: never silent."""
    cfg = load_config(None, SENSED)
    records, _ = _sensed_records(cfg)
    bad = copy.deepcopy(next(r for r in records if (r.get("sensing") or {}).get("frames")))
    bad["sensing"]["frames"][0] = bad["sensing"]["frames"][0][:3]
    logger = McapLogger.from_config(tmp_path / "log.mcap", cfg, {"command": "pytest"}).start()
    for rec in (*records[:2], bad):
        assert logger.log_cycle(rec)
    with caplog.at_level(logging.WARNING, logger="twdrone_mav.evidence.writer"):
        stats = logger.close()
    assert stats["cycles_written"] == 3 and stats["sensing_rows_undrawn"] == 1
    assert "could not be drawn" in caplog.text


def test_the_log_of_a_run_without_sensing_has_no_sensing_messages(tmp_path):
    cfg = load_config(None)
    path = tmp_path / "log.mcap"
    logger = McapLogger.from_config(path, cfg, {}).start()
    for i in range(5):
        logger.log_cycle(make_record(i, 5, t_wall=T0 + i))
    logger.close()
    _, messages = read_log(path)
    assert not [t for t, _, _ in messages if t.startswith("/sensing/")]


def test_the_live_view_sends_what_was_seen_and_the_map():
    pytest.importorskip("foxglove")
    from test_evidence_live import Client
    from twdrone_mav.evidence.live import LiveView
    cfg = load_config(None, SENSED)
    records, sensing = _sensed_records(cfg, n=20)
    live = LiveView("127.0.0.1:0", cfg).start()
    try:
        for rec in records[:10]:   # nobody watching: the map is still fed
            live.publish({**rec, "t_wall": time.time()})
            time.sleep(0.05)
        with Client(live.port) as client:
            for rec in records[10:]:
                live.publish({**rec, "t_wall": time.time()})
                time.sleep(0.05)
            time.sleep(1.1)   # the next map is due a second after the first
            live.publish({**records[-1], "t_wall": time.time(), "sensing": None})
            client.collect(1.5)
    finally:
        live.close()
    points = client.of("/sensing/points")
    assert points and all(len(cloud_points(m)) > 0 for m in points)
    maps = client.of("/sensing/map")
    assert maps
    for m in maps:
        jsonschema.validate(m, POINT_CLOUD_SCHEMA)
    expected = cell_centres(sensing.map.occupied, sensing.map.origin, sensing.map.resolution)
    np.testing.assert_allclose(cloud_points(maps[-1]), expected, atol=1e-5)


def test_the_plots_show_what_was_seen_for_a_sensed_run_only(tmp_path):
    cfg = load_config(None, SENSED)
    records, _ = _sensed_records(cfg, n=30)
    paths = [Path(p).name for p in write_plots(records, cfg.to_dict(), tmp_path / "sensed")]
    assert "sensing.png" in paths
    from matplotlib.image import imread
    img = imread(tmp_path / "sensed" / "sensing.png")
    assert img.shape[0] > 100 and (img[..., :3] < 0.9).any()
    unsensed = [{k: v for k, v in r.items() if k != "sensing"} for r in records]
    paths = [Path(p).name for p in write_plots(unsensed, load_config(None).to_dict(), tmp_path / "blind")]
    assert "sensing.png" not in paths and "path_top.png" in paths
    assert not (tmp_path / "blind" / "sensing.png").exists()
