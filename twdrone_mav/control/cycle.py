"""One control cycle, written once: the companion's loop, the in-process harness and replay all
run it, so an in-process result or a replayed log comes from the loop's own sequence.

The order is the method's and lives only here:

1. `estimate(x, t)`: the disturbance estimate learns from the interval the telemetry just closed
   (disturbance.enabled; control/disturbance.py);
2. `predicted(x, delay, dist)`: the state the command will act on, `delay` after the measured
   one, flown through the commands already sent with the planner's own model
   (decisions.predict_through);
3. `plan(x, t_plan, step, ...)`: the planner's step, then the command the vehicle gets
   (decisions.sent_input: the plan's u, or on a real-time overrun the previous plan shifted);
   it is handed to `send` at once, then joins the history the next prediction flies through and
   the estimator is told it was sent.

A cycle that does not plan (the safe action, a standby) still sends: `held(u)` keeps the history
and the estimator (invalidated: there is no interval to judge) in step with what was flown.
Pure apart from the planner and the estimator it is given: no clock, no I/O.
"""
from __future__ import annotations

import collections
from typing import Callable, NamedTuple

import numpy as np

from .decisions import HISTORY, predict_through, sent_input
from .sensing import Sensing


class Planned(NamedTuple):
    plan: object          # planner.PlanResult
    u: np.ndarray         # (4,) [f, eta_d] sent
    overrun: bool
    late: int | None      # the row of the previous plan sent instead (overrun), else None
    sensed: object = None  # the SensingRecord of the frames the map took first, else None


def no_overrun(prev_seq) -> tuple[bool, None]:
    """Lockstep and in process: a step never misses its deadline."""
    return False, None


class ControlCycle:
    """The cycle's state between cycles: the commands sent (for the latency prediction), the
    previous plan (for an overrun's shifted command) and the disturbance estimator.

    cfg: the resolved config (the prediction reads vehicle, attitude, planner and link).
    disturbance: a DisturbanceEstimator or None (disturbance.enabled = false).
    background: work that may wait (the guide's rebuild on the sensed map) runs off this thread
    (real time); else at once."""

    def __init__(self, planner, cfg, disturbance=None, background: bool = False, say=None):
        self.planner = planner
        self.cfg = cfg
        self.disturbance = disturbance
        self.history = collections.deque([np.zeros(4)], maxlen=HISTORY)   # sent, newest last
        self.prev_seq = None   # the previous plan's inputs (T, 4)
        self.unplanned = 0     # cycles sent without planning since it (held)
        # the sensed map ([sensing]; off: nothing); say(text, warning): its news as a STATUSTEXT
        self.sensing = Sensing(cfg, planner, background, say)

    def estimate(self, x, t):
        """(DisturbanceRecord, the planner's vector) from the telemetry (x, t); (None, None)
        without an estimator."""
        if self.disturbance is None:
            return None, None
        record = self.disturbance.update(x, t)
        return record, self.disturbance.vector()

    def predicted(self, x, delay: float, dist=None):
        """The state `delay` s after the measured x under the commands sent (x itself at 0)."""
        if delay == 0.0:
            return x
        return predict_through(x, self.history, delay, self.cfg, dist)

    def plan(self, x, t_plan, step, *, dist=None, deadline=None, blocks=None,
             late_of: Callable = no_overrun, send: Callable | None = None,
             flown=None, frames=(), measured=None, t_measured=None,
             logged_sensing=None) -> Planned:
        """Plan from x at t_plan, choose the command sent, send it, remember it.
        late_of(prev_seq) -> (overrun, late), called right after the step (real time: the clock
        says whether it ended after the next deadline; replay: the log says). send(u) flies it.
        flown: what the vehicle was sent when something else knows it better than this rule
        (replay: the logged command), remembered instead of u.
        frames: the range frames that came since the last plan (link RangeFrames), into the map
        first, placed with the measured state (default x) of vehicle time t_measured (frames
        older then are dropped: Sensing.update), then the guide rebuilt where the map blocks it;
        logged_sensing: a log's cycle instead (replay: its SensingRecord, or False where it has
        none), its frames inserted, its rebuild repeated."""
        if logged_sensing is not None:
            if logged_sensing is not False:
                self.sensing.insert_rows(logged_sensing.frames)
                self.sensing.insert_depth_rows(logged_sensing.depth)   # after the ring's, as live
                self.sensing.insert_distance_rows(logged_sensing.distances)   # then the rangefinders'
                self.sensing.replay(logged_sensing)
            self.sensing.track(None, t_measured)
            sensed = None
        else:
            sensed = self.sensing.update(frames, x if measured is None else measured, t_measured)
            sensed = self.sensing.replan(sensed, x, t_plan)
            sensed = self.sensing.track(sensed, t_measured)
        plan = self.planner.plan(x, t_plan, step, deadline=deadline, blocks=blocks,
                                 disturbance=dist)
        overrun, late = late_of(self.prev_seq)
        u = sent_input(plan.u, self.prev_seq, late)
        self.prev_seq, self.unplanned = plan.u_seq, 0
        u = np.array(u, dtype=float)   # a copy: the planner's arrays are its own
        if send is not None:
            send(u)
        self._sent(u if flown is None else np.array(flown, dtype=float))
        return Planned(plan, u, bool(overrun), late, sensed)

    def blind_input(self, f, eta_d, max_rows: int):
        """Telemetry gone in flight: the last plan's input for this cycle (row k of it, k cycles
        after it was planned), flown open loop for at most max_rows cycles: the plan saw the
        obstacles ahead, a level descent flies on by its momentum into them. (f, eta_d) as
        given once that is over, or without a plan."""
        k = self.unplanned + 1
        if self.prev_seq is None or k >= min(max_rows, len(self.prev_seq)):
            return f, eta_d
        row = self.prev_seq[k]
        return float(row[0]), np.array(row[1:4], dtype=float)

    def held(self, u):
        """A cycle that sent u without planning (the safe action, a standby; None: nothing, or
        nothing known, was sent)."""
        self.unplanned += 1
        if self.disturbance is not None:   # kept, not updated: no interval to judge
            self.disturbance.invalidate()
        if u is not None:
            self._sent(np.array(u, dtype=float))

    def flown(self, u):
        """A command flown before the cycles begin (the idle setpoint of the mode switch): the
        prediction flies through it; the estimator has nothing to learn yet."""
        self.history.append(np.array(u, dtype=float))

    def restart(self):
        """A fresh plan (the pilot handed the vehicle back): nothing of the plan before."""
        self.planner.reset_warm_start()
        self.prev_seq = None

    def _sent(self, u):
        if not np.all(np.isfinite(u)):   # a log's null command: not flown, as far as it shows
            return
        self.history.append(u)
        if self.disturbance is not None:
            self.disturbance.sent(u)
