"""`twdrone check` (tools/check.py, control/preflight.py): each check's evaluation from facts, and
the command end to end against the bundled SITL (a thread here, the CLI a child process); and
`twdrone run` refusing in the same words."""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

import twdrone_mav.sitl.server as server_mod  # MAVLink 2 before pymavlink is imported
from twdrone_mav.control import preflight
from twdrone_mav.control.preflight import FAIL, OK, WARN, Facts, evaluate, verdict
from twdrone_mav.errors import VehicleRefused
from twdrone_mav.link.dialect import PX4_RULES
from twdrone_mav.link.probe import TimeSync
from twdrone_mav.settings import load_config

from helpers.childenv import untraced_env
from helpers.mavlink_peers import QUICK, Client, Sitl, udpout
from helpers.ports import free_udp_port

mavlink = server_mod.mavlink
REPO = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "twdrone_mav.cli"]
SENSORS = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK

GOOD = Facts(
    who="vehicle 1 on udpout:127.0.0.1:14540", heartbeat_timeout=5.0, heartbeat_s=0.1,
    autopilot_setting="px4", autopilot=mavlink.MAV_AUTOPILOT_PX4, version=(1, 14, 0),
    rules=PX4_RULES, params={"COM_DISARM_LAND": -1.0, "COM_DISARM_PRFLT": -1.0, "COM_OF_LOSS_T": 0.5},
    configure=False, configure_setting="auto", window_s=1.0,
    geofence={"GF_MAX_HOR_DIST": 0.0, "GF_MAX_VER_DIST": 0.0},
    rates={"ODOMETRY": 100.0, "LOCAL_POSITION_NED": 100.0, "ATTITUDE": 100.0}, dt=0.02,
    telemetry_timeout=0.2, sys_status=(SENSORS | PREARM, SENSORS | PREARM, SENSORS | PREARM),
    battery=(12.3, 80.0), armed=False, mode="POSCTL", landed_state=1,
    signing={"signs": True, "key_file": "k.key", "rejected": 0}, timesync=TimeSync(0.002, 0.0))


def only(facts, what):
    items = [i for i in evaluate(facts) if i.what == what]
    assert len(items) == 1, items
    return items[0]


def levels(facts):
    return [i.level for i in evaluate(facts)]


# -- evaluation, from facts ------------------------------------------------------------------
def test_everything_right_is_ready_and_every_check_is_there():
    items = evaluate(GOOD)
    assert {i.level for i in items} == {OK} and verdict(items) == "ready"
    assert [i.what for i in items] == ["heartbeat", "autopilot", "parameter", "parameter", "parameter",
                                       "geofence", "telemetry", "estimator", "battery", "vehicle", "signing", "clock"]


def test_no_heartbeat_is_one_fail_and_nothing_else_checked():
    items = evaluate(Facts("vehicle 1 on udpout:127.0.0.1:9", 2.0, None))
    assert [i.level for i in items] == [FAIL] and "no HEARTBEAT from vehicle 1" in items[0].text
    assert verdict(items) == "not ready: 1 problem"


def test_a_wrong_parameter_fails_with_its_fix_or_warns_when_run_sets_it():
    wrong = replace(GOOD, params={**GOOD.params, "COM_DISARM_LAND": 2.0})
    bad = [i for i in evaluate(wrong) if i.level != OK]
    assert len(bad) == 1 and bad[0].level == FAIL
    assert bad[0].text.startswith("COM_DISARM_LAND = 2: PX4 disarms")
    assert "set COM_DISARM_LAND = -1" in bad[0].text and "link.configure_autopilot = true" in bad[0].text
    warned = [i for i in evaluate(replace(wrong, configure=True)) if i.level != OK]
    assert [i.level for i in warned] == [WARN] and "will be set to -1 by twdrone run" in warned[0].text
    assert verdict(evaluate(replace(wrong, configure=True))) == "ready"
    unread = replace(GOOD, params={"COM_DISARM_LAND": -1.0, "COM_DISARM_PRFLT": -1.0})
    assert [i.text for i in evaluate(unread) if i.level == FAIL] == [
        "COM_OF_LOSS_T could not be read (no PARAM_VALUE), so auto-disarm and setpoint-loss "
        "settings cannot be checked"]
    loss = replace(GOOD, params={**GOOD.params, "COM_OF_LOSS_T": 5.0}, configure=True)
    assert "will be set to 0.5" in [i for i in evaluate(loss) if i.level == WARN][0].text


