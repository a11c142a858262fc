"""ArduCopter 4.5 as the bundled SITL plays it (sitl.autopilot = "ardupilot"; docs/sitl.md, "The
ArduPilot personality", says what is ArduCopter's and what is not).

The plant, the attitude law, the position controller and the commander's auto modes are the
PX4 personality's (sitl/vehicle.py, commander.py, flight_control.py, position.py); this module
puts ArduCopter's face on them:

- modes: HEARTBEAT.custom_mode is ArduCopter's mode number; each mode the SITL flies maps onto
  one of sitl/modes.py's behaviours (`MODES`); `ArduCopter.set_mode` switches as
  Copter::set_mode does ("Mode change to X failed: ...", COMMAND_ACK FAILED);
- arming: AP_Arming's checks the SITL can fail, "Arm: ..." while arming, "PreArm: ..." every
  30 s while disarmed and for MAV_CMD_RUN_PREARM_CHECKS; auto-disarm after DISARM_DELAY s on
  the ground, LAND's disarm on touchdown;
- parameters: ArduCopter's names, types (INT8 / INT16 / INT32 / REAL32) and defaults (`specs`),
  values C-cast into PARAM_VALUE's float; `DERIVED` gives the PX4 names the shared code reads;
- SET_ATTITUDE_TARGET in GUIDED / GUIDED_NOGPS as GCS_MAVLINK_Copter reads it: thrust a climb
  rate (0.5 = hold altitude, WPNAV_SPEED_UP / _DN at 1 / 0) unless GUID_OPTIONS bit 3, then a
  thrust with the angle boost (ATC_ANGLE_BOOST); body rates all three or none; after
  GUID_TIMEOUT s without one: level at the last yaw, climb rate 0 (ModeGuided::angle_control_run);
- telemetry: the stream groups of SR0_* (and REQUEST_DATA_STREAM), no ODOMETRY (ArduPilot has no
  ap_message for it: SET_MESSAGE_INTERVAL is refused as ArduPilot refuses it).

`ArduCopter` here is the vehicle's side (no MAVLink); sitl/ardupilot_service.py the server's
(`ArduPilotService`, a mixin on SitlServer used only where `vehicle.ap` is set: commands, the
stream groups, SET_ATTITUDE_TARGET's decoding).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twdrone_mav.link.encoding import ARDUCOPTER_MODE_NAMES

from .ardupilot_rc import RC_HZ, rc_specs
from .mav2 import mavlink
from .modes import Mode
from .param_table import Params, Spec
from .vehicle_io import AttitudeSetpoint, Event, Result

COPTER_VERSION = (4, 5, 7)                       # AUTOPILOT_VERSION: ArduCopter V4.5.7 official
HOME_LAT_LON_ALT = (-35.363261, 149.165230, 584.0)   # ArduPilot SITL's default home (CMAC), deg, m
PREARM_DISPLAY_S = 30.0                          # AP_Arming: PREARM_DISPLAY_PERIOD
LAND_DETECTOR_S = 1.0                            # LAND_DETECTOR_TRIGGER_SEC: landed this long in LAND
ANGLE_MAX_DEG = 30.0                             # ANGLE_MAX 3000 cdeg: arming's "Leaning"
GUIDED_OPTION_THRUST = 8                         # GUID_OPTIONS bit 3: SetAttitudeTarget_ThrustAsThrust
ARMING_TEXT, DISARMING_TEXT = "Arming motors", "Disarming motors"   # SITL builds say so

INT8, INT16, INT32 = (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16,
                      mavlink.MAV_PARAM_TYPE_INT32)
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
TYPE_RANGE = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-2147483648, 2147483647),
              REAL32: (-3.4e38, 3.4e38)}


# -- modes -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ApMode:
    number: int
    behaviour: Mode          # what the SITL flies (sitl/modes.py)
    armable: bool            # Mode::allows_arming for a GCS's arm
    position_xy: bool        # HEARTBEAT base_mode GUIDED_ENABLED: pos_control->is_active_xy()

    @property
    def name(self) -> str:
        return ARDUCOPTER_MODE_NAMES[self.number]


MODES = {m.number: m for m in (
    ApMode(0, Mode.MANUAL, True, False),         # STABILIZE: no RC, throttle stick down: idle
    ApMode(2, Mode.AUTO_LOITER, True, False),    # ALT_HOLD: level, climb rate 0 (level_demand)
    ApMode(3, Mode.MANUAL, False, True),         # AUTO: no mission; only while disarmed
    ApMode(4, Mode.AUTO_LOITER, True, True),     # GUIDED: holds, takes off, follows setpoints
    ApMode(5, Mode.AUTO_LOITER, True, True),     # LOITER
    ApMode(6, Mode.AUTO_RTL, False, True),       # RTL
    ApMode(9, Mode.AUTO_LAND, False, True),      # LAND
    ApMode(17, Mode.AUTO_LOITER, False, True),   # BRAKE: stop, hold
    ApMode(20, Mode.OFFBOARD, True, False),      # GUIDED_NOGPS: SET_ATTITUDE_TARGET
)}
NUMBER = {m.name: n for n, m in MODES.items()}
GUIDED, GUIDED_NOGPS, ALT_HOLD, AUTO, LAND = 4, 20, 2, 3, 9
# the behaviours a number may show while the commander runs it (GUIDED: hold, take off, setpoints)
_COMPATIBLE = {n: {m.behaviour} for n, m in MODES.items()}
_COMPATIBLE[GUIDED] = {Mode.AUTO_LOITER, Mode.AUTO_TAKEOFF, Mode.OFFBOARD}
# the number a behaviour the commander entered by itself shows (Takeoff done -> hold, ...)
_DEFAULT = {Mode.MANUAL: 0, Mode.OFFBOARD: GUIDED_NOGPS, Mode.AUTO_LOITER: 5,
            Mode.AUTO_TAKEOFF: GUIDED, Mode.AUTO_LAND: LAND, Mode.AUTO_RTL: 6}


# -- parameters ------------------------------------------------------------------------------
def _p(name, kind, default, doc):
    lo, hi = TYPE_RANGE[kind]
    return Spec(name, kind, float(default), lo, hi, doc)


SR0_GROUPS = ("RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL", "POSITION", "EXTRA1", "EXTRA2",
              "EXTRA3", "PARAMS", "ADSB")
READ_ONLY = ("SYSID_THISMAV", "SITL_PLANT_DT")


def specs(cfg) -> tuple[Spec, ...]:
    """ArduCopter 4.5's names, types and defaults; the SITL's own (SITL_*) and defaults that
    differ from ArduCopter's say so in `doc`. The range is the type's: ArduPilot stores what it is
    sent (ints rounded), whatever its documentation's range."""
    s, b = cfg.sitl, cfg.sitl.battery
    hz = int(round(s.telemetry_hz))
    sr0 = {"RAW_SENS": 0, "EXT_STAT": 2, "RC_CHAN": RC_HZ, "RAW_CTRL": 0, "POSITION": hz, "EXTRA1": hz,
           "EXTRA2": 0, "EXTRA3": 1, "PARAMS": 10, "ADSB": 0}
    return (
        _p("SYSID_THISMAV", INT16, cfg.link.system_id, "this vehicle's system id (read only here)"),
        _p("ARMING_CHECK", INT32, 1, "1: all arming checks; 0: the mandatory ones (the mode) only"),
        _p("DISARM_DELAY", INT16, 10, "s on the ground (landed, throttle down) before auto-disarm; 0: off"),
        _p("GUID_OPTIONS", INT32, 0, "bit 3 (8): SET_ATTITUDE_TARGET's thrust is a thrust, not a climb rate"),
        _p("GUID_TIMEOUT", REAL32, 3.0, "s without SET_ATTITUDE_TARGET before GUIDED levels and holds altitude"),
        _p("ATC_ANGLE_BOOST", INT8, 1, "1: throttle raised by 1 / cos(tilt) (also a thrust-as-thrust setpoint)"),
        _p("ANGLE_MAX", INT16, 100 * ANGLE_MAX_DEG, "cdeg: arming refuses a vehicle leaning more"),
        _p("WPNAV_SPEED_UP", REAL32, 250.0, "cm/s: climb rate at thrust 1 (climb-rate setpoints), takeoff"),
        _p("WPNAV_SPEED_DN", REAL32, 150.0, "cm/s: descent rate at thrust 0 (climb-rate setpoints)"),
        _p("LAND_SPEED", INT16, 50, "cm/s: LAND's (and RTL's) final descent"),
        _p("RTL_ALT", INT32, 300, "cm above home RTL climbs to (ArduCopter: 1500; the arena is small)"),
        _p("FS_GCS_ENABLE", INT8, 0, "GCS failsafe (stored; not acted on by the SITL)"),
        _p("FS_GCS_TIMEOUT", REAL32, 5.0, "s (stored; not acted on)"),
        _p("FS_OPTIONS", INT32, 0, "failsafe options bitmask (stored; not acted on)"),
        _p("FS_THR_ENABLE", INT8, 1, "RC failsafe (stored; there is no RC)"),
        _p("FS_THR_VALUE", INT16, 975, "PWM (stored; there is no RC)"),
        _p("FS_EKF_ACTION", INT8, 1, "EKF failsafe action (stored; not acted on)"),
        _p("FS_EKF_THRESH", REAL32, 0.8, "EKF variance threshold (stored; not acted on)"),
        _p("FS_CRASH_CHECK", INT8, 1, "crash check (the SITL's tip-over check always runs)"),
        _p("BATT_MONITOR", INT8, 4 if b.enabled else 0, "4: analog voltage and current (0 without sitl.battery)"),
        _p("BATT_CAPACITY", INT32, round(b.capacity_ah * 1000), "mAh (sitl.battery.capacity_ah; ArduCopter: 3300)"),
        _p("BATT_ARM_VOLT", REAL32, 0.0, "V: arming refused below (0: off)"),
        _p("BATT_LOW_VOLT", REAL32, 10.5, "V: BATTERY_STATUS charge_state LOW below"),
        _p("BATT_CRT_VOLT", REAL32, 0.0, "V: charge_state CRITICAL below (0: off)"),
        _p("BATT_LOW_MAH", REAL32, 0.0, "mAh left: LOW below (0: off)"),
        _p("BATT_CRT_MAH", REAL32, 0.0, "mAh left: CRITICAL below (0: off)"),
        _p("BATT_FS_LOW_ACT", INT8, 0, "battery failsafe action (stored; not acted on)"),
        _p("BATT_FS_CRT_ACT", INT8, 0, "battery failsafe action (stored; not acted on)"),
        _p("BATT_LOW_TIMER", INT8, 10, "s (stored)"),
        _p("FENCE_ENABLE", INT8, 0, "geofence (stored; the SITL does not enforce it)"),
        _p("FENCE_TYPE", INT8, 7, "bitmask: 1 max altitude, 2 circle, 4 polygon, 8 min altitude"),
        _p("FENCE_ACTION", INT8, 1, "1: RTL or LAND (stored; not acted on)"),
        _p("FENCE_ALT_MAX", REAL32, 100.0, "m above home"),
        _p("FENCE_ALT_MIN", REAL32, -10.0, "m"),
        _p("FENCE_RADIUS", REAL32, 300.0, "m from home"),
        _p("FENCE_MARGIN", REAL32, 2.0, "m"),
        *(_p(f"SR0_{g}", INT16, sr0[g], "Hz of the stream group (ArduCopter: 0, a GCS asks; the SITL "
             "streams unasked, docs/sitl.md)") for g in SR0_GROUPS),
        *rc_specs(),
        Spec("SITL_ACCEPT_SYS", INT32, s.accept_system_id, 0, 255,
             "0: commands from any system; else only this one (sitl.accept_system_id)"),
        Spec("SITL_PLANT_DT", REAL32, s.plant_dt, s.plant_dt, s.plant_dt, "s plant step (read only)"),
    )


