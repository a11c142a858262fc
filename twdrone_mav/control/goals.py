"""Goals given at run time: which to refuse, and the reference a new goal makes.

A GCS or a script sends the companion SET_POSITION_TARGET_LOCAL_NED (position fields, frame
MAV_FRAME_LOCAL_NED) addressed to its own system and component (link.system_id,
link.component_id); the link converts it to the paper's world frame (`GoalRequest`) and the loop
decides here. An accepted goal becomes a new reference (the planner's kind: guide.make_reference) from
the position the planner planned from when it came; a refused one (reason in words, short enough
for a STATUSTEXT's 50 characters) leaves the old goal in force. A goal that passes these checks
but whose guide then finds no path (`unplannable`) is refused when its build ends: a second
decision, accepted false, and the vehicle keeps flying its current reference.
"""
from __future__ import annotations

import contextlib
import logging
import math
import threading
import time

import numpy as np

from ..link.gcs import GoalRequest  # noqa: F401  (what the link receives; refusal() judges it)
from ..planner.guide import make_reference
from ..model.obstacles import clearance

log = logging.getLogger(__name__)

SLOW_SEARCH_S = 2.0   # s: a guide search running longer than this is said on stderr
UNCHANGED_M = 1e-3  # a goal this close to the current one is the same goal (a GCS streaming it)


def refusal(request: GoalRequest, cfg, obstacles, fence=None) -> str | None:
    """Why the goal is refused, or None. obstacles: the planner's packed rows (inflated + margin);
    fence: the planner's (model.fence.Fence): a goal must lie safety.fence_margin inside it."""
    if request.problem:
        return request.problem
    if not cfg.goals.accept:
        return "goals at run time are off"
    goal = np.asarray(request.goal, dtype=float)
    if not np.all(np.isfinite(goal)):
        return "not finite"
    start = np.asarray(cfg.scenario.start, dtype=float)
    if math.hypot(*(goal[:2] - start[:2])) > cfg.goals.max_distance:
        return f"over {cfg.goals.max_distance:g} m from the start"
    if not 0.0 <= goal[2] <= cfg.goals.max_altitude:
        return f"altitude not in 0..{cfg.goals.max_altitude:g} m"
    for i, row in enumerate(obstacles):
        if clearance(goal[0], goal[1], goal[2], row) < 0.0:
            return f"inside obstacle {i}"
    if fence is not None and fence.active and fence.clearance(goal)[0] < fence.margin:
        return "outside the fence"
    return None


def unplannable(reference) -> str | None:
    """Why a built reference must not be flown (its guide found no path), or None."""
    search = getattr(reference, "search", None)   # the paper's line (guide off) has none
    return None if search is None or search.found else search.reason


def is_current(request: GoalRequest, goal) -> bool:
    g = np.asarray(request.goal, dtype=float)
    return bool(np.all(np.isfinite(g)) and np.max(np.abs(g - np.asarray(goal, dtype=float))) < UNCHANGED_M)


def reference_to(goal, start, t0: float, cfg, obstacles, fence=None, sensed=None, velocity=None):
    """The reference an accepted goal makes: from start (the vehicle's position) from time t0 on,
    of the planner's kind (the guide around and over the obstacles, or the paper's line); it
    takes up to a few hundred ms (the guide's grid search), so the loop builds it off its thread.
    sensed: the sensed map's snapshot the guide reads too (planner/guide_map.py); velocity: the
    vehicle's, where it takes over in motion (reference.TrapezoidReference)."""
    with said_if_slow(goal):
        return make_reference(start, goal, cfg.scenario, cfg.planner, obstacles, t0=t0, fence=fence,
                              sensed=sensed, velocity=velocity)


@contextlib.contextmanager
def said_if_slow(goal, after_s: float = SLOW_SEARCH_S):
    """A guide search still running after after_s says so on stderr (and how long it took once
    done): a big or blocked world can take many seconds, and silence reads as a hang."""
    t0, said = time.monotonic(), threading.Event()

    def say():
        said.set()
        log.warning("twdrone: still searching for a way to goal %s after %g s",
                    ", ".join(f"{c:.2f}" for c in goal), after_s)
    timer = threading.Timer(after_s, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        if said.is_set():
            log.warning("twdrone: the search for a way to goal %s took %.1f s",
                        ", ".join(f"{c:.2f}" for c in goal), time.monotonic() - t0)
