"""The SITL's battery (sitl/battery.py) against first principles: momentum-theory power, the
terminal voltage's I R sag, energy and charge integrals, and its seam in the vehicle."""
from __future__ import annotations

import math

import numpy as np
import pytest

from twdrone_mav.sitl.settings import BatteryConfig as BatteryCfg
from twdrone_mav.settings import ConfigError, load_config
from twdrone_mav.sitl.battery import Battery, OCV_CELL, rotor_power
from twdrone_mav.sitl.modes import Mode
from twdrone_mav.sitl.vehicle import Vehicle
from twdrone_mav.sitl.vehicle_io import Result

RHO = 1.225


def _hover_power(b: BatteryCfg, thrust: float) -> float:
    area = b.rotor_count * math.pi * b.rotor_radius_m ** 2
    return thrust ** 1.5 / math.sqrt(2 * RHO * area) / b.figure_of_merit + b.avionics_w


def test_rotor_power_is_momentum_theory_over_the_figure_of_merit():
    # ideal induced power T v_i with v_i = sqrt(T / (2 rho A)), for T = 10 N over 0.05 m^2
    t, area = 10.0, 0.05
    v_i = math.sqrt(t / (2 * RHO * area))
    assert rotor_power(t, RHO, area, 1.0) == pytest.approx(t * v_i, rel=1e-12)
    assert rotor_power(t, RHO, area, 0.5) == pytest.approx(2 * t * v_i, rel=1e-12)
    assert rotor_power(0.0, RHO, area, 0.6) == 0.0


def test_hover_energy_and_charge_match_the_analytic_values():
    b = BatteryCfg()
    bat = Battery(b, RHO)
    thrust, dt, seconds = 0.938 * 9.81, 0.001, 60.0
    p = _hover_power(b, thrust)
    e0 = bat.ocv()
    for _ in range(int(seconds / dt)):
        bat.step(thrust, dt)
    assert bat.energy_j == pytest.approx(p * seconds, rel=1e-6)   # V I = P at every step
    # the current of P = (E - I R) I rises as the OCV falls: the charge lies between the
    # start's and the end's current times t
    def current(e):
        return (e - math.sqrt(e * e - 4 * b.r_internal_ohm * p)) / (2 * b.r_internal_ohm)
    assert current(e0) * seconds < bat.charge_c < current(bat.ocv()) * seconds
    assert current(bat.ocv()) / current(e0) < 1.03   # a tight bracket
    assert bat.soc == pytest.approx(1.0 - bat.charge_c / (b.capacity_ah * 3600), abs=1e-9)
    assert bat.overloads == 0


def test_voltage_sags_by_exactly_i_r_and_soc_only_falls():
    b = BatteryCfg(r_internal_ohm=0.06, initial_soc=0.8)
    bat = Battery(b, RHO)
    socs = [bat.soc]
    for thrust in np.linspace(0.0, 18.4, 50):
        e = bat.ocv()
        bat.step(thrust, 0.5)
        assert bat.voltage == pytest.approx(e - bat.current * b.r_internal_ohm, rel=1e-12)
        assert bat.voltage * bat.current == pytest.approx(bat.power(thrust), rel=1e-9)
        socs.append(bat.soc)
    assert all(a >= c for a, c in zip(socs, socs[1:])) and socs[-1] < socs[0]


def test_no_thrust_draws_only_the_avionics_and_ocv_follows_the_curve():
    b = BatteryCfg(avionics_w=7.0)
    bat = Battery(b, RHO)
    assert bat.ocv() == pytest.approx(3 * OCV_CELL[-1])
    bat.step(0.0, 1.0)
    assert bat.voltage * bat.current == pytest.approx(7.0)
    empty = Battery(BatteryCfg(initial_soc=0.0), RHO)
    assert empty.ocv() == pytest.approx(3 * OCV_CELL[0])


