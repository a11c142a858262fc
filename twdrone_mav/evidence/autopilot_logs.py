"""Autopilots' own logs as cycle records: PX4 ULog, ArduPilot DataFlash, MAVLink telemetry logs.

`twdrone identify` and `twdrone plot` read a real vehicle's log through here. The format is
chosen by the file's first bytes, never by its name. Each log becomes a list of records shaped
like the companion's cycle records (t_sim, state = measured {xi, eta, xi_dot, eta_dot} in the
paper's frames, command {eta_d, thrust_norm}, mode), on an even grid of `dt`:

- the measured attitude, rates and position are interpolated linearly to the grid (yaw
  unwrapped first); the setpoint is held from its last sample before each grid time (an
  autopilot holds its setpoint until the next one, and interpolating would anticipate it);
- `airborne`: PX4's vehicle_land_detected / MAVLink's EXTENDED_SYS_STATE where logged, else the
  height above the first sample beyond AIRBORNE_HEIGHT_M;
- grid times beyond a gap in the attitude or the setpoint (GAP_S) are left out, so that a
  fit never runs across missing data.

What each format provides, and from which messages:

| | ULog (pyulog) | DataFlash (.bin) | tlog |
|---|---|---|---|
| attitude | vehicle_attitude.q | ATT Roll/Pitch/Yaw | ATTITUDE |
| rates | vehicle_angular_velocity.xyz, else vehicle_attitude rollspeed.. | RATE R/P/Y | ATTITUDE rollspeed.. |
| setpoint | vehicle_attitude_setpoint q_d, else roll/pitch/yaw_body | ATT DesRoll/.. | ATTITUDE_TARGET q |
| thrust | vehicle_attitude_setpoint thrust or -thrust_body[2] | CTUN ThO | ATTITUDE_TARGET thrust |
| position | vehicle_local_position | XKF1/NKF1 PN PE PD VN VE VD | LOCAL_POSITION_NED |
| landed | vehicle_land_detected.landed | (height) | EXTENDED_SYS_STATE |

All frame conversions are model/frames.py's (the logs are NED/FRD).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import LogError
from ..model import frames

ULOG_MAGIC = b"ULog\x01\x12\x35"
MCAP_MAGIC = b"\x89MCAP0\r\n"
DATAFLASH_HEAD = b"\xa3\x95\x80"     # a DataFlash binary log starts with its FMT message (id 128)
MAVLINK_STX = (0xFE, 0xFD)           # MAVLink 1 and 2 start bytes, after a tlog's 8-byte time
AIRBORNE_HEIGHT_M = 0.3
GAP_S = 0.25
LANDED_STATE_ON_GROUND = 1           # MAV_LANDED_STATE_ON_GROUND


def sniff(path) -> str:
    """The log's format by content: "mcap", "ulog", "dataflash" or "tlog"; LogError otherwise. A
    folder is a twdrone run's, its log in segments (the reader says if it holds none)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        return "mcap"
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from None
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_HEAD):
        return "dataflash"
    if len(head) > 8 and head[8] in MAVLINK_STX:
        return "tlog"
    raise LogError(f"{path}: not a log this tool reads (MCAP, PX4 ULog, ArduPilot DataFlash .bin "
                   f"or MAVLink .tlog); it starts with {head[:8]!r}")


@dataclass
class Series:
    """Irregular samples of one signal: t (N,) in seconds, v (N, ...)."""
    t: np.ndarray
    v: np.ndarray


@dataclass
class AutopilotLog:
    """What a foreign log says, as irregular series in the paper's frames."""
    source: str                               # "ulog", "dataflash", "tlog"
    eta: Series                               # [psi, theta, phi], NWU/FLU
    eta_d: Series                             # the attitude setpoint, same frame
    thrust: Series | None = None              # normalised thrust setpoint [0, 1]
    omega: Series | None = None               # body rates about FLU axes
    xi: Series | None = None                  # position NWU
    xi_dot: Series | None = None
    landed: Series | None = None              # 1.0 landed, 0.0 in the air
    info: dict = field(default_factory=dict)  # autopilot, version, hardware where the log says


