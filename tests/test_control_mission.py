"""A mission, not one scenario (issue 35): `--duration 0` runs until told to stop or until the
battery ends it; each goal a GCS sends is a leg, and with log.segment_on_goal each leg is a log
segment of the one run, which `twdrone replay` takes as a folder.

End to end over MAVLink in lockstep against the SITL: three GCS goals in a row, each sent once
the vehicle has held still on the ground at the last one, then a stop; the SITL's truth (after
the vehicle settled) says where it ended, on the ground and disarmed, and the folder replays bit
for bit. A mission with no duration that the battery ends. The pieces: segments named, listed,
rolled on time, size and request, pruned during a run (never the current run's).
"""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from helpers.mavlink_peers import Sitl, udpout
from twdrone_mav.cli import main as cli_main
from twdrone_mav.control.ending import cycles_of
from twdrone_mav.control.loop import CompanionLoop
from twdrone_mav.control.summary import RunTally, make_summary
from twdrone_mav.errors import LogError
from twdrone_mav.evidence.reader import log_is_complete, read_metadata, read_run
from twdrone_mav.evidence.run_folders import (prune_segments, segment_index, segment_path,
                                              segments)
from twdrone_mav.evidence.writer import McapLogger
from twdrone_mav.link.connection import Link
from twdrone_mav.planner.reference import GOAL_DISTANCE_M
from twdrone_mav.settings import DEFAULT_CONFIG, ConfigError, load_config
from twdrone_mav.tools.goal import send_goal
from twdrone_mav.tools.replay import replay_log
from twdrone_mav.tools.service import unit_text

POSTS = DEFAULT_CONFIG.parent / "scenarios" / "posts.toml"   # a drive-only course
SMALL = ("planner.K=256", "planner.k_aux=64", "safety.min_battery_start=0")
LEGS = [(1.0, -0.4, 0.0), (1.1, 0.6, 0.0), (0.1, 0.1, 0.0)]   # the GCS's goals, in turn
HOLD_CYCLES = 25        # the vehicle holds still at a goal this long before the next is sent
STILL_M_S = 0.05


def mission(tmp_path, overrides, legs, stop_after_last=True):
    """The companion loop in process, `--duration 0`, against a lockstep SitlServer; a GCS (the
    per-cycle hook, with send_goal: `twdrone goal`'s code) sends each of legs once the vehicle
    has held still at the previous goal, and stops the run once it holds at the last. Returns
    (result, records, summary, truth, cfg, sent-at cycles)."""
    cfg = load_config(POSTS, [*SMALL, *overrides])
    sitl = Sitl(cfg, lockstep=True)
    try:
        cfg = load_config(POSTS, [*SMALL, *overrides, f'link.connection="{udpout(sitl.port())}"'])
        logger = McapLogger.from_config(tmp_path / "log.mcap", cfg).start()
        link = Link(cfg.link, cfg.vehicle)
        counted, records, sent_at = RunTally(cfg), [], []
        todo = list(legs)
        box = {"goal": np.asarray(cfg.scenario.goal, dtype=float), "held": 0}

        def gcs(record):
            counted.add(record)
            records.append(record)
            x = record.state.vector()
            still = np.linalg.norm(x[6:9]) < STILL_M_S and x[2] < 0.02
            box["held"] = box["held"] + 1 if still and np.linalg.norm(x[0:3] - box["goal"]) < GOAL_DISTANCE_M else 0
            if box["held"] < HOLD_CYCLES or len(sent_at) > len(legs) - len(todo):
                return
            if not todo:
                if stop_after_last:
                    loop.stop()
                return
            goal = todo.pop(0)
            box["goal"], box["held"] = np.asarray(goal), 0
            sent_at.append(record.cycle)
            send_goal(f"udpout:127.0.0.1:{link.local_address()[1]}", goal, (1, 191), timeout=0.05)

        loop = CompanionLoop(cfg, link, lockstep=True, logger=logger, status=gcs, duration=0)
        link.open()
        try:
            res = loop.run()
        finally:
            link.close()
            log_stats = logger.close()
        time.sleep(0.2)
        truth = sitl.server.truth()
    finally:
        sitl.stop()
    return res, records, make_summary(cfg, counted, res, truth, log_stats, {}), truth, cfg, sent_at


