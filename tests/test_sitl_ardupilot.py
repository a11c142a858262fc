"""The SITL's ArduPilot personality (sitl.autopilot = "ardupilot", sitl/ardupilot.py): ArduCopter
4.5's HEARTBEAT, its modes by number, its parameter types, its arming wording, SET_ATTITUDE_TARGET's
thrust read as ArduCopter reads it, its streams; and the companion with link.autopilot =
"ardupilot" flying the paper scenario against it over MAVLink in lockstep (docs/sitl.md, "The
ArduPilot personality")."""
from __future__ import annotations

import math

import pytest

from helpers.childenv import lockstep_sim
from helpers.mavlink_peers import QUICK, mavlink, peers
from pymavlink import mavutil
from twdrone_mav.settings import load_config
from twdrone_mav.settings_loader import ConfigError

AP = 'sitl.autopilot="ardupilot"'
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
STABILIZE, ALT_HOLD, GUIDED, LOITER, LAND, GUIDED_NOGPS = 0, 2, 4, 5, 9, 20
G = 9.81


@pytest.fixture
def make():
    """make(*overrides, lockstep=True) -> (Sitl, Client) of an ArduPilot SITL; closed at the end."""
    peers_of = peers(QUICK)
    make_peer = next(peers_of)
    yield lambda *overrides, lockstep=True: make_peer(load_config(None, [AP, *overrides]), lockstep=lockstep)
    next(peers_of, None)


def mode(c, number):
    return c.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, number)


def step(c, thrust, q=(1.0, 0.0, 0.0, 0.0)):
    """Lockstep: one SET_ATTITUDE_TARGET (body rates ignored), then its telemetry set (ArduPilot's:
    LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE, EXTENDED_SYS_STATE)."""
    c.attitude(thrust, q=q)
    got = {}
    while "EXTENDED_SYS_STATE" not in got:
        m = c.recv(["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "EXTENDED_SYS_STATE",
                    "ODOMETRY"], timeout=5.0)
        assert m is not None, "no lockstep telemetry set"
        got[m.get_type()] = m
    return got


def fly(c, thrust, steps, q=(1.0, 0.0, 0.0, 0.0)):
    for _ in range(steps):
        got = step(c, thrust, q)
    return got


def airborne(c, *, climb_steps=50):
    """GUIDED_NOGPS, armed, climbed at thrust 0.7 (a 1 m/s climb rate) for climb_steps cycles, then
    held at thrust 0.5 until still."""
    assert mode(c, GUIDED_NOGPS) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    fly(c, 0.7, climb_steps)
    return fly(c, 0.5, 100)


def test_a_bad_autopilot_is_a_config_error_that_names_the_key():
    with pytest.raises(ConfigError, match='sitl.autopilot must be "px4" or "ardupilot"'):
        load_config(None, ['sitl.autopilot="arducopter"'])
    assert load_config(None, []).sitl.autopilot == "px4"
    with pytest.raises(ConfigError, match="not a mode of sitl.autopilot"):
        load_config(None, [AP, 'sitl.faults=[{at=1, kind="mode", mode="Hold"}]'])


