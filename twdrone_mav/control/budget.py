"""A real-time cycle's budget, measured on the machine it runs on (issue 22).

- The reserve: anytime planning stops scoring `reserve` before the next deadline, so that the
  work after scoring (the update, smoothing, the prediction, the send) still ends in the cycle.
  That work costs 1 ms on a fast machine and 4 ms or more on a slow one, so the reserve is
  measured: RESERVE_MARGIN times the second longest of the last RESERVE_WINDOW cycles (one
  preemption in a second is one overrun, not a second of fewer samples), never less than
  planner.anytime_reserve, never more than half a cycle.
- The calibration: before the run, the full planning steps the warm-up timed (the second
  fastest of them) say how many samples this machine scores in one cycle; the loop says so (status line, summary) and warns when the
  configured K cannot be scored at the planner's rate. With planner.auto_k (the default) K is a
  ceiling: each cycle scores at most that many samples (anytime planning may stop sooner), so a
  slow machine plans with what fits and leaves the rest of the cycle to the link, the log and
  whatever else runs there.
- The ceiling adapts to what the machine does now, not only to what it did at start-up (other
  processes, the SITL, the log): an overrun with another among the last OVERRUN_RECENT cycles
  cuts the blocks a cycle may score by BACK_OFF (never below the anytime minimum), and
  RECOVER_AFTER clean cycles in a row give one chunk back (up to the calibration's fit): a
  machine that is saturated plans with fewer samples instead of missing its deadlines. A lone
  overrun is a preemption, not the machine: measured on an emulated slow machine, cutting on
  every one held runs at the minimum (1 chunk back per 25 cycles, a quarter off per overrun)
  while the overruns came at the minimum as often as above it.
- Persistent overruns: more than OVERRUN_WARN_FRACTION of the last OVERRUN_WINDOW cycles, a
  warning (stderr, STATUSTEXT) at most every OVERRUN_WARN_EVERY_S.
"""
from __future__ import annotations

import collections

from ..evidence.streaming import Quantiles
from ..planner.kernels import LANES

RESERVE_WINDOW = 50          # cycles (1 s at 50 Hz) whose after-scoring work sets the reserve
RESERVE_MARGIN = 1.3         # on the longest of them
CALIBRATION_STEPS = 8        # timed full steps before the run (after the warm-up)
CALIBRATION_PICK = 1         # ... of which the second fastest is the machine's (calibration)
PLANNING_SHARE = 0.75        # of a cycle the planner may use: the rest reads, sends, logs
BACK_OFF = 0.75              # of the blocks a cycle may score, kept after a repeated overrun
OVERRUN_RECENT = 10          # cycles in which a second overrun backs the ceiling off
RECOVER_AFTER = 10           # clean cycles in a row before one chunk of blocks comes back
OVERRUN_WINDOW = 50
OVERRUN_WARN_FRACTION = 0.05
OVERRUN_WARN_EVERY_S = 10.0