def test_the_vehicle_draws_for_the_thrust_it_delivers():
    cfg = load_config()
    v = Vehicle(cfg)
    m, g = cfg.vehicle.m, cfg.vehicle.g
    # thrust m g on the ground (it does not lift off at exactly m g): a hover's load, standing
    v.set_torque_target([0.0, 0.0, 0.0], m * g, now=0.0)
    assert v.request_mode(Mode.OFFBOARD, 0.0) is Result.ACCEPTED and v.arm(0.0) is Result.ACCEPTED
    v.advance(2000)
    assert v.plant.on_ground
    assert v.battery.energy_j == pytest.approx(_hover_power(cfg.sitl.battery, m * g) * 2.0, rel=1e-6)


def test_battery_config_is_validated_and_the_realistic_profile_ages_it():
    with pytest.raises(ConfigError, match="sitl.battery.initial_soc"):
        load_config(overrides=["sitl.battery.initial_soc=1.5"])
    with pytest.raises(ConfigError, match="sitl.battery.capacity_ah"):
        load_config(overrides=["sitl.battery.capacity_ah=0"])
    real = load_config(overrides=["sitl.profile=\"realistic\"", "sitl.battery.initial_soc=0.5"])
    assert real.sitl.battery.r_internal_ohm == 0.05 and real.sitl.battery.initial_soc == 0.5
    assert load_config().sitl.battery.enabled
    off = Vehicle(load_config(overrides=["sitl.battery.enabled=false"]))
    assert off.battery is None


# -- over MAVLink: SYS_STATUS, BATTERY_STATUS and PX4's BAT1_* parameters ------------------------
def test_sys_status_and_battery_status_carry_the_battery_as_px4_sends_them():
    from helpers.mavlink_peers import PATIENT, Client, Sitl
    from twdrone_mav.sitl.mav2 import mavlink
    cfg = load_config(overrides=["sitl.battery.initial_soc=0.5"])
    sitl = Sitl(cfg)
    client = Client(f"udpout:127.0.0.1:{sitl.port()}", waits=PATIENT)
    try:
        client.recv("SYS_STATUS")
        st = client.recv("SYS_STATUS")    # the first may predate the first plant step
        bat = sitl.server.vehicle.battery
        # disarmed: only the avionics draw, so the reading holds still between messages
        assert st.voltage_battery == pytest.approx(bat.voltage * 1000, abs=2)
        assert st.current_battery == pytest.approx(bat.current * 100, abs=1)
        assert st.battery_remaining == 50
        assert st.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        bs = client.recv("BATTERY_STATUS")
        assert bs.id == 0 and bs.type == mavlink.MAV_BATTERY_TYPE_LIPO
        assert bs.voltages[:3] == [pytest.approx(bat.voltage / 3 * 1000, abs=2)] * 3
        assert bs.voltages[3:] == [0xFFFF] * 7
        assert bs.battery_remaining == 50 and bs.current_battery == st.current_battery
        assert bs.energy_consumed == pytest.approx(bat.energy_j / 100, abs=2)      # hJ
        assert bs.current_consumed == pytest.approx(bat.charge_c / 3.6, abs=1)      # mAh
        assert bs.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK
        assert sitl.server.truth()["battery"]["soc"] == pytest.approx(0.5, abs=1e-3)
    finally:
        client.close()
        sitl.stop()


def test_px4_battery_parameters_come_from_the_config_and_no_battery_reports_unknown():
    from twdrone_mav.sitl.param_table import Params
    from twdrone_mav.sitl.server import SitlServer
    p = Params(load_config(overrides=["sitl.battery.cells=4", "sitl.battery.capacity_ah=5.0"]))
    assert p["BAT1_N_CELLS"] == 4 and p["BAT1_CAPACITY"] == 5000.0
    assert p["BAT1_R_INTERNAL"] == pytest.approx(0.03 / 4) and p["BAT1_V_EMPTY"] == pytest.approx(3.6)
    server = SitlServer(load_config(overrides=["sitl.battery.enabled=false"]), "udpin:127.0.0.1:0")
    try:
        sent = []
        server.mav.sys_status_send = lambda *a: sent.append(a)
        server._send_stream("SYS_STATUS")
        assert sent[0][4:7] == (0xFFFF, -1, -1)          # voltage, current, remaining: unknown
        assert not server.wall_streams.enabled("BATTERY_STATUS")
        assert server.truth()["battery"] is None
    finally:
        server.close()
