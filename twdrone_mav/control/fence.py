"""The fence in force and what a breach does (docs/design.md 4, [safety]).

Before arming, the companion's own fence (safety.fence, safety.ceiling) is tightened by the
autopilot's where its geofence parameters are set: a horizontal circle around home (where the
vehicle stands before arming) and a ceiling above home; both kinds of limit stay in force (the
ceiling: the lower). PX4: GF_MAX_HOR_DIST (the circle's radius, > 0) and GF_MAX_VER_DIST (the
ceiling, > 0). ArduCopter: with FENCE_ENABLE set, FENCE_TYPE's circle (2) is FENCE_RADIUS and its
maximum altitude (1) FENCE_ALT_MAX; its polygon (4, points uploaded with the mission protocol) and
minimum altitude (8) are not read, and said so. A position outside the fence by more than
BREACH_TOLERANCE_M, or above the ceiling, is a breach (decisions.fence_breach):
safety.fence_breach = "land" ends the run (land and disarm, as the escalations do), "hold" flies
a reference to the ground below where the vehicle is (on the ground: it stops; in the air:
straight down), the fence's cost drawing the plan back inside.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from ..model.fence import Fence
from . import goals as run_goals

log = logging.getLogger(__name__)

# the geofence parameters read per autopilot (link.autopilot)
GEOFENCE_PARAMS = {"px4": ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"),
                   "sitl": ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"),
                   "ardupilot": ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_RADIUS", "FENCE_ALT_MAX")}
# ArduPilot's FENCE_TYPE bits (AC_Fence: AC_FENCE_TYPE_*)
TYPE_ALT_MAX, TYPE_CIRCLE, TYPE_POLYGON, TYPE_ALT_MIN = 1, 2, 4, 8


@dataclass(frozen=True)
class Limits:
    """The autopilot's geofence as its parameters say it: what the companion takes, in words."""
    radius: tuple[str, float] | None = None   # (parameter, m around home)
    height: tuple[str, float] | None = None   # (parameter, m above home)
    said: tuple[str, ...] = ()                # what was read, in words (twdrone check's line)
    unread: tuple[str, ...] = ()              # parameters that could not be read
    not_taken: tuple[str, ...] = ()           # limits in force on the autopilot, not read here


def read_geofence(autopilot: str, read_param) -> dict | None:
    """{name: value, None when unreadable} of the autopilot's geofence parameters
    (GEOFENCE_PARAMS); None for an autopilot whose are not read."""
    names = GEOFENCE_PARAMS.get(autopilot)
    return None if names is None else {name: read_param(name) for name in names}


def limits(autopilot: str, read: dict) -> Limits | None:
    """What the geofence parameters read (read_geofence's dict) put in force; None for an
    autopilot whose are not read."""
    reader = _LIMITS_READERS.get(autopilot)
    return None if reader is None else reader(read)


def _px4_limits(read: dict) -> Limits:
    """PX4's Geofence: GF_MAX_HOR_DIST's circle and GF_MAX_VER_DIST's ceiling, each off at <= 0."""
    horizontal, vertical = GEOFENCE_PARAMS["px4"]
    r, h = read.get(horizontal), read.get(vertical)
    said = [f"{n} = {v:g} m {where}" if v > 0 else f"{n} = {v:g} (off)"
            for n, v, where in ((horizontal, r, "around home"), (vertical, h, "above home")) if v is not None]
    return Limits(radius=(horizontal, float(r)) if r is not None and r > 0 else None,
                  height=(vertical, float(h)) if h is not None and h > 0 else None, said=tuple(said),
                  unread=tuple(n for n, v in ((horizontal, r), (vertical, h)) if v is None))


