"""The companion against each injected fault, end to end: `twdrone sim` with [[sitl.faults]]
(the SITL a child process, MAVLink on loopback), in lockstep where the fault lets the run stay
deterministic, in real time for the telemetry faults (in lockstep the companion waits for each
telemetry set, so nothing is ever stale) and for the kill switch (a real-time run lands at its
end unless it yielded: that no Land goes out is part of what is tested).

What each test reads: summary.json (stopped_by, events, counts), the log's cycle records and its
raw MAVLink sent by the companion, and the SITL's truth file (its record of the faults)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import twdrone_mav.sitl.server  # noqa: F401  (MAVLink 2 before pymavlink is imported)
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from helpers.childenv import LOCKSTEP_ARGS, untraced_env
from twdrone_mav.control.decisions import ESTIMATOR_BAD, KILLED, TELEMETRY_LOST_S
from twdrone_mav.evidence.reader import read_cycles, read_log
from twdrone_mav.evidence.schema import MAVLINK_TOPICS

REPO = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "twdrone_mav.cli"]
QUICK = ("planner.K=256", "planner.k_aux=64", "planner.threads=1", "scenario.goal=[1.0, 0.0, 0.0]")


def sim(out: Path, faults: str, duration: float, *extra, realtime=False, expect_rc=0):
    """`twdrone sim` with sitl.faults = [faults]; returns (summary, cycle records or None, the
    SITL's truth, [(t_wall, message)] the companion sent)."""
    args = [*CLI, "sim", "--out", str(out), "--quiet", "--no-plots"]
    for item in (*QUICK, f"scenario.duration={duration}", f"sitl.faults=[{faults}]", *extra):
        args += ["--set", item]
    # in real time the SITL runs at the companion's priority (sitl.sim_nice), as the real-time
    # tests' SITL does: at 0 under a companion at -10, a busy host starves its telemetry
    args += ["--realtime", "--set", "sitl.sim_nice=true"] if realtime else list(LOCKSTEP_ARGS)
    t0 = time.monotonic()
    proc = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=240,
                          env=untraced_env() if realtime else {**os.environ})
    print(f"twdrone sim ({'real time' if realtime else 'lockstep'}) {faults}: "
          f"{time.monotonic() - t0:.1f} s wall, rc {proc.returncode}")
    assert proc.returncode == expect_rc, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    if expect_rc != 0:
        assert summary["stopped_by"].startswith("refused to arm: ")
        assert summary["stopped_by"][len("refused to arm: "):] in proc.stderr, proc.stderr[-3000:]
    truth = json.loads((out / "sitl_truth.json").read_text())
    if expect_rc != 0:   # refused: nothing flown
        return summary, None, truth, []
    return summary, read_cycles(out / "log.mcap"), truth, sent(out / "log.mcap")


def sent(log: Path):
    """The companion's own messages in the log's raw MAVLink (topic tx), with their wall time."""
    parser = mavlink.MAVLink(None)
    out = []
    _, messages = read_log(log)
    for topic, t_ns, msg in messages:
        if topic == MAVLINK_TOPICS["tx"]:
            out += [(t_ns * 1e-9, m) for m in parser.parse_buffer(bytes(msg["raw"])) or []]
    return out


def event_cycle(records, kind):
    hits = [r for r in records if (r.get("event") or {}).get("kind") == kind]
    assert len(hits) == 1, [r.get("event") for r in records if r.get("event")]
    return hits[0]


