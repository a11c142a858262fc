"""The preflight check: what `twdrone check` prints and what `twdrone run` requires before arming.

    facts = gather(link, cfg)          the vehicle as the link sees it (I/O: about window_s + reads)
    items = evaluate(facts)            pure: one Item (OK / WARN / FAIL, what, the fix) per check
    require_ready(link, cfg)           `twdrone run`: VehicleRefused naming every FAIL

Only a FAIL makes the vehicle "not ready"; a WARN is said and flown with. What each check reads:
- heartbeat: the time from opening the link to the autopilot's first HEARTBEAT (none within
  link.heartbeat_timeout: FAIL, and nothing else can be checked).
- autopilot: HEARTBEAT.autopilot against link.autopilot; AUTOPILOT_VERSION's flight_sw_version.
- parameters: the dialect's rules (link/dialect.py), as params.check() judges them. A wrong one is
  a WARN when twdrone run will set it (link.configure_autopilot, "auto" = the dialect's default:
  on for the bundled SITL, off for px4 / ardupilot), else a FAIL with the value to set.
- geofence: the autopilot's geofence parameters (control/fence.py GEOFENCE_PARAMS: PX4's
  GF_MAX_HOR_DIST, GF_MAX_VER_DIST; ArduPilot's FENCE_ENABLE, FENCE_TYPE, FENCE_RADIUS,
  FENCE_ALT_MAX), which twdrone run plans inside; unreadable, or a limit of it that is not read
  (ArduPilot's polygon, its minimum altitude): WARN, the companion's own fence applies.
- telemetry: the state's arrivals over window_s after MAV_CMD_SET_MESSAGE_INTERVAL (ODOMETRY, or
  LOCAL_POSITION_NED with ATTITUDE / ATTITUDE_QUATERNION): FAIL below 1 / link.telemetry_timeout
  (the loop would sit in its safe action), WARN below 1 / planner.dt (cycles reuse a state).
- estimator: SYS_STATUS's sensors present and enabled but not healthy (FAIL, named); its pre-arm
  bit clear (WARN: the autopilot may refuse to arm); no SYS_STATUS: WARN.
- battery: SYS_STATUS voltage / remaining; not reported: WARN; remaining below
  safety.min_battery_start: FAIL.
- vehicle: its mode (HEARTBEAT), armed already (FAIL: a preflight is for a disarmed vehicle), a
  crash it reports (HEARTBEAT system_status CRITICAL / EMERGENCY, or its STATUSTEXT: FAIL),
  landed state (EXTENDED_SYS_STATE).
- kill switch (a dialect whose kill switch HEARTBEAT does not show: ArduCopter): RC1_OPTION ..
  RC16_OPTION (link/rc_kill.py); the motor emergency stop's channel: OK; none, or one unreadable:
  WARN (the pilot's switch would not be seen, the companion flies on against stopped motors).
- signing: whether this end signs (link.signing_key_file; unsigned: WARN) and rejected messages.
- clock: a TIMESYNC round trip; the offset is told, not judged (the loop times by the vehicle's
  stamps); no answer or a round trip over planner.dt: WARN.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkTimeout, VehicleRefused
from ..link.probe import TimeSync, sensor_names
from ..link.rc_kill import read_switches
from . import param_journal
from .fence import limits, read_geofence

WINDOW_S = 1.0                      # s of telemetry counted
VERSION_TIMEOUT_S = 0.5
EXPECTED_AUTOPILOT = {"sitl": mavlink.MAV_AUTOPILOT_PX4, "px4": mavlink.MAV_AUTOPILOT_PX4,
                      "ardupilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}
AUTOPILOT_NAMES = {mavlink.MAV_AUTOPILOT_PX4: "PX4", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}
LANDED_NAMES = {0: "landed state not reported", 1: "on the ground", 2: "in the air",
                3: "taking off", 4: "landing"}
OK, WARN, FAIL = "OK", "WARN", "FAIL"


class Item(NamedTuple):
    level: str          # OK | WARN | FAIL
    what: str           # heartbeat, autopilot, COM_DISARM_LAND, telemetry, ...
    text: str           # what was found and, for a WARN or FAIL, what to do

    def line(self) -> str:
        return f"{self.level:<4}  {self.what}: {self.text}"


@dataclass(frozen=True)
class Facts:
    """What gather() found; every field a plain value, so evaluate() needs no vehicle."""
    who: str                                    # "vehicle 1 on udpout:..."
    heartbeat_timeout: float
    heartbeat_s: float | None                   # open -> first HEARTBEAT; None: none came
    autopilot_setting: str = "sitl"             # link.autopilot
    autopilot: int | None = None                # HEARTBEAT.autopilot
    version: tuple | None = None                # (major, minor, patch) of AUTOPILOT_VERSION
    rules: tuple = ()                           # the dialect's ParamRules
    params: dict = field(default_factory=dict)  # name -> value, None when unreadable
    configure: bool = False                     # twdrone run sets a wrong parameter itself
    configure_setting: object = "auto"
    geofence: dict = field(default_factory=dict)  # GEOFENCE_PARAMS name -> value, None when unreadable
    window_s: float = WINDOW_S
    rates: dict = field(default_factory=dict)   # message -> Hz over window_s
    dt: float = 0.02                            # planner.dt
    telemetry_timeout: float = 0.2
    sys_status: tuple | None = None             # (present, enabled, health) bits
    battery: tuple | None = None                # (volts or None, remaining % or None)
    battery_min_pct: float = 20.0               # safety.min_battery_start, in %
    armed: bool = False
    mode: str = ""
    landed_state: int = 0
    crash: str | None = None                    # link.crash_report(): the vehicle says it crashed
    signing: dict = field(default_factory=dict)  # Probe.signing()
    timesync: TimeSync | None = None
    prearm_fail: tuple = ()                     # the vehicle's "Preflight Fail" texts (RUN_PREARM_CHECKS)
    left_behind: tuple = ()                     # (param_journal.describe, {name: value now}) per record
    kill_switches: object = None                # rc_kill.Switches; None: the dialect has none to read


# ---------------------------------------------------------------- evaluation (pure)

def evaluate(f: Facts) -> list[Item]:
    if f.heartbeat_s is None:
        return [Item(FAIL, "heartbeat", f"no HEARTBEAT from {f.who} within {f.heartbeat_timeout:g} s: "
                     f"is the vehicle running, is the URL right (udpin listens, udpout sends), is "
                     f"link.system_id the vehicle's system id? Nothing else can be checked")]
    return [Item(OK, "heartbeat", f"first HEARTBEAT {f.heartbeat_s:.2f} s after opening {f.who}"),
            autopilot_item(f), *param_items(f), geofence_item(f), telemetry_item(f), estimator_item(f),
            battery_item(f), vehicle_item(f), *kill_switch_items(f), signing_item(f), clock_item(f),
            *left_behind_items(f)]


def kill_switch_items(f: Facts) -> list[Item]:
    """ArduCopter's motor emergency stop: which RC channel, so that RC_CHANNELS shows it."""
    found = f.kill_switches
    if found is None:
        return []
    if found.switches and not found.unread:
        return [Item(OK, "kill switch", f"{found.said()}: twdrone run yields when RC_CHANNELS "
                     f"shows it")]
    return [Item(WARN, "kill switch", f"{found.said()}: twdrone run would not see the pilot's "
                 f"kill switch there and fly on against stopped motors; set RCn_OPTION = 31 on "
                 f"its channel")]