def _ardupilot_limits(read: dict) -> Limits:
    """AC_Fence: nothing unless FENCE_ENABLE; then FENCE_TYPE's circle and maximum altitude."""
    enable = read.get("FENCE_ENABLE")
    if enable is None:
        return Limits(unread=("FENCE_ENABLE",))
    if not enable:
        return Limits(said=("FENCE_ENABLE = 0 (off)",))
    kind = read.get("FENCE_TYPE")
    if kind is None:
        return Limits(unread=("FENCE_TYPE",))
    kind = int(kind)
    needed = [n for bit, n in ((TYPE_CIRCLE, "FENCE_RADIUS"), (TYPE_ALT_MAX, "FENCE_ALT_MAX"))
              if kind & bit and read.get(n) is None]
    if needed:
        return Limits(unread=tuple(needed))
    said = [f"FENCE_ENABLE = {enable:g}, FENCE_TYPE = {kind}"]
    radius = height = None
    if kind & TYPE_CIRCLE and read["FENCE_RADIUS"] > 0:
        radius = ("FENCE_RADIUS", float(read["FENCE_RADIUS"]))
        said.append(f"FENCE_RADIUS = {radius[1]:g} m around home")
    if kind & TYPE_ALT_MAX and read["FENCE_ALT_MAX"] > 0:
        height = ("FENCE_ALT_MAX", float(read["FENCE_ALT_MAX"]))
        said.append(f"FENCE_ALT_MAX = {height[1]:g} m above home")
    not_taken = tuple(what for bit, what in (
        (TYPE_POLYGON, "its polygon (FENCE_TYPE 4: the points are not read)"),
        (TYPE_ALT_MIN, "its minimum altitude (FENCE_TYPE 8, FENCE_ALT_MIN: not read)")) if kind & bit)
    return Limits(radius=radius, height=height, said=tuple(said), not_taken=not_taken)


# how each autopilot's geofence parameters read (the keys of GEOFENCE_PARAMS)
_LIMITS_READERS = {"px4": _px4_limits, "sitl": _px4_limits, "ardupilot": _ardupilot_limits}


def with_autopilot(fence: Fence, autopilot: str, read_param, home) -> tuple[Fence, list[str]]:
    """(fence tightened by the autopilot's geofence parameters, notes in words: what was read
    and what could not be). read_param(name) -> value or None; home: the vehicle's position
    (world, z up) before arming."""
    read = read_geofence(autopilot, read_param)
    if read is None:
        return fence, [f"the {autopilot} geofence parameters are not read"]
    lim = limits(autopilot, read)
    notes = [f"{name} could not be read: the autopilot's fence is not known" for name in lim.unread]
    notes += [f"the autopilot's fence has {what}: keep it wider than the companion's"
              for what in lim.not_taken]
    if lim.radius is not None:
        name, r = lim.radius
        fence = fence.tightened(circle=(float(home[0]), float(home[1]), r),
                                source=f"{name} = {r:g} m around home")
    if lim.height is not None:
        name, h = lim.height
        ceiling = float(home[2]) + h
        if ceiling < fence.ceiling:
            fence = fence.tightened(ceiling=ceiling, source=f"{name} = {h:g} m")
        else:
            notes.append(f"{name} = {h:g} m: above safety.ceiling")
    return fence, notes


def put_in_force(planner, cfg, read_param, home) -> tuple[Fence, str | None]:
    """Before arming: the planner's fence tightened by the autopilot's (its scenario reference
    rebuilt inside it where that changed it), logged (the CLI prints it on stderr); returns (the
    fence in force, why the scenario cannot be flown in it or None)."""
    fence, notes = with_autopilot(planner.fence, cfg.link.autopilot, read_param, home)
    for note in notes:
        log.info("twdrone: fence: %s", note)
    if fence != planner.fence:   # the autopilot's limits: the guide searches inside them
        planner.set_fence(fence)
    if fence.active:
        log.info("twdrone: fence in force: %s", describe(fence))
    sc = cfg.scenario
    if why := outside_problem(fence, sc.start, sc.goal):
        return fence, why
    if why := run_goals.unplannable(planner.reference):
        return fence, f"no path inside the fence ({why})"
    return fence, None


def outside_problem(fence: Fence, start, goal) -> str | None:
    """Why the scenario cannot be flown inside the fence in force (the autopilot's limits may
    exclude what the config check passed), or None."""
    if not fence.active:
        return None
    if fence.clearance(start)[0] < 0.0:
        return f"the start {list(map(float, start))} lies outside the fence ({describe(fence)})"
    if fence.clearance(goal)[0] < fence.margin:
        return f"scenario.goal {list(map(float, goal))} lies outside the fence ({describe(fence)})"
    return None


def describe(fence: Fence) -> str:
    """The fence in force in words (stderr, STATUSTEXT-free): its sources."""
    if not fence.active:
        return "no fence"
    ceiling = f", ceiling {fence.ceiling:g} m" if math.isfinite(fence.ceiling) else ""
    return "; ".join(fence.sources) + ceiling + f", margin {fence.margin:g} m"
