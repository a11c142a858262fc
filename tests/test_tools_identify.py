"""twdrone identify on synthetic logs with known answers (and one SITL log end to end)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from twdrone_mav.tools.identify import identify_cycles, toml_fragment
from twdrone_mav.evidence.record import state_dict

DT = 0.02
SUB = 20  # 1 ms integration steps per cycle


def synthetic_cycles(cfg, k, kd, delay, scale, n=600, seed=0, noise=0.0, excite=(True, True, True)):
    """Cycle records of a vehicle whose attitude follows eta_dd = -k (eta - eta_d(t - delay)) -
    kd eta_dot exactly and whose thrust is `scale` x commanded, hovering around 1 m."""
    rng = np.random.default_rng(seed)
    m, g = cfg.vehicle.m, cfg.vehicle.g
    # piecewise-constant commands: a new random level every 0.3 .. 0.6 s per axis
    eta_d = np.zeros((n, 3))
    for i in range(3):
        if not excite[i]:
            continue
        c = 0
        while c < n:
            length = int(rng.integers(15, 30))
            eta_d[c:c + length, i] = rng.uniform(-0.2, 0.2)
            c += length
    wobble = 1.0 + 0.15 * np.sin(np.arange(n) * DT * 2.3) + 0.05 * rng.standard_normal(n)
    f_cmd = np.zeros(n)
    h = DT / SUB
    d_steps = int(round(delay / h))
    eta, eta_dot = np.zeros(3), np.zeros(3)
    z, vz = 1.0, 0.0
    cmd_hist = []  # per fine step: (eta_d, f)
    records = []
    for c in range(n):
        x = np.zeros(12)
        x[2], x[8] = z, vz
        x[3:6], x[9:12] = eta, eta_dot
        # a hover controller that knows the scale, with a wobble that excites the vertical motion
        tilt = math.cos(eta[1]) * math.cos(eta[2])
        f_cmd[c] = m * (g + 4.0 * (1.0 - z) - 3.0 * vz) / (scale * tilt) * wobble[c]
        meas = x + noise * rng.standard_normal(12) * np.array([1, 1, 1, .5, .5, .5, 3, 3, 3, 2, 2, 2])
        records.append({"cycle": c, "t_sim": c * DT, "state": state_dict(meas),
                        "command": {"f": float(f_cmd[c] * scale), "eta_d": eta_d[c].tolist(),
                                    "thrust_norm": float(f_cmd[c] / cfg.vehicle.thrust_max)},
                        "replay": {"seed": 0, "step": c, "u_prev_crc": 0}})
        for _ in range(SUB):
            cmd_hist.append((eta_d[c], f_cmd[c]))
            u, f = cmd_hist[max(len(cmd_hist) - 1 - d_steps, 0)] if len(cmd_hist) > d_steps else (np.zeros(3), m * g / scale)
            # exact enough: semi-implicit Euler at 1 ms
            eta_dot = eta_dot + h * (-k * (eta - u) - kd * eta_dot)
            eta = eta + h * eta_dot
            vz = vz + h * (scale * f * math.cos(eta[1]) * math.cos(eta[2]) / m - g)
            z = z + h * vz
    assert min(r["state"]["xi"][2] for r in records) > 0.1  # stayed in flight
    return records


def test_recovers_known_attitude_delay_and_thrust(cfg):
    k = np.array([60.0, 250.0, 400.0])
    kd = np.array([12.0, 30.0, 40.0])
    recs = synthetic_cycles(cfg, k, kd, delay=0.04, scale=0.9, noise=0.002)
    out = identify_cycles(recs, cfg)
    assert out["refused"] == {}
    assert np.allclose(out["k_eta"], k, rtol=0.1), out
    assert np.allclose(out["k_eta_dot"], kd, rtol=0.15), out
    assert out["delay_s"] == pytest.approx(0.04, abs=0.005)
    assert out["thrust_scale"] == pytest.approx(0.9, abs=0.01)
    assert min(out["fit"]["attitude_r2"]) > 0.9
    frag = toml_fragment(out, cfg, "synthetic")
    assert "thrust_scale = 0.9" in frag and "[attitude]" in frag
    json.dumps(out, allow_nan=False)


def test_zero_delay(cfg):
    recs = synthetic_cycles(cfg, np.full(3, 400.0), np.full(3, 40.0), delay=0.0, scale=1.0, seed=3)
    out = identify_cycles(recs, cfg)
    assert np.allclose(out["k_eta"], 400.0, rtol=0.05), out
    assert out["delay_s"] == pytest.approx(0.0, abs=0.003)
    assert out["thrust_scale"] == pytest.approx(1.0, abs=0.005)


def test_refuses_an_axis_that_is_not_excited(cfg):
    recs = synthetic_cycles(cfg, np.full(3, 200.0), np.full(3, 25.0), delay=0.02, scale=1.0,
                            excite=(True, True, False))
    out = identify_cycles(recs, cfg)
    assert set(out["refused"]) == {"phi"}
    assert "roll (phi) is not excited" in out["refused"]["phi"]
    assert out["k_eta"][2] is None and out["k_eta"][0] == pytest.approx(200.0, rel=0.1)
    frag = toml_fragment(out, cfg)
    assert f"{cfg.attitude.k_eta[2]:.4g}" in frag.split("k_eta =")[1].split("\n")[0]
    assert "# phi: kept the logged config's value" in frag


def records_from_run(run, cfg):
    """Cycle records (the fields identify reads) from an in-process run of the SITL's vehicle."""
    recs = []
    for c, (x, u) in enumerate(zip(run.states, run.commands)):
        norm = min(max(u[0] / cfg.model.thrust_scale / cfg.vehicle.thrust_max, 0.0), 1.0)
        recs.append({"cycle": c, "t_sim": c * cfg.planner.dt, "state": state_dict(x),
                     "command": {"f": float(u[0]), "eta_d": [float(v) for v in u[1:4]],
                                 "thrust_norm": norm},
                     "replay": {"seed": 0, "step": c, "u_prev_crc": 0}})
    return recs


