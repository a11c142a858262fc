"""The SITL's MAVLink side: links, message decoding, telemetry and the two time modes.

`SitlServer` owns the links (sitl/links.py: one or more `--listen` URLs with a router between
them) and one `Vehicle`, and runs the services: commands (sitl/commands.py), offboard setpoints
(sitl/setpoints.py), telemetry (sitl/telemetry.py; frames converted with twdrone_mav.model.frames
only) and parameter / mission / TIMESYNC (sitl/services.py); this module dispatches and runs the plant either in real time (paced by
time.monotonic with drift-free deadlines) or in lockstep (each setpoint advances one control
period, then one telemetry set goes out stamped with the new sim time). docs/sitl.md describes
the protocol for clients. Injected faults ([[sitl.faults]], sitl/faults.py) act in the vehicle; the
server withholds the state messages a telemetry fault freezes and sends HEARTBEAT and SYS_STATUS at
once when a fault changes what they say.
"""
from __future__ import annotations

import logging
import math
import os
import time
import traceback
from collections import Counter

from twdrone_mav.settings_loader import ConfigError

from . import ardupilot_service, links, services
from .ardupilot_log import open_log
from .ardupilot_service import ArduPilotService
from .depth_link import depth_sender
from .rangefinder import rangefinder_on
from .commands import CommandService
from .mav2 import AUTOPILOT_COMPONENT, mavlink
from .setpoints import SetpointService
from .telemetry import (BATTERY_STATUS_HZ, EXTENDED_SYS_STATE_HZ, HEARTBEAT_PERIOD, REQUESTABLE_IDS,  # noqa: F401
                        SIM_STREAMS, STREAM_IDS, SYS_STATUS_HZ, WALL_DEFAULTS, WALL_STREAMS,
                        TelemetryService, message_ids)   # (the streams: also the server's API)
from .settings import REALTIME_FAULTS
from .vehicle import Vehicle, steps_per

log = logging.getLogger(__name__)

MAX_LAG = 0.25                   # s: real time further behind than this resynchronises (counted)
MAX_WAIT = 0.05                  # s: longest sleep, so a stop request is seen promptly
MAX_MESSAGES_PER_TICK = 500
HOST_STALL_S = 0.15              # s between two reads beyond the waits asked: the SITL was not run
MAX_HANDLER_TRACEBACKS = 5


class Streams:
    """Per-message intervals (None = disabled) and next due times on one clock."""

    def __init__(self, defaults: dict[str, float]):
        self.defaults = dict(defaults)
        self.interval = dict(defaults)
        self.next_due = {name: 0.0 for name in defaults}

    def set_interval(self, name: str, interval: float | None) -> None:
        self.interval[name] = interval

    def due(self, t: float) -> list[str]:
        out = []
        for name, interval in self.interval.items():
            if interval is None or t < self.next_due[name]:
                continue
            out.append(name)
            nxt = self.next_due[name] + interval
            self.next_due[name] = nxt if nxt > t else t + interval
        return out

    def time_to_next(self, t: float) -> float:
        waits = [self.next_due[n] - t for n, i in self.interval.items() if i is not None]
        return max(0.0, min(waits)) if waits else math.inf

    def enabled(self, name: str) -> bool:
        return self.interval.get(name) is not None


def _signing_state(mav, key: bytes) -> None:
    """Sign what mav sends and reject what it parses unless signed with key (pymavlink's own
    setup, as mavutil.setup_signing does it)."""
    epoch_2015 = 1420070400
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
    mav.signing.link_id = 0
    mav.signing.timestamp = int((max(time.time(), epoch_2015) - epoch_2015) * 100_000)