def test_heartbeat_is_arducopters_and_modes_switch_by_number(make):
    s, c = make()
    hb = c.heartbeat()
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.custom_mode == STABILIZE and hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.base_mode == (CUSTOM | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                            | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    assert mode(c, GUIDED_NOGPS) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    hb = c.heartbeat(lambda m: m.custom_mode == GUIDED_NOGPS)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.base_mode & CUSTOM
    assert mavutil.mode_string_v10(hb) == "GUIDED_NOGPS"      # what MAVProxy's prompt shows
    assert c.wait_text("Arming motors", 1.0) is not None
    c.conn.set_mode("BRAKE")                                   # MAVProxy's `mode BRAKE`, by name
    assert mavutil.mode_string_v10(c.heartbeat(lambda m: m.custom_mode == 17)) == "BRAKE"
    assert mode(c, LOITER) == mavlink.MAV_RESULT_ACCEPTED
    hb = c.heartbeat(lambda m: m.custom_mode == LOITER)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED   # LOITER holds a position
    assert s.server.vehicle.mode.name == "AUTO_LOITER"
    # SET_MODE: acknowledged with command 11, ArduPilot's (improper) id of SET_MODE
    c.conn.mav.set_mode_send(1, CUSTOM, GUIDED_NOGPS)
    ack = c.recv("COMMAND_ACK", cond=lambda m: m.command == mavlink.MAVLINK_MSG_ID_SET_MODE)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert c.heartbeat(lambda m: m.custom_mode == GUIDED_NOGPS) is not None
    # refusals: FAILED with Copter::set_mode's words; armed AUTO has no mission
    assert mode(c, 8) == mavlink.MAV_RESULT_FAILED and c.wait_text("No such mode 8", 1.0)
    assert mode(c, 3) == mavlink.MAV_RESULT_FAILED
    assert c.wait_text("Mode change to AUTO failed: initialisation failed", 1.0) is not None
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 0, LOITER) == mavlink.MAV_RESULT_DENIED  # no custom flag
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
    hb = c.heartbeat(lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.custom_mode == GUIDED_NOGPS   # ArduCopter keeps its mode when disarmed


def test_parameters_travel_with_arducopters_types_c_cast(make):
    s, c = make()
    want = {"DISARM_DELAY": (mavlink.MAV_PARAM_TYPE_INT16, 10.0),
            "GUID_OPTIONS": (mavlink.MAV_PARAM_TYPE_INT32, 0.0),
            "GUID_TIMEOUT": (mavlink.MAV_PARAM_TYPE_REAL32, 3.0),
            "FS_GCS_ENABLE": (mavlink.MAV_PARAM_TYPE_INT8, 0.0),
            "FS_OPTIONS": (mavlink.MAV_PARAM_TYPE_INT32, 0.0),
            "BATT_CAPACITY": (mavlink.MAV_PARAM_TYPE_INT32, 2200.0),
            "BATT_LOW_VOLT": (mavlink.MAV_PARAM_TYPE_REAL32, 10.5),
            "BATT_FS_LOW_ACT": (mavlink.MAV_PARAM_TYPE_INT8, 0.0),
            "FENCE_ENABLE": (mavlink.MAV_PARAM_TYPE_INT8, 0.0),
            "FENCE_TYPE": (mavlink.MAV_PARAM_TYPE_INT8, 7.0),
            "FENCE_RADIUS": (mavlink.MAV_PARAM_TYPE_REAL32, 300.0),
            "FENCE_ALT_MAX": (mavlink.MAV_PARAM_TYPE_REAL32, 100.0),
            "FENCE_ACTION": (mavlink.MAV_PARAM_TYPE_INT8, 1.0),
            "SR0_POSITION": (mavlink.MAV_PARAM_TYPE_INT16, 100.0)}
    for name, (ptype, value) in want.items():
        c.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        m = c.recv("PARAM_VALUE", cond=lambda m, n=name: m.param_id == n)
        assert m is not None, name
        assert (m.param_type, m.param_value) == (ptype, value), name   # the float is the value
    m = c.param_set("GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32)
    assert (m.param_type, m.param_value) == (mavlink.MAV_PARAM_TYPE_INT32, 8.0)
    m = c.param_set("DISARM_DELAY", 2.6, mavlink.MAV_PARAM_TYPE_INT16)
    assert m.param_value == 3.0                   # an integer type stores an integer
    assert c.param_set("COM_DISARM_LAND", -1.0) is None   # PX4's: no such parameter, no answer
    assert not [t for t in c.seen_of("STATUSTEXT") if "unknown param" in t.text]
    c.conn.mav.param_request_list_send(1, 1)
    m = c.recv("PARAM_VALUE")
    assert m.param_count == len(s.server.vehicle.params) and not any(
        name.startswith(("COM_", "MPC_", "BAT1_", "GF_")) for name in s.server.vehicle.params.values)


def test_arming_refusals_say_prearm_and_arm_as_arducopter(make):
    s, c = make()
    assert mode(c, LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_RUN_PREARM_CHECKS) == mavlink.MAV_RESULT_ACCEPTED
    text = c.wait_text("PreArm:", 1.0)
    assert text is not None and text.text == "PreArm: LAND mode not armable"
    assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
    since = len(c.seen)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_FAILED
    assert c.wait_text("Arm: LAND mode not armable", 1.0, since) is not None
    assert mode(c, GUIDED_NOGPS) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("mass_scale", [1.0, 1.3])
def test_thrust_is_a_climb_rate_unless_guid_options_bit_3(make, mass_scale):
    """From first principles. Climb rate (GUID_OPTIONS 0): 0.5 asks for none, so the altitude holds
    whatever the vehicle weighs (its controller finds the hover thrust); 0.7 climbs at
    (0.7 - 0.5) * 2 * WPNAV_SPEED_UP = 1 m/s. Thrust (bit 3): 0.5 is 0.5 thrust_max = m g of the
    config's vehicle (thrust_max = 2 m g), so a vehicle 1.3 times as heavy falls at g (1 - 1 / 1.3)."""
    s, c = make(f"sitl.mass_scale={mass_scale}")
    got = airborne(c)
    z0 = -got["LOCAL_POSITION_NED"].z
    assert 0.8 < z0 < 1.4, z0
    got = fly(c, 0.5, 100)                                             # 2 s more at 0.5
    assert abs(-got["LOCAL_POSITION_NED"].z - z0) < 0.02 and abs(got["LOCAL_POSITION_NED"].vz) < 0.02
    vz0 = -got["LOCAL_POSITION_NED"].vz
    assert c.param_set("GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32).param_value == 8.0
    got = fly(c, 0.5, 10)                                              # 0.2 s of thrust m g
    accel = (-got["LOCAL_POSITION_NED"].vz - vz0) / 0.2
    cfg = s.server.cfg
    expected = 0.5 * cfg.vehicle.thrust_max / (cfg.vehicle.m * mass_scale) - cfg.vehicle.g
    assert accel == pytest.approx(expected, abs=0.05 + 0.02 * abs(expected)), (accel, expected)


def test_angle_boost_and_the_guided_timeout(make):
    """Thrust as thrust, pitched 0.3 rad: with ATC_ANGLE_BOOST (ArduCopter's default) the throttle
    is raised by 1 / cos 0.3, so the vertical force stays m g; without it the vertical acceleration
    is g (cos 0.3 - 1). Then nothing for GUID_TIMEOUT: level, climb rate 0 (the altitude holds)."""
    s, c = make("sitl.lockstep_stall_timeout=0.2")
    airborne(c)
    for name, value in (("GUID_OPTIONS", 8.0), ("GUID_TIMEOUT", 1.0)):
        c.param_set(name, value)
    pitch = 0.3
    q = (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)           # NED/FRD: nose up
    for boost, expected in ((1.0, 0.0), (0.0, G * (math.cos(pitch) - 1.0))):
        c.param_set("ATC_ANGLE_BOOST", boost, mavlink.MAV_PARAM_TYPE_INT8)
        fly(c, 0.5, 25, q)                                             # the attitude settles
        vz0 = -step(c, 0.5, q)["LOCAL_POSITION_NED"].vz
        vz1 = -fly(c, 0.5, 15, q)["LOCAL_POSITION_NED"].vz
        assert (vz1 - vz0) / 0.3 == pytest.approx(expected, abs=0.1), boost
    fly(c, 0.55, 25)                                                   # level again, a little up
    c.idle(2.0)                                                        # no setpoint: real time, levelled
    a = c.recv("ATTITUDE", timeout=1.0)
    z1 = -c.recv("LOCAL_POSITION_NED", timeout=1.0).z
    c.idle(0.5)
    b = c.recv("ATTITUDE", timeout=1.0)
    z2 = -c.recv("LOCAL_POSITION_NED", timeout=1.0).z
    assert abs(a.pitch) < 0.02 and abs(b.pitch) < 0.02 and abs(b.roll) < 0.02
    assert abs(z2 - z1) < 0.05 and z2 > 0.5
    assert s.server.vehicle.armed and s.server.vehicle.ap.custom_mode(s.server.vehicle) == GUIDED_NOGPS


def test_streams_are_arducopters_and_odometry_is_refused(make):
    s, c = make(lockstep=False)
    c.idle(1.5)
    seen = {m.get_type() for m in c.seen}
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
            "EKF_STATUS_REPORT", "SYS_STATUS", "BATTERY_STATUS"} <= seen
    assert not seen & {"ODOMETRY", "ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE"}
    gp = c.seen_of("GLOBAL_POSITION_INT")[-1]
    assert gp.relative_alt == 0 and abs(gp.lat * 1e-7 - (-35.363261)) < 1e-4
    assert c.seen_of("EKF_STATUS_REPORT")[-1].flags & mavlink.EKF_ATTITUDE
    since = len(c.seen)
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 331, 10_000) == mavlink.MAV_RESULT_FAILED
    assert c.wait_text("No ap_message for mavlink id (331)", 1.0, since) is not None
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                     100_000) == mavlink.MAV_RESULT_ACCEPTED
    assert c.recv("EXTENDED_SYS_STATE", timeout=1.0) is not None
    # REQUEST_DATA_STREAM (MAVProxy's way): POSITION off, and SR0_POSITION says so
    c.conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 0, 0)
    c.idle(0.3)
    c.drain()
    since = len(c.seen)
    c.idle(0.5)
    assert not [m for m in c.seen[since:] if m.get_type() == "GLOBAL_POSITION_INT"]
    assert s.server.vehicle.params["SR0_POSITION"] == 0.0