def test_the_autopilots_geofence_is_said_and_an_unreadable_one_warns():
    off = only(GOOD, "geofence")
    assert off.level == OK and off.text == "GF_MAX_HOR_DIST = 0 (off), GF_MAX_VER_DIST = 0 (off)"
    on = only(replace(GOOD, geofence={"GF_MAX_HOR_DIST": 50.0, "GF_MAX_VER_DIST": 10.0}), "geofence")
    assert on.level == OK and "GF_MAX_HOR_DIST = 50 m around home" in on.text
    assert "GF_MAX_VER_DIST = 10 m above home" in on.text and "plans inside them" in on.text
    unread = only(replace(GOOD, geofence={"GF_MAX_HOR_DIST": 50.0}), "geofence")
    assert unread.level == WARN and unread.text.startswith("GF_MAX_VER_DIST could not be read")
    assert verdict(evaluate(replace(GOOD, geofence={}))) == "ready"   # a WARN is flown with


AP_FENCE = {"FENCE_ENABLE": 1.0, "FENCE_TYPE": 3.0, "FENCE_RADIUS": 50.0, "FENCE_ALT_MAX": 10.0}


@pytest.mark.parametrize("fence, level, text", [
    ({**AP_FENCE, "FENCE_ENABLE": 0.0}, OK, "FENCE_ENABLE = 0 (off)"),
    (AP_FENCE, OK, "FENCE_ENABLE = 1, FENCE_TYPE = 3, FENCE_RADIUS = 50 m around home, "
                   "FENCE_ALT_MAX = 10 m above home; twdrone run plans inside them"),
    ({**AP_FENCE, "FENCE_TYPE": 2.0}, OK, "FENCE_ENABLE = 1, FENCE_TYPE = 2, FENCE_RADIUS = 50 m "
                                          "around home; twdrone run plans inside them"),
    ({**AP_FENCE, "FENCE_TYPE": 7.0}, WARN, "FENCE_ALT_MAX = 10 m above home; twdrone run plans inside "
                                            "them; the autopilot's fence also has its polygon (FENCE_TYPE 4"),
    ({**AP_FENCE, "FENCE_RADIUS": None}, WARN, "FENCE_RADIUS could not be read (no PARAM_VALUE)"),
    ({}, WARN, "FENCE_ENABLE could not be read")],
    ids=["off", "circle-and-ceiling", "circle", "polygon-not-read", "radius-unread", "unread"])
def test_ardupilots_fence_is_read_as_px4s_gf_is(fence, level, text):
    """FENCE_ENABLE, FENCE_TYPE (1 maximum altitude, 2 circle, 4 polygon), FENCE_RADIUS and
    FENCE_ALT_MAX, as GF_MAX_HOR_DIST / GF_MAX_VER_DIST are for PX4; a polygon's points are not read."""
    ardupilot = replace(GOOD, autopilot_setting="ardupilot", autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                        rules=(), geofence=fence)
    item = only(ardupilot, "geofence")
    assert item.level == level and text in item.text, item


@pytest.mark.parametrize("rates, level", [
    ({"ODOMETRY": 100.0}, OK),
    ({"LOCAL_POSITION_NED": 60.0, "ATTITUDE_QUATERNION": 50.0}, OK),     # the parts: the slower
    ({"LOCAL_POSITION_NED": 100.0, "ATTITUDE": 20.0}, WARN),             # < 1 / planner.dt
    ({"LOCAL_POSITION_NED": 100.0}, FAIL),                               # no attitude: no state
    ({"ODOMETRY": 4.0}, FAIL),                                           # < 1 / telemetry_timeout
    ({}, FAIL)])
def test_telemetry_rate_against_what_the_loop_needs(rates, level):
    item = only(replace(GOOD, rates=rates), "telemetry")
    assert item.level == level, item
    if level == FAIL:
        assert "link.telemetry_timeout = 0.2 s" in item.text


