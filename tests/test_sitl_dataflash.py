"""The ArduPilot personality's DataFlash log (sitl.dataflash; sitl/dataflash.py, the format;
sitl/ardupilot_log.py, ArduCopter's messages): pymavlink's DFReader reads back a known state in
ArduCopter's units and frames, a log cut mid-message reads up to the cut, a bad setting is a
ConfigError, and from the .bin of a short lockstep flight `twdrone identify` recovers the
SITL's attitude gains and thrust scale, and `twdrone plot` draws it."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pymavlink import DFReader

from helpers.mavlink_peers import QUICK, mavlink, peers
from twdrone_mav.cli import main
from twdrone_mav.evidence.autopilot_logs import _read_dataflash, read_autopilot_log, sniff
from twdrone_mav.settings import load_config
from twdrone_mav.settings_loader import ConfigError

AP = 'sitl.autopilot="ardupilot"'
GUIDED_NOGPS = 20


def messages(path):
    r = DFReader.DFReader_binary(str(path), zero_time_base=True)
    out = {}
    while (m := r.recv_msg()) is not None:
        out.setdefault(m.get_type(), []).append(m)
    return r, out


def test_a_known_state_reads_back_in_arducopters_units_and_frames(tmp_path):
    """The paper's frame is NWU / FLU, ArduCopter's NED / FRD: roll keeps its sign, pitch and yaw
    change theirs, yaw is logged as a heading in [0, 360); angles in degrees (centidegrees on
    disk: DFReader scales "c" / "C" itself), body rates in deg/s, position in m."""
    from twdrone_mav.sitl.server import SitlServer
    path = tmp_path / "known.bin"
    cfg = load_config(None, [AP, f'sitl.dataflash="{path}"'])
    s = SitlServer(cfg, "udpin:127.0.0.1:0", lockstep=True)
    v = s.vehicle
    psi, theta, phi = 0.5, 0.1, -0.2                  # rad: yaw left, nose down, right wing up
    x = np.zeros(12)
    x[0:3] = (1.0, 2.0, 0.75)                         # 1 m north, 2 m west, 0.75 m up
    x[3:6] = (psi, theta, phi)
    x[6:9] = (0.3, -0.4, 0.5)
    x[9:12] = (0.0, 0.0, 0.7)                         # eta_dot: roll rate only, at theta != 0...
    v.plant.x = x
    eta_d = np.array([-0.25, 0.05, 0.15])
    s.vehicle.log.on_step(v, 0.5 * v.plant.thrust_max, np.zeros(3), (eta_d, np.zeros(3)))
    s.close()
    r, got = messages(path)
    att, rate, ekf, ctun = got["ATT"][0], got["RATE"][0], got["XKF1"][0], got["CTUN"][0]
    deg = math.degrees
    assert att.Roll == pytest.approx(deg(phi), abs=0.01)
    assert att.Pitch == pytest.approx(-deg(theta), abs=0.01)
    assert att.Yaw == pytest.approx(360.0 - deg(psi), abs=0.01)      # 331.35: a heading
    assert att.DesRoll == pytest.approx(deg(0.15), abs=0.01)
    assert att.DesPitch == pytest.approx(-deg(0.05), abs=0.01)
    assert att.DesYaw == pytest.approx(deg(0.25), abs=0.01)
    assert att.AEKF == 3
    body = v.plant.body_rates()                                       # FLU, rad/s
    assert (rate.R, rate.P, rate.Y) == pytest.approx((deg(body[0]), -deg(body[1]), -deg(body[2])), abs=1e-4)
    assert rate.R == pytest.approx(deg(0.7), abs=1e-4)               # phi_dot is the body roll rate here
    assert rate.AOut == pytest.approx(0.5) and ctun.ThO == pytest.approx(0.5)
    assert (ekf.PN, ekf.PE, ekf.PD) == pytest.approx((1.0, -2.0, -0.75), abs=1e-6)
    assert (ekf.VN, ekf.VE, ekf.VD) == pytest.approx((0.3, 0.4, -0.5), abs=1e-6)
    assert ekf.Roll == pytest.approx(deg(phi), abs=0.01) and ekf.OH == pytest.approx(584.0)
    assert ctun.Alt == pytest.approx(0.75) and ctun.CRt == pytest.approx(50.0)   # cm/s
    fmt = r.formats[r.name_to_id["ATT"]]
    assert fmt.units[2] == "deg" and r.formats[r.name_to_id["RATE"]].units[2] == "deg/s"
    assert got["MSG"][0].Message == "ArduCopter V4.5.7 (twdrone SITL)"
    parms = {m.Name: (m.Value, m.Default) for m in got["PARM"]}
    assert parms["GUID_OPTIONS"] == (0.0, 0.0) and parms["DISARM_DELAY"] == (10.0, 10.0)
    assert [(m.Mode, m.Rsn) for m in got["MODE"]] == [(0, 26)]      # STABILIZE, INITIALISED
    # the reader of `identify` / `plot` takes it into the paper's frame again (one sample: below
    # the two read_autopilot_log asks for)
    log = _read_dataflash(str(path))
    def wrapped(a, b):   # the yaw of a heading comes back within 2 pi
        return np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b))))
    assert np.abs(wrapped(log.eta.v[0], [psi, theta, phi])).max() < 2e-4
    assert np.abs(wrapped(log.eta_d.v[0], eta_d)).max() < 2e-4


def test_a_cut_log_reads_up_to_the_cut(tmp_path):
    """A SITL killed mid-run leaves a buffered file cut anywhere, even inside a message: what is
    whole reads."""
    from twdrone_mav.sitl.server import SitlServer
    path = tmp_path / "whole.bin"
    s = SitlServer(load_config(None, [AP, f'sitl.dataflash="{path}"']), "udpin:127.0.0.1:0", lockstep=True)
    s.vehicle.advance(1000)                           # 1 s on the ground
    s.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[: len(data) * 2 // 3 + 7])   # mid-message
    whole, part = read_autopilot_log(path), read_autopilot_log(cut)
    assert sniff(cut) == "dataflash"
    assert 380 <= len(whole.eta.t) <= 402              # 400 Hz
    assert 100 < len(part.eta.t) < len(whole.eta.t)
    assert np.array_equal(part.eta.t, whole.eta.t[: len(part.eta.t)])


def test_bad_settings_are_config_errors(tmp_path):
    from twdrone_mav.sitl.server import SitlServer
    with pytest.raises(ConfigError, match='needs sitl.autopilot = "ardupilot"'):
        load_config(None, ["sitl.dataflash=true"])
    with pytest.raises(ConfigError, match="a path ending in .bin"):
        load_config(None, [AP, 'sitl.dataflash="flight.log"'])
    with pytest.raises(ConfigError, match="true, false or a string"):
        load_config(None, [AP, "sitl.dataflash=1"])
    missing = tmp_path / "nowhere" / "f.bin"
    with pytest.raises(ConfigError, match="does not exist"):
        SitlServer(load_config(None, [AP, f'sitl.dataflash="{missing}"']), "udpin:127.0.0.1:0")
    s = SitlServer(load_config(None, [AP, "sitl.dataflash=true"]), "udpin:127.0.0.1:0", log_dir=tmp_path)
    s.close()
    assert sniff(tmp_path / "sitl.bin") == "dataflash"


@pytest.fixture
def make():
    peers_of = peers(QUICK)
    yield next(peers_of)
    next(peers_of, None)


def fly_excited(c, cfg, n, seed=0):
    """Lockstep GUIDED_NOGPS with thrust as thrust (GUID_OPTIONS bit 3): an altitude PD that
    does not know the thrust scale, with a wobble that excites the vertical motion, and
    piecewise-constant attitude commands (a new level every 0.3-0.6 s per axis), as
    tests/test_tools_identify.py's synthetic flight."""
    rng = np.random.default_rng(seed)
    eta_d = np.zeros((n, 3))
    for i in range(3):
        k = 0
        while k < n:
            length = int(rng.integers(15, 30))
            eta_d[k:k + length, i] = rng.uniform(-0.2, 0.2) if k > 100 else 0.0   # level take-off
            k += length
    m, g, tmax = cfg.vehicle.m, cfg.vehicle.g, cfg.vehicle.thrust_max
    from twdrone_mav.model import frames
    z = vz = 0.0
    for k in range(n):
        wobble = 1.0 + 0.15 * math.sin(k * 0.02 * 2.3) + 0.05 * rng.standard_normal()
        f = m * (g + 4.0 * (1.0 - z) - 3.0 * vz) * wobble
        q = frames.attitude_nwu_to_ned_quaternion(eta_d[k])
        c.attitude(min(max(f / tmax, 0.0), 1.0), q=tuple(float(e) for e in q))
        got = {}
        while "EXTENDED_SYS_STATE" not in got:
            msg = c.recv(["LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"], timeout=5.0)
            assert msg is not None, "no lockstep telemetry set"
            got[msg.get_type()] = msg
        z, vz = -got["LOCAL_POSITION_NED"].z, -got["LOCAL_POSITION_NED"].vz