def test_three_gcs_goals_in_a_row_each_a_leg_and_a_segment_until_told_to_stop(tmp_path):
    res, records, summary, truth, cfg, sent_at = mission(
        tmp_path, ["scenario.goal=[0.3, -0.3, 0.0]", "log.segment_on_goal=true", "log.segment_s=0"], LEGS)
    assert len(sent_at) == 3 and summary["stopped_by"] == "stopped"
    accepted = [g.goal for r in records for g in (r.goals or []) if g.accepted]
    assert np.allclose(accepted, LEGS, atol=1e-6) and summary["goal_changes"] == 3
    # it held still on the ground at each goal before the next was sent (the hook's rule), and
    # the SITL's truth after the end: at the last goal, on the ground, at rest and disarmed
    x = np.asarray(truth["state"])
    assert np.linalg.norm(x[0:3] - LEGS[-1]) <= GOAL_DISTANCE_M, x[0:3]
    assert truth["on_ground"] and not truth["armed"] and truth["collisions"] == 0
    assert np.linalg.norm(x[6:9]) < STILL_M_S and truth["flight_time"] < 0.5   # driven, never flown
    assert summary["reached_goal"] and summary["collisions"] == 0
    # one segment per leg: the scenario's goal, then each GCS goal's, which starts with the cycle
    # whose reference took it over
    files = segments(tmp_path)
    assert [os.path.basename(f) for f in files] == ["log.mcap", "log.0002.mcap", "log.0003.mcap",
                                                   "log.0004.mcap"]
    assert summary["log"]["segments"] == [os.path.basename(f) for f in files]
    assert all(log_is_complete(f) for f in files)
    firsts = [read_run(f).records[0] for f in files[1:]]
    assert all(r.reference_change is not None for r in firsts)
    assert [tuple(r.reference_change.goal) for r in firsts] == [tuple(np.float32(LEGS[i]).astype(float))
                                                                  for i in range(3)]
    assert read_metadata(files[1])["twdrone.segment"]["why"].startswith("goal 1.00,-0.40")
    run, log_summary, report = replay_log(tmp_path)
    assert log_summary["cycles"] == sum(1 for _ in run.records) == len(records) and run.complete
    assert report.ok and report.replayed == sum(r.replay is not None for r in records), report.diagnosis()
    assert log_summary["goal_changes"] == 3


def test_a_mission_with_no_duration_ends_when_the_battery_says_so(tmp_path):
    """A pack at the return level: it drives back to the start and the run ends there, though
    nothing limits its time and no goal is left to send."""
    res, records, summary, truth, cfg, sent_at = mission(
        tmp_path, ["sitl.battery.initial_soc=0.16", "sitl.battery.capacity_ah=0.05"], [],
        stop_after_last=False)
    assert summary["stopped_by"] == "battery return: back at the start"
    assert [e["kind"] for e in summary["events"]] == ["battery_return"]
    assert np.linalg.norm(np.asarray(truth["state"][0:3])) <= GOAL_DISTANCE_M
    assert truth["on_ground"] and not truth["armed"]


# -- the pieces ------------------------------------------------------------------------------
def test_segments_are_named_and_listed_in_order(tmp_path):
    assert segment_path(tmp_path, 1).name == "log.mcap" and segment_path(tmp_path, 12).name == "log.0012.mcap"
    assert [segment_index(n) for n in ("log.mcap", "log.0002.mcap", "log.10000.mcap", "x.mcap",
                                       "log.2.mcap")] == [1, 2, 10000, None, None]
    with pytest.raises(LogError, match="no twdrone log"):
        segments(tmp_path)
    for name in ("log.0010.mcap", "log.mcap", "log.0002.mcap", "summary.json"):
        (tmp_path / name).write_bytes(b"")
    assert [os.path.basename(f) for f in segments(tmp_path)] == ["log.mcap", "log.0002.mcap", "log.0010.mcap"]
    assert segments(tmp_path / "log.0002.mcap") == [str(tmp_path / "log.0002.mcap")]


def _log(folder, cycles, pause=0.0, pad=64, **kw):
    logger = McapLogger(folder / "log.mcap", {"vehicle": {}}, {"seed": 1}, chunk_size=16384, **kw).start()
    for i in range(cycles):
        logger.log_cycle({"cycle": i, "t_wall": time.time(), "pad": os.urandom(pad).hex()})
        if i == cycles // 2 and kw.get("segment_s", 0) == 0 and kw.get("segment_mb", 0) == 0:
            logger.roll("asked")
        time.sleep(pause)
    return logger.close()