def test_estimator_health_from_sys_status():
    gyro = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    sick = replace(GOOD, sys_status=(SENSORS | PREARM, SENSORS | PREARM, (SENSORS & ~gyro) | PREARM))
    item = only(sick, "estimator")
    assert item.level == FAIL and "3D_GYRO" in item.text and "3D_ACCEL" not in item.text
    disabled = replace(GOOD, sys_status=(SENSORS | PREARM, (SENSORS & ~gyro) | PREARM, PREARM))
    assert only(disabled, "estimator").level == FAIL            # accel enabled and unhealthy
    prearm = replace(GOOD, sys_status=(SENSORS | PREARM, SENSORS | PREARM, SENSORS))
    assert only(prearm, "estimator").level == WARN and "pre-arm" in only(prearm, "estimator").text
    assert only(replace(GOOD, sys_status=None), "estimator").level == WARN


@pytest.mark.parametrize("battery, level, said", [
    (None, WARN, "not reported"), ((None, None), WARN, "not reported"),
    ((12.3, 80.0), OK, "12.30 V, 80 %"), ((11.1, None), OK, "11.10 V"),
    ((10.5, 12.0), FAIL, "below safety.min_battery_start = 20 %")])
def test_battery(battery, level, said):
    item = only(replace(GOOD, battery=battery), "battery")
    assert item.level == level and said in item.text


def test_battery_from_sys_status_fields():
    class Ss:
        voltage_battery, battery_remaining = 0xFFFF, -1      # what the SITL sends: no battery
    assert preflight._battery(Ss) == (None, None)
    Ss.voltage_battery, Ss.battery_remaining = 12345, 55
    assert preflight._battery(Ss) == (12.345, 55.0)


def test_armed_autopilot_signing_and_clock():
    assert only(replace(GOOD, armed=True), "vehicle").level == FAIL
    mismatch = only(replace(GOOD, autopilot_setting="ardupilot"), "autopilot")
    assert mismatch.level == FAIL and "link.autopilot = 'ardupilot'" in mismatch.text
    assert only(replace(GOOD, version=None), "autopilot").level == WARN
    assert only(replace(GOOD, signing={"signs": False}), "signing").level == WARN
    assert only(replace(GOOD, signing={"signs": True, "key_file": "k", "rejected": 3}), "signing").level == WARN
    assert only(replace(GOOD, timesync=None), "clock").level == WARN
    assert only(replace(GOOD, timesync=TimeSync(0.05, 1.0)), "clock").level == WARN   # > planner.dt
    assert "+1.000 s" in only(replace(GOOD, timesync=TimeSync(0.001, 1.0)), "clock").text
    assert verdict(evaluate(replace(GOOD, armed=True, battery=(10.0, 5.0)))) == "not ready: 2 problems"


def test_require_ready_refuses_in_the_words_of_the_check(monkeypatch):
    facts = replace(GOOD, armed=True, params={**GOOD.params, "COM_DISARM_LAND": 2.0})
    monkeypatch.setattr(preflight, "gather", lambda link, cfg, **kw: facts)
    told = []
    with pytest.raises(VehicleRefused) as info:
        preflight.require_ready(None, None, report=told.append)
    msg = str(info.value)
    assert msg.startswith("refusing to arm vehicle 1 on udpout:127.0.0.1:14540: not ready: 2 problems: ")
    for item in evaluate(facts):
        assert (f"{item.what}: {item.text}" in msg) == (item.level == FAIL)
    monkeypatch.setattr(preflight, "gather", lambda link, cfg, **kw: replace(GOOD, signing={}))
    assert preflight.require_ready(None, None, report=told.append) == replace(GOOD, signing={})
    assert told == ["WARN  signing: the link is not signed: anyone on it can command the vehicle "
                    "(link.signing_key_file, the same key on both ends)"]


