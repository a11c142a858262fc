"""Before the first cycle: compile, meet the vehicle, refuse what must not be flown, switch and arm.

In this order (loop.py `CompanionLoop._run`): the planner's kernels are compiled (and in real
time a few steps are timed: how many samples this machine scores in a cycle, said up front);
the vehicle's HEARTBEAT and first telemetry are awaited; `twdrone run` then runs the checks of
`twdrone check` (preflight.py); the battery (safety.min_battery_start) and the fence in force
(fence.py) may refuse; the autopilot's parameters are set (auto-disarm would stop a driving
vehicle); the vehicle is switched to the companion's mode and armed behind a live setpoint
stream (PX4 refuses Offboard without one). Each refusal is said (log, STATUSTEXT) and returned,
never flown around.
"""
from __future__ import annotations

import logging
import threading
import time

import numpy as np

from ..errors import LinkError, LinkTimeout
from ..evidence.record import FenceRecord
from ..planner.kernels import LANES
from . import fence as run_fence
from . import param_journal
from .budget import CALIBRATION_STEPS, calibration, calibration_text

log = logging.getLogger(__name__)

FIRST_STATE_TIMEOUT_S = 60.0  # the SITL compiles its kernels on its first step


def warm_up(planner, planner_cfg, lockstep: bool, realtime: dict | None) -> int | None:
    """Compile before arming (the vehicle's setpoint timeout is wall time). Real time: time
    CALIBRATION_STEPS steps into realtime["calibration"]; with planner.auto_k the planner's
    ceiling becomes what fits a cycle here. Returns the calibration's fit (blocks), or None."""
    if lockstep:
        planner.warmup()
        return None
    planner.warmup(CALIBRATION_STEPS)
    realtime["calibration"] = measured = calibration(planner)
    if measured is None:
        return None
    log.info("twdrone: %s", calibration_text(measured, planner_cfg.dt, planner_cfg.auto_k))
    if not planner_cfg.auto_k:
        return None
    planner.max_blocks = measured["fit_blocks"]   # K is a ceiling: at most what fits a cycle here
    measured["auto_k_samples"] = min(planner.K, measured["fit_blocks"] * LANES)
    return measured["fit_blocks"]


def first_state(link, link_cfg, lockstep: bool):
    """The vehicle's first telemetry; LinkError when there is none or it is not finite."""
    if lockstep:
        link.request_state()
    else:
        link.request_rates()
    timeout = FIRST_STATE_TIMEOUT_S if lockstep else max(2.0, link_cfg.heartbeat_timeout)
    try:
        sample = link.wait_state_after(None, timeout=timeout)
    except LinkTimeout:
        raise LinkError(f"no telemetry (ODOMETRY, or LOCAL_POSITION_NED + ATTITUDE) from system "
                        f"{link_cfg.system_id} on {link_cfg.connection} within "
                        f"{timeout:.0f} s: refusing to arm") from None
    if not sample.valid:
        raise LinkError("the vehicle's telemetry is not finite (NaN/inf): refusing to arm")
    return sample


def battery_refusal(sample, least: float) -> str | None:
    """Why the battery forbids arming (below safety.min_battery_start = least), or None."""
    if sample is None or sample.remaining is None:
        if least > 0:
            log.info("twdrone: the vehicle reports no battery charge: safety.min_battery_start "
                     "is not checked")
        return None
    if sample.remaining < least:
        return (f"battery at {100 * sample.remaining:.0f} %, below safety.min_battery_start "
                f"= {100 * least:.0f} %")
    return None


def fence_in_force(planner, cfg, link, preflight_facts, position):
    """(fence, FenceRecord or None, why the scenario cannot be flown in it or None): the
    autopilot's geofence (what the preflight read is not asked again), home where the vehicle
    stands now, set on the planner (which rebuilds the scenario's reference inside it)."""
    read = getattr(preflight_facts, "geofence", None) or {}
    fence, refused = run_fence.put_in_force(
        planner, cfg, lambda name: read[name] if name in read else link.read_param(name), position)
    record = FenceRecord(**fence.describe()) if fence.active else None
    return fence, record, refused


def refuse(link, why: str) -> str:
    """Say a refusal to arm (stderr and the GCS); the run's stopped_by."""
    log.info("twdrone: %s: refusing to arm", why)
    link.send_statustext(f"twdrone: {why}", warning=True)
    return f"refused to arm: {why}"


def watch_kill_switches(link, facts):
    """ArduCopter's RC kill switches (link/rc_kill.py), from the preflight's reads (twdrone run)
    or read now, watched in RC_CHANNELS; none found, or an RCn_OPTION unread, is said (stderr
    and the GCS), then flown with: the pilot's switch would not be seen."""
    found = link.watch_kill_switches(facts.kill_switches if facts is not None else None)
    if found is None:   # PX4: its kill switch shows in HEARTBEAT
        return
    log.info("twdrone: RC kill switch: %s", found.said())
    if not found.switches or found.unread:
        link.send_statustext(f"twdrone: RC kill switch not seen: {found.said()}", warning=True)


def prepare_autopilot(link):
    for change in link.prepare_autopilot():  # auto-disarm would stop a driving vehicle
        log.info("twdrone: autopilot parameter %s", change)


