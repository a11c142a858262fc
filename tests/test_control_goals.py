"""Goals at run time (goals.py, the link's goal inbox, the loop, replay, `twdrone goal`).

Without a router between links, a sender reaches the companion by sending to the companion's own
UDP port (a udpout link receives from anyone and still sends only to the vehicle): that is what
the in-process loop tests do, with `send_goal` (the code of `twdrone goal`) as the GCS. The end
to end test uses the SITL's router (links: one for the companion, two for GCSs).
"""
from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from twdrone_mav.model import frames
from twdrone_mav.control.goals import GoalRequest, is_current, reference_to, refusal
from twdrone_mav.link.connection import POSITION_ONLY, Link
from twdrone_mav.evidence.reader import read_cycles
from twdrone_mav.evidence.writer import McapLogger
from twdrone_mav.control.loop import CompanionLoop
from twdrone_mav.control.summary import RunTally
from twdrone_mav.planner.planner import Planner
from twdrone_mav.settings import load_config
from twdrone_mav.planner.reference import goal_reached
from twdrone_mav.tools.replay import replay_log
from twdrone_mav.tools.goal import send_goal
from twdrone_mav.tools.sim import SitlProcess

DATA = Path(__file__).parent / "data"

CLI = [sys.executable, "-m", "twdrone_mav.cli"]
QUICK = ["planner.K=256", "planner.k_aux=64", "scenario.duration=7", "scenario.goal=[0.3, 0.0, 0.0]"]


def request(x, y, z, problem=None):
    return GoalRequest((x, y, z), (255, 190), 0.0, problem)


# -- deciding -------------------------------------------------------------------------------
def test_refusals_name_the_reason(cfg):
    obstacles = Planner(cfg).obstacles  # inflated + the planner's margin
    assert refusal(request(1.0, -0.5, 0.0), cfg, obstacles) is None
    assert refusal(request(1.0, -0.5, 1.5), cfg, obstacles) is None          # at max_altitude
    assert refusal(request(math.nan, 0.0, 0.0), cfg, obstacles) == "not finite"
    assert refusal(request(0.0, math.inf, 0.0), cfg, obstacles) == "not finite"
    assert refusal(request(20.5, 0.0, 0.0), cfg, obstacles) == "over 20 m from the start"
    assert refusal(request(1.0, 0.0, -0.01), cfg, obstacles) == "altitude not in 0..1.5 m"
    assert refusal(request(1.0, 0.0, 1.6), cfg, obstacles) == "altitude not in 0..1.5 m"
    assert refusal(request(0.6, 0.15, 0.0), cfg, obstacles) == "inside obstacle 1"   # on a post
    assert refusal(request(2.0, 3.0, 0.14), cfg, obstacles) == "inside obstacle 0"   # the lying bar
    assert refusal(request(1.0, 0.0, 0.0, "frame 8 is not LOCAL_NED (1)"), cfg, obstacles) == \
        "frame 8 is not LOCAL_NED (1)"
    off = load_config(None, ["goals.accept=false"])
    assert refusal(request(1.0, -0.5, 0.0), off, obstacles) == "goals at run time are off"
    # every reason fits a STATUSTEXT with its prefix
    assert len("goal refused: " + "altitude not in 0..1.5 m") <= 50


def test_the_same_goal_again_is_not_a_new_goal():
    assert is_current(request(1.0, 2.0, 0.0), [1.0, 2.0, 0.0005])
    assert not is_current(request(1.0, 2.0, 0.0), [1.0, 2.01, 0.0])
    assert not is_current(request(math.nan, 2.0, 0.0), [1.0, 2.0, 0.0])


