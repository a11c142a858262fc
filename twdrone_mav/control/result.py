"""How a run ended (the loop's result), beside the cycle records it does not repeat."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..evidence.streaming import Quantiles


@dataclass
class LoopResult:
    """How the run ended, and what its cycle records do not hold (the records themselves go to
    the logger and the per-cycle hook)."""
    stopped_by: str = "duration"
    stop_report: object = None
    t_vehicle_start: float = math.nan   # the vehicle stamp the run's time (t_plan) counts from
    jitter_ms: Quantiles = field(default_factory=Quantiles)   # real time: how late each cycle woke
    deadlines_skipped: int = 0   # real time: deadlines gone by while a late cycle ran (pacing.py)
    references_failed: int = 0   # accepted goals whose reference could not be built (then refused)
    guide: dict | None = None    # the scenario's guide search (found, reason, build_ms); None: guide off
    events: list = field(default_factory=list)   # the EventRecords logged (takeover, resume, ...)
    overruns_in_a_row_max: int = 0
    bad_fraction_max: float = 0.0   # of link.bad_window_s, the most that was bad at once
    yielded: bool = False           # the run ended with the vehicle in someone else's hands
    battery: dict | None = None     # summary `battery` (control/battery.py); None: none reported
    fence: dict | None = None       # summary `fence`: the fence in force (control/fence.py); None: none
    realtime: dict | None = None    # summary `realtime` (real time only): calibration, priority, reserve
    params_restored: list | None = None   # summary `params_restored`: Parameters.restore's rows
    params_left_behind: list | None = None   # summary `params_left_behind`: a killed run's, restored
    set_down: dict | None = None    # summary `set_down` (control/set_down.py); None: not set down
    sensing: dict | None = None     # summary `sensing` (control/sensing.py); None: off
    at_rest: dict | None = None     # summary `at_rest`: link.watch_until_at_rest's (real time)
    crashed: str | None = None      # the crash the companion saw (ending.crash_seen), or None
