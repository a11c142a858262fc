"""`twdrone identify LOG [--json]`: what the planner must assume about a vehicle, from a log.

Only the logged commands (what went out on the wire: eta_d, thrust_norm) and telemetry (the state
the loop measured, before any latency prediction) are used, so a real flight's log works as well
as a SITL's. LOG is a twdrone MCAP log (its cycle records, read typed: evidence/reader.py) or an
autopilot's (ULog, DataFlash, tlog: evidence/autopilot_logs.py). Estimates (the fits, pure
functions over the log's arrays, and how each is made: evidence/fits.py):

- per attitude axis (eta = [psi, theta, phi]): k_eta, k_eta_dot of the planner's second-order
  model, fitted by simulation error over windows of the logged commands, with the torque limit
  vehicle.torque_max / J; roll in flight only (the ground holds it at 0);
- thrust_scale (in flight): the vertical velocity's change against the commanded thrust;
- delay_s: the attitude fit's delay (the thrust fit's when no attitude axis is excited), less
  the latency the loop measured and compensated itself (real time);
- ground resistance (on the wheels, moving): the rolling-resistance coefficient and the wheel
  drag (N s/m), as the SITL's plant models them (sitl/effects.py ground_drag);
- air drag (in flight): drag_area at sitl.air_density, a steady wind fitted too.
The last two are printed as the [sitl] keys that make the bundled SITL behave as the log's
vehicle, and they are what the online estimate (control/disturbance.py) learns while it flies.

An axis whose command hardly moves (range below MIN_RANGE) or whose fit explains too little
(R^2 below MIN_R2) is refused, by name; so is the thrust scale without enough flight. The TOML
fragment then keeps the logged config's value for it, with a comment, and the command exits 2.
"""
from __future__ import annotations

import itertools
import json
import sys

import numpy as np

from ..errors import LogError
from ..evidence.autopilot_logs import read_autopilot_log, records, sniff
from ..evidence.fits import (AIRBORNE_Z, AXES, WINDOW, identify_air_drag, identify_attitude,
                             identify_ground, identify_thrust)
from ..evidence.reader import stream_run
from ..evidence.record import CycleRecord
from ..settings import load_config


class IdentifyError(LogError):
    """The log cannot be identified at all (too short, no usable cycles)."""


# ----------------------------------------------------------------------------- the data
def log_arrays(cycles, thrust_max, airborne=None):
    """(t, x (N, 12) measured, eta_d (N, 3), f (N,) N on the wire, airborne (N,)) of the cycle
    records (CycleRecords, or their dicts) with a finite measured state and a command, in order.
    airborne: a flag per record where the log says when the vehicle is landed (an autopilot's),
    else the measured height above AIRBORNE_Z."""
    t, xs, eta_d, f, air = [], [], [], [], []
    flags = airborne if airborne is not None else itertools.repeat(None)
    for rec, flag in zip(cycles, flags):
        rec = CycleRecord.coerce(rec)
        st, cmd = rec.measured_state, rec.command
        if st is None or cmd is None or rec.t_sim is None:
            continue
        try:
            x = st.vector()
            u = np.array(cmd.eta_d, dtype=float)
            thrust = float(cmd.thrust_norm) * thrust_max
        except (TypeError, ValueError):
            continue
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            continue
        t.append(float(rec.t_sim))
        xs.append(x)
        eta_d.append(u)
        f.append(thrust)
        air.append(bool(flag) if flag is not None else x[2] > AIRBORNE_Z)
    if len(t) < WINDOW + 2:
        raise IdentifyError(f"only {len(t)} usable cycles in the log; at least {WINDOW + 2} needed")
    return np.array(t), np.array(xs), np.array(eta_d), np.array(f), np.array(air, dtype=bool)