@pytest.mark.parametrize("guide", [False, True])
def test_a_new_reference_starts_where_and_when_the_goal_came(guide):
    cfg = load_config(None, [f"planner.guide={str(guide).lower()}"])
    obstacles = Planner(cfg).obstacles
    start, goal, t0 = [0.4, 0.1, 0.0], [3.2, -0.3, 0.0], 2.5   # past the lying bar
    ref = reference_to(goal, start, t0, cfg, obstacles)
    base = reference_to(goal, start, 0.0, cfg, obstacles)
    assert type(ref).__name__ == ("GuideReference" if guide else "TrapezoidReference")
    t = np.linspace(0.0, 12.0, 121)
    assert np.allclose(ref.sample(t0 + t), base.sample(t), atol=1e-12, rtol=0)  # the profile, shifted
    before = ref.sample([0.0, 1.0, t0])
    assert np.allclose(before, before[0]) and np.all(before[:, 3:6] == 0.0)    # it rests until t0
    assert np.allclose(before[0, 0:3], start, atol=0.02)                         # ... at the start
    assert np.allclose(ref.sample([t0 + base.t_end])[0], [*goal, 0, 0, 0], atol=1e-9)
    # built ahead and started later (the loop) = built with its t0 (replay), bit for bit
    late = reference_to(goal, start, 0.0, cfg, obstacles).start_at(t0)
    assert np.array_equal(late.sample(t0 + t), ref.sample(t0 + t))
    if guide:  # the guide flies over the lying bar; the line runs through it
        assert ref.sample(t0 + t)[:, 2].max() > 0.3


# -- the link ------------------------------------------------------------------------------
class Peer:
    """A UDP socket speaking MAVLink 2 as another system (a GCS, or the vehicle)."""

    def __init__(self, sysid=255, compid=190):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def send(self, msg, port):
        self.sock.sendto(msg.pack(self.mav), ("127.0.0.1", port))

    def goal(self, port, ned, target=(1, 191), frame=mavlink.MAV_FRAME_LOCAL_NED, mask=POSITION_ONLY):
        self.send(self.mav.set_position_target_local_ned_encode(
            0, target[0], target[1], frame, mask, *ned, 0, 0, 0, 0, 0, 0, 0, 0), port)

    def receive(self, seconds):
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            out += self.parser.parse_buffer(data) or []
        return out

    def close(self):
        self.sock.close()


def test_the_link_queues_goals_addressed_to_the_companion_from_anyone(cfg):
    vehicle, gcs = Peer(1, 1), Peer(255, 190)
    link = Link(load_config(None, [f'link.connection="udpout:127.0.0.1:{vehicle.port}"']).link, cfg.vehicle)
    try:
        link.open()
        deadline = time.monotonic() + 3.0
        while link.local_address() is None and time.monotonic() < deadline:
            time.sleep(0.01)  # a udpout socket is bound by its first send (the first HEARTBEAT)
        port = link.local_address()[1]
        gcs.goal(port, (1.0, 2.0, -0.5))                              # NED: north 1, east 2, up 0.5
        gcs.goal(port, (9.0, 9.0, 0.0), target=(1, 1))                # for the autopilot: not ours
        gcs.goal(port, (1.0, 0.0, 0.0), frame=mavlink.MAV_FRAME_BODY_NED)
        gcs.goal(port, (1.0, 0.0, 0.0), mask=POSITION_ONLY | 0b111)   # position ignored
        deadline = time.monotonic() + 3.0
        got = []
        while len(got) < 3 and time.monotonic() < deadline:
            got += link.take_goal_requests()
            time.sleep(0.02)
        assert [g.goal for g in got] == [(1.0, -2.0, 0.5), (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)]  # world NWU
        assert got[0].source == (255, 190) and got[0].problem is None
        assert got[1].problem == "frame 8 is not LOCAL_NED (1)"
        assert got[2].problem == "no position (type_mask ignores it)"
        assert link.take_goal_requests() == []
        assert link.counters()["foreign"] >= 1 and link.counters()["goal_requests"] == 3
        # the goal flown is reported to the vehicle's side at >= 1 Hz, in NED; STATUSTEXT too
        link.set_reported_goal([1.0, -2.0, 0.5])
        link.send_statustext("goal refused: not finite", warning=True)
        long = "twdrone: refused to arm: " + "the vehicle said why, at length; " * 6   # > 2 x 50
        link.send_statustext(long)
        msgs = vehicle.receive(2.6)
        reports = [m for m in msgs if m.get_type() == "POSITION_TARGET_LOCAL_NED"]
        assert len(reports) >= 3, [m.get_type() for m in msgs]
        r = reports[-1]
        assert (r.get_srcSystem(), r.get_srcComponent()) == (1, 191)
        assert (r.coordinate_frame, r.type_mask) == (mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY)
        assert np.allclose([r.x, r.y, r.z], frames.vec_nwu_to_ned([1.0, -2.0, 0.5]))
        texts = [m for m in msgs if m.get_type() == "STATUSTEXT"]
        assert texts and texts[0].text == "goal refused: not finite"
        assert texts[0].severity == mavlink.MAV_SEVERITY_WARNING and texts[0].id == 0
        # a long one in chunks of 50 (MAVLink 2's id, chunk_seq: what a GCS joins), none lost
        chunks = texts[1:]
        assert [c.chunk_seq for c in chunks] == list(range(len(chunks))) and len(chunks) == 4
        assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0
        assert "".join(c.text for c in chunks) == long[:200]
    finally:
        link.close()
        vehicle.close()
        gcs.close()


