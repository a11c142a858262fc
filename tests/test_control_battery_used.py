"""summary.json battery.used_pct is the companion's own figure (issue 31): the charge it
integrated over the pack's capacity as the autopilot is told it (BAT1_CAPACITY / BATT_CAPACITY,
mAh), not the fall of the autopilot's whole-percent battery_remaining; where the capacity is not
known, the fall, and pct_source says which."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from twdrone_mav.control.battery import REMAINING, BatteryMeter, pack_capacity
from twdrone_mav.link.telemetry import BatterySample


def _run(meter, amps=1.0, seconds=36, remaining=(0.90, 0.90)):
    """1 Hz samples of `amps` over `seconds` s, battery_remaining from remaining[0] to [1]."""
    for k in range(seconds + 1):
        rem = remaining[0] if k < seconds else remaining[1]
        meter.add(BatterySample(16.0, amps, rem, None, 0.0, k), float(k))
    return meter.summary()


def test_used_pct_is_charge_over_capacity():
    # 1 A for 36 s = 36 C = 10 mAh; of 2200 mAh: 0.4545 %. The autopilot's whole percent
    # has not moved (0.90 throughout), which used to be the summary's 0.0.
    s = _run(BatteryMeter(("BAT1_CAPACITY", 2200.0)))
    assert s["used_mAh"] == pytest.approx(10.0)
    assert s["used_pct"] == pytest.approx(100.0 * 10.0 / 2200.0) == pytest.approx(0.4545, abs=1e-4)
    assert s["pct_source"] == "charge / BAT1_CAPACITY"
    assert s["used_Wh"] == pytest.approx(16.0 * 36.0 / 3600.0)   # the energy, as before


def test_unknown_capacity_falls_back_to_the_remaining_fall_and_says_so():
    s = _run(BatteryMeter(None), remaining=(0.90, 0.89))
    assert s["used_pct"] == pytest.approx(1.0) and s["pct_source"] == REMAINING
    # capacity known but no current reported: nothing to integrate, the fall again
    m = BatteryMeter(("BAT1_CAPACITY", 2200.0))
    for k in range(3):
        m.add(BatterySample(16.0, None, 0.90 - 0.01 * k, None, 0.0, k), float(k))
    s = m.summary()
    assert s["used_pct"] == pytest.approx(2.0) and s["pct_source"] == REMAINING
    assert s["used_mAh"] is None
    # neither: no figure, never a zero
    m = BatteryMeter(None)
    m.add(BatterySample(16.0, None, None, None, 0.0, 1), 0.0)
    assert m.summary()["used_pct"] is None and m.summary()["pct_source"] is None


def _link(values):
    asked = []

    def read_param(name, **kw):
        asked.append(name)
        return values.get(name)
    return SimpleNamespace(read_param=read_param), asked


def test_pack_capacity_reads_the_dialects_parameter_and_refuses_unset_values():
    link, asked = _link({"BAT1_CAPACITY": 2200.0, "BATT_CAPACITY": 3300.0})
    assert pack_capacity(link, "px4") == ("BAT1_CAPACITY", 2200.0)
    assert pack_capacity(link, "ardupilot") == ("BATT_CAPACITY", 3300.0)
    assert pack_capacity(link, "sitl") == ("BAT1_CAPACITY", 2200.0)   # the SITL speaks PX4's
    assert asked == ["BAT1_CAPACITY", "BATT_CAPACITY", "BAT1_CAPACITY"]
    for unknown in (-1.0, 0.0, float("nan"), None):   # PX4's -1: not set; None: no answer
        assert pack_capacity(_link({"BAT1_CAPACITY": unknown})[0], "px4") is None
    assert pack_capacity(SimpleNamespace(), "px4") is None      # a fake link without parameters


def test_against_the_sitls_pack_its_own_state_of_charge_fall():
    """The SITL's battery (soc -= I dt / capacity at every plant step) read as the companion
    reads it: 50 Hz samples, the capacity from the SITL's BAT1_CAPACITY."""
    from twdrone_mav.settings import load_config
    from twdrone_mav.sitl.battery import Battery
    from twdrone_mav.sitl.param_table import specs
    cfg = load_config()
    capacity = {p.name: p.default for p in specs(cfg)}["BAT1_CAPACITY"]
    assert capacity == pytest.approx(cfg.sitl.battery.capacity_ah * 1000.0)
    pack = Battery(cfg.sitl.battery, rho=1.225)
    soc0, plant_dt, hover = pack.soc, 0.001, cfg.vehicle.m * cfg.vehicle.g
    meter = BatteryMeter(pack_capacity(_link({"BAT1_CAPACITY": capacity})[0], "sitl"))
    for step in range(10001):   # 10 s hovering
        if step % 20 == 0:
            meter.add(BatterySample(pack.voltage, pack.current, round(100 * pack.soc) / 100, None,
                                    0.0, step), step * plant_dt)
        pack.step(hover, plant_dt)
    s = meter.summary()
    truth = 100.0 * (soc0 - pack.soc)
    assert truth > 0.05 and s["pct_source"] == "charge / BAT1_CAPACITY"
    assert s["used_pct"] == pytest.approx(truth, rel=0.01), (s, truth)
