"""The depth camera's stream to the companion (issue 32): the framing (model/depth_wire.py), the
companion's sources (link/depth_source.py, link/realsense.py), the SITL's sender
(sitl/depth_link.py), every frame the map took in the log, and a lockstep run that replays."""
from __future__ import annotations

import json
import logging
import math
import socket
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from helpers.childenv import lockstep_sim
from helpers.polling import wait_until
from twdrone_mav.control.sensing import Sensing
from twdrone_mav.errors import ConfigError, LinkError
from twdrone_mav.link import depth_source
from twdrone_mav.control.session import depth_source as open_source
from twdrone_mav.link.depth_source import DEPTH_INBOX, UdpDepthSource
from twdrone_mav.link.realsense import RealSenseDepth, ranges_from_zdepth
from twdrone_mav.model import depth_wire
from twdrone_mav.model.depth_camera import DepthFrame, frame_points, pixel_rays
from twdrone_mav.model.obstacles import pack_obstacles
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import Obstacle, load_config
from twdrone_mav.sitl.depth_link import depth_sender
from twdrone_mav.sitl.sensors import DepthCamera
from twdrone_mav.tools.replay import replay_log
from twdrone_mav.tools.sim import sim_depth

ROOT = Path(__file__).resolve().parents[1]
WALL = Obstacle(type="box", center=(2.0, 0.0, 0.5), size=(0.2, 4.0, 3.0))


def _frame(t_usec=100_000, w=4, h=3, ranges=None):
    r = np.linspace(0.3, 5.0, w * h) if ranges is None else ranges
    return DepthFrame(t_usec, w, h, math.radians(87), math.radians(58), 0.1, (0.1, 0.0, 0.05),
                      np.asarray(r, dtype=np.float32), 0.2, 6.0)


@pytest.fixture
def source():
    s = UdpDepthSource("127.0.0.1", 0)   # bound, no thread: take_frames reads what is there
    yield s
    s.close()


def _send(source, *datagrams):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        for d in datagrams:
            out.sendto(d, ("127.0.0.1", source.port))


def test_a_frame_goes_over_the_wire_as_whole_millimetres():
    mm = np.arange(65536, dtype=np.uint16)
    assert np.array_equal(depth_wire.to_mm(depth_wire.from_mm(mm)), mm)   # every value survives
    f = _frame()
    data = depth_wire.encode(f, 41)
    assert len(data) == depth_wire.HEADER.size + 2 * 12 == 86 + 24
    seq, g = depth_wire.decode(data)
    assert seq == 41 and g[:7] == f[:7] and (g.min_range, g.max_range) == (0.2, 6.0)
    assert np.array_equal(g.ranges, depth_wire.quantised(f).ranges)
    assert np.abs(g.ranges - f.ranges).max() <= 0.0005 + 1e-7
    with pytest.raises(ValueError, match="fit one datagram"):
        depth_wire.encode(_frame(w=200, h=200), 0)


def test_malformed_datagrams_are_counted_and_dropped_never_raised(source):
    good = depth_wire.encode(_frame(), 0)
    header = bytearray(good[:depth_wire.HEADER.size])
    bad = [b"", b"TWDP", good[:50], good[:-1], good + b"\0\0",        # short, cut, too long
           b"XXXX" + good[4:], good[:4] + b"\x02" + good[5:],            # magic, version
           good[:5] + b"\x01" + good[6:]]                                # flags
    for offset, value in ((22, float("nan")), (22, 4.0), (30, 0.0), (38, 2.0),  # fov, tilt
                          (46, 50.0), (70, 7.0), (78, 70.0)):            # mount, min > max, max
        h = bytearray(header)
        h[offset:offset + 8] = np.float64(value).tobytes()
        bad.append(bytes(h) + good[depth_wire.HEADER.size:])
    h = bytearray(header)
    h[6:8] = (0).to_bytes(2, "little")                                   # a 0-wide frame
    bad.append(bytes(h))
    _send(source, *bad, depth_wire.encode(_frame(t_usec=7), 1))
    got = source.take_frames()
    assert [f.time_usec for f in got] == [7]
    assert source.counters()["depth_frames_invalid"] == len(bad)
    assert source.counters()["depth_frames"] == 1


def test_the_inbox_keeps_the_newest_and_counts_the_rest(source):
    n = DEPTH_INBOX + 3
    _send(source, *(depth_wire.encode(_frame(t_usec=k), k) for k in range(n)),
          depth_wire.encode(_frame(t_usec=99), n + 4))   # seq n .. n + 3 never came
    got = source.take_frames()
    assert [f.time_usec for f in got] == [*range(n - DEPTH_INBOX + 1, n), 99]   # oldest first
    c = source.counters()
    assert c["depth_frames"] == n + 1 and c["depth_frames_dropped"] == 4 and c["depth_frames_lost"] == 4
    assert source.take_frames() == []