def test_identify_recovers_the_sitls_gains_and_thrust_scale_from_its_dataflash_log(make, tmp_path, capsys):
    """The done-when case of issue 34: a SITL flight with thrust 0.9 x commanded and the paper's
    law with the [attitude] gains, logged as ArduCopter logs it; `twdrone identify` on the .bin
    gives 0.9 +- 0.05 and the gains within 20 % (as test_tools_identify.py from MCAP), and
    `twdrone plot` draws its figures."""
    path = tmp_path / "flight.bin"
    cfg = load_config(None, [AP, "sitl.thrust_scale=0.9", f'sitl.dataflash="{path}"'])
    s, c = make(cfg, lockstep=True)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, custom, GUIDED_NOGPS) == mavlink.MAV_RESULT_ACCEPTED
    assert c.param_set("GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32).param_value == 8.0
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    fly_excited(c, cfg, 650)
    s.stop()                                          # closes the log
    _, got = messages(path)
    assert [m.Mode for m in got["MODE"]] == [0, GUIDED_NOGPS] and got["MODE"][1].Rsn == 2
    assert [m.Id for m in got["EV"]] == [10]          # armed
    assert any(m.Name == "GUID_OPTIONS" and m.Value == 8.0 for m in got["PARM"])
    assert any(m.Message == "Arming motors" for m in got["MSG"])
    assert main(["identify", str(path), "--json", "--set", "sitl.thrust_scale=0.9"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["source"]["format"] == "dataflash" and out["source"]["firmware"].startswith("ArduCopter V4.5.7")
    assert out["refused"] == {}
    assert out["thrust_scale"] == pytest.approx(0.9, abs=0.05), out
    assert np.allclose(out["k_eta"], cfg.attitude.k_eta, rtol=0.2), out
    assert np.allclose(out["k_eta_dot"], cfg.attitude.k_eta_dot, rtol=0.2), out
    print(f"DataFlash identify: k_eta {out['k_eta']} (configured {list(cfg.attitude.k_eta)}), "
          f"k_eta_dot {out['k_eta_dot']} (configured {list(cfg.attitude.k_eta_dot)}), "
          f"thrust_scale {out['thrust_scale']:.4f} (configured 0.9), delay {out['delay_s']}, "
          f"R^2 {out['fit']['attitude_r2']}, thrust R^2 {out['fit']['thrust_r2']}")
    figures = tmp_path / "figures"
    assert main(["plot", str(path), "--out", str(figures)]) == 0
    assert (figures / "attitude.png").stat().st_size > 10_000
