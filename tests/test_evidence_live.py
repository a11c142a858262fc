"""The live view (`--live HOST:PORT`, live.py): Foxglove's WebSocket protocol, spoken by a plain
`websockets` client that joins after the run started.

The client offers the protocol's subprotocols, reads `serverInfo` and `advertise`, subscribes to
every channel and decodes the binary message frames (opcode 1, subscription id u32, log time u64,
JSON payload), as the Foxglove app does.
"""
from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import pytest
from websockets.sync.client import connect  # the test extra has websockets and foxglove-sdk

from twdrone_mav.evidence import foxglove as fg
from twdrone_mav.evidence.live import LiveError, LiveView, cycle_messages, parse_live
from twdrone_mav.evidence.schema import CYCLE_SCHEMA
from twdrone_mav.settings import load_config

CLI = [sys.executable, "-m", "twdrone_mav.cli"]
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
# the real-time tests' planner (test_control_loop.py): keeps the period on this shared 2-core machine
REALTIME_PLANNER = ("--set", "planner.K=500", "--set", "planner.k_aux=100", "--set", "planner.threads=1")
TOPICS = ("/scene/obstacles", "/tf", "/vehicle/pose", "/reference/pose", "/planner/path",
          "/twdrone/cycle")


class Client:
    """A Foxglove WebSocket client: subscribes to every advertised channel, collects messages."""

    def __init__(self, port: int):
        self.port = port
        self.channels, self.by_sub = {}, {}
        self.messages = []  # (topic, log_time_ns, message)

    def __enter__(self):
        self.ws = connect(f"ws://127.0.0.1:{self.port}", subprotocols=SUBPROTOCOLS,
                          open_timeout=10).__enter__()
        self._subscribe()
        return self

    def __exit__(self, *exc):
        self.ws.__exit__(*exc)

    def _subscribe(self):
        deadline = time.monotonic() + 10
        while set(TOPICS) - set(self.channels) and time.monotonic() < deadline:
            msg = self.ws.recv(timeout=5)
            if isinstance(msg, str):
                op = json.loads(msg)
                if op["op"] == "advertise":
                    self.channels.update({c["topic"]: c for c in op["channels"]})
        subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(self.channels.values(), 1)]
        self.by_sub = {s["id"]: topic for s, topic in zip(subs, self.channels)}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def collect(self, seconds: float):
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                msg = self.ws.recv(timeout=left)
            except TimeoutError:
                break
            if isinstance(msg, bytes) and msg[0] == 1:
                sub, t = struct.unpack_from("<IQ", msg, 1)
                self.messages.append((self.by_sub[sub], t, json.loads(msg[13:])))

    def of(self, topic):
        return [m for t, _, m in self.messages if t == topic]


def cycle_record(i, t_wall):
    x = 0.01 * i
    return {"cycle": i, "t_sim": 0.02 * i, "t_wall": t_wall, "t_plan": 0.02 * i,
            "state": {"xi": [x, 0.0, 0.0], "eta": [0.1, 0.0, 0.0], "xi_dot": [0.5, 0, 0],
                      "eta_dot": [0, 0, 0]},
            "reference": {"xi_d": [x + 0.01, 0.0, 0.0], "xi_dot_d": [0.5, 0.0, 0.0]},
            "mode": "O-Ground", "plan": {"positions": [[x + 0.01 * j, 0.0, 0.0] for j in range(5)]},
            "command": {"f": 1.0, "eta_d": [0.1, 0, 0], "tau": None, "thrust_norm": 0.05}}


