"""The MCAP log: content, Foxglove schemas, non-blocking queue, recovery after kill -9, plots."""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from helpers.log_synthetic import make_record, mavlink_packets
from twdrone_mav.evidence import foxglove as fg
from twdrone_mav.errors import LogError
from twdrone_mav.evidence.reader import read_config, read_cycles, read_log, read_metadata
from twdrone_mav.evidence.repair import repair_log
from twdrone_mav.evidence.schema import CYCLE_SCHEMA, MAVLINK_SCHEMA
from twdrone_mav.evidence.writer import McapLogger
from twdrone_mav.model.dynamics import rotation
from twdrone_mav.evidence.plots import _arrays, _attitude, _position, _thrust, write_plots
from twdrone_mav.tools.plot import main_plot
from twdrone_mav.evidence.record import CYCLE_TOPIC

N = 200
# the official Foxglove schemas, as vendored in the package (their README says from where)
OFFICIAL = Path(fg.__file__).resolve().parent / "foxglove_schemas"
FOXGLOVE_TOPICS = {"/scene/obstacles": "SceneUpdate", "/tf": "FrameTransform",
                   "/vehicle/pose": "PoseInFrame", "/reference/pose": "PoseInFrame",
                   "/planner/path": "PosesInFrame"}
T0 = 1.7e9


def _records(n=N, **kw):
    return [make_record(i, n, t_wall=T0 + 0.02 * i, **kw) for i in range(n)]


def _write(path, cfg, records, packets=(), **kw):
    logger = McapLogger.from_config(path, cfg, {"seed": 7, "command": "pytest"}) if not kw else \
        McapLogger(path, cfg.to_dict(), {}, cfg.scenario.obstacles, **kw)
    logger.start()
    for rec in records:
        for raw in packets:
            logger.log_mavlink("rx", rec["t_wall"], raw)
        assert logger.log_cycle(rec)
        if packets:
            logger.log_mavlink("tx", rec["t_wall"] + 0.001, packets[0])
    return logger.close()


@pytest.fixture(scope="module")
def logged(tmp_path_factory, cfg):
    path = tmp_path_factory.mktemp("log") / "log.mcap"
    records = _records()
    stats = _write(path, cfg, records, mavlink_packets(1))
    return path, records, stats