# the PX4 names the shared vehicle code reads, in PX4's units, from ArduCopter's parameters
DERIVED = {
    "COM_OF_LOSS_T": lambda v: v["GUID_TIMEOUT"],
    "MPC_TKO_SPEED": lambda v: v["WPNAV_SPEED_UP"] / 100.0,
    "MPC_LAND_SPEED": lambda v: v["LAND_SPEED"] / 100.0,
    "RTL_RETURN_ALT": lambda v: v["RTL_ALT"] / 100.0,
    "MIS_TAKEOFF_ALT": lambda v: 1.0,
}


# -- the vertical controller of climb-rate setpoints ----------------------------------------
POSZ_P = 1.0        # 1/s: PSC_POSZ_P
VELZ_P = 5.0        # 1/s: PSC_VELZ_P (m/s^2 per m/s)
ACCZ_I = 4.0        # 1/s: the acceleration loop's integral (PSC_ACCZ_I's job: the hover thrust, any mass)
Z_LEASH = 1.0       # m: the altitude target never runs further than this from the vehicle


class ClimbRate:
    """AC_PosControl's z axis for a climb rate (set_pos_target_z_from_climb_rate + update_z_controller):
    an altitude target moved by the climb rate; P on its error -> velocity; P on the velocity
    error -> acceleration; an integral of the acceleration error (the acceleration measured on
    the true state, one step late) adds what the mass the autopilot was told (vehicle.m) lacks
    (a payload: sitl.mass_scale). Force in N, upward."""

    def __init__(self):
        self.z_target = None
        self.integral = 0.0     # m/s^2
        self._vz = None         # the last step's vertical velocity
        self._a_sp = 0.0

    def reset(self, z: float) -> None:
        self.z_target = float(z)
        self._vz = None

    def force(self, x, climb: float, m: float, g: float, dt: float, limit: float) -> float:
        z, vz = float(x[2]), float(x[8])
        if self.z_target is None:
            self.z_target = z
        if self._vz is not None:
            a_err = self._a_sp - (vz - self._vz) / dt
            self.integral = min(max(self.integral + ACCZ_I * a_err * dt, -0.5 * g), 0.5 * g)
        self._vz = vz
        self.z_target = min(max(self.z_target + climb * dt, z - Z_LEASH), z + Z_LEASH)
        self._a_sp = VELZ_P * (POSZ_P * (self.z_target - z) + climb - vz)
        return min(max(m * (g + self._a_sp + self.integral), 0.0), limit)


