"""After the last cycle: how the run ended, in words, and what is done with the vehicle.

Whatever ended the cycles (the duration, a stop, a lost link, a battery land, a takeover), the
loop comes here once (loop.py `CompanionLoop._run`'s finally), after the companion's own set-down
where there was one (set_down.py, whose spot rule is here): the goal builder and the torque thread
are stopped, the battery's end reading is taken, the vehicle is landed and disarmed
(link.land_and_disarm) unless the pilot has it (a vehicle someone else took is never landed), the
autopilot's parameters are put back, and a crash the companion can see is said.
"""
from __future__ import annotations

import logging
import math
import sys

import numpy as np

from ..model.obstacles import clearances
from . import phases

log = logging.getLogger(__name__)

STOPPED = "stopped"
RETURNING = "duration (on the way back to the start: low battery)"


def cycles_of(duration: float, dt: float) -> int:
    """The cycles a run's duration allows (math.inf: until something else ends it)."""
    return int(round(duration / dt)) if math.isfinite(duration) else sys.maxsize


def stop_reason(stopped_by: str, stop_asked: bool, going_home: bool) -> str:
    """stopped_by once the cycles are over: a stop() (Ctrl-C) that ended a run still "duration"
    says so; a run whose duration ended on its way back for a low battery says that."""
    if stop_asked and stopped_by == "duration":
        return STOPPED
    if going_home and stopped_by == "duration":
        return RETURNING
    return stopped_by


def finish(loop, res, att_thread) -> None:
    """The run's end, in order: nothing more is planned or built, the torque thread is joined,
    the battery's last reading is kept, then the vehicle is landed and disarmed where the run
    asks for it and nobody else holds it."""
    loop.stop()
    if (pauses := loop.heap.thaw()) is not None and res.realtime is not None:
        res.realtime["gc"] = pauses   # the collector's pauses during the cycles (heap.py)
    loop.goals.close()
    loop.cycle.sensing.close()
    res.references_failed = loop.goals.references_failed
    if att_thread is not None:
        att_thread.join(timeout=1.0)
        if res.realtime is not None:   # how late the states the torque acted on were
            res.realtime["torque_state_age_ms"] = loop.output.age_summary()
    res.yielded = phases.left_yielded(loop.phase)
    res.sensing = loop.cycle.sensing.summary()
    loop.battery.add(loop.link.refresh_battery(), loop.t_last)   # the run's end reading
    res.battery = loop.battery.summary()
    if res.battery is not None:
        res.battery.update(loop.levels.summary())
    if loop.land_at_end and not res.yielded:   # never land a vehicle the pilot holds
        res.stop_report = loop.link.land_and_disarm()
    restore_parameters(loop.link, res)
    watch = loop.cfg.safety.end_watch
    if not loop.lockstep and watch > 0:   # lockstep: nothing moves once the cycles stop
        res.at_rest = loop.link.watch_until_at_rest(watch)
        if not res.at_rest["at_rest"]:
            text = (f"twdrone: the vehicle was not at rest {res.at_rest['waited_s']:g} s after "
                    f"the run (safety.end_watch): how it ends is not known here")
            log.warning("%s", text)
            loop.link.send_statustext(text, warning=True)
    res.crashed = crash_seen(loop.link.crash_report(), loop.link.latest_state())
    if res.crashed:
        log.info("twdrone: the vehicle crashed: %s", res.crashed)
        loop.link.send_statustext(f"twdrone: crashed: {res.crashed}", warning=True)


TIPPED_DEG = 60.0   # |roll| or |pitch| beyond this in the last telemetry: it lies on its side


def crash_seen(report: str | None, last) -> str | None:
    """Whether the vehicle crashed, from what the companion sees (it has no ground truth): the
    autopilot's own word (link.crash_report), else its last telemetry's attitude."""
    if report:
        return report
    x = None if last is None else np.asarray(last.x, dtype=float)
    if x is not None and np.all(np.isfinite(x[3:6])):
        worst = float(np.degrees(np.max(np.abs(x[4:6]))))
        if worst > TIPPED_DEG:
            return f"telemetry: tipped over (roll/pitch {worst:.0f} deg)"
    return None


def restore_parameters(link, res) -> None:
    """Every autopilot parameter the companion changed, put back and read back (once: a
    takeover restores at once, the end finds nothing left), said where a pilot reads it."""
    rows = link.restore_autopilot()
    res.params_restored = (res.params_restored or []) + rows
    for row in rows:
        if row["restored"]:
            text = f"twdrone: restored {row['name']} = {row['value']:g}"
        else:
            why = row.get("error") or f"it reads {row['read_back']}"
            text = f"twdrone: {row['name']} NOT restored to {row['value']:g}: {why}"
        log.info("%s", text)
        link.send_statustext(text, warning=not row["restored"])


# ---------------------------------------------------------------------------------- set-down
# A run that ends with the vehicle in the companion's hands and its planner and link alive
# ends on the ground, still, on a spot it chose: it flies (or drives) there with its own
# planner and waits until the vehicle is still before anyone disarms it (PX4's land detector and
# COM_DISARM_LAND wait likewise); only a dead link or planner leaves the landing to the autopilot.
SPOT_CLEARANCE = 0.15   # m of clearance from every inflated obstacle at the chosen spot
SPOT_RING_STEP = 0.1    # m between the rings searched around the vehicle
SPOT_RING_MAX = 3.0     # m: the farthest ring


def may_set_down(sets_down: bool, phase) -> bool:
    """Whether the companion itself may set the vehicle down (the one gate): the run asks for it
    (land at the end, safety.set_down) and nobody else holds the vehicle. Whether its link and
    planner still work for it is the loop's other half of the test (dead, recovered)."""
    return sets_down and not phases.left_yielded(phase)


def spot_is_clear(p, obstacles, fence=None) -> bool:
    """The CoG on the ground at p (x, y) clears every inflated obstacle by SPOT_CLEARANCE and
    lies inside the fence."""
    out = np.empty(obstacles.shape[0])
    clearances(float(p[0]), float(p[1]), 0.0, obstacles, out)
    if out.size and float(out.min()) < SPOT_CLEARANCE:
        return False
    return fence is None or not fence.active or fence.problem(np.array([p[0], p[1], 0.0]), 0.0) is None


def set_down_spot(x, obstacles, path=(), fence=None):
    """Where to set down from state x: below the vehicle if clear, else the nearest clear point
    of `path` (the reference's positions, the way it came and goes), else of rings around it;
    (x, y, 0), or None when nothing within SPOT_RING_MAX is clear."""
    here = np.asarray(x[0:2], dtype=float)
    if spot_is_clear(here, obstacles, fence):
        return np.array([here[0], here[1], 0.0])
    candidates = [np.asarray(p[0:2], dtype=float) for p in path]
    candidates = [p for p in candidates if np.linalg.norm(p - here) <= SPOT_RING_MAX]
    for radius in np.arange(SPOT_RING_STEP, SPOT_RING_MAX + 1e-9, SPOT_RING_STEP):
        n = max(8, int(2 * np.pi * radius / SPOT_RING_STEP))
        a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        candidates.extend(here + radius * np.stack([np.cos(a), np.sin(a)], axis=1))
    candidates.sort(key=lambda p: float(np.linalg.norm(p - here)))
    for p in candidates:
        if spot_is_clear(p, obstacles, fence):
            return np.array([p[0], p[1], 0.0])
    return None
