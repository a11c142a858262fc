"""Fault injection in the SITL ([[sitl.faults]], sitl/faults.py): the schedule's validation, what
each fault does to the vehicle and to what it says over MAVLink (as PX4 1.14 says it)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from helpers.mavlink_peers import PATIENT, mavlink, peers
from twdrone_mav.settings import ConfigError, load_config
from twdrone_mav.sitl.faults import Faults
from twdrone_mav.sitl.modes import Mode
from twdrone_mav.sitl.server import SitlServer
from twdrone_mav.sitl.settings import FAULT_MODES, Fault
from twdrone_mav.sitl.vehicle import Result, Vehicle

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
AHRS = mavlink.MAV_SYS_STATUS_AHRS


def faults(*tables):
    """load_config with sitl.faults = the given TOML inline tables."""
    return load_config(None, [f"sitl.faults=[{', '.join(tables)}]"])


# -- the schedule as config ----------------------------------------------------------------
def test_a_fault_list_parses_in_config_order_and_every_kind_is_accepted():
    cfg = faults('{at=4.0, kind="rc_kill"}', '{at=1.5, kind="mode", mode="Hold"}',
                 '{at=2, kind="battery_sag", volts=0.5, duration=1}',
                 '{at=0, kind="battery_sag", remaining=0.3}',
                 '{at=3, kind="telemetry_freeze", duration=0.5}',
                 '{at=3, kind="telemetry_flap", duration=2, period=0.5, duty=0.2}',
                 '{at=5, kind="estimator_bad"}')
    f = cfg.sitl.faults
    assert [x.kind for x in f] == ["rc_kill", "mode", "battery_sag", "battery_sag",
                                   "telemetry_freeze", "telemetry_flap", "estimator_bad"]
    assert f[0] == Fault(at=4.0, kind="rc_kill") and f[1].mode == "Hold" and f[3].remaining == 0.3
    assert load_config().sitl.faults == ()


@pytest.mark.parametrize("table, words", [
    ('{at=1, kind="lightning"}', "sitl.faults[0].kind must be one of mode, rc_kill"),
    ('{at=-0.5, kind="rc_kill"}', "sitl.faults[0].at must be >= 0 s of vehicle time (got -0.5)"),
    ('{at=1, kind="rc_kill", duration=-1}', "sitl.faults[0].duration must be >= 0"),
    ('{at=1, kind="mode", mode="Position"}', "sitl.faults[0].mode must be a mode the SITL flies"),
    ('{at=1, kind="mode"}', "sitl.faults[0].mode must be a mode the SITL flies"),
    ('{at=1, kind="mode", mode="Hold", volts=1.0}', "sitl.faults[0].volts does not apply to kind 'mode'"),
    ('{at=1, kind="rc_kill", period=1.0}', "sitl.faults[0].period does not apply to kind 'rc_kill'"),
    ('{at=1, kind="battery_sag"}', "battery_sag needs volts (V) or remaining (0..1)"),
    ('{at=1, kind="battery_sag", volts=-1}', "sitl.faults[0].volts must be >= 0 V"),
    ('{at=1, kind="battery_sag", remaining=1.5}', "sitl.faults[0].remaining must be in [0.0, 1.0]"),
    ('{at=1, kind="battery_sag", remaining=0.5, duration=2}', "duration applies to volts only"),
    ('{at=1, kind="telemetry_freeze"}', "sitl.faults[0].duration must be > 0 s for telemetry_freeze"),
    ('{at=1, kind="telemetry_flap", duration=2, period=1, duty=1.0}', "sitl.faults[0].duty must be in (0, 1)"),
    ('{at=1, kind="telemetry_flap", duration=2, duty=0.5}', "sitl.faults[0].period must be > 0 s"),
    ('{at=1, kind="rc_kill", when=3}', "unknown key 'sitl.faults[0].when'"),
    ('{at=1, kind="rc_kill", since="takeoff"}', 'sitl.faults[0].since must be "start" or "arming"'),
    ('{kind="rc_kill"}', "missing key 'sitl.faults[0].at'"),
    ('{at="soon", kind="rc_kill"}', "sitl.faults[0].at must be a number"),
])
def test_bad_faults_are_config_errors_that_name_the_key(table, words):
    with pytest.raises(ConfigError) as err:
        faults(table)
    assert words in str(err.value)


def test_a_battery_sag_needs_the_battery_and_telemetry_faults_need_real_time():
    with pytest.raises(ConfigError, match=r"sitl.faults\[1\]: battery_sag needs sitl.battery.enabled"):
        load_config(None, ["sitl.battery.enabled=false",
                           'sitl.faults=[{at=1, kind="rc_kill"}, {at=1, kind="battery_sag", volts=1}]'])
    cfg = faults('{at=1, kind="telemetry_flap", duration=2, period=1, duty=0.5}')
    with pytest.raises(ConfigError, match="telemetry_flap needs real time"):
        SitlServer(cfg, "udpin:127.0.0.1:0", lockstep=True)


def test_the_fault_modes_are_the_sitl_modes_by_px4_name():
    assert set(FAULT_MODES) == {m.px4_name for m in Mode}


# -- the schedule in vehicle time ----------------------------------------------------------
def test_a_flap_withholds_telemetry_for_the_off_part_of_each_period_and_ends():
    f = Faults((Fault(at=1.0, kind="telemetry_flap", duration=2.0, period=0.5, duty=0.2),))

    class V:   # the vehicle the flap never touches
        pass

    withheld = []
    for k in range(400):
        t = k * 0.01
        f.update(V, t)
        withheld.append(f.telemetry_withheld(t))
    w = np.array(withheld)
    t = np.arange(400) * 0.01
    assert not w[t < 1.0 - 1e-9].any() and not w[t >= 3.0 - 1e-9].any()
    phase = (t - 1.0) % 0.5
    inside = (t >= 1.0 - 1e-9) & (t < 3.0 - 1e-9)
    assert np.array_equal(w[inside], phase[inside] >= 0.1 - 1e-9)   # on 0.1 s, off 0.4 s
    assert f.record == [{"kind": "telemetry_flap", "at": 1.0, "since": "start", "t": 1.0, "text": "telemetry_flap",
                         "ended": pytest.approx(3.0)}]
    assert not f.busy


def test_a_fault_since_arming_counts_from_the_first_arming_whenever_that_is():
    cfg = faults('{at=0.3, kind="estimator_bad", since="arming"}', '{at=0.1, kind="estimator_bad", duration=0.1}')
    v = Vehicle(cfg)
    v.advance(1000)                                    # 1 s disarmed: only the one since the start
    assert [f["at"] for f in v.faults.record] == [0.1] and v.faults.estimator_ok
    now = time.monotonic()
    assert v.arm(now) == Result.ACCEPTED
    v.advance(299)
    assert v.faults.estimator_ok
    v.advance(1)
    assert not v.faults.estimator_ok
    assert v.faults.record[1] == {"kind": "estimator_bad", "at": 0.3, "since": "arming",
                                  "t": pytest.approx(1.3), "text": "estimator unhealthy"}


def flying_vehicle(*tables, thrust_fraction=1.2):
    """A Vehicle armed in Offboard, streaming a level setpoint above hover from t = 0."""
    cfg = faults(*tables)
    v = Vehicle(cfg)
    now = time.monotonic()
    v.set_attitude_target(np.zeros(3), thrust_fraction * v.hover, now)
    assert v.arm(now) == Result.ACCEPTED and v.request_mode(Mode.OFFBOARD, now) == Result.ACCEPTED
    return v


def test_rc_kill_cuts_the_motors_keeps_armed_and_mode_then_disarms_after_com_kill_disarm():
    v = flying_vehicle('{at=0.5, kind="rc_kill"}')
    v.params.set("COM_DISARM_LAND", -1.0)   # as the companion sets it: only the kill disarms
    v.advance(400)
    assert v.plant.x[2] > 0.01 and not v.faults.killed   # flying before the kill
    events = v.advance(101)
    assert [e.text for e in events if e.kind == "kill"] == ["Kill-switch engaged"]
    assert v.faults.killed and v.armed and v.mode is Mode.OFFBOARD
    assert v.command() == (0.0, pytest.approx(np.zeros(3)))
    assert v.arming_refusal(time.monotonic()) == "Arming denied: kill-switch engaged"
    kill_disarm = v.params["COM_KILL_DISARM"]
    assert kill_disarm == 5.0                                   # PX4's default
    v.advance(int(round((0.5 + kill_disarm - 0.01) / v.plant.dt)) - v.plant.steps)
    assert v.armed and v.plant.on_ground                        # it fell; still armed
    events = v.advance(20)
    assert not v.armed and "Disarmed by kill-switch" in [e.text for e in events]
    assert v.faults.record[0]["kind"] == "rc_kill" and v.faults.record[0]["t"] == pytest.approx(0.5)


def test_a_kill_with_a_duration_is_released_and_the_motors_run_again():
    v = flying_vehicle('{at=0.2, kind="rc_kill", duration=0.1}')
    v.advance(250)
    assert v.faults.killed
    events = v.advance(100)
    assert not v.faults.killed and "Kill-switch disengaged" in [e.text for e in events]
    assert v.command()[0] > 0 and v.armed


def test_a_battery_sag_lowers_the_voltage_for_its_duration_and_a_drop_is_for_good():
    v = flying_vehicle('{at=0.1, kind="battery_sag", volts=1.5, duration=0.2}',
                       '{at=0.5, kind="battery_sag", remaining=0.25}')
    b = v.battery
    v.advance(99)
    before, current, ocv = b.voltage, b.current, b.ocv()
    v.advance(2)
    # the open-circuit voltage 1.5 V lower; the same power drawn, at a higher current
    assert b.ocv() == pytest.approx(ocv - 1.5, abs=1e-3)
    assert b.voltage == pytest.approx(b.ocv() - b.current * b.r, rel=1e-5)   # ocv before the step's draw
    assert b.voltage * b.current == pytest.approx(before * current, rel=1e-6)
    assert b.current > current and b.voltage < before - 1.5
    v.advance(250)
    assert b.voltage == pytest.approx(before, abs=0.05) and b.sag_v == 0.0
    v.advance(200)
    assert b.soc <= 0.25 and b.min_voltage < before - 1.4


# -- over MAVLink (lockstep) -----------------------------------------------------------------
@pytest.fixture
def make():
    yield from peers(PATIENT)


def _sys_status(c, cond, timeout=5.0):
    return c.recv("SYS_STATUS", timeout, cond)


def test_over_mavlink_a_kill_is_a_flight_termination_heartbeat_and_a_bad_estimator_its_ahrs_bit(make):
    cfg = load_config(None, ['sitl.faults=[{at=0.1, kind="rc_kill"}, '
                             '{at=0.2, kind="estimator_bad", duration=0.2}]'])
    s, c = make(cfg, lockstep=True)
    dt = cfg.planner.dt
    step = lambda: c.step(lambda: c.attitude(0.6), dt)   # noqa: E731
    for _ in range(3):
        step()
    assert c.command(ARM, 1) == Result.ACCEPTED and c.set_mode(Mode.OFFBOARD) == Result.ACCEPTED
    hb = c.heartbeat()
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    healthy = _sys_status(c, lambda m: True)
    assert healthy.onboard_control_sensors_present & healthy.onboard_control_sensors_health & AHRS
    since = len(c.seen)
    while s.server.vehicle.plant.t < 0.15:
        step()
    # sent at once in the step's set: armed, still Offboard, flight termination
    hb = next(m for m in c.seen[since:] if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
              and m.system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == Mode.OFFBOARD.custom_mode
    assert c.wait_text("Kill-switch engaged", 2.0, since) is not None
    since = len(c.seen)
    while s.server.vehicle.plant.t < 0.25:
        step()
    bad = [m for m in c.seen[since:] if m.get_type() == "SYS_STATUS"]
    assert bad and not bad[-1].onboard_control_sensors_health & AHRS
    assert bad[-1].onboard_control_sensors_enabled & AHRS
    while s.server.vehicle.plant.t < 0.45:
        step()
    assert _sys_status(c, lambda m: m.onboard_control_sensors_health & AHRS) is not None
    truth = s.server.truth()
    assert [f["kind"] for f in truth["faults"]] == ["rc_kill", "estimator_bad"]
    assert truth["faults"][1]["ended"] == pytest.approx(0.4)


def test_over_mavlink_a_freeze_withholds_the_state_messages_in_real_time(make):
    cfg = load_config(None, ['sitl.faults=[{at=0.3, kind="telemetry_freeze", duration=0.4}]'])
    s, c = make(cfg)
    got = []
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and s.server.vehicle.plant.t < 1.0:
        m = c.recv(["ODOMETRY", "EXTENDED_SYS_STATE"], 1.0)
        if m is not None:
            got.append((s.server.vehicle.plant.t, m.get_type(),
                        getattr(m, "time_usec", 0) * 1e-6))
    stamps = [t for _, kind, t in got if kind == "ODOMETRY"]
    gaps = np.diff(stamps)
    assert gaps.max() == pytest.approx(0.4, abs=0.03), gaps.max()    # the frozen span
    assert not [t for t in stamps if 0.31 < t < 0.69]
    assert any(kind == "EXTENDED_SYS_STATE" and 0.35 < t < 0.65 for t, kind, _ in got)  # the rest flows
    assert s.counters["telemetry_withheld"] > 0