def angle_boost(x, eta_d) -> float:
    """AC_AttitudeControl_Multi::get_throttle_boosted's factor: 1 / cos of the target tilt (held
    to 0.1..1) times the inverted factor of the tilt now (fades out between 84 and 90 deg)."""
    cos_now = math.cos(x[4]) * math.cos(x[5])
    cos_target = math.cos(eta_d[1]) * math.cos(eta_d[2])
    return min(max(10.0 * cos_now, 0.0), 1.0) / min(max(cos_target, 0.1), 1.0)


# -- the vehicle's side ----------------------------------------------------------------------
class ArduCopter:
    """ArduCopter's rules on one Vehicle (which holds it as `vehicle.ap`)."""

    name = "ardupilot"
    home_lla = HOME_LAT_LON_ALT

    def __init__(self, cfg):
        self.number = 0                   # STABILIZE at boot (INITIAL_MODE)
        self.timed_out = False            # GUID_TIMEOUT passed without a setpoint (set by Vehicle.update)
        self.auto_armed = False           # copter.ap.auto_armed: a positive thrust / climb since arming
        self.z = ClimbRate()
        self.hold_yaw = 0.0               # ALT_HOLD's and the timeout's yaw
        self._ground_since = None         # DISARM_DELAY's timer
        self._landed_since = None         # LAND's land detector
        self._was_thrust = False          # the last demand flew thrust as thrust (z reset on change)

    # parameters
    def params(self, cfg) -> Params:
        return Params(cfg, specs(cfg), DERIVED)

    # modes
    def custom_mode(self, v) -> int:
        """HEARTBEAT.custom_mode: the number asked for, unless the commander has since entered
        a behaviour that number does not fly (then ArduCopter's number for it)."""
        if v.mode not in _COMPATIBLE.get(self.number, ()):
            self.number = _DEFAULT[v.mode]
        return self.number

    def mode_name(self, v) -> str:
        return ARDUCOPTER_MODE_NAMES[self.custom_mode(v)]

    def level_hold(self, v) -> bool:
        return self.custom_mode(v) == ALT_HOLD

    def set_mode(self, v, number: int, now: float) -> tuple[Result, str]:
        """Copter::set_mode: (result, the WARNING STATUSTEXT of a refusal or "")."""
        number = int(number)
        if number not in ARDUCOPTER_MODE_NAMES:
            return Result.FAILED, f"No such mode {number}"
        if number == self.custom_mode(v):
            return Result.ACCEPTED, ""
        mode = MODES.get(number)
        name = ARDUCOPTER_MODE_NAMES[number]
        if mode is None:
            return Result.FAILED, f"Mode change to {name} failed: not flown by this SITL"
        if number == AUTO and v.armed:      # ModeAuto::init: no mission (checks skipped disarmed)
            return Result.FAILED, f"Mode change to {name} failed: initialisation failed"
        self.number = number
        v.failsafe = False
        x = v.plant.x
        self.hold_yaw = float(x[3])
        self.z.reset(x[2])
        self.timed_out = False
        v._enter(mode.behaviour)
        if mode.behaviour is Mode.OFFBOARD:
            # ModeGuided::angle_control_start: level at the current yaw, climb rate 0, now
            v.setpoint = AttitudeSetpoint(np.array([x[3], 0.0, 0.0]), 0.0, climb=0.0)
            v.last_setpoint_wall = now
        return Result.ACCEPTED, ""

    def guided_setpoint(self, v) -> None:
        """A setpoint GUIDED / GUIDED_NOGPS took: the timeout starts again, GUIDED leaves its
        hold for the setpoint's control."""
        self.timed_out = False
        if self.custom_mode(v) == GUIDED and v.mode is not Mode.OFFBOARD:
            v._set_mode(Mode.OFFBOARD)

    def takes_attitude(self, v) -> bool:
        """SET_ATTITUDE_TARGET acts in GUIDED and GUIDED_NOGPS only (in_guided_mode)."""
        return self.custom_mode(v) in (GUIDED, GUIDED_NOGPS)

    def takes_position(self, v) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED: GUIDED only (GUIDED_NOGPS has no position)."""
        return self.custom_mode(v) == GUIDED

    # arming
    def arming_failure(self, v) -> str | None:
        """The first check that fails, in AP_Arming's words without the "PreArm: " / "Arm: "."""
        mode = MODES.get(self.custom_mode(v))
        if v.params["ARMING_CHECK"] != 0:
            if v.faults.killed:
                return "Motors Emergency Stopped"
            x = v.plant.x
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(x[4]) * math.cos(x[5])))))
            if v.crashed or tilt * 100.0 > v.params["ANGLE_MAX"]:
                return "Leaning"
            if not v.faults.estimator_ok:
                return "AHRS not healthy"
            volts = v.params["BATT_ARM_VOLT"]
            if v.battery is not None and volts > 0 and v.battery.voltage < volts:
                return "Battery 1 below minimum arming voltage"
        if mode is None or not mode.armable:
            return f"{self.mode_name(v)} mode not armable"
        return None

    def on_arm(self, v) -> None:
        self.auto_armed = False
        self._ground_since = self._landed_since = None
        self.timed_out = False
        self.hold_yaw = float(v.plant.x[3])
        self.z.reset(v.plant.x[2])

    # flying
    def attitude_demand(self, v, sp):
        """(f N, eta_d, eta_dot_d) of a guided attitude setpoint (ModeGuided::angle_control_run)."""
        x = v.plant.x
        climb = sp.climb
        if self.timed_out:       # level at the last yaw, climb rate 0; a thrust stream ends there
            sp = AttitudeSetpoint(np.array([sp.eta_d[0], 0.0, 0.0]), 0.0, climb=0.0)
            climb = 0.0
        use_thrust = not math.isfinite(climb)
        positive = sp.thrust > 0.0 if use_thrust else climb > 0.0
        if v.armed and positive:
            self.auto_armed = True
        if not self.auto_armed or (v.plant.on_ground and not positive):
            self.z.reset(x[2])           # make_safe_ground_handling: motors idle, z relaxed
            self._was_thrust = use_thrust
            return 0.0, np.array([x[3], 0.0, 0.0]), np.zeros(3)
        _, eta_d, eta_dot_d = v._attitude_demand(sp)
        boost = angle_boost(x, eta_d) if v.params["ATC_ANGLE_BOOST"] else 1.0
        limit = v.plant.thrust_max
        if use_thrust:
            f = sp.thrust * boost
        else:
            if self._was_thrust:        # init_z_controller: from where the vehicle is
                self.z.reset(x[2])
            f = self.z.force(x, climb, v.cfg.vehicle.m, v.plant.g, v.plant.dt, limit) * boost
        self._was_thrust = use_thrust
        return min(max(f, 0.0), limit), eta_d, eta_dot_d

    def level_demand(self, v):
        """ALT_HOLD with the sticks centred: level at the yaw it was entered with, climb rate 0;
        landed with the throttle down: idle."""
        sp = AttitudeSetpoint(np.array([self.hold_yaw, 0.0, 0.0]), 0.0, climb=0.0)
        if v.plant.on_ground:
            self.z.reset(v.plant.x[2])
            return 0.0, np.array([v.plant.x[3], 0.0, 0.0]), np.zeros(3)
        self.auto_armed = True
        return self.attitude_demand(v, sp)

    def after_step(self, v) -> list[Event]:
        """Auto-disarm (Copter::auto_disarm_check; DISARM_DELAY / 2 with the motors emergency
        stopped), LAND's disarm on touchdown, and the auto modes' progress."""
        from .flight_control import LANDED_XY_SPEED
        p = v.plant
        delay = v.params["DISARM_DELAY"]
        if v.faults.killed:
            if delay > 0 and p.t - v.faults.killed_at >= delay / 2.0 - 1e-9:
                return v._auto_disarm(DISARMING_TEXT) + [Event("status", "")]
            return []
        if v.mode.is_auto and p.steps % v.pos_div == 0:
            v._navigate()
        still = p.on_ground and math.hypot(*p.x[6:8]) <= LANDED_XY_SPEED
        if v.landing() and still:
            if self._landed_since is None:
                self._landed_since = p.t
            if p.t - self._landed_since >= LAND_DETECTOR_S - 1e-9:
                return v._auto_disarm(DISARMING_TEXT)
        else:
            self._landed_since = None
        if delay > 0 and p.on_ground:
            if self._ground_since is None:
                self._ground_since = p.t
            if p.t - self._ground_since >= delay - 1e-9:
                return v._auto_disarm(DISARMING_TEXT)
        else:
            self._ground_since = None
        return []

    # HEARTBEAT
    def base_mode(self, v) -> int:
        """GCS_MAVLINK_Copter::base_mode."""
        mode = MODES.get(self.custom_mode(v))
        base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        if mode is not None and mode.position_xy and v.mode is not Mode.OFFBOARD and v.mode is not Mode.MANUAL:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def system_status(self, v) -> int:
        """GCS_MAVLINK_Copter::vehicle_system_status: STANDBY while landed (armed or not)."""
        if v.failsafe:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_STANDBY if v.plant.on_ground else mavlink.MAV_STATE_ACTIVE