def left_behind_items(f: Facts) -> list[Item]:
    """A companion killed mid-run left autopilot parameters changed (param_journal.py): named,
    a WARN (the vehicle flies with the companion; flown without it, auto-disarm is off)."""
    items = []
    for said, now in f.left_behind:
        unread = [n for n, v in now.items() if v is None]
        items.append(Item(WARN, "left changed", f"{said}; they read "
                          + ", ".join(f"{n} = {'?' if v is None else format(v, 'g')}" for n, v in now.items())
                          + ("" if not unread else " (unreadable)")
                          + ": the next twdrone run restores them before it changes anything, "
                          "or set them back by hand"))
    return items


def autopilot_item(f: Facts) -> Item:
    want = EXPECTED_AUTOPILOT[f.autopilot_setting]
    name = AUTOPILOT_NAMES.get(f.autopilot, f"MAV_AUTOPILOT {f.autopilot}")
    if f.autopilot != want:
        return Item(FAIL, "autopilot", f"the vehicle says it is {name}, but link.autopilot = "
                    f"{f.autopilot_setting!r} expects {AUTOPILOT_NAMES[want]}: set link.autopilot "
                    f"to the vehicle's (sitl, px4 or ardupilot); modes and parameters differ")
    if f.version is None:
        return Item(WARN, "autopilot", f"{name}, version not reported (no AUTOPILOT_VERSION)")
    return Item(OK, "autopilot", f"{name} {'.'.join(map(str, f.version))} "
                f"(link.autopilot = {f.autopilot_setting})")


