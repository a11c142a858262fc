"""The end of a run in the companion's hands: set the vehicle down, still, on a clear spot.

When the cycles end (the duration, a stop, a battery land, a fence breach "land", back at the
start) with the vehicle the companion's and its link and planner working, the companion does not
hand the landing to the autopilot (MAV_CMD_NAV_LAND where the vehicle is: onto the obstacle
below, with nothing to brake a rolling vehicle). It chooses a spot (ending.set_down_spot: below
the vehicle if clear, else the nearest clear point of the way it flies, else of rings around
it), plans to it on the ground with its own planner (a reference change of purpose "set down",
logged and replayed; the run's goal stays what it was), and keeps cycling until the vehicle is
still: planned to the spot until it has arrived (wheels down and slow, for a dwell; stopped
farther than SPOT_REACHED_M off, it rests there if that is clear, else flies to the nearest
clear spot from there, SPOT_CHOICES flights at most), then at rest (no thrust, level at its
heading: the planner's small attitude corrections would keep it rocking) until
model.settle.still says its attitude rates have settled too. Then the run ends, and
ending.finish disarms it (the vehicle reports ON_GROUND by then). Given up after
safety.set_down_timeout, on a second stop, or when bad telemetry ends it: the autopilot lands
it, and the summary's `set_down` says why.
"""
from __future__ import annotations

import logging
import time

import numpy as np

from ..evidence.record import vec
from ..model.settle import Settle, still
from . import ending, goals as run_goals, phases

log = logging.getLogger(__name__)

PATH_SAMPLES = 80    # points of the reference's path searched for a clear spot ...
PATH_SPAN_S = 20.0   # ... over its first seconds (a reference holds its goal after its end)
BUILD_WAIT_S = 5.0   # the spot's reference (the guide's search) ready within this, or no set-down
#                      (the mission's plan flies on meanwhile; a search of 0.3 s took over 2 s
#                      on the 2-core VM with a sweep and CI beside it)
SPOT_REACHED_M = 0.05  # m: stopped this near its spot, it has reached it (farther, on clear
#                        ground, the spot is where it stopped: what the summary says of the spot
#                        stays within the telemetry's error of the truth)
SPOT_CHOICES = 3     # spots flown to at most (stopped short of one that is not clear: the next)


def fly(loop, res) -> None:
    """Set the vehicle down (module docstring); res.set_down says how it went."""
    sample = loop.link.latest_state()
    x = sample.x
    if not np.all(np.isfinite(x)):
        res.set_down = {"settled": False, "why": "no finite state to set down from"}
        return
    planner = loop.planner
    path = _path(planner.reference)
    spot = ending.set_down_spot(x, planner.obstacles, path, planner.fence)
    if spot is None:
        why = f"no clear spot within {ending.SPOT_RING_MAX:g} m"
        res.set_down = {"settled": False, "why": why}
        loop.link.send_statustext(f"twdrone: {why}: autopilot lands", warning=True)
        log.info("twdrone: %s: the autopilot lands it", why)
        return
    start = vec(x[0:3])
    loop.goals.end_of_run("the run is ending")   # first: no goal's build queues ahead of it
    loop.phase = phases.ending(loop.phase)
    t0 = time.monotonic()
    box = {"x": x, "cycles": 0}   # what the cycles of the set-down saw, and how many they were
    reason = res.stopped_by
    limit = int(round(loop.cfg.safety.set_down_timeout / loop.dt))
    first_spot = None

    def watch(settle, rule):
        def until(sample, status):
            on_ground = None if status is None or not status.landed_state else status.on_ground
            box["x"], box["cycles"] = sample.x, box["cycles"] + 1
            box["done"] = settle.update(rule(sample.x, on_ground), sample.t_vehicle)
            return box["done"]
        return until

    chosen = 0   # the spots chosen: each flown to, and the last maybe where it stopped
    for choice in range(1, SPOT_CHOICES + 1):
        reference, why = _reference_to(loop, res, spot, start, box)
        if choice == 1 and phases.left_yielded(loop.phase):   # the pilot took it meanwhile
            return
        if reference is None and choice == 1:   # no way there: the autopilot lands it, and says so
            res.set_down = {"spot": [float(c) for c in spot], "settled": False, "why": why,
                            "cycles": box["cycles"]}
            loop.link.send_statustext("twdrone: set-down failed: autopilot lands", warning=True)
            log.info("twdrone: set-down failed (%s): the autopilot lands it", why)
            return
        if reference is None:   # taken over meanwhile, or no way to the new spot: it stays
            spot, start = previous
            first_spot = None if spot is first_spot else first_spot
            if not phases.left_yielded(loop.phase):
                loop.link.send_statustext("twdrone: no way to the new spot: resting where it is",
                                          warning=True)
                log.info("twdrone: set-down: no way to the spot chosen again (%s)", why)
            break
        chosen += 1
        loop.next_reference = (start, reference, "set down")
        _aim(loop, spot, f"setting down at {spot[0]:.2f}, {spot[1]:.2f}", f" ({res.stopped_by})")
        # 1. planned to the spot until it has arrived (wheels down, slow, for a dwell)
        box["done"] = False
        cut = loop.run_cycles(res, max(1, limit - box["cycles"]), watch(Settle(), arrived))
        arrived_ok = box["done"] and not cut
        off = _distance(box["x"], spot)
        if not arrived_ok or off is None or off <= SPOT_REACHED_M:
            break
        # stopped on its wheels farther off (flown on by its momentum, down beyond the bar
        # with the spot behind it, out of reach there): on clear ground it rests where it is,
        # else the nearest clear spot from there is flown to, no longer one behind the bar
        here = np.array([box["x"][0], box["x"][1], 0.0])
        again = here if ending.spot_is_clear(here, planner.obstacles, planner.fence) else (
            None if choice == SPOT_CHOICES else
            ending.set_down_spot(box["x"], planner.obstacles, (), planner.fence))
        if again is None or _distance(again, spot) <= SPOT_REACHED_M:
            break
        first_spot = spot if first_spot is None else first_spot
        previous, spot, start = (spot, start), again, vec(box["x"][0:3])
        if again is here:
            chosen += 1
            _aim(loop, spot, f"stopped {off:.2f} m from the spot, on clear ground: setting "
                             "down there")
            break
        text = f"stopped {off:.2f} m from the spot, not clear there: choosing again"
        loop.link.send_statustext(f"twdrone: {text}", warning=True)
        log.info("twdrone: set-down: %s", text)
    # 2. at rest (no thrust, level) until it is still: its attitude rates settle too
    done = False
    if arrived_ok and not phases.left_yielded(loop.phase):
        loop.phase = phases.at_rest(loop.phase)
        box["done"] = False
        cut = loop.run_cycles(res, max(1, limit - box["cycles"]), watch(Settle(), still))
        done = box["done"] and not cut
    last = box["x"]
    res.set_down = {
        "spot": [float(c) for c in spot], "from": start, "chosen": chosen, "settled": bool(done),
        "time_s": round(time.monotonic() - t0, 3), "cycles": box["cycles"],
        "distance_m": _distance(last, spot)}
    if first_spot is not None:
        res.set_down["first_spot"] = [float(c) for c in first_spot]
    if not done:
        why = (res.stopped_by if res.stopped_by != reason else
               "stopped again" if loop.aborted() else
               f"not still within safety.set_down_timeout = {loop.cfg.safety.set_down_timeout:g} s")
        res.set_down["why"] = why
        loop.link.send_statustext("twdrone: set-down failed: autopilot lands", warning=True)
        log.info("twdrone: set-down failed (%s): the autopilot lands it", why)
    if not phases.left_yielded(loop.phase):
        res.stopped_by = reason   # what ended the run; the set-down's outcome is its own


