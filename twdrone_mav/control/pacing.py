"""Real time on the machine at hand: the cycle's schedule, its time budget, and where time went.

- The schedule is drift-free (next deadline = previous + dt); a cycle that ended after the next
  deadline is followed by `next_deadline`'s rule.
- Anytime planning (budget.py): scoring stops a measured reserve before the next deadline; with
  planner.auto_k the samples' ceiling starts at the calibration's fit and backs off on overruns;
  persistent overruns are said (stderr and the GCS).
- Each real-time planned cycle logs where its time went (TimingRecord).
"""
from __future__ import annotations

import logging
import time

from ..evidence.record import TimingRecord
from ..planner.kernels import ANYTIME_CHUNK
from .budget import CycleBudget

log = logging.getLogger(__name__)


def next_deadline(deadline: float, now: float, dt: float, resume_on_grid: bool) -> tuple[float, int]:
    """(the next cycle's deadline, on the grid; the deadlines skipped). `deadline` unless it has
    gone by. With planner.resume_on_grid a cycle that ended after it is followed at the next one
    ahead: a cycle begun late has less of its period and overruns in turn (measured on an
    emulated slow machine: streaks of 25 such cycles, each woken 5-17 ms "late" by the one
    before, ended runs); the vehicle flies the late cycle's shifted plan meanwhile. Without it,
    the next cycle starts at once unless a whole period has gone by too."""
    behind = now - deadline
    if behind <= 0.0 or (not resume_on_grid and behind <= dt):
        return deadline, 0
    missed = int(behind // dt) + (1 if resume_on_grid else 0)
    return deadline + missed * dt, missed


class Pacing:
    """The real-time side of the loop's cycles. planner_cfg: [planner]; fit_blocks: the
    calibration's fit (planner.auto_k's starting ceiling)."""

    def __init__(self, planner_cfg, planner, link):
        self.cfg = planner_cfg
        self.planner = planner
        self.link = link
        self.budget = CycleBudget(planner_cfg)        # the reserve after scoring
        self.fit_blocks = len(planner.block_order)
        self.wake = (0.0, 0.0, 0.0)                  # (monotonic, thread cpu, late s)
        self.prev_log_ms = 0.0                       # the last record's building and hand-off

    def woke(self, now: float, deadline: float) -> float:
        """The cycle woke at now for deadline: how late (ms)."""
        self.wake = (now, time.thread_time(), now - deadline)
        return 1e3 * (now - deadline)

    def plan_deadline(self, deadline: float, t_pre: float) -> tuple[float, float]:
        """(the perf_counter time scoring must stop, the reserve kept for the work after it):
        the command still goes out before the next cycle."""
        reserve = self.budget.reserve()
        return time.perf_counter() + (deadline + self.cfg.dt - reserve - t_pre), reserve

    def timing(self, stats, t_pre, t_planned, reserve, overrun) -> TimingRecord:
        """A planned cycle's TimingRecord, once its command is sent (the budget is fed first)."""
        t_sent, cpu_sent = time.monotonic(), time.thread_time()   # one interval: busy and cpu
        send = t_sent - t_planned
        self._budget_after(1e-3 * stats["after_ms"] + send, overrun, t_sent)
        woke, cpu0, late = self.wake
        r = lambda v: round(v, 3)   # noqa: E731 - ms to the microsecond
        return TimingRecord(wake_late=r(1e3 * late), pre=r(1e3 * (t_pre - woke)),
                            prep=r(stats["prep_ms"]), score=r(stats["score_ms"]),
                            after=r(stats["after_ms"]), send=r(1e3 * send),
                            busy=r(1e3 * (t_sent - woke)), cpu=r(1e3 * (cpu_sent - cpu0)),
                            reserve=r(1e3 * reserve), prev_log=r(self.prev_log_ms))

    def _budget_after(self, after_s, overrun, now):
        """The budget learns what the work after scoring took; with planner.auto_k the next
        cycle's ceiling follows the overrun or not; persistent overruns are said."""
        self.budget.after_scoring(after_s)
        if self.cfg.auto_k:   # a saturated machine plans with fewer samples
            p = self.planner
            p.max_blocks = self.budget.adapt_ceiling(overrun, p.max_blocks, p.min_blocks,
                                                     self.fit_blocks, ANYTIME_CHUNK)
        if warning := self.budget.overrun_warning(overrun, now):
            log.info("twdrone: %s", warning)
            self.link.send_statustext("twdrone: planner overruns persist", warning=True)

    def summary(self) -> dict:
        return self.budget.summary()