def restore_left_behind(link, sysid: int, connection: str) -> list[dict] | None:
    """What a killed companion left changed on this vehicle, put back before this run reads its
    "before" values (param_journal.py); None when nothing was left (or the link has no
    parameter protocol: an in-process fake)."""
    params = getattr(link, "params", None)
    if not hasattr(params, "set_param"):
        return None

    def say(text, warning):
        (log.warning if warning else log.info)("%s", text)
        link.send_statustext(text, warning=warning)
    return param_journal.restore_left_behind(params, sysid, say, connection) or None


def torque_thread(output, first, lockstep: bool):
    """output = "torque" in real time: the attitude thread, started (the torque stream must
    already run when offboard is asked for: the PX4 rule); None otherwise."""
    if not output.torque or lockstep:
        return None
    with output.setpoint_lock:
        output.setpoint = (0.0, np.array([first.x[3], 0.0, 0.0]))
    thread = threading.Thread(target=output.torque_loop, name="attitude", daemon=True)
    thread.start()
    return thread


def enter_offboard(link, output, cycle, first, lockstep: bool) -> float:
    """Switch to the companion's mode and arm, the idle setpoint (no thrust, level at the
    current heading) streaming before each command; returns the stamp of the last state flown on."""
    level = np.array([first.x[3], 0.0, 0.0])
    cycle.flown(np.array([0.0, *level]))
    t_last = first.t_vehicle

    def idle():
        nonlocal t_last
        _, t_last = output.fly(0.0, level, first.x, first.t_vehicle)
        if output.torque and not lockstep:
            # the torque thread streams, but start_offboard wants a setpoint sent by its
            # caller right before each command (a stalled torque thread may not have had
            # its turn yet): no torque at no thrust, the vehicle not yet armed
            link.send_torque(np.zeros(3), 0.0, int(first.t_vehicle * 1e3))

    link.start_offboard(idle, keepalive=not lockstep)
    return t_last


LISTEN_S = 1.5   # s the link has listened before arming: another companion's 1 Hz HEARTBEAT


def other_companions(link, lockstep: bool) -> list[str]:
    """Another onboard controller heard on this vehicle's network (its HEARTBEAT forwarded by
    the autopilot or a router, or setpoints it sends): one companion per vehicle, so the run is
    refused. Real time: after LISTEN_S of listening (lockstep: the bundled SITL is this run's own)."""
    opened = getattr(link, "opened_at", None)
    if opened is None:
        return []
    if not lockstep:
        time.sleep(max(0.0, opened + LISTEN_S - time.monotonic()))
    return link.other_controllers(opened)


def intruder(link, since: float | None) -> str | None:
    """Why the run must yield: another controller sends this vehicle setpoints (since: when the
    vehicle became the companion's), or None."""
    if since is None or getattr(link, "opened_at", None) is None:
        return None
    others = link.other_controllers(since, "setpoints")
    return f"another controller sends setpoints ({', '.join(others)})" if others else None


def prepare(loop, res):
    """Everything before the mode switch, in order; the first telemetry sample, or None when
    the run ends here (stopped while connecting, or refused: res.stopped_by says which)."""
    fit = warm_up(loop.planner, loop.cfg.planner, loop.lockstep, res.realtime)
    if fit is not None:
        loop.pacing.fit_blocks = fit
    link = loop.link
    link.set_reported_goal(loop.goals.goal)
    link.wait_heartbeat()
    first = first_state(link, loop.cfg.link, loop.lockstep)
    loop.first_seen(first)
    if loop.stopping():  # stopped (Ctrl-C) while connecting: never arm
        res.stopped_by = "stopped"
        return None
    # first: what a killed companion left (auto-disarm off) goes back, so that the checks see the
    # vehicle as it is, and a vehicle its failsafe landed, still armed, is disarmed by its own
    # auto-disarm (a check that refused it armed would never restore them); only records whose
    # companion is gone (param_journal: a live one's is its own) and of this connection
    lc = loop.cfg.link
    res.params_left_behind = restore_left_behind(link, lc.system_id, lc.connection)
    facts = loop.preflight(link) if loop.preflight is not None else None
    battery = link.refresh_battery()
    if battery is not None and loop.lockstep:   # a reading per cycle, not per wall second
        link.request_battery_rate(1.0 / loop.dt)
    if refused := battery_refusal(battery, loop.cfg.safety.min_battery_start):
        res.stopped_by = refuse(link, refused)
        return None
    if others := other_companions(link, loop.lockstep):
        res.stopped_by = refuse(link, f"another onboard controller is on this vehicle "
                                      f"({', '.join(others)})")
        return None
    fence, fence_record, refused = fence_in_force(loop.planner, loop.cfg, link, facts, first.x[0:3])
    loop.fence_set(fence_record)
    search = getattr(loop.planner.reference, "search", None)
    loop.guide = res.guide = search.summary() if search is not None else None
    res.fence = fence.describe() if fence.active else None
    if refused:
        res.stopped_by = refuse(link, refused)
        return None
    watch_kill_switches(link, facts)
    prepare_autopilot(link)
    if not loop.lockstep:   # compiled and checked: the collector never walks that heap again
        loop.heap.freeze()
    return first