def rc_set(c, thrust, steps):
    """Lockstep steps at thrust; each set's RC_CHANNELS (it comes first in the set)."""
    out = []
    for _ in range(steps):
        c.attitude(thrust)
        while (m := c.recv(["RC_CHANNELS", "EXTENDED_SYS_STATE"], timeout=5.0)).get_type() == "RC_CHANNELS":
            out.append(m)
    return out


def test_the_motor_emergency_stop_is_an_rc_switch_that_only_rc_channels_shows(make):
    """ArduCopter's motor emergency stop (RC8_OPTION 31 here): an `rc_kill` fault moves channel 8
    HIGH at once in RC_CHANNELS (SR0_RC_CHAN); 200 ms later (the switch's debounce) the motors stop
    and the vehicle says "RC8: MotorEStop HIGH" (INFO); HEARTBEAT (armed, GUIDED_NOGPS, ACTIVE in
    the air) and SYS_STATUS do not change. The switch LOW frees them ("RC8: MotorEStop LOW"). With
    RC8_OPTION 0 no switch stops anything, and the fault's record says so."""
    s, c = make('sitl.faults=[{at=0.5, kind="rc_kill", since="arming", duration=0.6}]')
    v = s.server.vehicle
    assert mode(c, GUIDED_NOGPS) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    sets = rc_set(c, 0.7, 40)                                          # 0.8 s: climbing
    armed_at = v.faults.armed_at
    assert all(m.chancount == 16 and m.chan3_raw == 1000 and m.rssi == 255 for m in sets)
    flip = next(i for i, m in enumerate(sets) if m.chan8_raw == 2000)
    assert all(m.chan8_raw == 1000 for m in sets[:flip]) and sets[flip].time_boot_ms * 1e-3 >= armed_at + 0.5
    record = v.faults.record[0]
    assert record["text"] == "RC8 HIGH (RC8_OPTION 31)" and record["engaged"] == pytest.approx(record["t"] + 0.2)
    assert v.faults.killed and v.armed and v.plant.thrust == 0.0
    text = c.wait_text("MotorEStop", 1.0)
    assert (text.text, text.severity) == ("RC8: MotorEStop HIGH", mavlink.MAV_SEVERITY_INFO)
    hb = c.heartbeat()
    assert hb.custom_mode == GUIDED_NOGPS and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE and not c.wait_text("Kill", 0.2)
    status = c.recv("SYS_STATUS", timeout=2.0)
    assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    sets = rc_set(c, 0.7, 30)                                          # the switch back LOW at 1.1 s
    assert sets[-1].chan8_raw == 1000 and not v.faults.killed and record["released"] > record["ended"]
    assert c.wait_text("RC8: MotorEStop LOW", 1.0) is not None
    assert v.ap.custom_mode(v) == GUIDED_NOGPS and v.armed