ARRIVED_SPEED = 0.01   # m/s: at rest nothing brakes it, so the planner brakes it this far first


RECOVERABLE = ("telemetry_lost",)   # an end whose link may come back (a freeze; not a flapping link)
RECOVER_S = 3.0        # s the companion waits, streaming the safe action, for telemetry again
RECOVER_DWELL_S = 0.2  # fit to plan on this long, at a stretch


def recovered(loop, res) -> bool:
    """After bad telemetry ended the run: whether it came back within RECOVER_S (the safe action
    streaming meanwhile: level, a gentle descent), so that the companion can set the vehicle
    down after all; else the autopilot lands it (said in `set_down`)."""
    loop.phase = phases.ending(loop.phase)   # ending.may_set_down has said yes
    settle, box = Settle(RECOVER_DWELL_S), {"done": False}

    def fresh(sample, status):
        box["done"] = settle.update(loop.fit_to_plan(sample, status), time.monotonic())
        return box["done"]

    cut = loop.run_cycles(res, int(round(RECOVER_S / loop.dt)), fresh)
    if box["done"] and not cut and not phases.left_yielded(loop.phase):
        log.info("twdrone: telemetry is back: setting the vehicle down")
        return True
    res.set_down = {"settled": False, "why": f"{res.stopped_by}: not back within {RECOVER_S:g} s"}
    return False


def arrived(x, on_ground) -> bool:
    """On its wheels and all but stopped: what still() asks, slower, but the attitude rates (the
    planner still nudges the attitude; at rest they settle)."""
    if not np.all(np.isfinite(x)):
        return False
    rateless = np.array(x, dtype=float)
    rateless[9:12] = 0.0
    return still(rateless, on_ground) and float(np.linalg.norm(rateless[6:9])) < ARRIVED_SPEED


def _aim(loop, spot, text, why=""):
    """The spot is the goal flown to and reported (POSITION_TARGET_LOCAL_NED), and said (the
    log adds why)."""
    loop.goals.goal = loop.goals.wanted = spot
    loop.link.set_reported_goal(spot)
    loop.link.send_statustext(f"twdrone: {text}")
    log.info("twdrone: %s%s", text, why)


def _reference_to(loop, res, spot, start, box):
    """The spot's reference, built off the control thread while the mission's plan flies on
    (lockstep: built on this thread's time); (reference, None) or (None, why)."""
    build = loop.goals.builder.submit(run_goals.reference_to, list(spot), start, 0.0, loop.cfg,
                                      loop.planner.obstacles, loop.planner.fence)

    def built(sample, status):
        box["cycles"] += 1
        return build.done()

    if not loop.lockstep:
        loop.run_cycles(res, int(round(BUILD_WAIT_S / loop.dt)), built)
    if phases.left_yielded(loop.phase):
        build.cancel()
        return None, "taken over"
    try:
        return build.result(timeout=0.0 if not loop.lockstep else None), None
    except Exception as exc:  # noqa: BLE001 - said by the caller
        return None, f"no reference to the spot ({type(exc).__name__}: {exc})"


def _distance(x, spot):
    """Horizontal metres from x to the spot, None without a finite position."""
    return float(np.linalg.norm(x[0:2] - spot[0:2])) if np.all(np.isfinite(x[0:2])) else None


def _path(reference):
    """Positions of the reference flown, for the spot search (the way it came and goes)."""
    try:
        return [row[0:3] for row in reference.sample(np.linspace(0.0, PATH_SPAN_S, PATH_SAMPLES))]
    except Exception as exc:  # noqa: BLE001 - the rings are searched anyway, and that is said
        log.warning("twdrone: set-down: the path flown could not be sampled (%s: %s): searching "
                    "rings around the vehicle only", type(exc).__name__, exc)
        return []