class SitlServer(CommandService, SetpointService, TelemetryService, ArduPilotService):
    """One MAVLink vehicle on one or more links. `serve(should_stop)` runs until should_stop()."""

    mavlink = mavlink

    def __init__(self, cfg, listen: str | list[str] | tuple[str, ...], lockstep: bool = False,
                 key: bytes | None = None, clock=time.monotonic, log_dir=None):
        self.cfg = cfg
        realtime_only = [f.kind for f in cfg.sitl.faults if f.kind in REALTIME_FAULTS]
        if lockstep and realtime_only:   # the companion would wait for the withheld set, not go stale
            raise ConfigError(f"sitl.faults: {realtime_only[0]} needs real time (twdrone sim --realtime, "
                              "twdrone sitl without --lockstep): in lockstep the companion waits for "
                              "each telemetry set")
        self.vehicle = Vehicle(cfg)
        self.vehicle.log = open_log(cfg, self.vehicle, log_dir)   # sitl.dataflash: true -> log_dir/sitl.bin
        self.vehicle.wall_clock = clock
        if lockstep:
            self.vehicle.min_timeout = cfg.sitl.lockstep_stall_timeout
        self.lockstep = lockstep
        self.clock = clock
        self._armed_at = None   # (process CPU s, plant t) when the vehicle first armed
        self.system_id = cfg.link.system_id
        self.accept_from = cfg.sitl.accept_system_id
        self.signed = key is not None
        self._key = key
        urls = [listen] if isinstance(listen, str) else list(listen)
        specs = [links.parse_listen(u) for u in urls]   # every URL checked before any opens
        ports = []
        try:
            for spec in specs:
                ports.append(links.open_port(spec, self._new_parser))
        except Exception:
            for p in ports:
                p.close()
            raise
        self.router = links.Router(ports, (self.system_id, AUTOPILOT_COMPONENT))
        self.router.cut = lambda: self.vehicle.faults.link_cut()
        self.mav = mavlink.MAVLink(self.router, srcSystem=self.system_id, srcComponent=AUTOPILOT_COMPONENT)
        if key is not None:
            _signing_state(self.mav, key)
        self.counters = Counter()
        dt = cfg.sitl.plant_dt
        self.dt = dt
        self.attitude_steps = steps_per(cfg.planner.dt, dt)
        self.torque_steps = steps_per(1.0 / cfg.link.torque_rate_hz, dt)
        tel = 1.0 / cfg.sitl.telemetry_hz
        if self.vehicle.ap is None:   # PX4
            self.sim_names, self.lockstep_always = SIM_STREAMS, ()
            self.sim_streams = Streams({name: 1.0 / EXTENDED_SYS_STATE_HZ if name == "EXTENDED_SYS_STATE"
                                        else tel for name in SIM_STREAMS})
            self.wall_streams = Streams(WALL_DEFAULTS)
            self.stream_ids, self.requestable = STREAM_IDS, REQUESTABLE_IDS
        else:                         # ArduCopter's stream groups (SR0_*), sitl/ardupilot_service.py
            sim, wall = ardupilot_service.stream_defaults(cfg)
            self.sim_names, self.lockstep_always = ardupilot_service.SIM_STREAMS, ardupilot_service.LOCKSTEP_ALWAYS
            self.sim_streams, self.wall_streams = Streams(sim), Streams(wall)
            self.stream_ids = message_ids(ardupilot_service.SIM_STREAMS + ardupilot_service.WALL_STREAMS)
            self.requestable = {**self.stream_ids, **message_ids(("HEARTBEAT", "AUTOPILOT_VERSION"))}
        self._prearm_failing, self._prearm_said = False, -math.inf
        self.ring = None   # [sitl.range_ring] (sitl/sensors.py), on its own clock of vehicle time
        if cfg.sitl.range_ring.enabled:
            from .sensors import RangeRing
            self.ring = RangeRing(cfg.sitl.range_ring, cfg.vehicle, cfg.sitl.seed)
        self.depth = depth_sender(cfg, self.counters)   # [sitl.depth_camera] over UDP, or None
        self.rangefinder = rangefinder_on(cfg)   # [sitl.rangefinder] as DISTANCE_SENSOR, or None
        if self.vehicle.battery is None:   # sitl.battery.enabled = false: no BATTERY_STATUS
            self.wall_streams.set_interval("BATTERY_STATUS", None)
        self._next_heartbeat = 0.0
        self.heartbeat_period = HEARTBEAT_PERIOD   # PX4: 1 Hz unless SET_MESSAGE_INTERVAL says
        self._pacer = None  # (wall t0, plant steps at t0) while real time runs
        self._stall_mark = None   # wall time of the last stall check; None: not served
        self._asked_wait = 0.0    # s of waiting asked for since then
        self._tracebacks = 0
        self._status_id = 0

    def _new_parser(self):
        mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=AUTOPILOT_COMPONENT)
        mav.robust_parsing = True
        if self._key is not None:
            _signing_state(mav, self._key)
        return mav

    @property
    def ports(self):
        return self.router.ports

    @property
    def conn(self):
        """The first link (tests read its socket: `server.conn.port.getsockname()`)."""
        return self.router.ports[0]

    # -- the loop ----------------------------------------------------------------------------
    @property
    def realtime(self) -> bool:
        """Real time unless lockstep; lockstep runs in real time while the autopilot itself flies
        (armed in Hold, Takeoff, Land, Return: nobody streams setpoints then)."""
        v = self.vehicle
        return not self.lockstep or (v.armed and (v.mode.is_auto or (v.ap is not None and v.ap.timed_out)))

    def serve(self, should_stop, on_tick=None) -> None:
        self._stall_mark = self.clock()   # stalls are watched while it serves
        while not should_stop():
            self.tick(self.clock())
            if on_tick is not None:
                on_tick(self)
            self._asked_wait += self._wait()

    def _watch_stalls(self, now: float) -> None:
        """Before the commands and the failsafe's check (serve() only: a test's clock may jump):
        wall time since the last check beyond the waits the SITL asked for is time in which it
        did not read its links: its host stalled it (as a VM's host does to a guest), other work
        had its cores, or its own catch-up took that long. A real autopilot runs on its own
        hardware and reads all the time: it saw the companion's setpoints meanwhile (those that
        come now were sent then). So such time does not count towards the setpoint timeout: on a
        host the companion shares, stalled with it, the SITL would land a vehicle whose
        companion is alive. Counted (truth counters host_stalls, host_stall_ms) and logged as a
        warning (stderr). (Thread CPU time is not subtracted: a host's steal may be charged as CPU.)"""
        lost = now - self._stall_mark - self._asked_wait
        self._stall_mark, self._asked_wait = now, 0.0
        if lost > HOST_STALL_S:
            self.counters["host_stalls"] += 1
            self.counters["host_stall_ms"] += round(1e3 * lost)
            self.vehicle.last_setpoint_wall += lost
            log.warning("sitl: did not read its links for %.2f s (a host stall): the setpoint "
                        "timeout does not count it", lost)

    def tick(self, now: float) -> None:
        """One pass: catch the plant up to `now` (real time), handle input, failsafe, periodic output."""
        if self._armed_at is None and self.vehicle.armed:
            self._armed_at = (time.process_time(), self.vehicle.plant.t)
        if self.realtime:
            self._run_realtime(now)
        else:
            if self._pacer is not None:   # back in lockstep (e.g. Offboard again): the set a
                self._send_set()          # lockstep client waits for, at the time reached
            self._pacer = None
        if self._stall_mark is not None:   # before the commands too: an arm after a stall
            self._watch_stalls(self.clock())
        self._receive()
        now = self.clock()
        if self._stall_mark is not None:
            self._watch_stalls(now)
        self._announce(self.vehicle.update(now))
        if self.vehicle.ap is not None:
            self._ap_prearm(now)
        self._send_periodic(now)

    def _run_realtime(self, now):
        plant = self.vehicle.plant
        if self._pacer is None:
            self._pacer = (now, plant.steps)
        t0, s0 = self._pacer
        due = int((now - t0) / self.dt) - (plant.steps - s0)
        if due * self.dt > MAX_LAG:
            self.counters["lag_resyncs"] += 1
            due = int(MAX_LAG / self.dt)
            self._pacer = (now, plant.steps + due)
        if due > 0:
            self._announce(self.vehicle.advance(due))
            self._send_sensors()
            for name in self.sim_streams.due(plant.t):
                self._send_stream(name)

    def _wait(self):
        now = self.clock()
        timeout = min(MAX_WAIT, max(0.0, self._next_heartbeat - now),
                      self.wall_streams.time_to_next(now))
        if self.realtime:
            timeout = min(timeout, self.sim_streams.time_to_next(self.vehicle.plant.t))
        self.router.wait(timeout)
        return timeout

    def close(self) -> None:
        for p in self.router.ports:
            p.close()
        if self.vehicle.log is not None:   # flushed: the .bin is whole
            self.vehicle.log.close()
        if self.depth is not None:
            self.depth.close()

    # -- input -------------------------------------------------------------------------------
    def _receive(self):
        for _ in range(MAX_MESSAGES_PER_TICK // 50 or 1):
            got = self.router.receive()
            if not got:
                return
            for port, msg in got:
                self._dispatch(port, msg)

    def _dispatch(self, port, msg):
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._on_bad_data(msg)
            return
        self.router.route(port, msg)
        handler = _HANDLERS.get(kind) or services.HANDLERS.get(kind)
        if handler is None:
            if kind != "HEARTBEAT":
                self.counters["ignored"] += 1
            return
        if self.accept_from and msg.get_srcSystem() != self.accept_from:
            self.counters["rejected_source"] += 1
            return
        try:
            handler(self, msg)
        except Exception:
            self.counters["handler_errors"] += 1
            if self._tracebacks < MAX_HANDLER_TRACEBACKS:
                self._tracebacks += 1
                log.warning("sitl: error handling %s:\n%s", kind, traceback.format_exc())

    def _on_bad_data(self, msg):
        if getattr(msg, "reason", "") == "Invalid signature":
            data = bytes(msg.data)
            signed = len(data) > 2 and data[0] == mavlink.PROTOCOL_MARKER_V2 and data[2] & mavlink.MAVLINK_IFLAG_SIGNED
            self.counters["bad_signature" if signed else "unsigned"] += 1
        else:
            self.counters["garbage"] += 1

    def _for_me(self, msg) -> bool:
        ok = (msg.target_system in (0, self.system_id)
              and getattr(msg, "target_component", 0) in (0, AUTOPILOT_COMPONENT))
        if not ok:
            self.counters["wrong_target"] += 1
        return ok

    def apply_param(self, name: str) -> None:
        """A PARAM_SET took effect: settings the server itself holds."""
        params = self.vehicle.params
        if self.vehicle.ap is not None:
            self._ap_apply_param(name)
        if name == "SITL_TELEM_HZ":
            for stream in SIM_STREAMS:
                if stream != "EXTENDED_SYS_STATE":
                    self.sim_streams.defaults[stream] = 1.0 / params[name]
                    self.sim_streams.set_interval(stream, 1.0 / params[name])
        elif name == "SITL_ACCEPT_SYS":
            self.accept_from = int(params[name])

    def _lockstep_advance(self, steps):
        if self.realtime:
            return
        self._announce(self.vehicle.advance(steps))
        self._send_set()

    def _send_set(self):
        """One lockstep telemetry set, stamped with the current sim time (a sensor frame due
        first: a lockstep companion has it when its set is complete)."""
        self._send_sensors()
        for name in self.sim_names:
            if self.sim_streams.enabled(name) or name in self.lockstep_always:
                self._send_stream(name)


    # -- ground truth ------------------------------------------------------------------------
    def truth(self) -> dict:
        v, p = self.vehicle, self.vehicle.plant
        counters = {**{k: 0 for k in ("garbage", "wrong_target", "nan", "invalid", "unsigned",
                                      "bad_signature", "rejected_source", "ignored",
                                      "handler_errors", "lag_resyncs", "host_stalls",
                                      "host_stall_ms", "commands")},
                    **self.counters, **v.counters, **self.router.counters}
        counters["garbage"] += sum(port.counters["garbage"] for port in self.ports)
        if self.signed:
            counters["signing_rejects"] = sum(mav.signing.reject_count
                                              for port in self.ports for mav in port.parsers())
        return {
            "t": p.t,
            # the SITL's CPU since the vehicle first armed (its compile and start-up before), and
            # the simulated time since: what it takes of a machine it shares with the companion
            "cpu_s": None if self._armed_at is None else time.process_time() - self._armed_at[0],
            "cpu_sim_s": None if self._armed_at is None else p.t - self._armed_at[1],
            "plant": self.cfg.sitl.plant,   # which physics engine this truth is from
            # the serving thread's nice (`--nice`; twdrone sim with sitl.sim_nice: the companion's)
            "nice": os.getpriority(os.PRIO_PROCESS, 0) if hasattr(os, "getpriority") else None,
            "state": [float(c) for c in p.x],
            "on_ground": bool(p.on_ground),
            "collisions": int(p.collisions),
            "min_clearance": [float(c) if math.isfinite(c) else None for c in p.min_clearance],
            "max_altitude": float(p.max_altitude),
            "flight_time": float(p.flight_time),
            "ground_time": float(p.ground_time),
            "touchdowns": int(p.touchdowns),
            "armed": bool(v.armed),
            "crashed": v.crashed or None,   # why (tipped over, diverged), None if it did not
            "mode": v.mode.name,
            # whose personality (sitl.autopilot) and its name of the mode (PX4's, or ArduCopter's)
            "autopilot": self.cfg.sitl.autopilot,
            "autopilot_mode": v.mode.px4_name if v.ap is None else v.ap.mode_name(v),
            "lockstep": self.lockstep,
            "params": dict(v.params.values),
            "counters": counters,
            "battery": None if v.battery is None else v.battery.truth(),
            "faults": v.faults.record,
            # the world's obstacles that move (sitl/world.py), where they are now
            "moving": p.motion.where(p.t) if getattr(p, "motion", None) is not None else [],
        }


_HANDLERS = {
    "COMMAND_LONG": SitlServer._on_command_long,
    "COMMAND_INT": SitlServer._on_command_int,
    "SET_MODE": SitlServer._on_set_mode,
    "SET_ATTITUDE_TARGET": SitlServer._on_attitude_target,
    "SET_POSITION_TARGET_LOCAL_NED": SitlServer._on_position_target,
    "SET_ACTUATOR_CONTROL_TARGET": SitlServer._on_actuator_target,
    "REQUEST_DATA_STREAM": SitlServer._on_request_data_stream,
}
