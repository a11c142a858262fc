"""The guide rebuilt on the sensed map when the map blocks its path (issue 32, [sensing] replan).

The guide's path (planner/guide.py) is found once, on the obstacles the companion was told; in
a world it was not told about, it runs through what the sensors then see, and MPPI, exploring
about two seconds around it, stops in front (measured: most failures of the first sensing part
were the vehicle stuck before a wall it saw). So each planned cycle, at most every
`sensing.replan_period` s, the path ahead of the vehicle (from its nearest point, less the first
SKIP_M) is checked against the map's blocked cells; where it enters one, the guide is built again
from the planned-from position to the same goal, on the config's obstacles and a snapshot of the
map (planner/guide_map.py), and flown from the cycle it is ready on:

- in real time off the control thread (the search takes tens of ms, its numba kernels release
  the GIL), handed over on the first cycle after it is done;
- in lockstep and in process at once, on the cycle it was asked for.

A build for another goal than the one flown by then (a goal given at run time, the set-down) is
dropped. A build whose lifts through space seen free find no way asks once more with lifts
through unseen space too (guide_map.py: what was never seen may be the way out), said once and
counted. One that finds no path even so (a goal the map proves enclosed) is said once per
reason, counted per reason, written in the cycle's record (`SensingRecord.replan_failed`), and
the reference flown stays: the planner's kernels keep the vehicle out of the blocked cells
whatever its reference. "Said" is stderr and, where the loop gives one (`say`), a STATUSTEXT
for the ground station.

The evidence: the cycle whose map was copied says so (`SensingRecord.map_taken`), the cycle the
new reference takes over logs it (`SensingRecord.replan`, a ReferenceChange of purpose "map"), so
a replay copies the map it rebuilt at the first and builds the same reference at the second.
"""
from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import logging
import math
import time

import numpy as np

from ..evidence.record import ReferenceChange, vec
from ..planner.guide_map import MapSnapshot
from . import goals as run_goals

log = logging.getLogger(__name__)

SKIP_M = 0.3        # m of the path next to the vehicle not checked: the planner's own business
SAME_GOAL_M = 1e-6  # a build is for the goal flown when its goal lies this close to it


