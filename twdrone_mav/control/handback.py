"""While the pilot has the vehicle (link.on_takeover = "wait"): has it been handed back, and is
the way from where the vehicle is to the goal ready to fly?

A HEARTBEAT received after the takeover that says armed in the companion's mode is a hand-back
(decisions.handed_back); the reference to the goal is then built (off the control thread in real
time, the standby setpoint streaming meanwhile). A build that fails leaves the run yielded and
says so (STATUSTEXT); the next cycle looks again.
"""
from __future__ import annotations

from ..evidence.record import vec
from . import decisions, phases
from .phases import Phase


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
