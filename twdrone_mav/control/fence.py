"""The fence in force and what a breach does (docs/design.md 4, [safety]).

Before arming, the companion's own fence (safety.fence, safety.ceiling) is tightened by the
autopilot's where its geofence parameters are set (> 0): PX4's GF_MAX_HOR_DIST, a horizontal
circle of that radius around home (where the vehicle stands before arming), and GF_MAX_VER_DIST,
a ceiling that far above home; both kinds of limit stay in force (the ceiling: the lower). A
position outside the fence by more than BREACH_TOLERANCE_M, or above the ceiling, is a breach
(decisions.fence_breach): safety.fence_breach = "land" ends the run (land and disarm, as the
escalations do), "hold" flies a reference to the ground below where the vehicle is (on the
ground: it stops; in the air: straight down), the fence's cost drawing the plan back inside.
"""
from __future__ import annotations

import logging
import math

from ..model.fence import Fence
from . import goals as run_goals

log = logging.getLogger(__name__)

# the geofence parameters read per autopilot (link.autopilot); ArduPilot's FENCE_* are not read
GEOFENCE_PARAMS = {"px4": ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"),
                   "sitl": ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST")}


def read_geofence(autopilot: str, read_param) -> dict | None:
    """{name: value, None when unreadable} of the autopilot's geofence parameters
    (GEOFENCE_PARAMS); None for an autopilot whose are not read."""
    names = GEOFENCE_PARAMS.get(autopilot)
    return None if names is None else {name: read_param(name) for name in names}


def with_autopilot(fence: Fence, autopilot: str, read_param, home) -> tuple[Fence, list[str]]:
    """(fence tightened by the autopilot's geofence parameters, notes in words: what was read
    and what could not be). read_param(name) -> value or None; home: the vehicle's position
    (world, z up) before arming."""
    read = read_geofence(autopilot, read_param)
    if read is None:
        return fence, [f"the {autopilot} geofence parameters are not read (only PX4's)"]
    horizontal, vertical = GEOFENCE_PARAMS[autopilot]
    notes = []
    values = {}
    for name, value in read.items():
        if value is None:
            notes.append(f"{name} could not be read: the autopilot's fence is not known")
        elif value > 0:
            values[name] = float(value)
    if horizontal in values:
        r = values[horizontal]
        fence = fence.tightened(circle=(float(home[0]), float(home[1]), r),
                                source=f"{horizontal} = {r:g} m around home")
    if vertical in values:
        ceiling = float(home[2]) + values[vertical]
        if ceiling < fence.ceiling:
            fence = fence.tightened(ceiling=ceiling, source=f"{vertical} = {values[vertical]:g} m")
        else:
            notes.append(f"{vertical} = {values[vertical]:g} m: above safety.ceiling")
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