class MapReplanner:
    def __init__(self, cfg, planner, background: bool):
        self.cfg, self.planner = cfg, planner
        self.period = cfg.sensing.replan_period
        self.wait = not background   # lockstep: each build is waited for, as goals.py's are
        self.builder = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="map-replan")
        self._building = None        # (future, start, goal, velocity) of the build under way
        self._t_last = -math.inf     # t_plan of the last check that asked for a build
        self._snapshot = None        # replay: the map copied at the cycle the log says
        self.asked = self.replans = self.dropped = self.unseen = 0
        self._said_unseen = False
        self.build_ms_max = 0.0
        self.failures = collections.Counter()   # reason -> builds that found no path for it
        self.failed_now = None       # the reason of a build that failed this cycle (its record)
        self.say = None              # say(text, warning): a STATUSTEXT (the loop's link)

    def warm_up(self, occupancy_map):
        """One build, its result dropped, before the vehicle is armed, on a copy of the map seen
        free but for a block halfway to the goal (what a rebuild goes round): a first build in
        flight would compile the guide's map kernels there (measured: a fresh install's first
        sensed real-time run took 2.2 s for its first rebuild). A build that finds no path is as
        good a warm-up."""
        start, goal = vec(self.cfg.scenario.start), vec(self.cfg.scenario.goal)
        snapshot = MapSnapshot.of(occupancy_map)
        snapshot.known[:] = 1
        i, j, _ = np.floor((0.5 * (np.asarray(start) + np.asarray(goal)) - snapshot.origin)
                           / snapshot.resolution).astype(int)
        snapshot.blocked[max(i - 2, 0):i + 3, max(j - 2, 0):j + 3, :] = 1
        try:
            self._build(start, goal, np.zeros(3), snapshot)
        except Exception as exc:  # noqa: BLE001 - a warm-up only: the run's builds say their own
            log.debug("map replanner warm-up: %s: %s", type(exc).__name__, exc)

    def step(self, occupancy_map, x, t_plan) -> tuple[ReferenceChange | None, bool]:
        """This cycle's part (before the plan): (the new reference's record, whether this cycle's
        map was copied for a build). A build ready now is flown from t_plan; else, the path ahead
        blocked and none under way, one is asked for. A build that failed this cycle leaves its
        reason in failed_now."""
        self.failed_now = None
        if self._building is not None and (self.wait or self._building[0].done()):
            return self._take(t_plan), False
        if self._building is not None or t_plan - self._t_last < self.period:
            return None, False
        if not self._blocked_ahead(occupancy_map, x):
            return None, False
        self._t_last, self.asked = t_plan, self.asked + 1
        snapshot = MapSnapshot.of(occupancy_map)
        start, goal, velocity = vec(x[0:3]), vec(self.planner.reference.goal), vec(x[6:9])
        self._building = (self.builder.submit(self._build, start, goal, velocity, snapshot), start,
                          goal, velocity)
        return (self._take(t_plan) if self.wait else None), True

    def replay(self, occupancy_map, map_taken: bool, change: ReferenceChange | None):
        """A log's cycle (tools/replay.py): the map copied where the run copied it, the reference
        it built set where the run set it."""
        if map_taken:
            self._snapshot = MapSnapshot.of(occupancy_map)
        if change is not None:
            self.planner.set_reference(self._reference(change.start, change.goal, change.t0,
                                                       change.velocity, self._snapshot)[0])

    def close(self):
        self.builder.shutdown(wait=False, cancel_futures=True)

    def summary(self) -> dict:
        return {"replans": self.replans, "replans_asked": self.asked,
                "replans_failed": sum(self.failures.values()), "replans_dropped": self.dropped,
                "replans_through_unseen": self.unseen,
                "replan_failures": dict(self.failures),
                "replan_ms_max": round(self.build_ms_max, 3)}

    def _blocked_ahead(self, occupancy_map, x) -> bool:
        path = getattr(self.planner.reference, "path", None)   # the paper's line has none
        if path is None or len(path) < 2:
            return False
        s = self.planner.reference.s_path
        near = int(np.argmin(np.sum((path - x[0:3]) ** 2, axis=1)))
        ahead = path[near:][s[near:] - s[near] >= SKIP_M]
        return bool(len(ahead)) and bool(MapSnapshot.of(occupancy_map, copy=False).blocked_along(ahead).any())

    def _build(self, start, goal, velocity, snapshot):
        """The reference on the map, lifts only through space seen free; where that finds no way,
        once more with lifts through unseen space too (planner/guide_map.py): (reference, ms,
        whether it took the second ask)."""
        t0 = time.perf_counter()
        reference, unseen = self._reference(start, goal, 0.0, velocity, snapshot)
        return reference, 1e3 * (time.perf_counter() - t0), unseen

    def _reference(self, start, goal, t0, velocity, snapshot):
        def build(sensed):
            return run_goals.reference_to(goal, start, t0, self.cfg, self.planner.obstacles,
                                          self.planner.fence, sensed=sensed, velocity=velocity)
        if snapshot is not None:   # sensing.unseen_lift_cost: the first ask's price of one
            s = self.cfg.sensing
            snapshot = dataclasses.replace(snapshot, unseen_cost=s.unseen_lift_cost,
                                           unseen_top=s.unseen_lift_top)
        reference = build(snapshot)
        if snapshot is None or run_goals.unplannable(reference) is None:
            return reference, False
        return build(dataclasses.replace(snapshot, unseen_lifts=True)), True

    def _take(self, t_plan) -> ReferenceChange | None:
        future, start, goal, velocity = self._building
        self._building = None
        try:
            reference, ms, unseen = future.result()
        except Exception as exc:  # noqa: BLE001 - the reference flown stays
            self._fail(f"{type(exc).__name__}: {exc}")
            return None
        self.build_ms_max = max(self.build_ms_max, ms)
        if np.max(np.abs(np.asarray(goal) - np.asarray(self.planner.reference.goal))) > SAME_GOAL_M:
            self.dropped += 1   # the goal changed while it was built
            return None
        why = run_goals.unplannable(reference)
        if why is not None:
            self._fail(why)
            return None
        if unseen:
            self.unseen += 1
            if not self._said_unseen:
                self._said_unseen = True
                self._say("no way through what the map saw free: the guide climbs through space "
                          "not seen yet (the map will say what is there)",
                          "guide climbs through unseen space")
        self.planner.set_reference(reference.start_at(t_plan))
        self.replans += 1
        return ReferenceChange(start=start, goal=goal, t0=t_plan, purpose="map", velocity=velocity)

    def _fail(self, why: str):
        self.failures[why] += 1
        self.failed_now = why
        if self.failures[why] == 1:
            self._say(f"the sensed map blocks the guide's path and no other was found ({why}): "
                      "flying on around what it saw", f"map replan failed: {why}")

    def _say(self, text: str, short: str):
        """text on stderr; short (a STATUSTEXT's 50 characters, less "twdrone: ") to say()."""
        log.warning("twdrone: %s", text)
        if self.say is not None:
            self.say(f"twdrone: {short}", warning=True)
