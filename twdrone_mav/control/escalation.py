"""When what goes wrong goes on long enough to end the run: bad telemetry for
decisions.TELEMETRY_LOST_S at a stretch or over more than link.bad_fraction of the last
link.bad_window_s (a link that flaps), and planner.max_consecutive_overruns overruns in a row.
The rules are decisions.py's; this keeps the counts they read."""
from __future__ import annotations

import collections

from . import decisions


class Escalation:
    def __init__(self, cfg):
        self.dt = cfg.planner.dt
        self.window_s, self.fraction = cfg.link.bad_window_s, cfg.link.bad_fraction
        self.max_overruns = cfg.planner.max_consecutive_overruns
        self.bad_fraction_max = 0.0      # of the window, the most that was bad at once
        self.overruns_in_a_row_max = 0
        self.reset()

    def reset(self):
        """A fresh start (a hand-back from the pilot): nothing of before counts."""
        self._bad_since = None
        self._bad = collections.deque()  # monotonic times of the recent bad cycles
        self._overruns = 0

    def good(self):
        """Telemetry fit to plan on: a spell of bad telemetry is over (the window remembers)."""
        self._bad_since = None

    def bad(self, now: float, problem: str) -> tuple[str, str] | None:
        """A cycle with bad telemetry at now (monotonic): (event kind, why) when it ends the run."""
        if self._bad_since is None:
            self._bad_since = now
        self._bad.append(now)
        window = decisions.bad_window_exceeded(self._bad, now, self.window_s, self.fraction, self.dt)
        self.bad_fraction_max = max(self.bad_fraction_max, len(self._bad) * self.dt / self.window_s)
        if decisions.telemetry_lost(self._bad_since, now):
            if problem == decisions.ESTIMATOR_BAD:
                return "estimator_bad", (f"estimator bad for {decisions.TELEMETRY_LOST_S:g} s "
                                         "(SYS_STATUS: AHRS unhealthy)")
            return "telemetry_lost", f"telemetry lost ({problem})"
        if window:
            return "bad_telemetry", (f"telemetry bad over more than {self.fraction:g} of the last "
                                     f"{self.window_s:g} s ({problem})")
        return None

    def planned(self, overrun: bool) -> str | None:
        """A planned cycle: why the run ends when it was one overrun too many in a row, or None."""
        self._overruns = self._overruns + 1 if overrun else 0
        self.overruns_in_a_row_max = max(self.overruns_in_a_row_max, self._overruns)
        if decisions.overruns_exceeded(self._overruns, self.max_overruns):
            return f"planner overran {self._overruns} cycles in a row"
        return None