# -- the loop, against the bundled SITL, and replay ------------------------------------------
def fly_with_goals(tmp_path, lockstep, overrides, schedule, config=None):
    """The companion loop in process against the bundled SITL; a GCS thread sends each goal of
    schedule [(after this many cycles, goal)] to the companion's own UDP port with send_goal.
    Returns (loop result, the summary's tally of the records, cycle records, messages the
    companion sent, the SITL's last truth)."""
    args = argparse.Namespace(config=config, overrides=overrides)
    with SitlProcess(args, tmp_path, lockstep=lockstep) as sitl:
        cfg = load_config(config, [*overrides, f'link.connection="{sitl.url}"'])
        logger = McapLogger.from_config(tmp_path / "log.mcap", cfg).start()
        sent, records, box = [], [], {}
        counted = RunTally(cfg)

        def on_cycle(record):
            counted.add(record)
            records.append(record.to_dict())

        def tap(direction, t_wall, raw):
            logger.log_mavlink(direction, t_wall, raw)
            if direction == "tx":
                sent.extend(mavlink.MAVLink(None).parse_buffer(raw) or [])

        link = Link(cfg.link, cfg.vehicle, on_raw=tap)
        loop = CompanionLoop(cfg, link, lockstep=lockstep, logger=logger, land_at_end=not lockstep,
                             status=on_cycle)

        def gcs():
            for after, goal in schedule:
                while len(records) < after and flying.is_alive():
                    time.sleep(0.01)
                url = f"udpout:127.0.0.1:{link.local_address()[1]}"
                # the companion answers on its own link (to the SITL), so no answer reaches us
                # here; one send each (a lockstep run flies many cycles in a wall-clock second)
                box.setdefault("answers", []).append(send_goal(url, goal, (1, 191), timeout=0.05))

        def fly():
            try:
                box["result"] = loop.run()
            except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
                box["error"] = exc

        flying = threading.Thread(target=fly, daemon=True)
        link.open()
        try:
            flying.start()
            sender = threading.Thread(target=gcs, daemon=True)
            sender.start()
            flying.join(timeout=600)
            sender.join(timeout=10)
        finally:
            link.close()
            logger.close()
        sitl.stop()  # it writes its last ground truth on SIGTERM
        truth = sitl.truth()
    assert "result" in box, f"the loop failed: {box.get('error')!r}"
    assert box["answers"] == [("no answer", None)] * len(schedule)
    return box["result"], counted, records, sent, truth


def mission(records):
    """The records before the companion's own set-down at the end (control/set_down.py)."""
    for i, r in enumerate(records):
        if (r.get("reference_change") or {}).get("purpose") == "set down":
            return records[:i]
    return records


def check_goal_flown(result, counted, records, truth, new_goal, tmp_path):
    """One accepted goal, flown to within 0.15 m (ground truth); the log replays bit for bit."""
    assert result.stopped_by == "duration"
    accepted = [g for r in records for g in (r.get("goals") or []) if g["accepted"]]
    assert len(accepted) == 1, accepted  # the same goal again is not a new goal
    assert np.allclose(accepted[0]["goal"], new_goal, atol=1e-6)  # float32 on the wire
    decided = next(r for r in records if r.get("goals") and r["goals"][-1]["accepted"])
    changes = [r for r in records if r.get("reference_change")
               and not r["reference_change"].get("purpose")]   # the set-down is its own
    assert len(changes) == 1 and changes[0]["cycle"] >= decided["cycle"]
    ref = changes[0]["reference_change"]
    assert ref["start"] == decided["state"]["xi"] and ref["t0"] == changes[0]["t_plan"]
    assert ref["goal"] == accepted[0]["goal"]
    assert np.allclose(mission(records)[-1]["reference"]["xi_d"], new_goal, atol=1e-6)  # it ends there
    assert np.allclose(counted.goal, new_goal, atol=1e-6) and counted.goal_changes == 1
    x = np.asarray(truth["state"])
    assert np.linalg.norm(x[0:3] - new_goal) <= 0.15, x[0:3]
    run, summary, report = replay_log(tmp_path / "log.mcap")
    assert report.ok and report.replayed == len([r for r in records if r["replay"]]), report.diagnosis()
    assert summary["goal"] == accepted[0]["goal"] and summary["goal_changes"] == 1
    assert len(read_cycles(tmp_path / "log.mcap")) == len(records)
    return decided, changes[0]


