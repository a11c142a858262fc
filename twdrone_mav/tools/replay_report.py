"""What `twdrone replay` reports: the comparison of each replayed command (ReplayReport, with
its diagnosis of where a replay parted from the log) and the printed summary and report."""
from __future__ import annotations

import sys
from dataclasses import dataclass, field


@dataclass
class CycleDiff:
    cycle: int
    df: float            # |f_logged - f_replayed| (N); nan when the logged one is null
    deta: float          # max |eta_d_logged - eta_d_replayed| (rad)
    late: int | None     # the shift applied (overrun), None for plan.u


@dataclass
class ReplayReport:
    seed: int
    planned: int = 0                 # records the loop planned on
    replayed: int = 0                # of them, re-planned and compared
    matched: int = 0                 # commands equal bit for bit
    skipped_safe: int = 0            # safe-action cycles (not planned)
    skipped_null: int = 0            # planned records whose state or t_plan has nulls
    overruns: int = 0                # overrun cycles replayed
    shifted: int = 0                 # of them, the command was the previous plan shifted
    late_inferred: int = 0           # shifts inferred (logs without planner.late)
    differing: int = 0
    first_diff: int | None = None    # cycle index of the first differing command
    max_df: float = 0.0
    max_deta: float = 0.0
    diffs: list = field(default_factory=list)   # the first MAX_DIFFS CycleDiffs
    crc_mismatches: int = 0
    first_crc_mismatch: int | None = None
    disturbance_checked: int = 0               # estimates recomputed (disturbance.enabled)
    disturbance_differing: int = 0             # of them, not the logged bits
    first_disturbance_diff: int | None = None
    missing_cycles: list = field(default_factory=list)

    MAX_DIFFS = 20

    @property
    def ok(self) -> bool:
        """Every planned command reproduced bit for bit (and there was at least one)."""
        return (self.replayed > 0 and self.differing == 0 and self.skipped_null == 0
                and self.disturbance_differing == 0)

    def diagnosis(self) -> str:
        if self.replayed == 0:
            return "no planned cycles to replay"
        if self.ok:
            return "every planned command reproduced bit for bit"
        parts = []
        if self.first_diff is not None:
            parts.append(f"the first differing command is at cycle {self.first_diff}")
        if self.first_crc_mismatch is None:
            parts.append("the warm start matches the log at every cycle, so the planner's state "
                         "never diverged: the logged command itself differs from the planner's "
                         "output (an edited record, or a changed send rule)")
        elif self.first_diff is not None and self.first_crc_mismatch <= self.first_diff:
            parts.append(f"the warm start already differs at cycle {self.first_crc_mismatch} "
                         "(a missing record, another config or seed, or a changed planner)")
        else:
            parts.append(f"the planner's output differs at cycle {self.first_diff} from the same "
                         f"warm start (another config, state or planner build); the warm start "
                         f"differs from cycle {self.first_crc_mismatch} on")
        if self.skipped_null:
            parts.append(f"{self.skipped_null} planned records have null states and could not be "
                         "replayed")
        if self.disturbance_differing:
            parts.append(f"the disturbance estimate recomputed from the log differs from the "
                         f"logged one from cycle {self.first_disturbance_diff} on")
        return "; ".join(parts)


def _fmt(v, unit="", spec=".3f"):
    return "-" if v is None else f"{v:{spec}}{unit}"


def print_log_summary(summary: dict, file=None):
    plan = summary["plan_ms"]
    safe = ", ".join(f"{k}: {n}" for k, n in summary["safe_actions"].items())
    rows = [
        ("log", "complete" if summary["complete"] else
         "truncated: no footer (cut short, e.g. kill -9); recovered up to its last complete chunk"),
        ("cycles", f"{summary['cycles']} (cycle {summary['first_cycle']} .. {summary['last_cycle']}"
         + (f", {len(summary['missing_cycles'])} missing" if summary["missing_cycles"] else "") + ")"),
        ("planned", summary["planned_cycles"]),
        ("overruns", f"{summary['overruns']} ({summary['shifted_commands']} sent the previous plan shifted)"),
        ("safe-action cycles", summary["safe_action_cycles"] if not safe else
         f"{summary['safe_action_cycles']} ({safe})"),
        *([("goal changes", f"{summary['goal_changes']} at run time; the last: "
                            + ", ".join(f"{c:.3f}" for c in summary["goal"]))]
          if summary["goal_changes"] else []),
        ("reached goal", f"{summary['reached_goal']} (final distance {_fmt(summary['final_distance_m'], ' m')}, "
         f"speed {_fmt(summary['final_speed_m_s'], ' m/s')}; last logged state)"),
        ("max altitude", _fmt(summary["max_altitude_m"], " m")),
        ("flight-mode cycles", summary["flight_cycles"]),
        ("plan ms p50/p99/max", "-" if plan is None else "{p50:.2f} / {p99:.2f} / {max:.2f}".format(**plan)),
        ("duration", f"{summary['duration_s']:.2f} s (vehicle time)"),
        ("seed", summary["seed"]),
    ]
    _rows(rows, file)


def print_report(rep: ReplayReport, file=None):
    rows = [
        ("replayed", f"{rep.replayed} of {rep.planned} planned cycles (skipped: {rep.skipped_safe} "
         f"safe-action, {rep.skipped_null} null state)"),
        ("overruns replayed", f"{rep.overruns} ({rep.shifted} shifted"
         + (f", {rep.late_inferred} shifts inferred" if rep.late_inferred else "") + ")"),
        ("bit-for-bit", f"{rep.matched} / {rep.replayed}"),
        ("differing cycles", rep.differing),
        ("first differing", "-" if rep.first_diff is None else f"cycle {rep.first_diff}"),
        ("max |df|", f"{rep.max_df:.3e} N"),
        ("max |d eta_d|", f"{rep.max_deta:.3e} rad"),
        ("warm-start CRC", "matches at every cycle" if rep.crc_mismatches == 0 else
         f"{rep.crc_mismatches} mismatches, first at cycle {rep.first_crc_mismatch}"),
        *([("disturbance estimate", f"{rep.disturbance_checked - rep.disturbance_differing} / "
            f"{rep.disturbance_checked} recomputed bit for bit")] if rep.disturbance_checked else []),
        ("diagnosis", rep.diagnosis()),
    ]
    file = file or sys.stdout
    _rows(rows, file)
    for d in rep.diffs[:5]:
        print(f"    cycle {d.cycle}: |df| {d.df:.3e} N, |d eta_d| {d.deta:.3e} rad"
              + (f" (shifted by {d.late})" if d.late is not None else ""), file=file)


def _rows(rows, file):
    file = file or sys.stdout
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}", file=file)