def read_autopilot_log(path) -> AutopilotLog:
    kind = sniff(path)
    reader = {"ulog": _read_ulog, "dataflash": _read_dataflash, "tlog": _read_tlog}.get(kind)
    if reader is None:
        raise LogError(f"{os.fspath(path)}: a twdrone MCAP log, not an autopilot's")
    log = reader(os.fspath(path))
    if len(log.eta.t) < 2 or len(log.eta_d.t) < 2:
        raise LogError(f"{os.fspath(path)}: the log has no attitude and attitude setpoint "
                       f"({len(log.eta.t)} and {len(log.eta_d.t)} samples)")
    return log


# ---- the grid -----------------------------------------------------------------------------------
def records(log: AutopilotLog, dt: float, thrust_max: float) -> list[dict]:
    """The log on an even grid of dt, as cycle-record dicts (see the module docstring)."""
    t0 = max(log.eta.t[0], log.eta_d.t[0])
    t1 = min(log.eta.t[-1], log.eta_d.t[-1])
    if not t1 > t0 + dt:
        raise LogError("the log's attitude and setpoint do not overlap in time")
    grid = t0 + dt * np.arange(int((t1 - t0) / dt) + 1)
    keep = _covered(log.eta.t, grid) & _covered(log.eta_d.t, grid)
    eta = _unwrapped_yaw_interp(log.eta, grid)
    eta_d = _hold(log.eta_d, grid)
    eta_d[:, 0] = eta[:, 0] + np.angle(np.exp(1j * (eta_d[:, 0] - eta[:, 0])))  # yaw within pi
    if log.omega is not None:
        omega = _interp(log.omega, grid)
        eta_dot = np.array([frames.euler_rates_from_body_rates(e, w) for e, w in zip(eta, omega)])
    else:
        eta_dot = np.gradient(eta, dt, axis=0)
    xi = _interp(log.xi, grid) if log.xi is not None else np.zeros((len(grid), 3))
    xi_dot = _interp(log.xi_dot, grid) if log.xi_dot is not None else np.zeros((len(grid), 3))
    thrust = _hold(log.thrust, grid) if log.thrust is not None else np.full(len(grid), math.nan)
    if log.landed is not None:
        airborne = _hold(log.landed, grid) < 0.5
    else:
        airborne = (xi[:, 2] - xi[0, 2]) > AIRBORNE_HEIGHT_M
    out = []
    for n in np.flatnonzero(keep):
        state = {"xi": xi[n].tolist(), "eta": eta[n].tolist(), "xi_dot": xi_dot[n].tolist(),
                 "eta_dot": eta_dot[n].tolist()}
        tn = float(thrust[n])
        out.append({
            "t_sim": float(grid[n] - t0), "state": state, "measured": state,
            "command": {"eta_d": eta_d[n].tolist(), "thrust_norm": tn,
                        "f": tn * thrust_max if math.isfinite(tn) else None},
            "mode": "Flight" if airborne[n] else "O-Ground", "airborne": bool(airborne[n]),
        })
    return out


def _covered(t, grid):
    """Grid times with a sample of t within GAP_S on both sides."""
    i = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    return (t[i] - t[i - 1] <= GAP_S) & (grid >= t[0]) & (grid <= t[-1])


def _interp(s: Series, grid):
    v = s.v.reshape(len(s.t), -1)
    return np.stack([np.interp(grid, s.t, v[:, j]) for j in range(v.shape[1])], axis=1)


def _unwrapped_yaw_interp(s: Series, grid):
    v = s.v.copy()
    v[:, 0] = np.unwrap(v[:, 0])
    return _interp(Series(s.t, v), grid)


def _hold(s: Series, grid):
    # a sample within a microsecond (the logs' resolution) of a grid time counts as at it
    i = np.clip(np.searchsorted(s.t, grid + 1e-6, side="right") - 1, 0, len(s.t) - 1)
    return s.v[i]


def _finite_rows(t, v):
    t = np.asarray(t, dtype=float)
    v = np.asarray(v, dtype=float)
    ok = np.isfinite(t) & np.all(np.isfinite(v.reshape(len(t), -1)), axis=1)
    order = np.argsort(t[ok], kind="stable")
    return Series(t[ok][order], v[ok][order])


def _ned_attitude(q_rows):
    return np.array([frames.attitude_ned_quaternion_to_nwu(q) for q in q_rows])


def _euler_rows(yaw, pitch, roll):
    return np.array([frames.euler_ned_to_nwu(y, p, r) for y, p, r in zip(yaw, pitch, roll)])