def test_goals_in_lockstep_are_refused_or_flown_logged_and_replayed(tmp_path):
    new_goal = (0.3, -0.4, 0.0)
    result, counted, records, sent, truth = fly_with_goals(
        tmp_path, True, QUICK,
        [(25, (math.nan, 0.0, 0.0)), (50, (0.6, 0.15, 0.0)), (75, new_goal), (100, new_goal)])
    reasons = [g["reason"] for r in records for g in (r.get("goals") or []) if not g["accepted"]]
    assert "not finite" in reasons and "inside obstacle 1" in reasons and counted.goals_refused >= 2
    decided, changed = check_goal_flown(result, counted, records, truth, new_goal, tmp_path)
    assert changed is decided and decided["cycle"] >= 75  # lockstep: the reference is built at once
    assert goal_reached(np.asarray(truth["state"]), new_goal)[0]
    texts = [m.text for m in sent if m.get_type() == "STATUSTEXT"]
    assert "goal refused: not finite" in texts and "goal refused: inside obstacle 1" in texts
    assert "goal 0.30,-0.40,0.00 accepted" in texts
    reports = [m for m in sent if m.get_type() == "POSITION_TARGET_LOCAL_NED"]
    assert reports and np.allclose([reports[-1].x, reports[-1].y, reports[-1].z], [0.3, 0.4, 0.0])


def test_a_goal_with_no_path_is_refused_and_the_current_reference_flies_on(tmp_path):
    """Issue 18: the goal passes refusal()'s checks, but it lies inside a ring of posts; its
    guide proves it enclosed, so it is refused when its build ends, never flown as a line."""
    enclosed = (3.0, 0.5, 0.0)
    result, counted, records, sent, truth = fly_with_goals(
        tmp_path, True, QUICK, [(25, enclosed)], config=str(DATA / "enclosed_goal.toml"))
    assert result.guide["found"] is True and result.guide["build_ms"] > 0   # the scenario's own
    decisions = [g for r in records for g in (r.get("goals") or [])]
    assert [(g["accepted"], g["reason"]) for g in decisions] == [(True, None), (False, "goal enclosed")]
    assert not any(r.get("reference_change") for r in records)
    assert counted.goal_changes == 0 and counted.goals_refused == 1
    texts = [m.text for m in sent if m.get_type() == "STATUSTEXT"]
    assert "goal refused: goal enclosed" in texts
    assert np.allclose(mission(records)[-1]["reference"]["xi_d"], [0.3, 0.0, 0.0])   # the old goal's
    assert goal_reached(np.asarray(truth["state"]), (0.3, 0.0, 0.0))[0]