# ----------------------------------------------------------------------------- the whole
def identify_cycles(cycles, cfg, ground_axes=("psi", "theta"), airborne=None) -> dict:
    """The estimates of a run's cycle records (CycleRecords, or their logged dicts; see the
    module docstring) as one dict. airborne: as log_arrays takes it. cycles is read twice (the
    arrays, the latency): a list, or a streamed run's records (reader.stream_run)."""
    dt = cfg.planner.dt
    t, x, eta_d, f, airborne = log_arrays(cycles, cfg.vehicle.thrust_max, airborne)
    # the torque limit as an angular-acceleration limit per eta axis: psi ~ z, theta ~ y, phi ~ x
    v = cfg.vehicle
    a_max = tuple(v.torque_max[b] / v.J[b] for b in (2, 1, 0))
    att, delay = identify_attitude(t, x, eta_d, dt, a_max, airborne, ground_axes)
    thrust = identify_thrust(t, x, f, dt, cfg.vehicle.m, cfg.vehicle.g, airborne)
    refused = {}
    k_eta, k_eta_dot, r2s = [], [], []
    for name in AXES:
        v = att[name]
        if isinstance(v, str):
            refused[name] = v
            k_eta.append(None), k_eta_dot.append(None), r2s.append(None)
        else:
            k_eta.append(v[0]), k_eta_dot.append(v[1]), r2s.append(v[2])
    if isinstance(thrust, str):
        refused["thrust_scale"] = thrust
        scale = thrust_r2 = thrust_delay = None
        flight_s = float(np.sum(airborne) * dt)
    else:
        scale, thrust_r2, thrust_delay, flight_s = thrust
    if delay is None:
        delay = thrust_delay
    if delay is None:
        refused["delay_s"] = "no attitude axis and no thrust fit to measure a delay from"
    else:  # real time: the loop already predicts over the telemetry's age and the planning time
        delay = max(delay - measured_latency(cycles, cfg), 0.0)
    made = scale if scale is not None else cfg.model.thrust_scale
    lag = thrust_delay if thrust_delay is not None else (delay or 0.0)
    ground = identify_ground(t, x, f, dt, cfg.vehicle.m, cfg.vehicle.g, made, lag, cfg.vehicle.l)
    air = identify_air_drag(t, x, f, dt, cfg.vehicle.m, made, lag, cfg.sitl.air_density)
    # not identified is said, but is no refusal (exit status): nothing the companion assumes
    resistance, unknown = {}, {}
    if isinstance(ground, str):
        unknown["rolling_resistance"] = ground
    else:
        resistance.update(rolling_resistance=ground[0], wheel_drag=ground[1], ground_r2=ground[2],
                          ground_windows=ground[3])
    if isinstance(air, str):
        unknown["drag_area"] = air
    else:
        resistance.update(drag_area=air[0], air_r2=air[1], air_windows=air[2])
    return {
        "k_eta": k_eta, "k_eta_dot": k_eta_dot, "thrust_scale": scale, "delay_s": delay,
        "fit": {"attitude_r2": r2s, "thrust_r2": thrust_r2, "thrust_delay_s": thrust_delay},
        "resistance": resistance, "resistance_unknown": unknown,
        "refused": refused,
        "samples": {"cycles": int(len(t)), "duration_s": float(t[-1] - t[0]), "flight_s": flight_s},
    }


def measured_latency(cycles, cfg) -> float:
    """Median of the latency the loop measured and compensated itself (real time; 0 in lockstep):
    the logged latency_s less the model.delay_s it included."""
    lat = [r.latency_s - cfg.model.delay_s for r in map(CycleRecord.coerce, cycles)
           if isinstance(r.latency_s, (int, float)) and r.replay is not None]
    return max(float(np.median(lat)), 0.0) if lat else 0.0


def identify_log(path, config=None, overrides=()) -> tuple[dict, object]:
    """(estimates, config) of a log. A twdrone MCAP log carries its config; an autopilot's log
    (ULog, DataFlash, tlog: evidence/autopilot_logs.py) is read against `config` (a path or a
    bundled name; default paper.toml) and fitted as a multicopter's: every axis in flight only."""
    if sniff(path) == "mcap":
        run = stream_run(path)   # an hour's records are 4.6 GB held; their arrays, 20 MB
        cfg = run.build_config()
        return identify_cycles(run.records, cfg), cfg
    cfg = load_config(config, overrides)
    log = read_autopilot_log(path)
    recs = records(log, cfg.planner.dt, cfg.vehicle.thrust_max)   # dicts, with the landed flag
    result = identify_cycles(recs, cfg, ground_axes=(), airborne=[r["airborne"] for r in recs])
    result["source"] = {"format": log.source, **{k: v for k, v in log.info.items() if k != "messages"}}
    return result, cfg