def _vec_rows(rows):
    return np.array([frames.vec_ned_to_nwu(r) for r in rows])


# ---- PX4 ULog -----------------------------------------------------------------------------------
def _read_ulog(path) -> AutopilotLog:
    try:
        from pyulog import ULog
    except ImportError:  # pragma: no cover - a dependency of the package
        raise LogError("reading a ULog needs pyulog (pip install pyulog)") from None
    try:
        ulog = ULog(path)
    except Exception as exc:  # pyulog raises bare Exceptions on a corrupt file
        raise LogError(f"{path}: not a readable ULog: {exc}") from None
    topics = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}
    t0 = ulog.start_timestamp

    def t(data):
        return (data["timestamp"].astype(np.int64) - t0) / 1e6

    att = topics.get("vehicle_attitude")
    sp = topics.get("vehicle_attitude_setpoint")
    if att is None or sp is None:
        missing = [n for n, d in (("vehicle_attitude", att), ("vehicle_attitude_setpoint", sp)) if d is None]
        raise LogError(f"{path}: the ULog has no {' and no '.join(missing)} topic (an attitude "
                       "fit needs both; PX4 logs the setpoint in attitude-controlled modes)")
    q = np.stack([att[f"q[{i}]"] for i in range(4)], axis=1)
    eta = _finite_rows(t(att), _ned_attitude(q))
    if "q_d[0]" in sp and not ("q_d_valid" in sp and not np.any(sp["q_d_valid"])):
        qd = np.stack([sp[f"q_d[{i}]"] for i in range(4)], axis=1)
        good = np.linalg.norm(qd, axis=1) > 0.5
        eta_d = _finite_rows(t(sp)[good], _ned_attitude(qd[good]))
    else:
        eta_d = _finite_rows(t(sp), _euler_rows(sp["yaw_body"], sp["pitch_body"], sp["roll_body"]))
    if "thrust" in sp:
        thrust = _finite_rows(t(sp), sp["thrust"])
    elif "thrust_body[2]" in sp:
        thrust = _finite_rows(t(sp), -sp["thrust_body[2]"])
    else:
        thrust = None
    omega = None
    av = topics.get("vehicle_angular_velocity")
    if av is not None:
        omega = _finite_rows(t(av), _vec_rows(np.stack([av[f"xyz[{i}]"] for i in range(3)], axis=1)))
    elif "rollspeed" in att:
        omega = _finite_rows(t(att), _vec_rows(np.stack([att["rollspeed"], att["pitchspeed"],
                                                         att["yawspeed"]], axis=1)))
    xi = xi_dot = None
    lp = topics.get("vehicle_local_position")
    if lp is not None:
        xi = _finite_rows(t(lp), _vec_rows(np.stack([lp["x"], lp["y"], lp["z"]], axis=1)))
        xi_dot = _finite_rows(t(lp), _vec_rows(np.stack([lp["vx"], lp["vy"], lp["vz"]], axis=1)))
    landed = None
    ld = topics.get("vehicle_land_detected")
    if ld is not None:
        landed = _finite_rows(np.maximum(t(ld), 0.0), ld["landed"].astype(float))
    info = {k: ulog.msg_info_dict.get(k) for k in ("sys_name", "ver_hw", "ver_sw") if k in ulog.msg_info_dict}
    return AutopilotLog("ulog", eta, eta_d, thrust, omega, xi, xi_dot, landed, info)


