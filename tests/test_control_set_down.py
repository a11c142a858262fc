"""How a run ends, end to end (issue 31): `twdrone run` in real time against `twdrone sitl`, each
case judged on the SITL's truth once the vehicle has settled (read again after the companion has
exited), and the summary checked against it.

Every case: no collision, no crash, the vehicle disarmed and still on the ground, every autopilot
parameter the companion changed back as it was, and the summary saying what the truth says.
The cases: the paper scenario's duration ending in flight over the lying bar (3 durations), in
flight over open ground, on the ground at the goal, a battery land in flight and while driving,
a pilot's Land and Return mid-run (the autopilot's own auto-disarm then disarms it) and a Hold
while driving, Ctrl-C in flight, and a telemetry freeze while driving (the link comes back: the
companion sets it down after all).

In the pilot's cases the companion yields at once and puts the autopilot's parameters back, so
that the autopilot's auto-disarm disarms the vehicle once it has landed; how the autopilot
lands it is the autopilot's: the SITL's Land does not brake a rolling vehicle (seen: disarmed at
0.28 m/s, rolling on), and its Return flies straight home at its return altitude through the
paper's posts (they have no height limit: 1 collision), so those two are printed, not asserted.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import time

import numpy as np
import pytest

from helpers.childenv import untraced_env
from test_control_loop import CLI, REPO, SitlProcess, logged_cycles, wait_until
from test_model_fence import L_ROOM_TOML

SETTLE_WAIT_S = 2.5      # after the companion exits: the truth of a vehicle left alone that long
STILL = 0.05             # m/s


def _run(tmp_path, sitl, *extra, signal_after=None):
    out = tmp_path / "run"
    proc = subprocess.Popen([*CLI, "run", "--connect", sitl.url, "--out", str(out), "--quiet",
                             "--no-plots", *extra], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=untraced_env())
    try:
        if signal_after is not None:
            assert wait_until(lambda: logged_cycles(out / "log.mcap") > signal_after / 0.02, 60.0,
                              period=0.25), "no cycles logged"
            proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 0, stderr[-3000:]
    time.sleep(SETTLE_WAIT_S)
    return json.loads((out / "summary.json").read_text()), sitl.fresh_truth(), stderr


def _disarmed_by_the_autopilot(sitl):
    """The pilot's cases: the autopilot lands and disarms it itself, with the auto-disarm the
    companion put back; its truth once that has happened (and SETTLE_WAIT_S more)."""
    assert wait_until(lambda: (t := sitl.truth()) is not None and not t["armed"], PILOT_S,
                      period=0.25), "the autopilot never disarmed it"
    time.sleep(SETTLE_WAIT_S)
    return sitl.fresh_truth()


def _faults(*items):
    return ("--set", "sitl.faults=[" + ", ".join(items) + "]")


# a goal in the air over open ground (the SITL's world and the companion's the same)
OPEN = ("--set", "scenario.obstacles=[]", "--set", "scenario.goal=[2.0, 0.0, 0.6]")
FENCED = tuple(x for kv in (f"safety.fence={L_ROOM_TOML}", "scenario.goal=[3.0, 2.5, 0.0]",
                            "scenario.obstacles=[]", "planner.w_obs=0", "planner.guide=false")
               for x in ("--set", kv))
# not the companion's to end: the pilot's (or the autopilot's failsafe), then the autopilot's
# own auto-disarm with the parameters the companion put back; what stopped_by says then
NOT_THE_COMPANIONS = {"pilot's Land in flight": "pilot took control",
                      "pilot's Return in flight": "pilot took control",
                      "pilot's Hold while driving": "pilot took control",
                      "pilot's disarm while driving": "vehicle disarmed by the pilot",
                      "link cut while driving": "telemetry lost",
                      "link cut while driving, ArduCopter": "telemetry lost"}
# the pilot's disarm while it drives: PX4 takes a disarm on the ground at once, and a two-wheeled
# drone balanced on its thrust, pitched to drive, falls over (seen on 2026-12-24: pitch -85 deg
# 1 s later); nothing the companion can do, but it must say so: its summary's `crashed` agrees
TIPS_OVER = {"pilot's disarm while driving"}
PILOT_S = 25.0   # the pilot's cases: the autopilot's own landing and auto-disarm, at most this long
# Flown blind before the run ends: a freeze over the bar, the safe action (level, a gentle
# descent) carries the vehicle on by its momentum into the bar (1 collision, seen on
# 2026-12-24), before the ending this file tests; an open finding (the safe action could fly
# the last plan on instead), so its collisions are printed, not asserted
BLIND = ()


CASES = {
    # name: (twdrone sitl args, twdrone run args, the companion sets it down itself)
    "duration 4.0 s over the bar": ((), ("--duration", "4.0"), True),
    "duration 4.5 s over the bar": ((), ("--duration", "4.5"), True),
    "duration 5.0 s over the bar": ((), ("--duration", "5.0"), True),
    "in flight over open ground": (OPEN, ("--duration", "3.0", *OPEN), True),
    "on the ground at the goal": ((), ("--duration", "10.0"), True),
    "battery land in flight": (_faults('{at=3.9, since="arming", kind="battery_sag", remaining=0.05}'),
                               ("--duration", "10.0"), True),
    "battery land while driving": (_faults('{at=1.0, since="arming", kind="battery_sag", remaining=0.05}'),
                                   ("--duration", "10.0"), True),
    # past the bar, where the autopilot's own landing (straight down) meets no obstacle
    "pilot's Land in flight": (_faults('{at=6.0, since="arming", kind="mode", mode="Land"}'),
                               ("--duration", "10.0"), False),
    "pilot's Return in flight": (_faults('{at=6.0, since="arming", kind="mode", mode="Return"}'),
                                 ("--duration", "10.0"), False),
    "pilot's Hold while driving": (_faults('{at=1.0, since="arming", kind="mode", mode="Hold"}'),
                                   ("--duration", "10.0"), False),
    "pilot's disarm while driving": (_faults('{at=1.0, since="arming", kind="disarm"}'),
                                     ("--duration", "10.0"), False),
    # the link dead both ways for 8 s: the autopilot's setpoint-loss failsafe lands it; the
    # companion ends its run and waits (link.restore_wait) for the link to put auto-disarm back
    "link cut while driving": (_faults('{at=1.0, since="arming", kind="link_cut", duration=8.0}'),
                               ("--duration", "10.0"), False),
    # the same against the ArduCopter personality: GUID_TIMEOUT levels it and holds its altitude
    # (on the ground: motors idle), DISARM_DELAY, put back once the link is, disarms it. Unlike
    # PX4's Land, nothing brakes it: without rolling resistance it rolled on at 0.47 m/s into a
    # post (2026-12-24; docs/safety.md), so here the ground has some (0.1), as real ground has
    "link cut while driving, ArduCopter": (
        ("--set", 'sitl.autopilot="ardupilot"', "--set", "sitl.rolling_resistance=0.1",
         *_faults('{at=1.0, since="arming", kind="link_cut", duration=8.0}')),
        ("--duration", "10.0", "--set", 'link.autopilot="ardupilot"', "--set", "link.configure_autopilot=true"),
        False),
    # a planner that ignores the fence drives out of the L (test_control_fence.py); "land": the
    # companion brakes and disarms where it is
    "fence breach while driving": (FENCED, ("--duration", "10.0", *FENCED,
                                            "--set", 'safety.fence_breach="land"'), True),
    # the link comes back: the companion sets it down after all (set_down.recovered)
    "telemetry freeze in flight": (_faults('{at=3.9, since="arming", kind="telemetry_freeze", '
                                           'duration=2.0}'), ("--duration", "10.0"), True),
    "telemetry freeze while driving": (_faults('{at=1.0, since="arming", kind="telemetry_freeze", '
                                               'duration=2.0}'), ("--duration", "10.0"), True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_every_end_leaves_the_vehicle_safe_and_says_so(tmp_path, case):
    sitl_args, run_args, sets_down = CASES[case]
    sitl = SitlProcess(tmp_path, *sitl_args)
    try:
        before = sitl.fresh_truth()["params"]
        summary, truth, stderr = _run(tmp_path, sitl, *run_args)
        if case in NOT_THE_COMPANIONS:
            assert summary["stopped_by"].startswith(NOT_THE_COMPANIONS[case]), summary["stopped_by"]
            truth = _disarmed_by_the_autopilot(sitl)
        speed = float(np.linalg.norm(truth["state"][6:9]))
        print(f"\n{case}: stopped by {summary['stopped_by']!r}; set down {summary.get('set_down')}; "
              f"truth: armed {truth['armed']}, mode {truth['mode']}, on ground {truth['on_ground']}, "
              f"speed {speed:.3f} m/s, x {truth['state'][0]:.2f} y {truth['state'][1]:.2f}, "
              f"collisions {truth['collisions']}, crashed {truth['crashed']}")
        # the truth, once the vehicle was left alone
        assert truth["on_ground"] and not truth["armed"], truth
        assert summary["at_rest"]["at_rest"], summary["at_rest"]   # the companion watched it end
        if case in TIPS_OVER:   # what the companion says must agree with it
            assert truth["crashed"] and summary["crashed"], (truth["crashed"], summary["crashed"])
            assert all(r["restored"] for r in summary["params_restored"])
            return
        assert not truth["crashed"], truth
        if "pilot" not in case:   # the pilot's: the autopilot's own landing (see below)
            assert speed < STILL, truth
        if "pilot" not in case and case not in BLIND:
            assert truth["collisions"] == 0, truth
        assert all(truth["params"][k] == v for k, v in before.items()), \
            {k: (v, truth["params"][k]) for k, v in before.items() if truth["params"][k] != v}
        # what the companion says agrees with it
        assert summary["crashed"] is None and summary["collisions"] == 0
        assert summary["params_restored"] and all(r["restored"] for r in summary["params_restored"])
        assert {r["name"] for r in summary["params_restored"]} >= (
            {"DISARM_DELAY", "GUID_TIMEOUT"} if "ArduCopter" in case else {"COM_DISARM_LAND", "COM_DISARM_PRFLT"})
        if sets_down:
            sd = summary["set_down"]
            assert sd["settled"] and sd["distance_m"] < 0.1, sd
            assert summary["stop"] == {"landed": True, "disarmed": True, "problems": []}
            # where it stopped is where the companion chose: beside the bar, not on it
            assert math.dist(truth["state"][0:2], sd["spot"][0:2]) < 0.1
        else:   # none tried, or (a lost link) tried and given up, said so
            assert summary["set_down"] is None or not summary["set_down"]["settled"], summary["set_down"]
    finally:
        sitl.stop()


def test_ctrl_c_in_flight_sets_it_down_beside_the_bar(tmp_path):
    sitl = SitlProcess(tmp_path)
    try:
        summary, truth, _ = _run(tmp_path, sitl, "--duration", "20.0", signal_after=4.3)
        assert summary["stopped_by"] == "stopped" and summary["set_down"]["settled"]
        assert truth["collisions"] == 0 and not truth["crashed"] and not truth["armed"]
        assert float(np.linalg.norm(truth["state"][6:9])) < STILL
        assert all(r["restored"] for r in summary["params_restored"])
    finally:
        sitl.stop()


def test_two_companions_on_one_vehicle_never_both_fly_it(tmp_path):
    """One companion per vehicle: the SITL forwards each link's traffic to the others, as an
    autopilot with forwarding (or a router) does. Two `twdrone run` started 0.4 s apart, both
    before either has armed: each hears the other's HEARTBEAT (an onboard controller) while it
    listens before arming, and refuses; the vehicle is never armed by two."""
    sitl = SitlProcess(tmp_path, "--listen", "udpin:127.0.0.1:0")
    try:
        import re
        ports = sorted(set(map(int, re.findall(r"udpin:127\.0\.0\.1:(\d+)", sitl.first_line))))
        assert len(ports) == 2, sitl.first_line
        procs = []
        for i, port in enumerate(ports):
            procs.append(subprocess.Popen(
                [*CLI, "run", "--connect", f"udpout:127.0.0.1:{port}", "--out", str(tmp_path / f"c{i}"),
                 "--quiet", "--no-plots", "--duration", "6.0"], cwd=REPO, stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True, env=untraced_env()))
            time.sleep(0.4)
        errs = []
        try:
            for p in procs:
                errs.append(p.communicate(timeout=120)[1])
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
        summaries = [json.loads((tmp_path / f"c{i}" / "summary.json").read_text()) for i in range(2)]
        refused = [s["stopped_by"] for s in summaries if s["stopped_by"].startswith("refused")]
        print(f"\ntwo companions: {[s['stopped_by'] for s in summaries]}")
        assert any("another onboard controller is on this vehicle" in r for r in refused), errs
        assert [p.returncode for p in procs].count(1) == len(refused)
        time.sleep(SETTLE_WAIT_S)
        truth = sitl.fresh_truth()
        assert truth["counters"]["arms"] <= 1 and not truth["armed"], truth["counters"]
        assert truth["collisions"] == 0 and not truth["crashed"]
    finally:
        sitl.stop()


def test_a_companion_killed_mid_run_leaves_a_record_that_check_names_and_the_next_run_restores(tmp_path):
    """kill -9 while driving: nothing of the companion's own ending runs. What it changed on the
    autopilot (auto-disarm off) is on disk beside its log before it was changed; `twdrone check`
    names it; the next `twdrone run` puts it back before anything else, and the autopilot's own
    auto-disarm then disarms the vehicle its failsafe landed."""
    sitl = SitlProcess(tmp_path)
    try:
        before = sitl.fresh_truth()["params"]
        out = tmp_path / "killed"
        proc = subprocess.Popen([*CLI, "run", "--connect", sitl.url, "--out", str(out), "--quiet",
                                 "--no-plots", "--duration", "20.0"], cwd=REPO,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=untraced_env())
        try:
            assert wait_until(lambda: logged_cycles(out / "log.mcap") > 50, 90.0, period=0.25)
        finally:
            proc.kill()
            proc.wait(10)
        record = json.loads((out / "autopilot_changes.json").read_text())
        assert record["pid"] == proc.pid
        changed = {c["name"]: c for c in record["changes"]}
        assert set(changed) >= {"COM_DISARM_LAND", "COM_DISARM_PRFLT"}
        assert all(changed[n]["before"] == before[n] for n in changed)
        truth = sitl.fresh_truth()
        assert truth["params"]["COM_DISARM_LAND"] == -1.0 and truth["armed"]   # left so

        check = subprocess.run([*CLI, "check", "--connect", sitl.url], cwd=REPO, capture_output=True,
                               text=True, timeout=120, env=untraced_env())
        named = [line for line in check.stdout.splitlines() if "left changed" in line]
        print(f"\n{check.stdout}")
        assert named and f"pid {proc.pid}" in named[0] and "COM_DISARM_LAND = -1 (was 2)" in named[0]

        again = tmp_path / "again"
        run = subprocess.run([*CLI, "run", "--connect", sitl.url, "--out", str(again), "--quiet",
                              "--no-plots", "--duration", "3.0"], cwd=REPO, capture_output=True,
                             text=True, timeout=180, env=untraced_env())
        summary = json.loads((again / "summary.json").read_text())
        print(f"the next run: exit {run.returncode}, {summary['stopped_by']!r}; "
              f"{summary['params_left_behind']}")
        rows = summary["params_left_behind"]
        assert rows and all(r["restored"] and r["left_by"] == proc.pid for r in rows), rows
        assert f"left by pid {proc.pid}" in run.stderr
        assert not (out / "autopilot_changes.json").exists()   # nothing left to restore
        # the truth, once the autopilot's own auto-disarm had its parameters back
        assert wait_until(lambda: (t := sitl.truth()) is not None and not t["armed"], PILOT_S,
                          period=0.25), "never disarmed"
        time.sleep(SETTLE_WAIT_S)
        truth = sitl.fresh_truth()
        assert all(truth["params"][k] == v for k, v in before.items())
        assert not truth["crashed"] and truth["collisions"] == 0
        assert float(np.linalg.norm(truth["state"][6:9])) < STILL
    finally:
        sitl.stop()