def test_sitl_flight_with_thrust_scale_0_9(cfg):
    """The done-when case: a SITL flight (ideal profile, the paper's law with the [attitude]
    gains) whose thrust is 0.9 x commanded: identify reports 0.9 +- 0.05 and the gains within
    20 %. The flight samples with the paper's flight noise: with the defaults' smaller one (issue
    18) the roll command spans under 1 deg and identify rightly refuses roll as not excited."""
    from twdrone_mav.settings import load_config
    from twdrone_mav.tools.harness import run_sitl_closed_loop
    c = load_config(overrides=["sitl.thrust_scale=0.9", "planner.sigma_flight=[2.25, 0.03, 0.03, 0.03]"])
    run = run_sitl_closed_loop(c, seed=5)
    assert run.flight_time > 1.0
    out = identify_cycles(records_from_run(run, c), c)
    assert out["thrust_scale"] == pytest.approx(0.9, abs=0.05)
    assert out["refused"] == {}
    assert np.allclose(out["k_eta"], c.attitude.k_eta, rtol=0.2), out
    assert np.allclose(out["k_eta_dot"], c.attitude.k_eta_dot, rtol=0.2), out


def test_a_run_folder_in_segments_is_identified_as_the_one_log_it_holds(cfg, tmp_path, capsys):
    from twdrone_mav.cli import main
    from twdrone_mav.evidence.writer import McapLogger
    recs = synthetic_cycles(cfg, np.full(3, 150.0), np.full(3, 20.0), delay=0.03, scale=0.8, n=400)
    outs = []
    for folder, roll_at in ((tmp_path / "one", None), (tmp_path / "three", (130, 260))):
        logger = McapLogger(folder / "log.mcap", cfg.to_dict(), {}, cfg.scenario.obstacles).start()
        for i, r in enumerate(recs):
            if roll_at and i in roll_at:
                logger.roll("a new leg")
            logger.log_cycle(r)
        logger.close()
        assert main(["identify", str(folder), "--json"]) == 0
        outs.append(json.loads(capsys.readouterr().out))
    assert len(list((tmp_path / "three").glob("log*.mcap"))) == 3
    assert outs[0] == outs[1] and outs[1]["samples"]["cycles"] == 400
    assert main(["identify", str(tmp_path / "three" / "log.0002.mcap"), "--json"]) == 0   # one alone
    assert json.loads(capsys.readouterr().out)["samples"]["cycles"] == 130
    (tmp_path / "empty").mkdir()
    assert main(["identify", str(tmp_path / "empty")]) == 1
    assert "a folder with no twdrone log in it" in capsys.readouterr().err


def test_cli_on_a_logged_run(cfg, tmp_path, capsys):
    from twdrone_mav.cli import main
    from twdrone_mav.evidence.writer import McapLogger
    recs = synthetic_cycles(cfg, np.full(3, 150.0), np.full(3, 20.0), delay=0.03, scale=0.8, n=400)
    path = tmp_path / "log.mcap"
    logger = McapLogger(path, cfg.to_dict(), {}, cfg.scenario.obstacles).start()
    for r in recs:
        logger.log_cycle(r)
    logger.close()
    assert main(["identify", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"k_eta", "k_eta_dot", "thrust_scale", "delay_s", "fit", "refused"}
    assert out["thrust_scale"] == pytest.approx(0.8, abs=0.01)
    assert out["delay_s"] == pytest.approx(0.03, abs=0.005)
    assert main(["identify", str(path)]) == 0
    text = capsys.readouterr().out
    import tomllib
    frag = tomllib.loads(text)
    assert frag["model"]["thrust_scale"] == pytest.approx(0.8, abs=0.01)
    assert len(frag["attitude"]["k_eta"]) == 3


def test_sitl_ground_resistance_is_identified_and_printed_as_the_sitl_keys(cfg):
    """A SITL run (ideal profile but for the ground: rolling resistance 0.05, wheel drag 0.3
    N s/m): identify reports both within their fit, and the TOML fragment says them as [sitl]."""
    import tomllib
    from twdrone_mav.settings import load_config
    from twdrone_mav.tools.harness import run_sitl_closed_loop
    c = load_config(overrides=["sitl.rolling_resistance=0.05", "sitl.wheel_drag=0.3",
                               "disturbance.enabled=true"])
    run = run_sitl_closed_loop(c, seed=1)
    out = identify_cycles(records_from_run(run, c), c)
    res = out["resistance"]
    assert res["rolling_resistance"] == pytest.approx(0.05, abs=0.01), res
    assert res["wheel_drag"] == pytest.approx(0.3, abs=0.15), res
    assert res["ground_r2"] > 0.5 and "rolling_resistance" not in out["resistance_unknown"]
    frag = tomllib.loads(toml_fragment(out, c, "test"))
    assert frag["sitl"]["rolling_resistance"] == pytest.approx(res["rolling_resistance"], abs=1e-4)
    assert frag["sitl"]["wheel_drag"] == pytest.approx(res["wheel_drag"], abs=1e-4)