def test_parse_live():
    assert parse_live("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert parse_live("0.0.0.0:0") == ("0.0.0.0", 0)
    assert parse_live(":9000") == ("127.0.0.1", 9000)
    for bad in ("8765", "host:", "host:99999", "a b:1"):
        with pytest.raises(LiveError, match="HOST:PORT"):
            parse_live(bad)


def test_cycle_messages_follow_the_schemas():
    t = 1_700_000_000_123_456_789
    rec = cycle_record(3, t * 1e-9)
    out = dict(cycle_messages(rec, t))
    assert set(out) == set(TOPICS) - {"/scene/obstacles"}
    assert out["/twdrone/cycle"] == {k: v for k, v in rec.items() if k != "plan"}  # the path: below
    jsonschema.Draft202012Validator(CYCLE_SCHEMA).validate(out["/twdrone/cycle"])
    schemas = {"/tf": "FrameTransform", "/vehicle/pose": "PoseInFrame", "/reference/pose": "PoseInFrame",
               "/planner/path": "PosesInFrame"}
    for topic, name in schemas.items():
        jsonschema.validate(out[topic], json.loads(fg.schema_bytes(name)))
    assert out["/vehicle/pose"]["pose"]["position"] == {"x": 0.03, "y": 0.0, "z": 0.0}
    path = [p["position"]["x"] for p in out["/planner/path"]["poses"]]
    assert path == [0.03, 0.07]  # every 4th point of the plan (0.03 .. 0.07), and the last
    # a safe-action cycle (no state, no plan) still sends the record
    assert [topic for topic, _ in cycle_messages({"cycle": 4, "state": None}, t)] == ["/twdrone/cycle"]


def test_a_late_client_gets_the_obstacles_and_the_newest_cycles():
    cfg = load_config()
    live = LiveView("127.0.0.1:0", cfg).start()
    try:
        assert live.port > 0
        for i in range(100):  # nobody is watching: published, not sent, never blocked
            live.publish(cycle_record(i, time.time()))
        time.sleep(0.3)
        with Client(live.port) as client:
            for i in range(100, 150):
                live.publish(cycle_record(i, time.time()))
                time.sleep(0.005)
            client.collect(1.5)
    finally:
        stats = live.close()
    scenes = client.of("/scene/obstacles")
    assert scenes and len(scenes[0]["entities"]) == len(cfg.scenario.obstacles) == 3
    cycles = [m["cycle"] for m in client.of("/twdrone/cycle")]
    assert cycles and cycles[0] >= 100 and cycles == sorted(cycles) and cycles[-1] == 149
    assert client.of("/vehicle/pose") and client.of("/planner/path") and client.of("/reference/pose")
    assert stats["offered"] == 150 and stats["subscriptions"] >= len(TOPICS)


def test_a_room_from_a_mesh_is_served_live_as_the_log_draws_it(tmp_path):
    """config/maps/room.toml (a mesh, merged into 14 boxes when it loads): a late client gets one
    cube entity per box, each the box's size and place, the same SceneUpdate the log writes."""
    pytest.importorskip("trimesh")
    cfg = load_config("maps/room")
    boxes = [ob for ob in cfg.scenario.obstacles if ob.type == "box"]
    assert len(boxes) == len(cfg.scenario.obstacles) == 14
    live = LiveView("127.0.0.1:0", cfg).start()
    try:
        with Client(live.port) as client:
            live.publish(cycle_record(0, time.time()))
            client.collect(1.0)
    finally:
        live.close()
    scene = client.of("/scene/obstacles")[0]
    # each entity: the box, then its inflated region (translucent)
    assert len(scene["entities"]) == 14 and all(len(e["cubes"]) == 2 for e in scene["entities"])
    cubes = [e["cubes"][0] for e in scene["entities"]]
    for ob, cube in zip(boxes, cubes):
        assert [cube["size"][k] for k in ("x", "y", "z")] == pytest.approx(list(ob.size))
        assert [cube["pose"]["position"][k] for k in ("x", "y", "z")] == pytest.approx(list(ob.center))
    from twdrone_mav.model.obstacles import inflation
    # what the log's /scene/obstacles holds (writer.py: the same builder, the same inflation)
    logged = fg.scene_update(cfg.scenario.obstacles, 0, inflation(cfg.vehicle.d, cfg.vehicle.l))
    assert [e["cubes"] for e in logged["entities"]] == [e["cubes"] for e in scene["entities"]]


def test_a_client_joining_a_realtime_sim_sees_it_fly(tmp_path):
    """`twdrone sim --realtime --live`: a client connects once the vehicle is armed, receives the
    obstacles, poses, planned paths and cycle records, and the run reaches its goal."""
    out = tmp_path / "run"
    cmd = [*CLI, "sim", "--realtime", "--live", "127.0.0.1:0", "--out", str(out), "--quiet",
           "--no-plots", "--set", "scenario.duration=6", "--set", "scenario.goal=[0.3, -0.3, 0.0]",
           "--set", "sitl.sim_nice=true", *REALTIME_PLANNER]   # the SITL at the companion's priority
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines, port = [], []

    def read_stderr():
        for line in proc.stderr:
            lines.append(line)
            if line.startswith("live view: ws://"):
                port.append(int(line.split()[2].rsplit(":", 1)[1]))

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 180
        truth = out / "sitl_truth.json"
        while time.monotonic() < deadline and proc.poll() is None:
            if port and truth.exists() and _armed(truth):
                break
            time.sleep(0.1)
        assert port and proc.poll() is None, "".join(lines)[-3000:]
        with Client(port[0]) as client:  # the run is already flying
            client.collect(2.0)
        stdout, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=5)
    assert proc.returncode == 0, "".join(lines)[-3000:]
    cycles = [m["cycle"] for m in client.of("/twdrone/cycle")]
    assert cycles and cycles[0] > 0, "joined after the start, so the first record seen is not cycle 0"
    assert len(client.of("/scene/obstacles")[0]["entities"]) == 3
    assert client.of("/vehicle/pose") and client.of("/planner/path") and client.of("/tf")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reached_goal"], summary
    assert summary["live"]["subscriptions"] >= len(TOPICS) and summary["live"]["error"] is None


def _armed(path: Path) -> bool:
    try:
        return bool(json.loads(path.read_text())["armed"])
    except (OSError, ValueError, KeyError):
        return False


def test_the_foxglove_layout_shows_only_topics_we_serve():
    layout = json.loads((Path(__file__).resolve().parent.parent / "docs" / "foxglove_layout.json").read_text())
    panels = layout["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    kinds = {name.split("!")[0] for name in panels}
    assert {"3D", "Plot", "RawMessages"} <= kinds
    used = set(panels["3D!twdrone"]["topics"])
    for name, config in panels.items():
        used |= {p["value"].split(".")[0] for p in config.get("paths", [])}
        if "topicPath" in config:
            used.add(config["topicPath"].split(".")[0])
    served = set(TOPICS) | {"/sensing/points", "/sensing/map"}   # the sensing ones: sensed runs
    assert used <= served, used - served
    # every plotted field exists in a cycle record
    rec = {**cycle_record(1, 0.0), "planner": {"plan_ms": 1.0, "ess": 2.0}}
    for config in panels.values():
        for p in config.get("paths", []):
            node = rec
            for part in p["value"].removeprefix("/twdrone/cycle.").replace("]", "").replace("[", ".").split("."):
                node = node[int(part)] if isinstance(node, list) else node[part]
            assert isinstance(node, (int, float)), p["value"]
