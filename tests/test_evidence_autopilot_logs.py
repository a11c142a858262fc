"""Autopilots' own logs (ULog, DataFlash, tlog) into `twdrone identify` and `twdrone plot`.

The real logs are tests/data/autopilot_logs/ (README there: source, licence). They are bench and
hop logs, so the fits on them are refusals by name; a telemetry log written here from a vehicle
with a known attitude law checks that a fit through this path finds the law's gains.
"""
from __future__ import annotations

import math
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from tests.test_tools_identify import synthetic_cycles
from twdrone_mav.cli import main
from twdrone_mav.errors import LogError
from twdrone_mav.evidence.autopilot_logs import read_autopilot_log, records, sniff
from twdrone_mav.model import frames
from twdrone_mav.settings import load_config
from twdrone_mav.tools.identify import identify_log

DATA = Path(__file__).parent / "data" / "autopilot_logs"
ULOG_CUBE = DATA / "sample_log_small.ulg"
ULOG_V4PRO = DATA / "sample_appended_multiple.ulg"
DATAFLASH = DATA / "test.BIN"


def test_the_format_is_chosen_by_content_not_by_name(tmp_path):
    for src, kind in ((ULOG_CUBE, "ulog"), (DATAFLASH, "dataflash")):
        renamed = tmp_path / f"{kind}.mcap"      # a misleading extension
        shutil.copy(src, renamed)
        assert sniff(renamed) == kind
    text = tmp_path / "notes.ulg"
    text.write_text("not a log at all\n")
    with pytest.raises(LogError, match="not a log this tool reads"):
        sniff(text)
    with pytest.raises(LogError, match="cannot read"):
        sniff(tmp_path / "missing.ulg")


def test_ulog_attitude_agrees_with_px4s_own_heading():
    """PX4 logs the heading (NED yaw) separately in vehicle_local_position: the yaw taken from
    vehicle_attitude's quaternion through frames.py must be its negative (NWU)."""
    from pyulog import ULog
    log = read_autopilot_log(ULOG_CUBE)
    lp = ULog(str(ULOG_CUBE)).get_dataset("vehicle_local_position").data
    t_lp = (lp["timestamp"].astype(np.int64) - ULog(str(ULOG_CUBE)).start_timestamp) / 1e6
    psi = np.interp(t_lp, log.eta.t, np.unwrap(log.eta.v[:, 0]))
    err = np.angle(np.exp(1j * (psi + lp["heading"])))
    assert np.median(np.abs(err)) < 0.02
    assert log.info["ver_hw"] == "CUBEPILOT_CUBEORANGE"


def test_dataflash_angles_are_degrees_in_ned():
    from pymavlink import DFReader
    first = DFReader.DFReader_binary(str(DATAFLASH), zero_time_base=True).recv_match(type="ATT")
    log = read_autopilot_log(DATAFLASH)
    psi, theta, phi = log.eta.v[0]
    assert math.isclose(phi, math.radians(first.Roll), abs_tol=1e-9)
    assert math.isclose(theta, -math.radians(first.Pitch), abs_tol=1e-9)
    assert math.isclose(math.cos(psi), math.cos(-math.radians(first.Yaw)), abs_tol=1e-9)
    assert math.isclose(log.eta_d.v[0][2], math.radians(first.DesRoll), abs_tol=1e-9)


def test_the_grid_holds_the_setpoint_and_skips_gaps():
    cfg = load_config()
    log = read_autopilot_log(ULOG_CUBE)
    recs = records(log, 0.02, cfg.vehicle.thrust_max)
    t = np.array([r["t_sim"] for r in recs])
    assert np.all(np.diff(t) > 0.0199)
    # the setpoint on the grid is always one of the logged setpoints (held, never interpolated)
    logged = {round(v, 9) for v in log.eta_d.v[:, 1]}
    assert {round(r["command"]["eta_d"][1], 9) for r in recs} <= logged
    assert any(r["airborne"] for r in recs) and not all(r["airborne"] for r in recs)