def test_an_rc_kill_with_no_kill_switch_set_up_stops_nothing(make):
    s, c = make('sitl.faults=[{at=0.2, kind="rc_kill", since="arming"}]')
    assert c.param_set("RC8_OPTION", 0.0, mavlink.MAV_PARAM_TYPE_INT16).param_value == 0.0
    assert mode(c, GUIDED_NOGPS) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    sets = rc_set(c, 0.7, 30)
    v = s.server.vehicle
    assert all(m.chan8_raw == 1000 for m in sets) and not v.faults.killed and v.plant.thrust > 0
    assert v.faults.record[0]["text"] == "no RCn_OPTION is 31 or 165: no switch stops the motors"


def test_the_companion_on_ardupilot_flies_the_paper_scenario(tmp_path):
    """link.autopilot = "ardupilot" against sitl.autopilot = "ardupilot", lockstep over MAVLink:
    the companion sets DISARM_DELAY, GUID_OPTIONS, ATC_ANGLE_BOOST and GUID_TIMEOUT, flies
    GUIDED_NOGPS with thrust as thrust, reaches the goal and puts the parameters back."""
    done, summary = lockstep_sim(tmp_path, AP, 'link.autopilot="ardupilot"', "link.configure_autopilot=true",
                                 duration=10.0)
    assert summary["reached_goal"] is True, summary["final_distance_m"]
    assert summary["final_distance_m"] <= 0.1 and summary["collided"] is False
    assert summary["stopped_by"] == "duration" and summary["flight_time_s"] > 0
    for name in ("GUID_OPTIONS 0 -> 8", "DISARM_DELAY 10 -> 0", "ATC_ANGLE_BOOST 1 -> 0"):
        assert name in done.stderr
    restored = {r["name"]: (r["set"], r["read_back"], r["restored"]) for r in summary["params_restored"]}
    assert restored["GUID_OPTIONS"] == (8.0, 0.0, True) and restored["DISARM_DELAY"] == (0.0, 10.0, True)
    print(f"ArduPilot personality: reached, final distance {summary['final_distance_m']:.4f} m, "
          f"max altitude {summary['max_altitude_m']:.3f} m")