def test_the_thread_receives_and_a_silent_source_is_said_once(monkeypatch, caplog):
    s = open_source(load_config(None, ["sensing.enabled=true", 'sensing.depth.source="sitl"',
                                       "sensing.depth.port=0"]))
    try:
        _send(s, depth_wire.encode(_frame(t_usec=5), 0))
        assert wait_until(lambda: s.counters()["depth_frames"] == 1, 5.0)   # the thread read it
        assert [f.time_usec for f in s.take_frames()] == [5]
    finally:
        s.close()
    monkeypatch.setattr(depth_source, "NO_FRAMES_S", 0.0)
    quiet = UdpDepthSource("127.0.0.1", 0)
    try:
        with caplog.at_level(logging.WARNING):
            for _ in range(3):
                quiet.take_frames()
    finally:
        quiet.close()
    assert caplog.text.count("no depth frame from udp 127.0.0.1") == 1


def test_the_config_and_the_default_of_no_camera(caplog):
    cfg = load_config(None, ["sensing.enabled=true"])
    assert cfg.sensing.depth.source == "none" and open_source(cfg) is None
    with caplog.at_level(logging.WARNING):   # a camera set with sensing off: not read, said
        assert open_source(load_config(None, ['sensing.depth.source="sitl"'])) is None
    assert "sensing.enabled is false: the depth camera is not read" in caplog.text
    for bad, says in (('sensing.depth.source="kinect"', "sensing.depth.source"),
                      ('sensing.depth.address="localhost"', "IPv4"),
                      ("sensing.depth.port=-1", "sensing.depth.port"),
                      ("sensing.depth.max_range=80", "sensing.depth.max_range"),
                      ("sensing.depth.min_range=7", "above min_range"),
                      ("sensing.depth.mount=[5, 0, 0]", "mount"),
                      ("sitl.depth_camera.max_range=100", "sitl.depth_camera.max_range"),
                      ("sitl.depth_camera.height=480", "one UDP datagram")):
        with pytest.raises(ConfigError, match=says):
            load_config(None, ["sitl.depth_camera.width=640", bad])
    load_config(None, ["sitl.depth_camera.width=640", "sitl.depth_camera.height=480",
                       "sitl.depth_camera.port=0"])   # not sent: in process, any size
    # twdrone sim: the camera goes to the companion only when it reads it
    on = ["sitl.depth_camera.enabled=true", "sensing.enabled=true"]
    assert sim_depth(load_config(None, on[:1])) == (None, ("sitl.depth_camera.port=0",), ())
    src, to_sitl, to_companion = sim_depth(load_config(None, on))
    try:
        assert f"sitl.depth_camera.port={src.port}" in to_sitl and src.port > 0
        assert 'sensing.depth.source="sitl"' in to_companion
    finally:
        src.close()


def test_without_pyrealsense2_or_a_camera_it_says_what_is_missing(monkeypatch):
    cfg = load_config(None, ["sensing.enabled=true", 'sensing.depth.source="realsense"'])
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)   # as if not installed
    with pytest.raises(ConfigError, match=r"pyrealsense2.*pip install 'twdrone-mav\[realsense\]'"):
        open_source(cfg)

    class Pipeline:   # librealsense with no device plugged in
        def start(self, config):
            raise RuntimeError("No device connected")
    fake = types.SimpleNamespace(pipeline=Pipeline, config=lambda: types.SimpleNamespace(
        enable_stream=lambda *a: None), stream=types.SimpleNamespace(depth=1),
        format=types.SimpleNamespace(z16=1))
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake)
    with pytest.raises(LinkError, match="no RealSense depth camera.*No device connected"):
        RealSenseDepth(cfg.sensing.depth)


def _pinhole(W=848, H=480, f=420.0):
    """A camera's intrinsics and each pixel's optical ray (x right, y down, z forward; z = 1)."""
    ppx, ppy = (W - 1) / 2, (H - 1) / 2
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    return (f, f, ppx, ppy), (u - ppx) / f, (v - ppy) / f