# -- end to end, against the bundled SITL ------------------------------------------------------
def twdrone(*args, timeout=120):
    return subprocess.run([*CLI, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout,
                          env=untraced_env())


@pytest.fixture
def sitl(request):
    """The SITL on two links: 0 for the command under test, 1 for a GCS; request.param (indirect):
    its --set overrides (sitl.autopilot)."""
    s = Sitl(load_config(None, list(getattr(request, "param", ()))),
             listen=("udpin:127.0.0.1:0", "udpin:127.0.0.1:0"))
    yield s
    s.stop()


AP_SITL = ('sitl.autopilot="ardupilot"',)
AP_LINK = ("--set", 'link.autopilot="ardupilot"')


def test_check_against_the_bundled_sitl_is_ready(sitl):
    proc = twdrone("check", "--connect", udpout(sitl.port()))
    lines = proc.stdout.strip().splitlines()
    assert proc.returncode == 0 and lines[-1] == "ready", proc.stdout + proc.stderr[-2000:]
    text = proc.stdout
    assert "OK    autopilot: PX4 1.14.0" in text and "OK    estimator" in text
    assert "WARN  parameter: COM_DISARM_LAND = 2" in text and "will be set to -1 by twdrone run" in text
    assert "OK    battery: " in text and "OK    clock: TIMESYNC round trip" in text   # the SITL has one
    assert "OK    vehicle: disarmed, mode MANUAL, on the ground" in text
    assert "OK    telemetry: state" in text and "kill switch" not in text   # PX4's: in HEARTBEAT
    assert sitl.server.vehicle.counters["arms"] == 0 and sitl.server.vehicle.params["COM_DISARM_LAND"] == 2.0


# per personality: the link's --set, the parameters a GCS sets right (and their types), the one
# left wrong, the FAIL line's start and its fix
WRONG_PARAMETER = {
    "px4": ((), {"COM_DISARM_PRFLT": (-1.0, mavlink.MAV_PARAM_TYPE_REAL32),
                 "COM_DISARM_LAND": (2.0, mavlink.MAV_PARAM_TYPE_REAL32)},
            "FAIL  parameter: COM_DISARM_LAND = 2: ", "set COM_DISARM_LAND = -1"),
    "ardupilot": (AP_LINK, {"DISARM_DELAY": (0.0, mavlink.MAV_PARAM_TYPE_INT16),
                            "ATC_ANGLE_BOOST": (0.0, mavlink.MAV_PARAM_TYPE_INT8),
                            "GUID_TIMEOUT": (0.5, mavlink.MAV_PARAM_TYPE_REAL32)},
                  "FAIL  parameter: GUID_OPTIONS = 0: bit 3 makes SET_ATTITUDE_TARGET's thrust a thrust",
                  "set GUID_OPTIONS = 8 (needs bit 3 set)")}


@pytest.mark.parametrize("sitl, autopilot", [((), "px4"), (AP_SITL, "ardupilot")], indirect=["sitl"],
                         ids=["px4", "ardupilot"])
def test_a_wrong_parameter_is_named_with_its_fix_by_check_and_run(sitl, tmp_path, autopilot):
    """PX4: only COM_DISARM_LAND wrong (2, as a GCS left it); ArduCopter: only GUID_OPTIONS (0,
    its default: bit 3 clear, SET_ATTITUDE_TARGET's thrust a climb rate). `twdrone check` fails
    naming it and what to set; `twdrone run` refuses in the same words and arms nothing."""
    link_sets, right, fail_start, fix = WRONG_PARAMETER[autopilot]
    gcs = Client(udpout(sitl.port(1)), waits=QUICK)
    try:
        for name, (value, ptype) in right.items():
            assert gcs.param_set(name, value, ptype).param_value == value, name
    finally:
        gcs.close()
    url, off = udpout(sitl.port()), ("--set", "link.configure_autopilot=false", *link_sets)
    proc = twdrone("check", "--connect", url, *off)
    assert proc.returncode == 1, proc.stdout + proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    assert lines[-1] == "not ready: 1 problem", proc.stdout
    (fail,) = [line for line in lines if line.startswith("FAIL")]
    assert fail.startswith(fail_start) and fix in fail, fail
    run = twdrone("run", "--connect", url, "--quiet", "--out", str(tmp_path), *off, timeout=240)
    assert run.returncode == 1, run.stderr[-2000:]
    refusal = run.stderr.strip().splitlines()[-1]
    assert refusal.startswith("VehicleRefused: refusing to arm vehicle 1 on ") and "not ready: 1 problem" in refusal
    assert fail[len("FAIL  "):] in refusal            # the same words
    assert sitl.server.vehicle.counters["arms"] == 0
    # nothing lost: summary.json says why, in the same words; nothing was flown
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stopped_by"] == "refused to arm: " + refusal[len("VehicleRefused: "):], summary["stopped_by"]
    assert summary["cycles"] == 0 and summary["stop"] is None


@pytest.mark.parametrize("sitl", [AP_SITL], indirect=True, ids=["ardupilot"])
def test_check_against_the_ardupilot_sitl_names_what_run_will_set(sitl):
    """ArduCopter's defaults (DISARM_DELAY 10, GUID_OPTIONS 0, ATC_ANGLE_BOOST 1, GUID_TIMEOUT 3):
    with link.configure_autopilot = true each is a WARN that twdrone run sets it; ready. Its
    fence (FENCE_ENABLE 0) is read and said."""
    proc = twdrone("check", "--connect", udpout(sitl.port()), *AP_LINK,
                   "--set", "link.configure_autopilot=true")
    assert proc.returncode == 0 and proc.stdout.strip().splitlines()[-1] == "ready", proc.stdout
    text = proc.stdout
    assert "OK    autopilot: ArduPilot 4.5.7 (link.autopilot = ardupilot)" in text
    assert "WARN  parameter: GUID_OPTIONS = 0: bit 3 makes" in text and "will be set to 8 by twdrone run" in text
    for name, fixed in (("DISARM_DELAY = 10", "0"), ("ATC_ANGLE_BOOST = 1", "0"), ("GUID_TIMEOUT = 3", "0.5")):
        assert f"WARN  parameter: {name}: " in text and f"will be set to {fixed} by twdrone run" in text, name
    assert "OK    geofence: FENCE_ENABLE = 0 (off)" in text
    assert "OK    vehicle: disarmed, mode STABILIZE, on the ground" in text
    assert ("OK    kill switch: RC8_OPTION = 31 (motor emergency stop: HIGH stops the motors): "
            "twdrone run yields when RC_CHANNELS shows it") in text
    assert sitl.server.vehicle.params["GUID_OPTIONS"] == 0.0 and sitl.server.vehicle.counters["arms"] == 0
    gcs = Client(udpout(sitl.port(1)), waits=QUICK)   # no kill switch set up: said, not ignored
    try:
        assert gcs.param_set("RC8_OPTION", 0.0, mavlink.MAV_PARAM_TYPE_INT16).param_value == 0.0
    finally:
        gcs.close()
    proc = twdrone("check", "--connect", udpout(sitl.port()), *AP_LINK, "--set", "link.configure_autopilot=true")
    assert proc.returncode == 0, proc.stdout
    assert "WARN  kill switch: no RCn_OPTION is 31 or 165: twdrone run would not see" in proc.stdout, proc.stdout


def test_an_armed_vehicle_is_not_ready(sitl):
    gcs = Client(udpout(sitl.port(1)), waits=QUICK)
    try:
        gcs.param_set("COM_DISARM_PRFLT", -1.0)        # stays armed on the ground
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == mavlink.MAV_RESULT_ACCEPTED
        proc = twdrone("check", "--connect", udpout(sitl.port()))
    finally:
        gcs.close()
    assert proc.returncode == 1, proc.stdout + proc.stderr[-2000:]
    assert "FAIL  vehicle: already armed" in proc.stdout


def test_no_heartbeat_fails_within_the_heartbeat_timeout():
    proc = twdrone("check", "--connect", f"udpout:127.0.0.1:{free_udp_port()}",
                   "--set", "link.heartbeat_timeout=1", timeout=60)
    lines = proc.stdout.strip().splitlines()
    assert proc.returncode == 1 and lines[-1] == "not ready: 1 problem", proc.stdout + proc.stderr
    assert lines[0].startswith("FAIL  heartbeat: no HEARTBEAT from vehicle 1 on udpout:127.0.0.1:")
    assert "within 1 s" in lines[0]


@pytest.mark.parametrize("args, named", [
    (("--connect", "udp:127.0.0.1:14540"), "LinkError: unsupported connection URL 'udp:127.0.0.1:14540'"),
    (("--connect", "udpout:127.0.0.1:14540", "--set", "link.bogus=1"), "ConfigError: unknown key 'link.bogus'"),
    (("--connect", "udpout:127.0.0.1:14540", "--window", "0"), "ConfigError: --window must be > 0 s")])
def test_a_bad_url_or_config_is_exit_2_naming_it(args, named):
    proc = twdrone("check", *args, timeout=60)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines()[-1].startswith(named), proc.stderr


def test_a_vehicle_that_reports_a_crash_is_not_ready_and_says_why():
    """Issue 31: after a tip-over `twdrone check` said "OK vehicle: disarmed ... on the ground"
    and ready while the vehicle refused to arm ("Arming denied: vehicle crashed")."""
    crashed = replace(GOOD, crash="Crash: vehicle tipped over (roll 3, pitch 85 deg)")
    items = {i.what: i for i in evaluate(crashed)}
    assert items["vehicle"].level == FAIL and "tipped over" in items["vehicle"].text
    assert verdict(evaluate(crashed)) != verdict(evaluate(GOOD))
    assert {i.what: i for i in evaluate(GOOD)}["vehicle"].level == OK


def test_arducopters_kill_switch_is_read_from_rcn_option_and_one_unread_or_none_is_said():
    """link/rc_kill.py: RC1..16_OPTION; 31 stops HIGH, 165 LOW; an unread one or none found is a
    WARN naming it (the pilot's switch would not be seen), PX4 has no such line."""
    import dataclasses

    from twdrone_mav.link.rc_kill import ARDUPILOT_KILL_OPTIONS, read_switches
    values = {"RC8_OPTION": 31.0, "RC5_OPTION": 165.0, "RC3_OPTION": None}
    found = read_switches(ARDUPILOT_KILL_OPTIONS, lambda n: values.get(n, 0.0))
    assert [(s.channel, s.option, s.stops) for s in found.switches] == [(5, 165, "LOW"), (8, 31, "HIGH")]
    assert found.unread == ("RC3_OPTION",)
    s8 = found.switches[1]
    assert [s8.position(p) for p in (0, 1000, 1500, 1900, 2200)] == [None, "LOW", "MIDDLE", "HIGH", None]
    item = only(dataclasses.replace(GOOD, kill_switches=found), "kill switch")
    assert item.level == WARN and "RC3_OPTION could not be read" in item.text and "RC8_OPTION = 31" in item.text
    one = read_switches(ARDUPILOT_KILL_OPTIONS, lambda n: 31.0 if n == "RC8_OPTION" else 0.0)
    item = only(dataclasses.replace(GOOD, kill_switches=one), "kill switch")
    assert item.level == OK and item.text.startswith("RC8_OPTION = 31 (motor emergency stop: HIGH stops")
    none = read_switches(ARDUPILOT_KILL_OPTIONS, lambda n: 0.0)
    item = only(dataclasses.replace(GOOD, kill_switches=none), "kill switch")
    assert item.level == WARN and item.text.startswith("no RCn_OPTION is 31 or 165: ")
    assert not [i for i in evaluate(GOOD) if i.what == "kill switch"]      # PX4: HEARTBEAT shows it


def test_rc_channels_engage_and_release_the_kill_switch_and_a_switch_not_seen_is_said():
    import types

    from twdrone_mav.control.arming import watch_kill_switches
    from twdrone_mav.link.rc_kill import ARDUPILOT_KILL_OPTIONS, RcKill, read_switches
    transport = types.SimpleNamespace(handlers={})
    rc = RcKill(transport)
    rc.watch(read_switches(ARDUPILOT_KILL_OPTIONS, lambda n: 31.0 if n == "RC8_OPTION" else 0.0).switches)

    def channels(ch8, count=16):
        return types.SimpleNamespace(chancount=count, **{f"chan{n}_raw": ch8 if n == 8 else 1000
                                                         for n in range(1, 19)})
    on = transport.handlers["RC_CHANNELS"]
    on(channels(1000), 0.0)
    assert rc.engaged is None
    on(channels(1900), 0.1)
    assert rc.engaged.startswith("RC kill switch engaged: RC8 HIGH (1900 us; RC8_OPTION 31")
    on(channels(0), 0.2)                        # no reading (the receiver lost): it stays engaged
    on(channels(2000, count=7), 0.3)            # a receiver with fewer channels: not read
    assert rc.engaged is not None
    on(channels(1000), 0.4)
    assert rc.engaged is None and rc.messages == 5

    texts = []
    link = types.SimpleNamespace(send_statustext=lambda text, warning=False: texts.append((text, warning)),
                                 watch_kill_switches=lambda found: read_switches(
                                     ARDUPILOT_KILL_OPTIONS, lambda n: None if n == "RC2_OPTION" else 0.0))
    watch_kill_switches(link, None)
    assert texts == [("twdrone: RC kill switch not seen: no RCn_OPTION is 31 or 165; RC2_OPTION "
                      "could not be read (no PARAM_VALUE)", True)]