def test_a_blocked_scenario_is_refused_before_arming_over_mavlink(tmp_path):
    """`twdrone sim` of a course whose goal is enclosed: exit 1 naming the reason, summary.json
    says so, and the SITL saw no setpoint and no arming."""
    proc = subprocess.run([*CLI, "sim", "--config", str(DATA / "enclosed_goal.toml"), "--out",
                           str(tmp_path), "--quiet", "--no-plots"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "GuideRefused" in proc.stderr and "goal enclosed" in proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["refused"] == "goal enclosed" and summary["stopped_by"] == "refused"
    assert summary["guide"]["found"] is False and summary["guide"]["reason"] == "goal enclosed"
    assert summary["guide"]["build_ms"] > 0 and summary["cycles"] == 0
    truth = json.loads((tmp_path / "sitl_truth.json").read_text())
    assert truth["counters"]["setpoints"] == 0 and truth["counters"]["arms"] == 0
    assert not truth["armed"]


def test_a_goal_in_real_time_takes_over_once_its_reference_is_built(tmp_path):
    """Real time: the guide's reference is built on a worker thread, so the planner gets it at a
    later cycle than the one that accepted the goal (or the same, if it was quick)."""
    new_goal = (0.6, -0.5, 0.0)
    result, counted, records, sent, truth = fly_with_goals(
        tmp_path, False, [*QUICK, "planner.threads=1"], [(50, new_goal)])
    decided, changed = check_goal_flown(result, counted, records, truth, new_goal, tmp_path)
    print(f"goal decided at cycle {decided['cycle']}, reference from cycle {changed['cycle']}")


def test_twdrone_goal_without_a_companion_says_so(capsys):
    from twdrone_mav.cli import main
    quiet = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    quiet.bind(("127.0.0.1", 0))
    try:
        rc = main(["goal", "1", "2", "0", "--connect", f"udpout:127.0.0.1:{quiet.getsockname()[1]}",
                   "--timeout", "0.5"])
        got = quiet.recv(4096)  # it did send (a HEARTBEAT first)
    finally:
        quiet.close()
    assert rc == 1 and got
    assert "no report from the companion within 0.5 s" in capsys.readouterr().err
    assert main(["goal", "nan", "0", "0", "--connect", "udpout:127.0.0.1:9"]) == 1
    assert "the goal must be finite" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["udp:127.0.0.1:1", "nowhere"])
def test_twdrone_goal_rejects_a_bad_url(bad, capsys):
    from twdrone_mav.cli import main
    assert main(["goal", "1", "2", "0", "--connect", bad]) == 1
    assert "unsupported connection URL" in capsys.readouterr().err


# -- end to end: the SITL routing between two links, `twdrone run` on one, a GCS on the other ----
REALTIME_PLANNER = ["--set", "planner.K=500", "--set", "planner.k_aux=100", "--set", "planner.threads=1"]


def test_a_gcs_sends_a_goal_through_the_autopilot_and_the_drone_flies_there(tmp_path):
    """Real time, as on a vehicle: the SITL has a link for the companion and one for the GCSs and
    routes between them. A second after arming, `twdrone goal` (on the GCS link) sends a goal;
    the companion reports it back through the router, flies there (within 0.15 m, ground truth)
    and the log replays bit for bit."""
    truth_path, out = tmp_path / "truth.json", tmp_path / "run"
    sitl = subprocess.Popen([*CLI, "sitl", "--listen", "udpin:127.0.0.1:0", "--listen", "udpin:127.0.0.1:0",
                             "--listen", "udpin:127.0.0.1:0", "--truth", str(truth_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    run = monitor = None
    try:
        line = sitl.stdout.readline()
        ports = [int(p) for p in re.findall(r"udpin:127\.0\.0\.1:(\d+)", line)]
        assert len(ports) == 3, line
        run = subprocess.Popen([*CLI, "run", "--connect", f"udpout:127.0.0.1:{ports[0]}", "--duration", "12",
                                "--out", str(out), "--quiet", *REALTIME_PLANNER],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        monitor = Peer(255, 190)                       # a GCS on the second link
        seen, armed_at = set(), None
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and run.poll() is None:
            monitor.send(monitor.mav.heartbeat_encode(6, 8, 0, 0, 4), ports[1])  # GCS, invalid autopilot
            for m in monitor.receive(0.2):
                seen.add((m.get_srcSystem(), m.get_srcComponent(), m.get_type()))
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and \
                        m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and armed_at is None:
                    armed_at = time.monotonic()
            if armed_at is not None and time.monotonic() > armed_at + 1.0:
                break
        assert armed_at is not None, run.stderr.read()[-2000:] if run.poll() is not None else seen
        assert (1, 191, "HEARTBEAT") in seen  # the companion's, routed to the GCS link
        goal = (0.8, -0.5, 0.0)
        sent = subprocess.run([*CLI, "goal", *map(str, goal), "--connect", f"udpout:127.0.0.1:{ports[2]}"],
                              capture_output=True, text=True, timeout=60)
        assert sent.returncode == 0 and "accepted" in sent.stdout, sent.stdout + sent.stderr
        _, err = run.communicate(timeout=120)
        assert run.returncode == 0, err[-3000:]
    finally:
        for p in (run, sitl):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
        if monitor is not None:
            monitor.close()
    summary = json.loads((out / "summary.json").read_text())
    assert np.allclose(summary["goal"], goal, atol=1e-6) and summary["goal_changes"] == 1
    truth = json.loads(truth_path.read_text())
    x = np.asarray(truth["state"])
    print(f"{sent.stdout.strip()}; ends {np.linalg.norm(x[0:3] - goal):.3f} m from it (ground truth), "
          f"{summary['overruns']} overruns in {summary['cycles']} cycles")
    # 12 s of wall clock for a flight of about 5: a real-time SITL that cannot keep up drops sim
    # time (lag_resyncs), and the vehicle then has less time to get there than the wall clock says
    assert np.linalg.norm(x[0:3] - goal) <= 0.15, (x[0:3], summary["final_distance_m"],
                                                    truth["counters"]["lag_resyncs"])
    check = subprocess.run([*CLI, "replay", str(out / "log.mcap"), "--check"], capture_output=True,
                           text=True, timeout=600)
    assert check.returncode == 0 and "check: OK" in check.stdout, check.stdout[-3000:]


class HeldBuilder:
    """A reference builder whose builds wait until released (a slow guide search), counting what
    it was asked to build and what actually ran."""

    def __init__(self):
        self.submitted, self.ran = [], []

    def submit(self, fn, *args):
        future = concurrent.futures.Future()
        self.submitted.append((future, fn, args))
        return future

    def release(self):
        pending, self.submitted = self.submitted, []
        for future, fn, args in pending:
            if future.set_running_or_notify_cancel():   # False: cancelled before it began
                self.ran.append(list(args[0]))
                future.set_result(fn(*args))

    def shutdown(self, **kw):
        pass


def test_a_goal_flood_builds_only_the_newest_and_the_way_home_goes_first():
    """Issue 31: 200 goals a second once kept a single-thread builder busy for seconds while the
    vehicle flew on to the old goal. Now each accepted goal supersedes the one still building
    (cancelled before it begins, and said), and a battery return supersedes any goal."""
    from twdrone_mav.control.runtime_goals import RunTimeGoals
    from twdrone_mav.link.gcs import GoalRequest
    from helpers.inprocess import small_config
    from twdrone_mav.planner.planner import Planner
    cfg = small_config()
    planner = Planner(cfg, seed=0)

    class Link:
        texts, requests = [], []

        def take_goal_requests(self):
            out, self.requests = self.requests, []
            return out

        def take_range_frames(self):
            return []

        def send_statustext(self, text, warning=False):
            self.texts.append(text)

        def set_reported_goal(self, goal):
            pass

    link = Link()
    goals = RunTimeGoals(cfg, link, lockstep=False)
    goals.builder = held = HeldBuilder()
    flood = [(0.3 + 0.005 * k, -0.4, 0.0) for k in range(50)]   # clear of the posts
    link.requests = [GoalRequest(g, (255, 190), 0.0) for g in flood]
    decided, change = goals.take(np.zeros(12), 0.0, planner)
    assert len(decided) == 50 and all(d.accepted for d in decided) and change is None
    assert goals.superseded == 49
    assert sum("superseded: a newer goal" in t for t in link.texts) == 49
    held.release()
    assert held.ran == [list(flood[-1])]          # only the newest was built
    _, change = goals.take(np.zeros(12), 0.1, planner)
    assert change is not None and change.goal == list(flood[-1])
    # a goal still building when the battery sends the vehicle home is dropped: home goes first
    link.requests = [GoalRequest((0.9, -0.3, 0.0), (255, 190), 0.0)]
    goals.take(np.zeros(12), 0.2, planner)
    goals.go_home([0.0, 0.0, 0.0], np.zeros(12), planner.obstacles)
    assert "superseded: the battery return goes first" in link.texts[-1]
    held.release()
    assert held.ran[-1] == [0.0, 0.0, 0.0] and [0.9, -0.3, 0.0] not in held.ran


def test_a_long_guide_search_says_so(caplog):
    """A search still running after its limit is said (then how long it took); a quick one is not."""
    import logging
    import time as _time

    from twdrone_mav.control.goals import said_if_slow
    with caplog.at_level(logging.WARNING):
        with said_if_slow([1.0, 2.0, 0.5], after_s=0.05):
            _time.sleep(0.3)
        assert "still searching for a way to goal 1.00, 2.00, 0.50 after 0.05 s" in caplog.text
        assert "took 0.3 s" in caplog.text
        caplog.clear()
        with said_if_slow([1.0, 2.0, 0.5], after_s=5.0):
            pass
        assert caplog.text == ""
