"""The companion's battery: parsing what a vehicle reports (unknowns included), the run's use
(control/battery.py) and, end to end over MAVLink in lockstep, the paper scenario's Wh against
the SITL's own integral, and a refusal to arm on a low battery."""
from __future__ import annotations

import json
import subprocess
import sys
import types

import pytest

from twdrone_mav.control.battery import BatteryMeter
from twdrone_mav.link.telemetry import BatterySample, Telemetry


def _telemetry():
    t = Telemetry.__new__(Telemetry)
    t._battery = None
    return t


def test_unknown_battery_fields_stay_none_and_known_ones_are_in_si_units():
    t = _telemetry()
    t._on_sys_status(types.SimpleNamespace(voltage_battery=0xFFFF, current_battery=-1,
                                           battery_remaining=-1), 1.0)
    assert t._battery is None                    # a vehicle without a battery monitor
    t._on_sys_status(types.SimpleNamespace(voltage_battery=11520, current_battery=-1,
                                           battery_remaining=87), 2.0)
    assert t._battery.voltage == pytest.approx(11.52) and t._battery.current is None
    assert t._battery.remaining == pytest.approx(0.87)
    t._on_battery_status(types.SimpleNamespace(id=0, voltages=[3840] * 3 + [0xFFFF] * 7,
                                               current_battery=1234, battery_remaining=86,
                                               energy_consumed=-1), 3.0)
    b = t._battery
    assert b.voltage == pytest.approx(11.52) and b.current == pytest.approx(12.34)
    assert b.energy_j is None and b.count == 2
    t._on_battery_status(types.SimpleNamespace(id=1, voltages=[1] * 10, current_battery=1,
                                               battery_remaining=1, energy_consumed=5), 4.0)
    assert t._battery == b                       # a second battery is not BAT1


def test_the_meter_integrates_v_i_and_prefers_a_counter_with_enough_resolution():
    m = BatteryMeter()
    assert m.summary() is None
    for k in range(11):   # 12 V, 10 A for 10 s: 1200 J
        m.add(BatterySample(12.0 - 0.01 * k, 10.0, 0.9, None, 0.0, k), float(k))
    s = m.summary()
    assert s["used_Wh"] == pytest.approx(sum(12.0 - 0.01 * k for k in range(10)) * 10 / 3600)
    assert s["min_V"] == pytest.approx(11.9) and s["source"] == "integrated V I"
    big = BatteryMeter()
    big.add(BatterySample(12.0, 10.0, 0.9, 1000.0, 0.0, 1), 0.0)
    big.add(BatterySample(12.0, 10.0, 0.5, 21000.0, 0.0, 2), 100.0)
    s = big.summary()
    assert s["used_Wh"] == pytest.approx(20000 / 3600) and s["source"] == "energy_consumed"
    assert s["used_pct"] == pytest.approx(40.0)


def _sim(tmp_path, *sets):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "twdrone_mav.cli", "sim", "--out", str(out),
                           "--set", "sitl.setpoint_timeout=10", *sum((["--set", s] for s in sets), [])],
                          capture_output=True, text=True, timeout=900)
    return proc, out


def test_paper_scenario_reports_the_energy_the_sitl_integrated(tmp_path):
    proc, out = _sim(tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    battery = json.loads((out / "summary.json").read_text())["battery"]
    truth = json.loads((out / "sitl_truth.json").read_text())["battery"]
    assert battery["used_Wh"] == pytest.approx(truth["energy_wh"], rel=0.10)
    # the companion sees the voltage at the telemetry's rate, the SITL's truth at every plant
    # step: a sample is never below the true minimum (1 mV: the message's resolution), and a
    # sag shorter than the reporting interval (a takeoff's thrust peak) can fall between
    # samples (seen: 0.021 V above the truth in one CI run, within 0.01 V in others; 0.099 V on
    # 2026-12-24, 1 run of 3: the SITL streams SYS_STATUS on wall time, in lockstep too, and a
    # lockstep run outpaces the wall clock, so fewer samples fall in a sag)
    assert truth["min_voltage"] - 0.001 <= battery["min_V"] <= truth["min_voltage"] + 0.15


def test_a_low_battery_is_refused_before_arming(tmp_path):
    proc, out = _sim(tmp_path, "sitl.battery.initial_soc=0.1")
    assert proc.returncode == 1, proc.stderr[-2000:]   # refused: nothing was flown
    summary = json.loads((out / "summary.json").read_text())
    assert "below safety.min_battery_start" in summary["stopped_by"], summary["stopped_by"]
    assert "refusing to arm" in proc.stderr
    truth = json.loads((out / "sitl_truth.json").read_text())
    assert truth["counters"]["arms"] == 0