# ---- ArduPilot DataFlash ------------------------------------------------------------------------
def _read_dataflash(path) -> AutopilotLog:
    from pymavlink import DFReader

    try:
        reader = DFReader.DFReader_binary(path, zero_time_base=True)
    except Exception as exc:  # DFReader raises what its parser meets
        raise LogError(f"{path}: not a readable DataFlash log: {exc}") from None
    rows = {"ATT": [], "RATE": [], "CTUN": [], "XKF1": [], "NKF1": []}
    info = {}
    while True:
        try:
            m = reader.recv_match(type=list(rows) + ["MSG"])
        except Exception as exc:
            raise LogError(f"{path}: the DataFlash log breaks off: {exc}") from None
        if m is None:
            break
        kind = m.get_type()
        if kind == "MSG":
            info.setdefault("messages", []).append(m.Message)
            continue
        if kind in ("XKF1", "NKF1") and getattr(m, "C", 0) != 0:
            continue  # the primary EKF core only
        rows[kind].append(m)
    att = rows["ATT"]
    if not att:
        raise LogError(f"{path}: the DataFlash log has no ATT messages")

    def ts(ms):
        return np.array([m.TimeUS / 1e6 for m in ms])

    rad = math.radians
    eta = _finite_rows(ts(att), _euler_rows([rad(m.Yaw) for m in att], [rad(m.Pitch) for m in att],
                                            [rad(m.Roll) for m in att]))
    eta_d = _finite_rows(ts(att), _euler_rows([rad(m.DesYaw) for m in att],
                                              [rad(m.DesPitch) for m in att],
                                              [rad(m.DesRoll) for m in att]))
    omega = None
    if rows["RATE"]:
        r = rows["RATE"]
        omega = _finite_rows(ts(r), _vec_rows([[rad(m.R), rad(m.P), rad(m.Y)] for m in r]))
    thrust = None
    ct = [m for m in rows["CTUN"] if hasattr(m, "ThO")]
    if ct:
        thrust = _finite_rows(ts(ct), [m.ThO for m in ct])
    xi = xi_dot = None
    ekf = rows["XKF1"] or rows["NKF1"]
    if ekf:
        xi = _finite_rows(ts(ekf), _vec_rows([[m.PN, m.PE, m.PD] for m in ekf]))
        xi_dot = _finite_rows(ts(ekf), _vec_rows([[m.VN, m.VE, m.VD] for m in ekf]))
    if info.get("messages"):
        info["firmware"] = info["messages"][0]
    return AutopilotLog("dataflash", eta, eta_d, thrust, omega, xi, xi_dot, None, info)


# ---- MAVLink telemetry log ----------------------------------------------------------------------
def _read_tlog(path) -> AutopilotLog:
    from pymavlink import mavutil

    try:
        log = mavutil.mavlogfile(path, notimestamps=False)
    except Exception as exc:
        raise LogError(f"{path}: not a readable telemetry log: {exc}") from None
    att, tgt, pos, ext = [], [], [], []
    wanted = ["ATTITUDE", "ATTITUDE_TARGET", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"]
    while True:
        try:
            m = log.recv_match(type=wanted)
        except Exception as exc:
            raise LogError(f"{path}: the telemetry log breaks off: {exc}") from None
        if m is None:
            break
        {"ATTITUDE": att, "ATTITUDE_TARGET": tgt, "LOCAL_POSITION_NED": pos,
         "EXTENDED_SYS_STATE": ext}[m.get_type()].append(m)
    log.close()
    if not att or not tgt:
        raise LogError(f"{path}: the telemetry log has {len(att)} ATTITUDE and {len(tgt)} "
                       "ATTITUDE_TARGET messages; an attitude fit needs both")
    start = min(m._timestamp for m in att + tgt)

    def ts(ms):
        return np.array([m._timestamp - start for m in ms])

    eta = _finite_rows(ts(att), _euler_rows([m.yaw for m in att], [m.pitch for m in att],
                                            [m.roll for m in att]))
    omega = _finite_rows(ts(att), _vec_rows([[m.rollspeed, m.pitchspeed, m.yawspeed] for m in att]))
    tgt = [m for m in tgt if math.hypot(*m.q) > 0.5]   # type_mask may leave q unset (zeros)
    if not tgt:
        raise LogError(f"{path}: no ATTITUDE_TARGET in the telemetry log carries an attitude")
    eta_d = _finite_rows(ts(tgt), _ned_attitude([list(m.q) for m in tgt]))
    thrust = _finite_rows(ts(tgt), [m.thrust for m in tgt])
    xi = xi_dot = None
    if pos:
        xi = _finite_rows(ts(pos), _vec_rows([[m.x, m.y, m.z] for m in pos]))
        xi_dot = _finite_rows(ts(pos), _vec_rows([[m.vx, m.vy, m.vz] for m in pos]))
    landed = None
    if ext:
        landed = _finite_rows(ts(ext), [float(m.landed_state == LANDED_STATE_ON_GROUND) for m in ext])
    return AutopilotLog("tlog", eta, eta_d, thrust, omega, xi, xi_dot, landed, {})