def test_z_depth_becomes_the_range_along_each_ray_from_first_principles():
    """A pinhole camera 0.5 m above a floor, a wall 3 m ahead: its z-depth image made by hand
    (a pixel's ray (x, y, 1) meets the wall at z = 3 and the floor at y = 0.5, so z = 0.5 / y);
    each DepthFrame ray's range must put its end on the surface that ray meets first."""
    (fx, fy, ppx, ppy), x, y = _pinhole()
    with np.errstate(divide="ignore"):
        floor = np.where(y > 0, 0.5 / y, np.inf)
    z = np.minimum(3.0, floor)
    hfov, vfov = 2 * math.atan(424 / fx), 2 * math.atan(240 / fy)
    r = ranges_from_zdepth(z, fx, fy, ppx, ppy, 16, 12, hfov, vfov, 0.2, 6.0)
    rays = pixel_rays(16, 12, hfov, vfov, 0.0)   # FLU: x forward, z up
    with np.errstate(divide="ignore"):
        t_floor = np.where(rays[:, 2] < 0, -0.5 / rays[:, 2], np.inf)
    expected = np.minimum(3.0 / rays[:, 0], t_floor)   # the wall is x = 3, the floor z = -0.5
    seen = r > 0
    assert seen.sum() >= 0.9 * len(r)   # only the far corners fall off the pinhole image
    # the nearest pixel's z is within a pixel's angle of the ray's own
    assert np.allclose(r[seen], expected[seen], rtol=0.02)
    wall = seen & (expected < t_floor)
    assert np.allclose(r[wall], 3.0 / rays[wall, 0], rtol=1e-6)   # a plane of constant z: exact
    # nothing nearer than min_range or beyond max_range is a return
    assert np.count_nonzero(ranges_from_zdepth(z, fx, fy, ppx, ppy, 16, 12, hfov, vfov, 0.2, 2.5)
                            [wall]) == 0
    # a 0 (no return) stays one; a ray off the image too
    assert not ranges_from_zdepth(np.zeros_like(z), fx, fy, ppx, ppy, 4, 3, hfov, vfov, 0.2, 6).any()
    wide = ranges_from_zdepth(z, fx, fy, ppx, ppy, 9, 3, 1.8 * hfov, vfov, 0.2, 6.0)
    assert wide[9] == 0 and wide[13] == pytest.approx(3.0)   # the middle row: far left off, centre on


def test_the_map_takes_the_logged_millimetres_and_a_replay_builds_it_again():
    cfg = load_config(None, ["sensing.enabled=true", "scenario.obstacles=[]"])
    live, again = Sensing(cfg, Planner(cfg)), Sensing(cfg, Planner(cfg))
    unrounded = Sensing(cfg, Planner(cfg))
    cam = DepthCamera(load_config(None, ["sitl.depth_camera.enabled=true"]).sitl.depth_camera,
                      cfg.vehicle, 0)
    logged = []
    for k in range(20):   # driving toward the wall, yawing a little
        x = np.zeros(12)
        x[0], x[3] = 0.04 * k, 0.01 * k
        f = cam.frame(x, pack_obstacles([WALL], 0.0, 0.0), 0.1 * k)
        rec = live.update([f], x, t=0.1 * k)
        assert rec.depth_frames == 1 and rec.points > 0
        logged.append(json.loads(json.dumps(rec.to_dict())))   # as the log holds it
        unrounded._insert(x[0:3], *frame_points(f, x[3:6], x[0:3]), f.time_usec * 1e-6)
    row = logged[0]["depth"][0]
    assert len(row) == 18 and isinstance(row[17], str) and len(row[17]) == 4 * math.ceil(2 * 768 / 3)
    for d in logged:
        again.insert_rows(d["frames"])
        again.insert_depth_rows(d["depth"])
    assert np.array_equal(live.map.logodds, again.map.logodds)
    assert np.array_equal(live.map.blocked, again.map.blocked)
    assert live.map.blocked.any()
    assert not np.array_equal(live.map.logodds, unrounded.map.logodds)   # the rounding matters


def test_the_sitl_sends_each_due_frame_to_the_companion(source):
    cfg = load_config(None, ["sitl.depth_camera.enabled=true", f"sitl.depth_camera.port={source.port}"])
    counters = {"depth_frames_sent": 0}
    sender = depth_sender(cfg, counters)
    plant = types.SimpleNamespace(t=0.0, x=np.zeros(12), world_rows=pack_obstacles([WALL], 0.0, 0.0))
    try:
        for k in range(10):   # 10 ms apart: a 15 Hz camera is due at 0, 70 ms
            plant.t = 0.01 * k
            sender.send_due(plant)
    finally:
        sender.close()
    got = source.take_frames()
    assert [f.time_usec for f in got] == [0, 70_000] and counters["depth_frames_sent"] == 2
    assert got[0].ranges.reshape(24, 32)[12, 16] == pytest.approx(1.8, abs=0.1)   # the wall ahead
    assert depth_sender(load_config(None, ["sitl.depth_camera.enabled=true",
                                           "sitl.depth_camera.port=0"]), {}) is None


def test_a_lockstep_run_seeing_with_the_camera_replays_bit_for_bit(tmp_path):
    """`twdrone sim` wires the SITL's camera to the companion on a free port; the map takes its
    frames, each is logged, and the replay rebuilds the map and every command bit for bit."""
    out = tmp_path / "run"
    done, summary = lockstep_sim(out, "sitl.hide_scenario_obstacles=true", "sensing.enabled=true",
                                 "sitl.depth_camera.enabled=true", duration=3.0)
    link = summary["link"]
    assert link["depth_frames"] >= 30 and link["depth_frames_invalid"] == link["depth_frames_lost"] == 0
    assert summary["sensing"]["frames"] == link["depth_frames"] and summary["sensing"]["points"] > 0
    assert "no depth frame" not in done.stderr
    run, _, report = replay_log(out / "log.mcap")
    taken = sum(len(c.sensing.depth or ()) for c in run.records if c.sensing is not None)
    assert taken == summary["sensing"]["frames"]
    assert report.replayed == report.matched > 0 and report.ok, report.diagnosis()