@pytest.mark.parametrize("path", [ULOG_CUBE, ULOG_V4PRO, DATAFLASH], ids=lambda p: p.name)
def test_identify_on_real_logs_fits_or_refuses_each_axis_by_name(path):
    result, _ = identify_log(path)
    for i, name in enumerate(("psi", "theta", "phi")):
        if name in result["refused"]:
            assert name in result["refused"][name]
            assert result["k_eta"][i] is None
        else:
            assert result["fit"]["attitude_r2"][i] >= 0.5
    assert result["source"]["format"] in ("ulog", "dataflash")


def test_identify_on_the_cube_orange_hop_says_why():
    result, _ = identify_log(ULOG_CUBE)
    refused = result["refused"]
    assert "not excited" in refused["phi"]            # the roll command spans ~1 deg
    assert set(refused) >= {"psi", "theta", "phi"}
    assert result["delay_s"] is None or "delay_s" not in refused
    assert 0.5 < result["samples"]["flight_s"] < 2.0   # PX4's land detector: about 1.1 s


def test_the_cli_reads_a_ulog_and_plots_it(tmp_path, capsys):
    assert main(["identify", str(ULOG_CUBE)]) == 2    # refusals: exit 2, each named on stderr
    err = capsys.readouterr().err
    assert "identify: refused phi" in err
    assert main(["plot", str(ULOG_CUBE), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "attitude.png").stat().st_size > 10_000


# ---- a telemetry log with a known answer --------------------------------------------------------
def write_tlog(path, cycles, thrust_max):
    """The cycles as a MAVLink telemetry log: ATTITUDE, ATTITUDE_TARGET, LOCAL_POSITION_NED and
    EXTENDED_SYS_STATE, each behind the tlog's 8-byte big-endian microsecond time."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with open(path, "wb") as f:
        for rec in cycles:
            t = rec["t_sim"]
            st = rec["state"]
            eta, eta_dot = np.array(st["eta"]), np.array(st["eta_dot"])
            yaw, pitch, roll = frames.euler_nwu_to_ned(eta)
            p, q, r = frames.body_rates_flu_to_frd(frames.body_rates_from_euler_rates(eta, eta_dot))
            xi, v = frames.vec_nwu_to_ned(st["xi"]), frames.vec_nwu_to_ned(st["xi_dot"])
            qd = frames.attitude_nwu_to_ned_quaternion(rec["command"]["eta_d"])
            ms = int(t * 1000)
            msgs = [mav.attitude_encode(ms, roll, pitch, yaw, p, q, r),
                    mav.attitude_target_encode(ms, 0, qd.tolist(), 0, 0, 0, rec["command"]["thrust_norm"]),
                    mav.local_position_ned_encode(ms, *xi, *v),
                    mav.extended_sys_state_encode(0, 2)]   # MAV_LANDED_STATE_IN_AIR
            for m in msgs:
                f.write(struct.pack(">Q", int(1.7e15 + t * 1e6)) + m.pack(mav))


def test_a_telemetry_log_of_a_known_attitude_law_gives_its_gains(tmp_path):
    cfg = load_config()
    k, kd = 120.0, 18.0
    cycles = synthetic_cycles(cfg, k, kd, delay=0.0, scale=1.0, n=500)
    path = tmp_path / "flight.tlog"
    write_tlog(path, cycles, cfg.vehicle.thrust_max)
    assert sniff(path) == "tlog"
    result, _ = identify_log(path)
    assert result["source"]["format"] == "tlog"
    for i in range(3):
        assert result["k_eta"][i] == pytest.approx(k, rel=0.1)
        assert result["k_eta_dot"][i] == pytest.approx(kd, rel=0.15)
        assert result["fit"]["attitude_r2"][i] > 0.9
    assert result["samples"]["flight_s"] > 9.0