@pytest.mark.parametrize("kw", [{}, {"segment_mb": 1.0, "pad": 1000}, {"segment_s": 1.0}])
def test_a_log_rolls_on_request_size_or_time_and_reads_back_whole(tmp_path, kw):
    stats = _log(tmp_path, 1200, pause=0.002 if "segment_s" in kw else 0.0, **kw)
    files = segments(tmp_path)
    assert stats["segments"] == [os.path.basename(f) for f in files] and len(files) >= 2
    assert stats["cycles_written"] == 1200 and stats["dropped"] == 0
    assert stats["bytes"] == sum(os.path.getsize(f) for f in files)
    each = [read_run(f) for f in files]
    assert all(r.complete for r in each) and all(r.config == {"vehicle": {}} for r in each)
    cycles = [c.cycle for r in each for c in r.records]
    assert cycles == list(range(1200))      # nothing lost, nothing twice, in order
    assert [int(r.metadata["twdrone.segment"]["index"]) for r in each] == list(range(1, len(files) + 1))
    whole = read_run(tmp_path)
    assert [c.cycle for c in whole.records] == cycles and whole.stats["cycles_written"] == "1200"
    if "segment_mb" in kw:   # rolled at the size; then its summary repeats the schemas (~40 kB)
        assert all(os.path.getsize(f) < 1.0e6 + 0.1e6 for f in files)


def test_keep_mb_during_a_run_deletes_the_oldest_finished_segments_never_the_current_runs(tmp_path):
    template = str(tmp_path / "runs" / "{time}")
    old = [tmp_path / "runs" / f"20261224-10000{i}" for i in range(3)]
    for i, run in enumerate(old):
        run.mkdir(parents=True)
        for name in ("log.mcap", "log.0002.mcap"):
            (run / name).write_bytes(b"x" * 100_000)
        (run / "summary.json").write_text("{}")
        os.utime(run, (1000 + i, 1000 + i))
    current = tmp_path / "runs" / "20261224-110000"
    current.mkdir()
    (current / "log.mcap").write_bytes(b"x" * 250_000)
    said = []
    deleted = prune_segments(template, 0.5, current, said.append)   # 0.85 MB in all
    # the oldest run's two segments, then the folder with them gone; then the next one's first
    assert deleted[:3] == [old[0] / "log.mcap", old[0] / "log.0002.mcap", old[0]]
    assert deleted[3:] == [old[1] / "log.mcap", old[1] / "log.0002.mcap"] and not old[0].exists()
    assert (old[1] / "summary.json").exists() and (old[2] / "log.mcap").exists()   # under the cap now
    assert (current / "log.mcap").exists() and len(said) == 5
    said.clear()
    (current / "log.0002.mcap").write_bytes(b"x" * 650_000)
    prune_segments(template, 0.5, current, said.append)
    assert not any(p.exists() for p in old) and (current / "log.0002.mcap").exists()
    assert "the current run's log alone is 0.9 MB" in said[-1]


def test_a_duration_of_zero_is_until_stopped_and_a_bad_one_is_refused(capsys):
    assert cycles_of(10.0, 0.02) == 500 and cycles_of(float("inf"), 0.02) > 10 ** 12
    for bad in ("-1", "nan", "inf", "soon"):
        with pytest.raises(SystemExit):
            cli_main(["run", "--connect", "udpout:127.0.0.1:1", "--duration", bad])
        assert "--duration: must be a number of seconds >= 0" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="log.segment_s must be 0"):
        load_config(None, ["log.segment_s=0.5"])
    with pytest.raises(ConfigError, match="log.segment_mb 0 or >= 1 MB"):
        load_config(None, ["log.segment_mb=0.5"])


def test_the_mission_unit_runs_until_stopped():
    plain = unit_text("/etc/twdrone/vehicle.toml", "/dev/ttyAMA0:921600", "pilot", "/opt/twdrone")
    assert "--wait-vehicle 0\n" in plain and "--duration" not in plain
    text = unit_text("/etc/twdrone/vehicle.toml", "/dev/ttyAMA0:921600", "pilot", "/opt/twdrone", mission=True)
    assert "run --config /etc/twdrone/vehicle.toml --connect /dev/ttyAMA0:921600 --wait-vehicle 0 --duration 0 --no-plots\n" in text