def param_items(f: Facts) -> list[Item]:
    items = []
    for rule in f.rules:
        value = f.params.get(rule.name)
        if value is None:
            items.append(Item(FAIL, "parameter", f"{rule.name} could not be read (no PARAM_VALUE), so auto-disarm "
                              "and setpoint-loss settings cannot be checked"))
        elif rule.ok(value):
            items.append(Item(OK, "parameter", f"{rule.name} = {value:g} (needs {rule.need})"))
        elif f.configure:
            items.append(Item(WARN, "parameter", f"{rule.name} = {value:g}: {rule.why}; will be set to "
                              f"{rule.fix(value):g} by twdrone run (link.configure_autopilot = "
                              f"{f.configure_setting})"))
        else:
            items.append(Item(FAIL, "parameter", f"{rule.name} = {value:g}: {rule.why}; set {rule.name} = "
                              f"{rule.fix(value):g} (needs {rule.need}), or let twdrone run set "
                              f"it: link.configure_autopilot = true"))
    return items


def geofence_item(f: Facts) -> Item:
    lim = limits(f.autopilot_setting, f.geofence)
    if lim is None:
        return Item(WARN, "geofence", f"the {f.autopilot_setting} geofence parameters are not read: "
                    f"twdrone run plans inside its own fence only (safety.fence, safety.ceiling); "
                    f"keep the autopilot's fence wider than it")
    if lim.unread:
        return Item(WARN, "geofence", f"{', '.join(lim.unread)} could not be read (no PARAM_VALUE): the "
                    f"autopilot's fence is not known, twdrone run plans inside its own only")
    text = ", ".join(lim.said) + ("; twdrone run plans inside them"
                                  if lim.radius is not None or lim.height is not None else "")
    if lim.not_taken:   # a limit the companion does not know: it may plan across it
        return Item(WARN, "geofence", f"{text}; the autopilot's fence also has "
                    f"{' and '.join(lim.not_taken)}: keep it wider than the companion's own "
                    f"(safety.fence, safety.ceiling)")
    return Item(OK, "geofence", text)


def state_rate(rates: dict) -> float:
    """Complete states per second: ODOMETRY, or position and attitude, whichever is more."""
    attitude = max(rates.get("ATTITUDE", 0.0), rates.get("ATTITUDE_QUATERNION", 0.0))
    return max(rates.get("ODOMETRY", 0.0), min(rates.get("LOCAL_POSITION_NED", 0.0), attitude))