class CycleBudget:
    def __init__(self, planner_cfg):
        self.dt = planner_cfg.dt
        self.floor = planner_cfg.anytime_reserve
        self._after = collections.deque(maxlen=RESERVE_WINDOW)
        self._overruns = collections.deque(maxlen=OVERRUN_WINDOW)
        self._warned_at = -float("inf")
        self._clean = 0                   # clean cycles in a row (adapt_ceiling)
        self._recent = collections.deque(maxlen=OVERRUN_RECENT)   # adapt_ceiling's overruns
        self.reserve_ms = Quantiles()   # each cycle's reserve (the summary's p50 and max)

    def reserve(self) -> float:
        """s before the next deadline at which scoring stops this cycle."""
        measured = RESERVE_MARGIN * sorted(self._after)[-2] if len(self._after) > 1 else 0.0
        r = min(max(self.floor, measured), 0.5 * self.dt)
        self.reserve_ms.add(1e3 * r)
        return r

    def after_scoring(self, seconds: float) -> None:
        """What this cycle's work from the end of scoring to the command sent took."""
        self._after.append(seconds)

    def adapt_ceiling(self, overrun: bool, ceiling: int, least: int, most: int, chunk: int) -> int:
        """The blocks the next cycle may score, from this one's ceiling and whether it overran."""
        self._recent.append(bool(overrun))
        if overrun:
            self._clean = 0
            if sum(self._recent) < 2:   # a lone overrun: a preemption, not the machine
                return ceiling
            return max(least, int(BACK_OFF * ceiling))
        self._clean += 1
        if self._clean >= RECOVER_AFTER and ceiling < most:
            self._clean = 0
            return min(most, ceiling + chunk)
        return ceiling

    def overrun_warning(self, overrun: bool, now: float) -> str | None:
        """A warning to give now, when overruns persist; else None."""
        self._overruns.append(bool(overrun))
        n = sum(self._overruns)
        if len(self._overruns) < OVERRUN_WINDOW or n <= OVERRUN_WARN_FRACTION * OVERRUN_WINDOW \
                or now - self._warned_at < OVERRUN_WARN_EVERY_S:
            return None
        self._warned_at = now
        return (f"planner overran {n} of the last {OVERRUN_WINDOW} cycles: this machine cannot "
                f"plan at {1 / self.dt:.0f} Hz with this config (see the summary's realtime)")

    def summary(self) -> dict:
        r = self.reserve_ms
        return {"reserve_ms_p50": round(r.percentile(50), 3) if len(r) else None,
                "reserve_ms_max": round(r.max, 3) if len(r) else None}


def calibration(planner) -> dict | None:
    """From the full steps planner.warmup(CALIBRATION_STEPS) timed: the cost per sample scored,
    the fixed cost of a step, and how many samples fit in PLANNING_SHARE of a cycle (None when
    nothing was timed). Sets the anytime prediction's first cost per block."""
    if not planner.step_timings:
        return None
    # the second fastest step, not the median: the ceiling that auto_k starts from is also the
    # most it gives back after backing off, so a calibration taken while the machine was busy
    # (the SITL loading its kernels beside it: seen at 15 ms of fixed cost, a fit of 0 samples)
    # held a whole run at the minimum; one too high costs a few overruns, then backs off
    timings = sorted(planner.step_timings, key=sum)
    score, fixed_s = (float(v) for v in timings[min(CALIBRATION_PICK, len(timings) - 1)])
    n_blocks = len(planner.block_order)
    per_block = score / n_blocks
    planner.block_s = per_block
    budget = PLANNING_SHARE * planner.dt - fixed_s
    fit_blocks = max(0, int(budget / per_block)) if per_block > 0 else n_blocks
    return {"K": planner.K, "step_ms_p50": round(1e3 * (score + fixed_s), 3),
            "fit_blocks": int(min(fit_blocks, n_blocks)),
            "us_per_sample": round(1e6 * per_block / LANES, 3), "fixed_ms": round(1e3 * fixed_s, 3),
            "samples_fit": int(min(planner.K, fit_blocks * LANES)),
            "fits": bool(fit_blocks * LANES >= planner.K)}


def calibration_text(c: dict, dt: float, auto_k: bool) -> str:
    rate = f"{1 / dt:.0f} Hz"
    if c["fits"]:
        return (f"calibration: a full step (K = {c['K']}) takes {c['step_ms_p50']:.1f} ms here: "
                f"fits {rate}")
    if auto_k:
        return (f"calibration: K = {c['K']} does not fit {rate} here (a full step "
                f"{c['step_ms_p50']:.1f} ms): planner.auto_k scores at most {c['samples_fit']} "
                f"samples a cycle")
    return (f"calibration: planner.K = {c['K']} cannot be scored at {rate} here (a full step "
            f"{c['step_ms_p50']:.1f} ms); anytime planning will score about {c['samples_fit']} "
            f"samples a cycle: lower planner.K or the horizon, or set planner.auto_k")
