"""While the pilot has the vehicle (link.on_takeover = "wait"): has it been handed back, and is
the way from where the vehicle is to the goal ready to fly?

A HEARTBEAT received after the takeover that says armed in the companion's mode is a hand-back
(decisions.handed_back); the reference to the goal is then built (off the control thread in real
time, the standby setpoint streaming meanwhile). A build that fails leaves the run yielded and
says so (STATUSTEXT); the next cycle looks again.
"""
from __future__ import annotations

import logging

from ..evidence.record import vec
from ..errors import TwdroneError
from . import arming, decisions, phases
from .phases import Phase

log = logging.getLogger(__name__)


class HandBack:
    def __init__(self, goals, planner, link, lockstep: bool):
        self.goals, self.planner, self.link, self.lockstep = goals, planner, link, lockstep
        self._pending = None   # (start, future) of the reference being built

    def poll(self, phase, status, problem, x):
        """(the phase now, (start, reference) when the companion may fly again, else None)."""
        if phase.phase is Phase.YIELDED:
            if problem or not decisions.handed_back(status, phase.yielded_heartbeats):
                return phase, None
            start = vec(x[0:3])
            self._pending = (start, self.goals.build_to_goal(start, self.planner.obstacles,
                                                             self.planner.fence))
            phase = phases.handed_back(phase)
        start, future = self._pending
        if problem or not (self.lockstep or future.done()):
            return phase, None
        self._pending = None
        try:
            reference = future.result()
        except Exception as exc:  # noqa: BLE001 - stays yielded, and says so
            self.link.send_statustext(f"resume failed: {type(exc).__name__}", warning=True)
            return phases.resume_failed(phase), None
        return phase, (start, reference)

    def cycle(self, loop, step, sample, problem, status, t_wall, deadline, res):
        """A cycle while yielded ("wait"): the standby setpoint (the safe action's: it keeps the
        offboard signal live, which PX4 wants before a switch back, and the autopilot ignores it
        in any other mode) until handed back and the way to the goal is ready (handback.py);
        then the planner starts afresh on it."""
        loop.phase, ready = self.poll(loop.phase, status, problem, sample.x)
        if ready is not None:   # the parameters were put back at the takeover: set them again
            try:
                arming.prepare_autopilot(loop.link)
            except TwdroneError as exc:
                loop.phase = phases.resume_failed(loop.phase)
                loop.link.send_statustext(f"resume refused: {exc}", warning=True)
                log.info("twdrone: resume refused: %s", exc)
                ready = None
        if ready is None:
            return loop.safe_cycle(step, sample, decisions.YIELDED, t_wall)
        event = loop.event(res, "resume", f"handed back: mode {loop.mode_name(status.custom_mode)}",
                            t_wall, status)
        loop.cycle.restart()   # a fresh plan: nothing of the plan before the takeover
        loop.escalation.reset()
        loop.phase = phases.resumed(loop.phase, status.heartbeats)
        res.stopped_by = "duration"
        record = loop.plan_cycle(step, sample, t_wall, deadline, resume=ready)
        record.event = event
        return record