def _num(v, spec=".4g"):
    return format(v, spec)


def toml_fragment(result: dict, cfg, source: str = "") -> str:
    """A config fragment to paste: [attitude] gains and [model] thrust_scale, delay_s. What was
    refused keeps the logged config's value, with a comment saying why."""
    refused = result["refused"]
    k = [v if v is not None else cfg.attitude.k_eta[i] for i, v in enumerate(result["k_eta"])]
    kd = [v if v is not None else cfg.attitude.k_eta_dot[i] for i, v in enumerate(result["k_eta_dot"])]
    r2 = ["-" if v is None else f"{v:.3f}" for v in result["fit"]["attitude_r2"]]
    s = result["samples"]
    lines = [f"# twdrone identify {source}: {s['cycles']} cycles, {s['duration_s']:.1f} s, "
             f"{s['flight_s']:.1f} s in flight",
             "[attitude]",
             f"k_eta = [{', '.join(_num(v) for v in k)}]          # [psi, theta, phi]; fit R^2 "
             + " ".join(r2),
             f"k_eta_dot = [{', '.join(_num(v) for v in kd)}]"]
    for name in AXES:
        if name in refused:
            lines.append(f"# {name}: kept the logged config's value: {refused[name]}")
    lines.append("")
    lines.append("[model]")
    if result["thrust_scale"] is None:
        lines.append(f"thrust_scale = {_num(cfg.model.thrust_scale)}   # kept: {refused['thrust_scale']}")
    else:
        lines.append(f"thrust_scale = {result['thrust_scale']:.4f}     # fit R^2 "
                     f"{result['fit']['thrust_r2']:.3f} (vertical velocity in flight)")
    if result["delay_s"] is None:
        lines.append(f"delay_s = {_num(cfg.model.delay_s)}   # kept: {refused['delay_s']}")
    else:
        lines.append(f"delay_s = {result['delay_s']:.3f}          # command to response, beyond the "
                     "telemetry's measured age")
    lines += ["", "# the resistance the log implies, as the SITL's keys (simulate this vehicle: twdrone "
              "sim); the companion learns it online (disturbance.enabled)", "[sitl]"]
    res, unknown = result.get("resistance", {}), result.get("resistance_unknown", {})
    if "rolling_resistance" in res:
        lines.append(f"rolling_resistance = {res['rolling_resistance']:.4f}   # fit R^2 "
                     f"{res['ground_r2']:.3f} ({res['ground_windows']} windows driving)")
        lines.append(f"wheel_drag = {res['wheel_drag']:.4f}           # N s/m")
    else:
        lines.append(f"# rolling_resistance, wheel_drag: not identified: {unknown['rolling_resistance']}")
    if "drag_area" in res:
        lines.append(f"drag_area = {res['drag_area']:.4f}            # m^2; fit R^2 {res['air_r2']:.3f} "
                     f"({res['air_windows']} separate windows in flight, a steady wind fitted too)")
    else:
        lines.append(f"# drag_area: not identified: {unknown['drag_area']}")
    return "\n".join(lines) + "\n"


def main_identify(args) -> int:
    result, cfg = identify_log(args.log, getattr(args, "config", None), getattr(args, "overrides", ()))
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print(toml_fragment(result, cfg, args.log), end="")
    for name, why in result["refused"].items():
        print(f"identify: refused {name}: {why}", file=sys.stderr)
    for name, why in result.get("resistance_unknown", {}).items():
        print(f"identify: {name} not identified: {why}", file=sys.stderr)
    return 2 if result["refused"] else 0
