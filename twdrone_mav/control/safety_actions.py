"""What the loop does mid-run when safety says so: the battery's return and land
(battery_levels.py decides) and a fence breach (fence.py, safety.fence_breach). Each acts on the
loop (its goals, link and planner) and says it: an event, a STATUSTEXT, stderr.
"""
from __future__ import annotations

import logging

import numpy as np

from ..evidence.record import vec
from ..planner.reference import goal_reached
from . import goals as run_goals, phases
from .battery_levels import LAND, RETURN, battery_decision

log = logging.getLogger(__name__)


def battery_action(loop, sample, reading, record, res, t_wall) -> bool:
    """safety.battery_return / battery_land on a planned cycle (battery_levels.py); True when
    the run ends here: landing where it is, or back at the start."""
    home = loop.goals.home
    back = home is not None and np.array_equal(loop.goals.goal, home) \
        and goal_reached(sample.x, home)[0]
    level = None if back else loop.levels.update(reading, sample.t_vehicle)
    action, text, charge = battery_decision(level, loop.goals.home_refused, back, reading)
    if action == RETURN:
        record.event = loop.event(res, "battery_return", text, t_wall)
        loop.link.send_statustext(f"twdrone: {text}", warning=True)
        loop.goals.go_home(loop.home, record.state.vector(), loop.planner.obstacles)
        return False
    if action is None:
        return False
    res.stopped_by = text
    if action == LAND:
        record.event = loop.event(res, "battery_land", text, t_wall)
        loop.link.send_statustext(f"twdrone: {charge}: landing", warning=True)
    return True


def fence_breach(loop, step, sample, why, t_wall, deadline, res):
    """(record, ends the run) of a breach: safety.fence_breach "land" ends the run (land and
    disarm); "hold" plans on to the ground below where the vehicle is (a reference change,
    replayed)."""
    loop.phase = phases.breach_acted_on(loop.phase)
    action = loop.cfg.safety.fence_breach
    res.stopped_by = f"fence breach: {why}: {action}"
    loop.link.send_statustext(f"fence breach: {why}: {action}", warning=True)
    log.info("twdrone: %s", res.stopped_by)
    if action == "land":
        record = loop.safe_cycle(step, sample, "fence breach", t_wall)
    else:
        start = vec(sample.x[0:3])
        loop.goals.goal = loop.goals.wanted = np.array([start[0], start[1], 0.0])
        loop.link.set_reported_goal(loop.goals.goal)
        reference = run_goals.reference_to(list(loop.goals.goal), start, 0.0, loop.cfg,
                                           loop.planner.obstacles, loop.planner.fence)
        record = loop.plan_cycle(step, sample, t_wall, deadline, resume=(start, reference))
    record.event = loop.event(res, "fence_breach", res.stopped_by, t_wall)
    return record, action == "land"