def check_yielded(summary, records, messages, why):
    """Nothing sent after the takeover's cycle; no Land, no Disarm, no mode switch but the one
    into Offboard; the summary says who took the vehicle."""
    taken = event_cycle(records, "takeover")
    assert taken is records[-1] and taken["command"] is None and taken["safety"] == "pilot in control"
    assert summary["stopped_by"] == why and taken["event"]["text"] == why
    assert [e["kind"] for e in summary["events"]] == ["takeover"]
    assert summary["yielded_cycles"] == 1 and summary["stop"] is None
    setpoints = [t for t, m in messages if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert setpoints and max(setpoints) <= taken["t_wall"], "a setpoint after the takeover"
    commands = [m for _, m in messages if m.get_type() == "COMMAND_LONG"]
    assert not [m for m in commands if m.command == mavlink.MAV_CMD_NAV_LAND]
    arming = [m.param1 for m in commands if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert arming == [1.0], arming                                       # the arm, only
    assert sum(m.command == mavlink.MAV_CMD_DO_SET_MODE for m in commands) == 1   # into Offboard
    return taken


# -- lockstep ------------------------------------------------------------------------------
AP = ('sitl.autopilot="ardupilot"', 'link.autopilot="ardupilot"', "link.configure_autopilot=true")
# a pilot's switch, per personality: its --set, the mode as the fault (and the autopilot) names
# it, the behaviour the SITL flies there, the companion's name of it (link/dialect.py)
SWITCHES = {"px4-Hold": ((), "Hold", "AUTO_LOITER", "AUTO.LOITER"),
            "ardupilot-LOITER": (AP, "LOITER", "AUTO_LOITER", "LOITER"),
            "ardupilot-BRAKE": (AP, "BRAKE", "AUTO_LOITER", "BRAKE"),
            "ardupilot-LAND": (AP, "LAND", "AUTO_LAND", "LAND")}


@pytest.mark.parametrize("switch", SWITCHES)
def test_a_pilots_mode_switch_mid_run_is_a_takeover_at_that_step_and_a_sag_shows_in_the_battery(tmp_path, switch):
    """PX4's Hold; ArduCopter's LOITER, BRAKE and LAND (a GCS or an RC mode switch out of
    GUIDED_NOGPS): the companion yields on the first cycle after it, sends nothing more, never
    lands (no NAV_LAND, no switch to LAND of its own) or disarms; the SITL is in the pilot's mode."""
    personality, mode, behaviour, named = SWITCHES[switch]
    faults = f'{{at=1.0, kind="battery_sag", volts=1.5}}, {{at=2.0, kind="mode", mode="{mode}"}}'
    summary, records, truth, messages = sim(tmp_path, faults, 6.0, *personality)
    taken = check_yielded(summary, records, messages, f"pilot took control: mode {named}")
    # seen on the first cycle whose telemetry set came after the switch (the SITL sends its
    # HEARTBEAT at once, before that set): deterministic in lockstep
    assert taken["t_sim"] >= 2.0 > records[-2]["t_sim"], (records[-2]["t_sim"], taken["t_sim"])
    assert all(r["planner"] is not None for r in records[:-1])
    assert truth["mode"] == behaviour and truth["autopilot_mode"] == mode and truth["armed"]
    assert truth["autopilot"] == ("ardupilot" if personality else "px4")
    assert [(f["kind"], f["at"]) for f in truth["faults"]] == [("battery_sag", 1.0), ("mode", 2.0)]
    assert truth["faults"][1]["t"] == pytest.approx(2.0, abs=1e-3)
    assert summary["battery"]["min_V"] < truth["battery"]["voltage"] + 0.1 < 12.6 - 1.4, summary["battery"]


@pytest.mark.parametrize("autopilot, hold, back", [("px4", "Hold", "Offboard"),
                                                   ("ardupilot", "LOITER", "GUIDED_NOGPS")],
                         ids=["px4", "ardupilot"])
def test_with_on_takeover_wait_a_pilot_who_switches_back_to_offboard_hands_the_vehicle_back(
        tmp_path, autopilot, hold, back):
    faults = f'{{at=2.0, kind="mode", mode="{hold}"}}, {{at=3.0, kind="mode", mode="{back}"}}'
    summary, records, truth, messages = sim(tmp_path, faults, 8.0, 'link.on_takeover="wait"',
                                            *(AP if autopilot == "ardupilot" else ()))
    taken, resumed = event_cycle(records, "takeover"), event_cycle(records, "resume")
    assert taken["t_sim"] >= 2.0 and resumed["t_sim"] >= 3.0
    assert resumed["planner"] is not None and resumed["reference_change"] is not None
    standby = records[records.index(taken):records.index(resumed)]
    assert all(r["safety"] == "pilot in control" and r["planner"] is None for r in standby)
    assert summary["stopped_by"] == "duration" and summary["final_distance_m"] < 0.15, summary
    commands = [m for _, m in messages if m.get_type() == "COMMAND_LONG"]
    assert sum(m.command == mavlink.MAV_CMD_DO_SET_MODE for m in commands) == 1   # never switched back itself
    assert [f["kind"] for f in truth["faults"]] == ["mode", "mode"] and truth["mode"] == "OFFBOARD"


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_bad_estimator_is_the_safe_action_then_ends_the_run_as_estimator_bad(tmp_path, autopilot):
    summary, records, truth, messages = sim(tmp_path, '{at=2.0, kind="estimator_bad"}', 8.0,
                                            *(AP if autopilot == "ardupilot" else ()))
    ended = event_cycle(records, "estimator_bad")
    assert ended is records[-1]
    assert summary["stopped_by"] == ended["event"]["text"] == (
        f"estimator bad for {TELEMETRY_LOST_S:g} s (SYS_STATUS: AHRS unhealthy)")
    assert [e["kind"] for e in summary["events"]] == ["estimator_bad"]
    first = next(i for i, r in enumerate(records) if r["safety"] is not None)
    bad = records[first:]
    assert records[first]["t_sim"] >= 2.0 > records[first - 1]["t_sim"]
    assert all(r["safety"] == ESTIMATOR_BAD and r["planner"] is None for r in bad)   # no planning
    assert all(r["command"]["eta_d"][1:] == [0.0, 0.0] for r in bad)                # held level
    # lockstep counts the spell in vehicle time: TELEMETRY_LOST_S of cycles, plus the one that ends it
    assert abs(len(bad) - (TELEMETRY_LOST_S / 0.02 + 1)) <= 1, len(bad)
    assert summary["safe_action_cycles"] == len(bad) and summary["planned_cycles"] == first
    assert truth["faults"][0]["kind"] == "estimator_bad"


def test_a_battery_that_dropped_before_the_start_is_refused(tmp_path):
    summary, records, truth, messages = sim(tmp_path, '{at=0.0, kind="battery_sag", remaining=0.1}',
                                            4.0, expect_rc=1)
    assert summary["stopped_by"] == ("refused to arm: battery at 10 %, below "
                                     "safety.min_battery_start = 20 %"), summary["stopped_by"]
    assert not truth["armed"] and truth["counters"]["arms"] == 0



@pytest.mark.parametrize("autopilot, said", [("px4", "Arming denied: kill-switch engaged"),
                                              ("ardupilot", "Arm: Motors Emergency Stopped")],
                         ids=["px4", "ardupilot"])
def test_a_vehicle_that_refuses_to_arm_leaves_a_summary_in_its_words(tmp_path, autopilot, said):
    """The vehicle's own pre-arm check says no (PX4's kill switch, ArduCopter's motor emergency
    stop, engaged before the start): exit 1 with the vehicle's words, and summary.json says the
    same; nothing was flown."""
    summary, records, truth, messages = sim(tmp_path, '{at=0.0, kind="rc_kill"}', 4.0,
                                            *(AP if autopilot == "ardupilot" else ()), expect_rc=1)
    assert summary["stopped_by"].startswith("refused to arm: vehicle 1 on "), summary["stopped_by"]
    assert summary["stopped_by"].endswith(f"it said: {said}"), summary["stopped_by"]
    assert summary["cycles"] == 0 and not truth["armed"] and truth["counters"]["arms"] == 0

AP_KILLED = "RC kill switch engaged: RC8 HIGH (2000 us; RC8_OPTION 31, motor emergency stop; RC_CHANNELS)"


def test_arducopters_motor_emergency_stop_is_a_takeover_at_the_first_rc_channels_that_shows_it(tmp_path):
    """Lockstep: the pilot's e-stop switch (RC8_OPTION 31, read before arming) goes HIGH; the
    companion yields on the first cycle whose telemetry set carries it (RC_CHANNELS comes first in
    the set), before the vehicle's 200 ms debounce has stopped the motors; HEARTBEAT never changed."""
    summary, records, truth, messages = sim(tmp_path, '{at=1.5, kind="rc_kill", since="arming"}', 6.0, *AP)
    taken = check_yielded(summary, records, messages, AP_KILLED)
    fault = truth["faults"][0]
    assert taken["t_sim"] >= fault["t"] > records[-2]["t_sim"], (records[-2]["t_sim"], fault["t"])
    assert taken["t_sim"] < fault["t"] + 0.2 and "engaged" not in fault   # the SITL stops with the run
    assert fault["text"] == "RC8 HIGH (RC8_OPTION 31)" and truth["armed"] and truth["autopilot_mode"] == "GUIDED_NOGPS"
    reads = [m.param_id for _, m in messages if m.get_type() == "PARAM_REQUEST_READ"]
    assert {f"RC{n}_OPTION" for n in range(1, 17)} <= set(reads)


# -- real time -----------------------------------------------------------------------------
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_an_rc_kill_is_a_takeover_and_nothing_lands_or_disarms_afterwards(tmp_path, autopilot):
    """PX4's kill switch (HEARTBEAT: flight termination) and ArduCopter's motor emergency stop
    (RC_CHANNELS, RC8_OPTION 31): a takeover, nothing sent after it; the companion watches the
    vehicle to rest (rolling resistance stops it), and its summary agrees with the SITL's truth
    then: the motors stopped, at rest where it rolled, tipped over or not (armed unless the crash
    check disarmed it: the autopilot's own kill disarm comes 5 s later), no collision."""
    ap = autopilot == "ardupilot"
    summary, records, truth, messages = sim(tmp_path, '{at=1.5, kind="rc_kill", since="arming"}', 8.0,
                                            "sitl.rolling_resistance=0.1", *(AP if ap else ()),
                                            realtime=True)
    taken = check_yielded(summary, records, messages, AP_KILLED if ap else KILLED)
    fault = truth["faults"][0]
    assert taken["t_sim"] >= fault["t"] - 0.05 and fault["t"] > 1.5 and fault["kind"] == "rc_kill"
    if ap:   # seen in RC_CHANNELS before the vehicle's debounce stopped the motors
        assert fault["text"] == "RC8 HIGH (RC8_OPTION 31)" and fault["said"] == ["RC8: MotorEStop HIGH"]
        assert fault["engaged"] == pytest.approx(fault["t"] + 0.2) and taken["t_sim"] < fault["engaged"]
        assert truth["params"]["DISARM_DELAY"] == 10.0   # put back at the yield
        asked = [m for _, m in messages if m.get_type() == "COMMAND_LONG" and m.param1 == mavlink.MAVLINK_MSG_ID_RC_CHANNELS
                 and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
        assert asked and asked[0].param2 <= 20_000, asked   # at the telemetry rate, not SR0_RC_CHAN's 10 Hz
    else:
        assert fault["text"] == "Kill-switch engaged"
    assert summary["at_rest"]["at_rest"], summary["at_rest"]
    assert max(abs(v) for v in truth["state"][6:9]) < 0.02, truth["state"]
    # motors off on two wheels: it may tip over (then the crash check disarmed it), or come to
    # rest leaning; whichever, the companion's summary says what the SITL's truth says
    assert summary["crashed"] == truth["crashed"], (summary["crashed"], truth["crashed"])
    assert truth["armed"] == (truth["crashed"] is None)
    assert truth["collisions"] == 0 and (not ap or truth["autopilot_mode"] == "GUIDED_NOGPS")


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_telemetry_freeze_is_the_safe_action_then_lost_telemetry(tmp_path, autopilot):
    summary, records, truth, messages = sim(
        tmp_path, '{at=1.5, kind="telemetry_freeze", duration=2.0, since="arming"}', 10.0,
        *(AP if autopilot == "ardupilot" else ()), realtime=True)
    ended = event_cycle(records, "telemetry_lost")
    assert summary["stopped_by"] == "telemetry lost (stale telemetry)"
    # the freeze ends: the companion, streaming the safe action, sees its telemetry again and
    # sets the vehicle down itself (control/set_down.py); those cycles follow the mission's
    assert summary["set_down"]["settled"], summary["set_down"]
    records = records[:records.index(ended) + 1]
    # the spell that ended the run: from the last planned cycle on. It began at the freeze: the
    # last state planned on is the last one sent before it (t_sim, the state's own time). A busy
    # host can make telemetry late for a moment before it too (> link.telemetry_timeout): such a
    # spell ends by itself, and is shown, not counted here.
    last_good = max(i for i, r in enumerate(records) if r["safety"] is None)
    stale = records[last_good + 1:]
    earlier = [r["t_sim"] for r in records[:last_good] if r["safety"] is not None]
    print(f"stale before the freeze (busy host) at t_sim {sorted(set(earlier))}" if earlier else
          "no stale cycle before the freeze")
    t_freeze = truth["faults"][0]["t"]
    assert t_freeze - 0.2 < records[last_good]["t_sim"] <= t_freeze, (records[last_good]["t_sim"], t_freeze)
    assert all(r["safety"] == "stale telemetry" and r["planner"] is None for r in stale)
    span = stale[-1]["t_wall"] - stale[0]["t_wall"]
    assert TELEMETRY_LOST_S - 0.05 < span < TELEMETRY_LOST_S + 0.5, span
    assert summary["stop"]["landed"] and summary["stop"]["disarmed"], summary["stop"]
    assert truth["counters"]["telemetry_withheld"] > 0
    check_settled(summary, truth)


def check_settled(summary, truth):
    """The SITL's truth once the companion has watched the vehicle to rest, and the summary
    saying the same: down, disarmed, still, no crash, no collision."""
    speed = max(abs(v) for v in truth["state"][6:9])
    print(f"truth: armed {truth['armed']}, on ground {truth['on_ground']}, speed {speed:.3f} m/s, "
          f"crashed {truth['crashed']}, collisions {truth['collisions']}; summary at_rest {summary['at_rest']}")
    assert truth["on_ground"] and not truth["armed"] and speed < 0.05, truth
    assert summary["at_rest"]["at_rest"], summary["at_rest"]
    assert truth["crashed"] is None and summary["crashed"] is None
    assert truth["collisions"] == 0 and summary["collisions"] == 0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_flapping_link_ends_the_run_on_the_window(tmp_path, autopilot):
    summary, records, truth, messages = sim(
        tmp_path, '{at=1.5, kind="telemetry_flap", duration=10.0, period=1.0, duty=0.2, since="arming"}',
        14.0, *(AP if autopilot == "ardupilot" else ()), realtime=True)
    ended = event_cycle(records, "bad_telemetry")
    assert ended is records[-1]   # a flapping link: the autopilot lands it, no set-down
    assert summary["set_down"] is None
    assert summary["stopped_by"] == ("telemetry bad over more than 0.34 of the last 3 s "
                                     "(stale telemetry)"), summary["stopped_by"]
    assert summary["bad_telemetry_fraction_max"] > 0.34
    # every stale spell is shorter than the 1 s that ends a run: only the window could end it
    t_flap = truth["faults"][0]["t"]
    planned_after = [r for r in records if r["t_sim"] and r["t_sim"] > t_flap + 0.5 and r["planner"] is not None]
    assert planned_after, "no good samples between the flaps"
    assert ended["t_sim"] < t_flap + 4.0
    assert summary["stop"]["landed"], summary["stop"]
    check_settled(summary, truth)


def test_twdrone_check_names_a_bad_estimator_and_twdrone_run_refuses_in_its_words(tmp_path):
    from helpers.mavlink_peers import Sitl, udpout
    from twdrone_mav.settings import load_config
    s = Sitl(load_config(None, ['sitl.faults=[{at=0.0, kind="estimator_bad"}]']))
    try:
        url = udpout(s.port())
        check = subprocess.run([*CLI, "check", "--connect", url], cwd=REPO, capture_output=True,
                               text=True, timeout=120, env=untraced_env())
        assert check.returncode == 1, check.stdout + check.stderr[-2000:]
        (fail,) = [line for line in check.stdout.splitlines() if line.startswith("FAIL")]
        assert fail.startswith("FAIL  estimator: SYS_STATUS reports unhealthy: ") and "AHRS" in fail, fail
        run = subprocess.run([*CLI, "run", "--connect", url, "--quiet", "--out", str(tmp_path)],
                             cwd=REPO, capture_output=True, text=True, timeout=240, env=untraced_env())
        assert run.returncode == 1 and fail[len("FAIL  "):] in run.stderr, run.stderr[-2000:]
        assert s.server.vehicle.counters["arms"] == 0
    finally:
        s.stop()