def _summary(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def _topic_counts(path):
    s = _summary(path)
    return {ch.topic: s.statistics.channel_message_counts.get(cid, 0) for cid, ch in s.channels.items()}


def test_one_cycle_record_per_cycle_in_order(logged):
    path, records, stats = logged
    assert stats["cycles_written"] == N and stats["cycles_dropped"] == 0 and stats["error"] is None
    assert stats["mavlink_written"] == 4 * N and stats["bytes"] == os.path.getsize(path)
    cycles = read_cycles(path)
    assert [c["cycle"] for c in cycles] == list(range(N))
    assert cycles == records  # JSON round-trips every float exactly
    assert jsonschema.Draft202012Validator(CYCLE_SCHEMA).is_valid(cycles[0])


def test_file_has_a_valid_summary(logged):
    path, _, stats = logged
    summary = _summary(path)
    assert summary is not None and summary.statistics.chunk_count >= 1
    assert summary.statistics.message_count == stats["messages"]
    counts = _topic_counts(path)
    assert counts["/twdrone/cycle"] == N and counts["/tf"] == N and counts["/planner/path"] == N
    assert counts["/mavlink/rx"] == 3 * N and counts["/mavlink/tx"] == N
    assert counts["/scene/obstacles"] == 1
    with open(path, "rb") as f:  # the index-based reader sees the same messages
        n = sum(1 for _ in make_reader(f).iter_messages(topics=["/twdrone/cycle"]))
    assert n == N


@pytest.fixture(scope="module")
def validated(logged):
    """topic -> messages of the synthetic log validated against their embedded schemas."""
    return _validate_against_embedded_schemas(logged[0])


def test_foxglove_topics_follow_the_official_schemas(logged, validated):
    path, _, _ = logged
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {ch.topic: ch for ch in summary.channels.values()}
    for topic, name in FOXGLOVE_TOPICS.items():
        official = json.loads((OFFICIAL / f"{name}.json").read_text())
        schema = summary.schemas[channels[topic].schema_id]
        assert schema.name == official["title"] == f"foxglove.{name}"
        assert schema.encoding == "jsonschema" and channels[topic].message_encoding == "json"
        assert json.loads(schema.data) == official
    # every message of each topic was validated against that schema
    assert {t: validated[t] for t in FOXGLOVE_TOPICS} == {
        "/scene/obstacles": 1, "/tf": N, "/vehicle/pose": N, "/reference/pose": N, "/planner/path": N}


def test_cycle_and_mavlink_messages_follow_their_schemas(logged, validated):
    path, _, _ = logged
    seen = validated
    assert seen["/twdrone/cycle"] == N and seen["/mavlink/rx"] == 3 * N and seen["/mavlink/tx"] == N
    embedded = _embedded_schemas(path)
    assert embedded["/twdrone/cycle"] == CYCLE_SCHEMA and embedded["/mavlink/rx"] == MAVLINK_SCHEMA


def _embedded_schemas(path) -> dict:
    """topic -> the JSON schema the file itself carries for it."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {ch.topic: json.loads(summary.schemas[ch.schema_id].data) for ch in summary.channels.values()}


def _validate_against_embedded_schemas(path) -> dict:
    """Validate every message of the log against the schema embedded for its topic (the Foxglove
    ones must be the vendored official schemas); returns topic -> messages validated."""
    seen = {}
    with open(path, "rb") as f:
        validators = {}
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in validators:
                data = json.loads(schema.data)
                if schema.name.startswith("foxglove."):
                    official = json.loads((OFFICIAL / f"{schema.name.split('.')[1]}.json").read_text())
                    assert data == official, f"{channel.topic}: not the official {schema.name}"
                jsonschema.Draft202012Validator.check_schema(data)
                validators[channel.topic] = jsonschema.Draft202012Validator(data)
            validators[channel.topic].validate(json.loads(message.data))
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    return seen


@pytest.fixture(scope="module")
def real_log(tmp_path_factory):
    """A log written by the real-time loop itself (in process, on a fake clock): planned cycles,
    a telemetry dropout long enough for stale-telemetry safe-action cycles, NaN telemetry, and
    recovery from both."""
    from helpers.clocks import FakeClock
    from helpers.inprocess import DrivingVehicle, realtime_loop, small_config
    mp = pytest.MonkeyPatch()
    try:
        cfg = small_config()
        path = tmp_path_factory.mktemp("real") / "log.mcap"
        logger = McapLogger.from_config(path, cfg, {"seed": 3, "command": "pytest"}).start()
        clock = FakeClock()
        vehicle = DrivingVehicle(clock, dropouts=[(0.2, 0.55)], nan=[(0.8, 0.9)])
        loop, _, _, rec = realtime_loop(mp, cfg, vehicle, duration=1.2, logger=logger, seed=3)
        result = loop.run()
        stats = logger.close()
    finally:
        mp.undo()
    assert result.stopped_by == "duration" and stats["cycles_dropped"] == 0
    return path, rec.records, cfg


def test_real_logs_with_safe_action_cycles_follow_their_own_schemas(real_log):
    path, records, cfg = real_log
    cycles = read_cycles(path)
    assert cycles == json.loads(json.dumps(records))   # every record as the loop handed it over
    safety = [c["safety"] for c in cycles]
    assert "stale telemetry" in safety and "nan state" in safety and safety[-1] is None
    safe = [c for c in cycles if c["safety"]]
    assert all(c["mode"] is None and c["planner"] is None and c["reference"] is None for c in safe)
    assert any(c["state"]["xi"] == [None, None, None] for c in safe)   # the NaN state
    seen = _validate_against_embedded_schemas(path)
    planned = len(cycles) - len(safe)
    finite = sum(1 for c in cycles if None not in c["state"]["xi"] + c["state"]["eta"])
    assert seen[CYCLE_TOPIC] == len(cycles)
    assert seen["/tf"] == seen["/vehicle/pose"] == finite
    assert seen["/reference/pose"] == seen["/planner/path"] == planned
    assert seen["/scene/obstacles"] == 1
    # the schema is not vacuous: a record that breaks it is refused
    validator = jsonschema.Draft202012Validator(_embedded_schemas(path)[CYCLE_TOPIC])
    for bad in ({**safe[0], "mode": "Hover"}, {**safe[0], "cycle": -1},
                {**safe[0], "state": {**safe[0]["state"], "xi": [0.0, 0.0]}},
                {k: v for k, v in cycles[0].items() if k != "mode"}):
        assert not validator.is_valid(bad)


def test_log_time_is_t_wall_and_tf_is_the_state(logged):
    path, records, _ = logged
    _, messages = read_log(path)
    tfs = [(t, m) for topic, t, m in messages if topic == "/tf"]
    assert [t for t, _ in tfs] == [round(r["t_wall"] * 1e9) for r in records]
    t, tf = tfs[150]
    rec = records[150]
    assert tf["parent_frame_id"] == "world" and tf["child_frame_id"] == "base_link"
    assert [tf["translation"][k] for k in "xyz"] == rec["state"]["xi"]
    assert tf["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9}
    q = tf["rotation"]
    assert np.allclose(_quat_matrix(q), rotation(np.array(rec["state"]["eta"])), atol=1e-12)
    path_msg = next(m for topic, _, m in read_log(path)[1] if topic == "/planner/path")
    assert len(path_msg["poses"]) == len(records[0]["plan"]["positions"])


def _quat_matrix(q):
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("axis", [(0, 0, 1), (0, 1, 0), (1, 0, 0), (0, 0, -1), (1, -2, 0.5)])
def test_cylinder_local_z_is_the_axis(axis):
    a = np.array(axis, dtype=float) / np.linalg.norm(axis)
    R = _quat_matrix(fg.quaternion_z_to(axis))
    assert np.allclose(R @ [0, 0, 1], a) or np.allclose(R @ [0, 0, 1], -a)
    assert np.allclose(R.T @ R, np.eye(3))


def test_scene_has_the_obstacles(logged, cfg):
    path, _, _ = logged
    scene = next(m for topic, _, m in read_log(path)[1] if topic == "/scene/obstacles")
    assert len(scene["entities"]) == len(cfg.scenario.obstacles)
    lying = scene["entities"][0]["cylinders"][0]  # config/paper.toml: axis y, infinite
    assert lying["size"]["z"] == fg.INFINITE_DRAW_LENGTH and lying["size"]["x"] == pytest.approx(0.1)
    assert [lying["pose"]["position"][k] for k in "xyz"] == list(cfg.scenario.obstacles[0].center)


def test_metadata_holds_config_versions_run_and_stats(logged, cfg):
    path, _, _ = logged
    assert read_config(path) == cfg.to_dict()
    meta = read_metadata(path)
    import twdrone_mav
    assert meta["twdrone.versions"]["twdrone_mav"] == twdrone_mav.__version__
    assert {"numpy", "numba", "pymavlink", "python"} <= set(meta["twdrone.versions"])
    assert meta["twdrone.run"] == {"seed": "7", "command": "pytest"}
    assert meta["twdrone.stats"]["cycles_written"] == str(N)
    assert meta["twdrone.stats"]["cycles_dropped"] == "0"


def test_raw_mavlink_can_be_refed(logged):
    from pymavlink.dialects.v20 import common
    path, _, _ = logged
    packets = mavlink_packets(1)
    rx = [m for topic, _, m in read_log(path)[1] if topic == "/mavlink/rx"]
    assert [m["raw"] for m in rx[:3]] == packets
    assert [m["name"] for m in rx[:3]] == ["ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT"]
    assert rx[0]["msgid"] == common.MAVLINK_MSG_ID_ATTITUDE and rx[0]["sysid"] == 1
    parser = common.MAVLink(None)
    msgs = [parser.parse_char(m["raw"]) for m in rx[:3]]
    assert [m.get_type() for m in msgs] == ["ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT"]


def test_nan_and_unencodable_records_do_not_stop_the_writer(tmp_path, cfg):
    records = _records(5)
    records[1]["state"]["xi"][0] = float("nan")
    records[2]["command"]["f"] = np.float64(1.5)
    records[2]["plan"]["positions"] = np.zeros((3, 3))
    records[3]["safety"] = object()
    path = tmp_path / "odd.mcap"
    logger = McapLogger(path, cfg.to_dict(), {}, cfg.scenario.obstacles).start()
    for rec in records:
        logger.log_cycle(rec)
    stats = logger.close()
    assert stats["cycles_written"] == 4 and stats["cycles_dropped"] == 1 and stats["unencodable"] == 1
    assert "cannot encode" in stats["error"]
    cycles = read_cycles(path)
    assert [c["cycle"] for c in cycles] == [0, 1, 2, 4]
    assert cycles[1]["state"]["xi"][0] is None and cycles[2]["command"]["f"] == 1.5
    assert _topic_counts(path)["/tf"] == 3  # no transform for the NaN state


def test_a_control_thread_that_never_sleeps_does_not_starve_the_log(tmp_path, cfg):
    """Paced (the real-time loop), the writer encodes only while the control thread sleeps; a
    loop that overruns never sleeps long enough. Within MAX_DEFER_S the writer catches up anyway:
    the records reach the file while the run goes on (once they waited for the run's end,
    then the queue filled), and nothing is dropped."""
    from twdrone_mav.evidence.writer import MAX_DEFER_S
    path = tmp_path / "busy.mcap"
    logger = McapLogger(path, cfg.to_dict(), {}, (), flush_interval=0.1).start()
    try:
        logger.pace(0.0)            # the control thread is busy from now on, never quiet
        for rec in _records(40):
            logger.log_cycle(rec)
        deadline = time.monotonic() + MAX_DEFER_S + 3.0
        on_disk = 0
        while time.monotonic() < deadline and on_disk < 40:
            time.sleep(0.1)
            try:
                on_disk = len(read_cycles(path))
            except LogError:
                on_disk = 0
        assert on_disk == 40, f"{on_disk} of 40 records on disk while the run goes on"
        assert logger._catch_ups >= 1
    finally:
        stats = logger.close()
    assert stats["cycles_written"] == 40 and stats["dropped"] == 0
    assert stats["catch_ups"] >= 1   # and the summary says so (summary.json log.catch_ups)


def test_a_paced_writer_waits_while_the_control_thread_runs_and_wakes_when_it_sleeps(
        tmp_path, cfg, monkeypatch):
    """While the control thread runs the writer encodes nothing; pace() (the thread goes to
    sleep) lets it write (MAX_DEFER_S made long here, so that the writer's catch-up cannot be
    what writes them)."""
    from twdrone_mav.evidence import writer as writer_module
    monkeypatch.setattr(writer_module, "MAX_DEFER_S", 60.0)
    path = tmp_path / "paced.mcap"
    logger = McapLogger(path, cfg.to_dict(), {}, (), flush_interval=0.1).start()
    try:
        logger.pace(0.0)            # busy from now on
        for rec in _records(10):
            logger.log_cycle(rec)
        time.sleep(0.5)
        assert logger.stats()["cycles_written"] == 0   # nothing while the control thread runs
        logger.pace(30.0)           # asleep for 30 s: write now
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and logger.stats()["cycles_written"] < 10:
            time.sleep(0.05)
        assert logger.stats()["cycles_written"] == 10
        assert logger._catch_ups == 0
    finally:
        stats = logger.close()
    assert stats["cycles_written"] == 10 and stats["dropped"] == 0


def test_full_queue_drops_and_counts_instead_of_blocking(tmp_path, cfg, caplog):
    path = tmp_path / "stalled.mcap"
    logger = McapLogger(path, cfg.to_dict(), {}, (), queue_size=8, flush_interval=0.1)
    release = threading.Event()
    handle = logger._handle
    logger._handle = lambda item: (release.wait(), handle(item))  # a writer stalled on I/O
    logger.start()
    records, raw = _records(40), mavlink_packets(1)[0]
    box = {}

    def producer():  # the control loop's side; were a call to wait, it would wait for ever
        box["mav"] = [logger.log_mavlink("rx", T0, raw) for _ in range(20)]
        box["cyc"] = [logger.log_cycle(rec) for rec in records]

    caller = threading.Thread(target=producer, daemon=True)
    caller.start()
    caller.join(60.0)   # a bound against a hang only
    assert not caller.is_alive() and not release.is_set(), "a call waited for the stalled writer"
    mav_ok, cyc_ok = box["mav"], box["cyc"]
    # 8 slots, the last 2 kept for cycles: MAVLink is refused first, cycles get the reserve
    assert 5 <= sum(mav_ok) <= 7 and 1 <= sum(cyc_ok) <= 3
    assert sum(mav_ok) + sum(cyc_ok) <= 9
    release.set()
    with caplog.at_level("WARNING", logger="twdrone_mav.evidence.writer"):
        stats = logger.close()
    assert stats["cycles_written"] == sum(cyc_ok) and stats["cycles_dropped"] == 40 - sum(cyc_ok)
    assert stats["mavlink_dropped"] == 20 - sum(mav_ok) and stats["dropped"] > 0
    assert "dropped" in caplog.text
    assert len(read_cycles(path)) == sum(cyc_ok)
    assert read_metadata(path)["twdrone.stats"]["cycles_dropped"] == str(40 - sum(cyc_ok))
    # calls after close are refused and counted, never raise
    assert logger.log_cycle(records[0]) is False


def test_flushed_by_time_while_running(tmp_path, cfg):
    path = tmp_path / "live.mcap"
    logger = McapLogger(path, cfg.to_dict(), {}, cfg.scenario.obstacles, flush_interval=0.1).start()
    for rec in _records(10):
        logger.log_cycle(rec)
    assert _wait_for_cycles(path, 10) == list(range(10))  # flushed while running: no footer yet
    assert path.read_bytes()[-8:] != b"\x89MCAP0\r\n"
    logger.close()
    assert path.read_bytes()[-8:] == b"\x89MCAP0\r\n"


def _wait_for_cycles(path, n, timeout=60.0):
    """The cycle indices in a log still being written, once it holds at least n (a bound
    against a hang only)."""
    deadline = time.monotonic() + timeout
    got = []
    while time.monotonic() < deadline:
        try:
            got = [c["cycle"] for c in read_cycles(path)]
        except LogError:
            got = []
        if len(got) >= n:
            return got
        time.sleep(0.02)
    return got


_CHILD = r"""
import sys, time
sys.path.insert(0, {tests!r})
from helpers.log_synthetic import make_record, mavlink_packets
from twdrone_mav.evidence.writer import McapLogger
from twdrone_mav.settings import load_config
cfg = load_config()
logger = McapLogger({path!r}, cfg.to_dict(), {{}}, cfg.scenario.obstacles, flush_interval=0.1,
                    chunk_size=1 << 24)
logger.start()
packets = mavlink_packets(1)
print("ready", flush=True)
i, t0 = 0, time.monotonic()
while True:
    for raw in packets:
        logger.log_mavlink("rx", time.time(), raw)
    logger.log_cycle(make_record(i, 10000))
    i += 1
    time.sleep(max(0.0, t0 + 0.02 * i - time.monotonic()))
"""


def test_kill_9_recovery(tmp_path):
    path = tmp_path / "killed.mcap"
    code = _CHILD.format(tests=str(Path(__file__).parent), path=str(path))
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env)
    try:
        assert child.stdout.readline().strip() == b"ready"
        # kill it once the file (flushed by time, no footer) shows 60 cycles written
        on_disk = _wait_for_cycles(path, 60)
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    assert len(on_disk) >= 60, "the writer never flushed while running"
    cycles = read_cycles(path)
    assert [c["cycle"] for c in cycles] == list(range(len(cycles)))  # none lost before the cut
    assert len(cycles) >= len(on_disk)  # what was on disk before the kill is still there
    assert path.read_bytes()[-8:] != b"\x89MCAP0\r\n"  # really cut short: no footer, no magic
    fixed = tmp_path / "fixed.mcap"
    result = repair_log(path, fixed)
    assert result["truncated"] and result["cycles"] == len(cycles)
    summary = _summary(fixed)
    assert summary is not None
    assert _topic_counts(fixed)["/twdrone/cycle"] == len(cycles)
    assert summary.statistics.message_count == result["messages"]
    assert read_cycles(fixed) == cycles
    assert read_config(fixed) == read_config(path)
    assert repair_log(fixed, tmp_path / "again.mcap")["truncated"] is False


def test_unreadable_files_raise_log_error_naming_the_file(tmp_path, cfg):
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n" * 10)
    for bad in (text, tmp_path / "missing.mcap"):
        with pytest.raises(LogError, match=bad.name):
            read_cycles(bad)
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/chatter", "json", w.register_schema("x", "jsonschema", b"{}"))
        w.add_message(ch, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    with pytest.raises(LogError, match="foreign.mcap.*not a twdrone log"):
        read_log(foreign)
    empty = tmp_path / "empty.mcap"
    McapLogger(empty, cfg.to_dict(), {}, ()).start().close()
    with pytest.raises(LogError, match="empty.mcap.*no /twdrone/cycle"):
        read_cycles(empty)
    with pytest.raises(LogError, match="notes.mcap"):
        repair_log(text, tmp_path / "out.mcap")


def _pixels(path):
    import matplotlib.image
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return matplotlib.image.imread(path)[..., :3]


def _drawn_fraction(path, empty_path):
    """The share of the pixels that differ from the same figure with no data in it."""
    a, b = _pixels(path), _pixels(empty_path)
    assert a.shape == b.shape
    return float(np.mean(np.any(np.abs(a - b) > 0.1, axis=-1)))


def _no_data(records):
    """The records with every number gone (axes, legends and titles stay)."""
    nan3 = [None, None, None]
    return [{**r, "state": {k: nan3 for k in r["state"]}, "reference": None,
             "command": {"f": None, "eta_d": nan3, "tau": None}} for r in records]


FIGURES = ["position.png", "attitude.png", "thrust.png", "path_top.png", "path_side.png", "modes.png"]


def test_plots_are_built_from_the_log(logged, tmp_path, cfg, capsys):
    path, records, _ = logged
    out = tmp_path / "from_log"
    assert main_plot(argparse.Namespace(log=str(path), out=str(out))) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(FIGURES)
    assert capsys.readouterr().out.split() == [str(out / name) for name in FIGURES]
    # the data is drawn: each figure differs from the same one without data (a blank PNG, or
    # axes alone, would not); the mode timeline has no "no data" form, it is all data
    empty = write_plots(_no_data(records), cfg.to_dict(), tmp_path / "empty")
    for name, e in zip(FIGURES, empty):
        if name != "modes.png":
            assert _drawn_fraction(out / name, e) > 0.005, name
    white = np.all(_pixels(out / "modes.png") > 0.95, axis=-1)
    assert 0.02 < 1 - white.mean() < 0.9
    # the same figures straight from the records: the log held everything the plots need
    direct = write_plots(records, cfg.to_dict(), tmp_path / "direct")
    assert all(Path(p).read_bytes() == (out / Path(p).name).read_bytes() for p in direct)
    # different records give different figures
    other = write_plots(_records(scale=0.7), cfg.to_dict(), tmp_path / "other")
    assert all(Path(p).read_bytes() != (out / Path(p).name).read_bytes()
               for p in other if Path(p).name in ("position.png", "path_top.png", "path_side.png"))
    # obstacles may also come as a list (no scenario then: no start and goal marks)
    from twdrone_mav.evidence.plots import _scene
    assert _scene(list(cfg.scenario.obstacles)) == (list(cfg.scenario.obstacles), None, 0.0)
    with pytest.raises(ValueError, match="no cycle records"):
        write_plots([], cfg.to_dict(), tmp_path / "none")


def test_the_battery_figure_comes_only_with_a_battery_in_the_log(logged, tmp_path, cfg):
    _, records, _ = logged
    assert "battery" not in records[0]   # a log without the field: no battery.png
    with_battery = [{**r, "battery": {"voltage": 12.4 - 0.01 * i, "current": 2.0,
                                      "remaining": 0.9 - 0.002 * i}} for i, r in enumerate(records)]
    paths = write_plots(with_battery, cfg.to_dict(), tmp_path / "battery")
    assert [Path(p).name for p in paths] == [*FIGURES, "battery.png"]
    d = _arrays(with_battery)
    np.testing.assert_allclose(d["battery"][:, 0], [r["battery"]["voltage"] for r in with_battery])
    unknown = [{**r, "battery": {"voltage": None, "current": None, "remaining": None}}
               for r in with_battery]
    empty = write_plots(unknown, cfg.to_dict(), tmp_path / "unknown")
    assert "battery.png" not in [Path(p).name for p in empty]
    flat = [{**r, "battery": {**r["battery"], "remaining": 0.5}} for r in with_battery]
    other = write_plots(flat, cfg.to_dict(), tmp_path / "flat")
    assert _drawn_fraction(paths[-1], other[-1]) > 0.005   # other data draws otherwise


def test_figures_plot_the_records_values(logged):
    _, records, _ = logged
    d = _arrays(records)
    t = np.array([r["t_sim"] for r in records]) - records[0]["t_sim"]
    for fig, actual, desired in ((_position(d), "xi", "xi_d"), (_attitude(d), "eta", "eta_d")):
        axes = fig.axes
        assert len(axes) == 3
        for k, ax in enumerate(axes):
            np.testing.assert_array_equal(ax.lines[0].get_xdata(), t)
            want = [r["state"][actual][k] for r in records]
            np.testing.assert_array_equal(ax.lines[0].get_ydata(), want)
            section = "reference" if desired == "xi_d" else "command"
            np.testing.assert_array_equal(ax.lines[1].get_ydata(),
                                          [r[section][desired][k] for r in records])
    (ax,) = _thrust(d).axes
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), [r["command"]["f"] for r in records])


def test_plots_of_a_real_log_with_safe_action_cycles(real_log, tmp_path):
    path, records, _ = real_log
    out = tmp_path / "plots"
    assert main_plot(argparse.Namespace(log=str(path), out=str(out))) == 0
    # the SITL reports a battery and the estimate is on by default: their figures come too
    extra = [name for name, key in (("battery.png", "battery"), ("disturbance.png", "disturbance"))
             if any(r.get(key) for r in records)]
    assert sorted(p.name for p in out.iterdir()) == sorted(FIGURES + extra)
    for name in FIGURES + extra:
        assert _pixels(out / name).std() > 0.05, name


def test_boxes_and_spheres_are_drawn_as_cubes_and_spheres():
    """foxglove.SceneUpdate of a turned box, a sphere and a cylinder: valid against the official
    schema; the box a cube of its size turned by its yaw (and one grown by the inflation), the
    sphere a sphere of its diameter."""
    from twdrone_mav.settings import Obstacle
    obstacles = [Obstacle(type="box", center=(1.0, 2.0, 0.3), size=(0.4, 0.2, 0.6), yaw=0.5,
                          name="room.stl box 0"),
                 Obstacle(type="sphere", center=(0.0, 1.0, 0.5), radius=0.25),
                 Obstacle(center=(2.0, 0.0, 0.14), axis=(0.0, 1.0, 0.0), radius=0.05)]
    msg = fg.scene_update(obstacles, 10**9, inflation=0.2)
    official = json.loads((OFFICIAL / "SceneUpdate.json").read_text())
    jsonschema.Draft202012Validator(official).validate(msg)
    box, sphere, cyl = msg["entities"]
    assert [len(e["cubes"]) for e in msg["entities"]] == [2, 0, 0]
    assert box["cubes"][0]["size"] == {"x": 0.4, "y": 0.2, "z": 0.6}
    assert box["cubes"][1]["size"] == pytest.approx({"x": 0.8, "y": 0.6, "z": 1.0})
    q = box["cubes"][0]["pose"]["orientation"]
    assert (q["z"], q["w"]) == pytest.approx((math.sin(0.25), math.cos(0.25)))
    assert {"key": "name", "value": "room.stl box 0"} in box["metadata"]
    assert sphere["spheres"][0]["size"] == {"x": 0.5, "y": 0.5, "z": 0.5}
    assert sphere["spheres"][1]["size"]["x"] == pytest.approx(0.9)
    assert len(cyl["cylinders"]) == 2 and not cyl["cubes"] and not cyl["spheres"]


def test_plots_draw_boxes_and_spheres_in_top_and_side_views():
    """A box's patch is the outline of its corners projected (a rectangle when axis-aligned,
    its grown outline dotted), filled where the path passes beside it and outlined where the
    path passes under it; a sphere is a circle."""
    from twdrone_mav.evidence import plots
    table = {"type": "box", "center": [2.5, 0.0, 0.625], "size": [1.0, 2.0, 0.05]}
    path = np.array([[x, 0.0, 0.0] for x in np.linspace(0.0, 5.0, 51)])
    top = plots._obstacle_patches(table, (0, 1), 0.2, 10.0, path)
    assert len(top) == 2 and not top[0].get_fill()           # driven under: an outline
    np.testing.assert_allclose(sorted(map(tuple, top[0].get_xy()[:4])),
                               [(2.0, -1.0), (2.0, 1.0), (3.0, -1.0), (3.0, 1.0)])
    side = plots._obstacle_patches(table, (0, 2), 0.2, 10.0, path + [0.0, 0.0, 0.62])
    assert side[0].get_fill()                                 # the path meets it in that view
    turned = plots._obstacle_patches({**table, "yaw": math.pi / 4}, (0, 1), 0.0, 10.0)
    assert len(turned) == 1 and len(turned[0].get_xy()) == 5   # 4 corners, closed
    ball = plots._obstacle_patches({"type": "sphere", "center": [1, 2, 0.5], "radius": 0.3},
                                   (0, 2), 0.2, 10.0)
    assert [round(p.get_radius(), 9) for p in ball] == [0.3, 0.5]