def telemetry_item(f: Facts) -> Item:
    hz = state_rate(f.rates)
    shown = ", ".join(f"{name} {f.rates.get(name, 0.0):.0f}" for name in
                      ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION"))
    text = f"state {hz:.0f} Hz over {f.window_s:.1f} s ({shown} Hz)"
    need, floor = 1.0 / f.dt, 1.0 / f.telemetry_timeout
    if hz < floor:
        return Item(FAIL, "telemetry", f"{text}; the loop needs a state every "
                    f"link.telemetry_timeout = {f.telemetry_timeout:g} s or it holds the vehicle "
                    f"in its safe action: stream ODOMETRY (or LOCAL_POSITION_NED and ATTITUDE) at "
                    f">= {need:.0f} Hz (the autopilot refused or ignored SET_MESSAGE_INTERVAL)")
    if hz < 0.9 * need:
        return Item(WARN, "telemetry", f"{text}; below one state per cycle ({need:.0f} Hz at "
                    f"planner.dt = {f.dt:g} s): cycles plan on a repeated state")
    return Item(OK, "telemetry", f"{text}; the loop needs {need:.0f} Hz")


def estimator_item(f: Facts) -> Item:
    if f.sys_status is None:
        return Item(WARN, "estimator", "no SYS_STATUS: sensor and estimator health unknown")
    present, enabled, health = f.sys_status
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    bad = present & enabled & ~health & ~prearm
    if bad:
        return Item(FAIL, "estimator", f"SYS_STATUS reports unhealthy: {', '.join(sensor_names(bad))}; "
                    f"fix or calibrate them on the autopilot before flying")
    if f.prearm_fail:   # it said which check fails: it will refuse to arm for that
        return Item(FAIL, "estimator", f"the autopilot's pre-arm checks fail: "
                    f"{' | '.join(f.prearm_fail)}; fix that on the vehicle before flying")
    if present & enabled & prearm and not health & prearm:
        return Item(WARN, "estimator", "sensors healthy, but the autopilot's pre-arm checks do "
                    "not pass now (SYS_STATUS pre-arm bit): it may refuse to arm; see its messages")
    return Item(OK, "estimator", f"SYS_STATUS: {len(sensor_names(present & enabled))} sensors and "
                "controllers enabled, all healthy")


def battery_item(f: Facts) -> Item:
    volts, pct = f.battery if f.battery is not None else (None, None)
    if volts is None and pct is None:
        return Item(WARN, "battery", "not reported by the vehicle (SYS_STATUS): check it yourself")
    said = ", ".join(s for s in (f"{volts:.2f} V" if volts is not None else "",
                                 f"{pct:.0f} %" if pct is not None else "") if s)
    if pct is not None and pct < f.battery_min_pct:
        return Item(FAIL, "battery", f"{said}: below safety.min_battery_start = "
                    f"{f.battery_min_pct:g} %; charge or change it")
    return Item(OK, "battery", said)


def vehicle_item(f: Facts) -> Item:
    landed = LANDED_NAMES.get(f.landed_state, f"landed state {f.landed_state}")
    if f.crash:   # CRITICAL / EMERGENCY, or its STATUSTEXT: it will not arm, and must not
        return Item(FAIL, "vehicle", f"reports a crash ({f.crash}); inspect it, then restart "
                    f"or reset the autopilot")
    if f.armed:
        return Item(FAIL, "vehicle", f"already armed (mode {f.mode}, {landed}): a preflight is for "
                    f"a disarmed vehicle; disarm it first")
    return Item(OK, "vehicle", f"disarmed, mode {f.mode}, {landed}")


def signing_item(f: Facts) -> Item:
    s = f.signing
    if not s.get("signs"):
        return Item(WARN, "signing", "the link is not signed: anyone on it can command the vehicle "
                    "(link.signing_key_file, the same key on both ends)")
    if s.get("rejected"):
        return Item(WARN, "signing", f"signed ({s.get('key_file')}), but {s['rejected']} messages "
                    f"were rejected: a sender with another key, or none")
    return Item(OK, "signing", f"signed ({s.get('key_file')}); unsigned messages are rejected")


def clock_item(f: Facts) -> Item:
    ts = f.timesync
    if ts is None:
        return Item(WARN, "clock", "no TIMESYNC answer: round trip and clock offset unknown")
    text = (f"TIMESYNC round trip {ts.round_trip_s * 1e3:.1f} ms, vehicle clock - ours "
            f"{ts.offset_s:+.3f} s (told, not judged: the loop times by the vehicle's stamps)")
    if ts.round_trip_s > f.dt:
        return Item(WARN, "clock", f"{text}; the round trip exceeds a cycle (planner.dt = {f.dt:g} s)")
    return Item(OK, "clock", text)


def problems(items: list[Item]) -> list[Item]:
    return [i for i in items if i.level == FAIL]


def verdict(items: list[Item]) -> str:
    n = len(problems(items))
    return "ready" if n == 0 else f"not ready: {n} problem{'s' if n != 1 else ''}"


# ---------------------------------------------------------------- gathering (I/O)

def gather(link, cfg, window_s: float = WINDOW_S, request_rates: bool = True) -> Facts:
    """Ask the vehicle behind an open link; about window_s plus the parameter reads."""
    lc = cfg.link
    who = f"vehicle {lc.system_id} on {lc.connection}"
    probe = link.probe
    try:
        link.wait_heartbeat(lc.heartbeat_timeout)
    except LinkTimeout:
        return Facts(who, lc.heartbeat_timeout, None)
    t_first = min(probe.arrival_times("HEARTBEAT"), default=time.monotonic())
    heartbeat_s = max(0.0, t_first - link.transport.t_open)
    if request_rates:
        link.request_rates()
    t0 = time.monotonic()
    link.request_message("AUTOPILOT_VERSION")
    av = probe.wait_for_message("AUTOPILOT_VERSION", VERSION_TIMEOUT_S)
    version = None if av is None else tuple((av.flight_sw_version >> s) & 0xFF for s in (24, 16, 8))
    params = {rule.name: link.read_param(rule.name) for rule in link.dialect.rules}
    geofence = read_geofence(lc.autopilot, link.read_param) or {}
    options = link.dialect.kill_options
    kill_switches = read_switches(options, link.read_param) if options else None
    timesync = probe.timesync()
    _, prearm_fail = link.commands.prearm_report()
    left_behind = tuple((param_journal.describe(record),
                         {name: link.read_param(name) for name, _, _ in record["changes"]})
                        for _, record in param_journal.left_behind(lc.system_id, lc.connection))
    remaining = t0 + window_s - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)
    t1 = time.monotonic()
    rates = {name: probe.rate_hz(name, t0, t1) for name in
             ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION")}
    hb = probe.last("HEARTBEAT")
    ss = probe.last("SYS_STATUS")
    st = link.vehicle_status()
    return Facts(
        who, lc.heartbeat_timeout, heartbeat_s, lc.autopilot,
        autopilot=None if hb is None else hb.autopilot, version=version,
        rules=tuple(link.dialect.rules), params=params, configure=link.params.configures(),
        configure_setting=lc.configure_autopilot, geofence=geofence, window_s=t1 - t0, rates=rates,
        dt=cfg.planner.dt, telemetry_timeout=lc.telemetry_timeout,
        sys_status=None if ss is None else (ss.onboard_control_sensors_present,
                                            ss.onboard_control_sensors_enabled,
                                            ss.onboard_control_sensors_health),
        battery=None if ss is None else _battery(ss),
        battery_min_pct=100.0 * cfg.safety.min_battery_start,
        armed=st.armed, mode=link.dialect.mode_name(st.custom_mode), landed_state=st.landed_state,
        crash=link.crash_report(), signing=probe.signing(), timesync=timesync,
        prearm_fail=tuple(prearm_fail), left_behind=left_behind, kill_switches=kill_switches)


def _battery(ss) -> tuple:
    """SYS_STATUS's battery: (volts or None, remaining % or None); UINT16_MAX / 0 V / -1 = unknown."""
    mv, pct = ss.voltage_battery, ss.battery_remaining
    volts = mv / 1000.0 if 0 < mv < 0xFFFF else None
    return volts, (float(pct) if pct >= 0 else None)


def require_ready(link, cfg, report=None) -> Facts:
    """`twdrone run` before arming: the check; VehicleRefused naming every FAIL, in the words
    `twdrone check` prints. report(line) gets each WARN line (None: not told). Returns the facts
    gathered, so that the loop need not ask the vehicle again (its geofence parameters)."""
    facts = gather(link, cfg, request_rates=False)   # the loop has asked for them
    items = evaluate(facts)
    if report is not None:
        for item in items:
            if item.level == WARN:
                report(item.line())
    bad = problems(items)
    if bad:
        raise VehicleRefused(f"refusing to arm {facts.who}: {verdict(items)}: "
                             + "; ".join(f"{i.what}: {i.text}" for i in bad))
    return facts
