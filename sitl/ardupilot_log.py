"""The DataFlash log (.bin) the ArduPilot personality writes (sitl.dataflash; docs/sitl.md).

ArduCopter 4.5's messages, with its names, format characters, units and multipliers (AP_AHRS,
AP_NavEKF3 and AP_Logger LogStructure.h, ArduCopter/Log.cpp), written through sitl/dataflash.py:

| message | rate | from |
|---|---|---|
| ATT   | 400 Hz (SCHED_LOOP_RATE, as with LOG_BITMASK's ATTITUDE_FAST) | the attitude and the attitude target the loop flies, centidegrees, NED |
| RATE  | 400 Hz | body rates FRD deg/s: the demand's feed-forward rates (the paper's law has no rate loop), the rates, the torque / torque_max; vertical acceleration (cm/s/s) and the throttle |
| CTUN  | 10 Hz (ArduCopter's ten_hz_logging_loop) | throttle in / boost / out, hover throttle, altitude target and altitude, climb rates |
| XKF1  | 25 Hz, core 0 | attitude, velocity and position NED (LOCAL_POSITION_NED's frame) |
| MODE, EV | on change | mode number (ModeReason GCS_COMMAND or UNKNOWN), EV 10 armed / 11 disarmed |
| PARM  | at start, and each change | every parameter of the personality, with its default |
| MSG   | at start, and each STATUSTEXT | the first is the firmware string |

TimeUS is the SITL's sim time (its "boot" is sim time 0). The state logged is the plant's true
state: the estimator's noise and delay (sitl.profile "realistic") are in the MAVLink telemetry,
not here. Frames through twdrone_mav.model.frames only (the paper's NWU/FLU to NED/FRD).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from twdrone_mav.model import frames
from twdrone_mav.settings_loader import ConfigError

from .ardupilot import COPTER_VERSION, HOME_LAT_LON_ALT, angle_boost
from .dataflash import DataFlashWriter
from .modes import Mode
from .vehicle_io import AttitudeSetpoint

LOOP_HZ = 400.0          # ATT, RATE: SCHED_LOOP_RATE
CTUN_HZ = 10.0
EKF_HZ = 25.0
FLUSH_S = 1.0            # s of sim time between flushes to the operating system
DEFAULT_NAME = "sitl.bin"
EV_ARMED, EV_DISARMED = 10, 11              # LogEvent
REASON_UNKNOWN, REASON_GCS, REASON_INITIALISED = 0, 2, 26   # ModeReason
FIRMWARE = "ArduCopter V{}.{}.{} (twdrone SITL)".format(*COPTER_VERSION)

# name: (format, labels, units, multipliers), as ArduCopter 4.5 defines them
MESSAGES = {
    "PARM": ("QNff", "TimeUS,Name,Value,Default", "s---", "F---"),
    "MSG": ("QZ", "TimeUS,Message", "s-", "F-"),
    "MODE": ("QMBB", "TimeUS,Mode,ModeNum,Rsn", "s---", "F---"),
    "EV": ("QB", "TimeUS,Id", "s-", "F-"),
    "ATT": ("QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF",
            "sddddhhdh-", "FBBBBBBBB-"),
    "RATE": ("Qffffffffffff", "TimeUS,RDes,R,ROut,PDes,P,POut,YDes,Y,YOut,ADes,A,AOut",
             "skk-kk-kk-oo-", "F?????????BB-"),
    "CTUN": ("Qffffffefffhh", "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt",
             "s----mmmmmmnn", "F----00B000BB"),
    "XKF1": ("QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH",
             "s#ddhnnnnmmmkkkm", "F-BBB0000000BBBB"),
}


def dataflash_path(setting, folder=None) -> Path | None:
    """Where sitl.dataflash says to write: None (false), `folder`/sitl.bin (true; folder: the
    ground truth's, `twdrone sim`'s run folder; else the working directory), or the path given."""
    if setting is False:
        return None
    path = Path(folder or ".") / DEFAULT_NAME if setting is True else Path(setting)
    if not path.parent.is_dir():
        raise ConfigError(f"sitl.dataflash: cannot write {path}: the folder {path.parent} does not exist")
    return path


def open_log(cfg, vehicle, folder=None):
    """The vehicle's ArduCopterLog where sitl.dataflash asks for one, else None."""
    path = dataflash_path(cfg.sitl.dataflash, folder)
    return None if path is None else ArduCopterLog(vehicle, path)


