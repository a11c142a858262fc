"""Goals at run time (docs/goals.md): the goal requests a GCS sends, decided on the planned cycle
after they arrive (decisions.judge_goal), and an accepted goal's reference built off the control
thread (the guide's search can take a few hundred ms) and handed to the planner once ready."""
from __future__ import annotations

import concurrent.futures

import numpy as np

from ..evidence.record import GoalDecision, ReferenceChange, vec
from . import decisions
from . import goals as run_goals


class RunTimeGoals:
    """goal: the goal flown; wanted: the last one accepted (its reference may still be building)."""

    def __init__(self, cfg, link, lockstep: bool, on_leg=None):
        self.cfg, self.link, self.lockstep = cfg, link, lockstep
        self.on_leg = on_leg         # on_leg(why) as a goal takes effect (log.segment_on_goal)
        self.legs = 0                # goals given at run time that took effect
        self.goal = np.asarray(cfg.scenario.goal, dtype=float)
        self.wanted = self.goal
        self._building = None      # (start, goal, future, request) of a reference being built
                                   # (request None: the way home, go_home)
        self.builder = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="goal-reference")
        self.references_failed = 0   # accepted goals whose reference could not be built (then refused)
        self.home = None             # the start, once safety.battery_return sent the vehicle back
        self.home_refused = None     # why the reference back to the start could not be built
        self.closed = None           # why every goal is refused now (the run is ending), or None
        self.superseded = 0          # accepted goals dropped before they took effect

    def build_to_goal(self, start, obstacles, fence=None):
        """The future reference from start to the goal flown (a hand-back from the pilot)."""
        return self.builder.submit(run_goals.reference_to, list(self.goal), start, 0.0, self.cfg,
                                   obstacles, fence)

    def go_home(self, home, x, obstacles):
        """safety.battery_return: the start becomes the goal, its reference built from the
        planned-from position x as an accepted goal's is (handed over by take()); from now on
        goals from a GCS are refused."""
        self.home = self.wanted = np.asarray(home, dtype=float)
        start = vec(x[0:3])
        self._supersede("the battery return goes first")
        self._building = (start, vec(home), self.builder.submit(
            run_goals.reference_to, vec(home), start, 0.0, self.cfg, obstacles), None)

    def end_of_run(self, why: str):
        """From now on every goal is refused (the run is ending); a build under way is dropped."""
        self.closed = why
        self._supersede(why)

    def _supersede(self, why: str):
        """Drop the reference being built, if any: its build is cancelled where it has not begun
        (only the newest goal is built: a flood of goals cannot queue ahead of the way home),
        and the GCS is told the goal it was for will never be flown."""
        if self._building is None:
            return
        _, goal, future, req = self._building
        self._building = None
        future.cancel()
        if req is not None:
            self.superseded += 1
            self.link.send_statustext(f"goal {','.join(f'{c:.2f}' for c in goal)} superseded: "
                                      f"{why}", warning=True)

    def close(self):
        self.builder.shutdown(wait=False, cancel_futures=True)

    def take(self, x, t_plan, planner):
        """Decide on the goal requests that arrived since the last planned cycle (a refusal is
        answered at once; the same goal again, a GCS streaming it, changes nothing), and hand the
        planner an accepted goal's reference once it is built: off this thread in real time (the
        guide's search takes up to a few hundred ms), at once in lockstep. Returns the record's
        (goals, reference_change), each None when there is nothing to say."""
        handled = []
        for req in self.link.take_goal_requests():
            verdict = decisions.judge_goal(req, self.wanted, self.cfg, planner.obstacles,
                                           planner.fence)
            if verdict is None:
                continue
            if verdict.accepted and self.home is not None:
                verdict = decisions.GoalVerdict(False, "returning: low battery")
            if verdict.accepted and self.closed is not None:
                verdict = decisions.GoalVerdict(False, self.closed)
            handled.append(GoalDecision(goal=list(req.goal), source=list(req.source),
                                        t_wall=req.t_wall, accepted=verdict.accepted,
                                        reason=verdict.reason))
            if verdict.accepted:
                self.wanted = np.asarray(req.goal, dtype=float)
                start = vec(x[0:3])
                self._supersede("a newer goal")
                self._building = (start, list(req.goal), self.builder.submit(
                    run_goals.reference_to, req.goal, start, 0.0, self.cfg, planner.obstacles,
                    planner.fence),
                    req)
                self.link.send_statustext(f"goal {','.join(f'{c:.2f}' for c in req.goal)} accepted")
            else:
                self.link.send_statustext(f"goal refused: {verdict.reason}", warning=True)
        change = None
        if self._building is not None and (self.lockstep or self._building[2].done()):
            start, goal, future, req = self._building
            self._building = None
            try:
                reference = future.result()
            except Exception as exc:  # noqa: BLE001 - the old goal stays in force
                if req is None:   # the way home: the loop lands instead
                    self.home_refused = f"{type(exc).__name__}: {exc}"
                    return handled or None, None
                self.link.send_statustext(f"goal refused: {type(exc).__name__}", warning=True)
                self.references_failed += 1
                self.wanted = self.goal
                return handled or None, None
            why = run_goals.unplannable(reference)
            if why is not None and req is None:   # no path home: the loop lands instead
                self.home_refused = why
                return handled or None, None
            if why is not None:   # no path: refused now, the current reference flies on
                handled.append(GoalDecision(goal=list(req.goal), source=list(req.source),
                                            t_wall=req.t_wall, accepted=False, reason=why))
                self.link.send_statustext(f"goal refused: {why}", warning=True)
                self.wanted = self.goal
                return handled, None
            planner.set_reference(reference.start_at(t_plan))
            self.goal = np.asarray(goal, dtype=float)
            self.link.set_reported_goal(self.goal)
            change = ReferenceChange(start=start, goal=goal, t0=t_plan)
            if req is not None:   # a new leg (the way home is the same leg's end)
                self.legs += 1
                if self.on_leg is not None:   # before this cycle's record is logged: it starts the segment
                    self.on_leg(f"goal {','.join(f'{c:.2f}' for c in goal)}")
        return handled or None, change