def _deg(r):
    return math.degrees(r)


def _heading(r):
    """Yaw in [0, 360) degrees, as wrap_360_cd logs it."""
    return math.degrees(r) % 360.0


class ArduCopterLog:
    """The .bin log of one ArduPilot-personality Vehicle; `on_step(vehicle, f, tau, demand)` runs
    before each plant step and writes what is due on sim time: the state at the step's start and
    the outputs the loop flies from then on (ArduCopter's loop reads its state, computes, logs)."""

    def __init__(self, vehicle, path):
        self.path = Path(path)
        try:
            self.out = DataFlashWriter(self.path, 0)
        except OSError as exc:
            raise ConfigError(f"sitl.dataflash: cannot write {path}: {exc.strerror}") from None
        for name, spec in MESSAGES.items():
            self.out.define(name, *spec)
        v = vehicle
        self.thrust_max = v.plant.thrust_max
        self.hover = v.cfg.vehicle.m * v.cfg.vehicle.g / v.cfg.vehicle.thrust_max   # MOT_THST_HOVER
        self.torque_max = np.array(v.cfg.vehicle.torque_max, dtype=float)
        self.origin_alt = HOME_LAT_LON_ALT[2]
        self.home_z = float(v.home[2])
        self.message(0.0, FIRMWARE)
        for spec in v.params.specs:
            self.out.write("PARM", 0, spec.name, v.params[spec.name], spec.default)
        self._mode = None
        self._armed = False
        self._due = {"loop": 0.0, "ctun": 0.0, "ekf": 0.0, "flush": FLUSH_S}
        self._vz = (0.0, float(v.plant.x[8]))   # (t, vz) of the last RATE: its acceleration
        self._mode_reason = REASON_INITIALISED
        self._mode_and_arming(v, 0.0)            # the mode at boot

    # -- events the server reports ---------------------------------------------------------
    def message(self, t, text) -> None:
        self.out.write("MSG", _us(t), text[:64])

    def param(self, t, name, value, default) -> None:
        self.out.write("PARM", _us(t), name, value, default)

    def commanded_mode(self) -> None:
        """The next mode change is a GCS's (MAV_CMD_DO_SET_MODE, SET_MODE)."""
        self._mode_reason = REASON_GCS

    # -- every plant step, before it --------------------------------------------------------
    def on_step(self, v, f, tau, demand) -> None:
        """demand: (eta_d, eta_dot_d) the attitude loop flies this step, or None (idle: the
        target relaxes to the attitude, as ArduCopter's does on the ground)."""
        t = v.plant.t
        due = self._due
        if t + 1e-9 >= due["loop"]:
            due["loop"] = _next(due["loop"], t, 1.0 / LOOP_HZ)
            self._mode_and_arming(v, t)
            self._loop(v, t, f, tau, demand)
        if t + 1e-9 >= due["ctun"]:
            due["ctun"] = _next(due["ctun"], t, 1.0 / CTUN_HZ)
            self._ctun(v, t, f, demand)
        if t + 1e-9 >= due["ekf"]:
            due["ekf"] = _next(due["ekf"], t, 1.0 / EKF_HZ)
            self._xkf1(v, t)
        if t >= due["flush"]:
            due["flush"] = t + FLUSH_S
            self.out.flush()

    def _mode_and_arming(self, v, t):
        number = v.ap.custom_mode(v)
        if number != self._mode:
            self.out.write("MODE", _us(t), number, number, self._mode_reason)
            self._mode = number
        self._mode_reason = REASON_UNKNOWN   # a refused command's reason does not carry over
        if v.armed != self._armed:
            self.out.write("EV", _us(t), EV_ARMED if v.armed else EV_DISARMED)
            self._armed = v.armed

    def _loop(self, v, t, f, tau, demand):
        x = v.plant.x
        yaw, pitch, roll = frames.euler_nwu_to_ned(x[3:6])
        if demand is None:
            eta_d, eta_dot_d = x[3:6], np.zeros(3)
        else:
            eta_d, eta_dot_d = demand
        dyaw, dpitch, droll = frames.euler_nwu_to_ned(eta_d)
        us = _us(t)
        self.out.write("ATT", us, _deg(droll), _deg(roll), _deg(dpitch), _deg(pitch), _heading(dyaw),
                       _heading(yaw), 0, 0, 3)   # ErrRP, ErrYaw: no gyro drift here; AEKF: EKF3
        rates = frames.body_rates_flu_to_frd(v.plant.body_rates())
        want = frames.body_rates_flu_to_frd(frames.body_rates_from_euler_rates(eta_d, eta_dot_d))
        out = frames.body_rates_flu_to_frd(np.asarray(tau, dtype=float) / self.torque_max)
        t0, vz0 = self._vz
        accel = (x[8] - vz0) / (t - t0) if t > t0 else 0.0
        self._vz = (t, float(x[8]))
        a_des = v.ap.z._a_sp if _climb(v) is not None else 0.0   # the z controller's, when it runs
        self.out.write("RATE", us, _deg(want[0]), _deg(rates[0]), out[0], _deg(want[1]), _deg(rates[1]),
                       out[1], _deg(want[2]), _deg(rates[2]), out[2], 100.0 * a_des, 100.0 * accel,
                       f / self.thrust_max)

    def _ctun(self, v, t, f, demand):
        x, ap = v.plant.x, v.ap
        alt = float(x[2]) - self.home_z
        thr_out = f / self.thrust_max
        boost = 1.0   # a guided or ALT_HOLD demand's (ArduCopter.attitude_demand): ThI is before it
        if demand is not None and (v.mode is Mode.OFFBOARD or ap.level_hold(v)) and v.params["ATC_ANGLE_BOOST"]:
            boost = angle_boost(x, demand[0])
        thr_in = thr_out / boost
        climb = _climb(v)
        d_alt = ap.z.z_target - self.home_z if climb is not None and ap.z.z_target is not None else alt
        self.out.write("CTUN", _us(t), thr_in, thr_out - thr_in, thr_out, self.hover, d_alt, alt, alt,
                       math.nan, 0.0, math.nan, 100.0 * (climb or 0.0), 100.0 * float(x[8]))

    def _xkf1(self, v, t):
        x = v.plant.x
        yaw, pitch, roll = frames.euler_nwu_to_ned(x[3:6])
        vel, pos = frames.vec_nwu_to_ned(x[6:9]), frames.vec_nwu_to_ned(x[0:3])
        self.out.write("XKF1", _us(t), 0, _deg(roll), _deg(pitch), _heading(yaw), *vel, vel[2], *pos,
                       0.0, 0.0, 0.0, self.origin_alt)

    def close(self) -> None:
        self.out.close()


def _climb(v):
    """The climb rate (m/s up) ArduCopter's z controller flies now (a guided setpoint's with
    GUID_OPTIONS bit 3 clear, 0 after GUID_TIMEOUT and in ALT_HOLD), None where it does not run."""
    sp = v.setpoint
    if v.ap.level_hold(v) or (v.mode is Mode.OFFBOARD and v.ap.timed_out):
        return 0.0
    if v.mode is Mode.OFFBOARD and isinstance(sp, AttitudeSetpoint) and math.isfinite(sp.climb):
        return sp.climb
    return None


def _us(t) -> int:
    return int(round(t * 1e6))


def _next(due, t, period):
    """The next due time on a drift-free grid (a late step does not shift it), never in the past."""
    nxt = due + period
    return nxt if nxt > t else t + period
