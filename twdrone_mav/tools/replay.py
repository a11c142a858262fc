"""`twdrone replay LOG.mcap [--check] [--repair OUT.mcap]`: re-run the planner on a logged run.

The planner's state (its warm start) evolves only through `Planner.plan(x, t_plan, step)`, and a
step's noise comes from (seed, step) alone, so a fresh `Planner(cfg, seed)` fed the logged
sequence of (state, t_plan, step) reproduces every plan bit for bit. For each cycle record, in
order:

- a safe-action cycle (``replay`` is null) or one whose state has nulls is skipped: the loop did
  not plan on it;
- a goal given at run time (``reference_change``, record.py) sets the same reference as in the
  loop (goals.reference_to from the logged start, goal and t0) before the step is re-planned;
- a ``fence`` (the fence in force, logged on the first planned cycle: the autopilot's geofence
  is read at run time) is set on the planner, which rebuilds the scenario's reference inside it;
- a ``resume`` event (the pilot handed the vehicle back, loop.py) resets the warm start first,
  as the loop did;
- the logged ``replay.u_prev_crc`` is compared with the replay's warm start
  (`Planner.warm_start_crc()`): the first mismatch says where the planners' states parted;
- the step is re-planned and the command the loop must have sent is rebuilt with the loop's own
  rule (control/decisions.py `sent_input`): ``plan.u``, or for an overrun cycle (real time) the
  previous plan shifted, ``u_seq_prev[planner.late]``; logs written before ``late`` was recorded
  get it inferred from the previous plan;
- the logged [f, eta_d] is compared with it bit for bit;
- with disturbance.enabled the estimate (control/disturbance.py) is recomputed from the logged
  telemetry, stamps and commands and compared with the logged one bit for bit; the planner is
  given the logged estimate, so a differing estimate and a differing plan are told apart.

The run's summary comes from the log alone (cycle records + config metadata). Logs cut short
(kill -9, a crash: no footer) are read up to their last complete chunk; ``--repair`` writes a
complete copy. The planner kernels use numba ``parallel=True``, but their results do not depend
on the thread count, so a replay on any machine reproduces a run made with any thread count.
"""
from __future__ import annotations

import json
import math
import os
import sys
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..errors import LogError
from ..control.decisions import sent_input
from ..control.disturbance import DisturbanceEstimator
from ..control.goals import reference_to
from ..evidence.reader import log_is_complete, read_log
from ..evidence.repair import repair_log
from ..settings import ConfigError, config_from_dict
from ..evidence.record import CYCLE_TOPIC, CycleRecord, state_from_dict
from ..model.fence import Fence
from ..planner.packing import pack_disturbance
from ..planner.reference import goal_reached



# ---------------------------------------------------------------------------------- reading
@dataclass
class LoggedRun:
    path: str
    metadata: dict
    config: dict
    cycles: list
    complete: bool          # the file has its footer (closed cleanly)
    stats: dict | None      # the logger's twdrone.stats metadata (written at close), if any


def load_log(path) -> LoggedRun:
    """Read a complete or truncated twdrone log; LogError if it is not one or has no cycles."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise LogError(f"{path}: no such log")
    meta, messages = read_log(path)
    cycles = [m for topic, _, m in messages if topic == CYCLE_TOPIC]
    if not cycles:
        raise LogError(f"{path}: no {CYCLE_TOPIC} records in the log")
    try:
        config = json.loads(meta["twdrone.config"]["json"])
    except (KeyError, ValueError):
        raise LogError(f"{path}: the twdrone.config metadata is missing or not JSON") from None
    return LoggedRun(path, meta, config, cycles, log_is_complete(path), meta.get("twdrone.stats"))


def rebuild_config(run: LoggedRun):
    try:
        return config_from_dict(run.config)
    except ConfigError as exc:
        raise LogError(f"{run.path}: the logged config does not rebuild: {exc}") from None


def logged_seed(run: LoggedRun, cfg) -> int:
    for rec in run.cycles:
        seed = _record_seed(rec)
        if seed is not None:
            return seed
    return _metadata_seed(run, cfg)


def _record_seed(rec) -> int | None:
    rp = rec.get("replay")
    return rp["seed"] if rp and isinstance(rp.get("seed"), int) else None


def _metadata_seed(run: LoggedRun, cfg) -> int:
    """The seed of a log whose records say none: the run's metadata, else the config's."""
    seed = (run.metadata.get("twdrone.run") or {}).get("seed")
    try:
        return int(seed)
    except (TypeError, ValueError):
        return cfg.planner.seed


# ---------------------------------------------------------------------------------- summary
def _finite_state(rec):
    try:
        x = state_from_dict(rec["state"])
    except (KeyError, TypeError, ValueError):
        return None
    return x if np.all(np.isfinite(x)) else None


def log_summary(run: LoggedRun, cfg) -> dict:
    """The run's summary from the log alone (telemetry the planner saw, not ground truth), in
    one pass over the cycle records."""
    cycles = run.cycles
    planned = overruns = shifted = null_states = goal_changes = 0
    plan_ms, modes, safety, seen = [], Counter(), Counter(), set()
    goal, last_state, max_alt, seed = list(cfg.scenario.goal), None, None, None
    t_first = t_last = None
    n_t = 0   # records with a vehicle time
    for rec in cycles:
        if rec.get("replay") is not None:
            planned += 1
            seed = _record_seed(rec) if seed is None else seed
            p = rec.get("planner")
            if p:
                overruns += bool(p.get("overrun"))
                shifted += p.get("late") is not None
                if isinstance(p.get("plan_ms"), (int, float)):
                    plan_ms.append(p["plan_ms"])
        x = _finite_state(rec)
        if x is None:
            null_states += 1
        else:
            last_state = x
            max_alt = float(x[2]) if max_alt is None else max(max_alt, float(x[2]))
        if rec.get("reference_change"):
            goal = rec["reference_change"]["goal"]
            goal_changes += 1
        if isinstance(rec.get("t_sim"), (int, float)):
            t_first = rec["t_sim"] if t_first is None else t_first
            t_last = rec["t_sim"]
            n_t += 1
        if rec.get("mode"):
            modes[rec["mode"]] += 1
        if rec.get("safety"):
            safety[rec["safety"]] += 1
        if isinstance(rec.get("cycle"), int):
            seen.add(rec["cycle"])
    if last_state is not None:
        reached, dist, speed = goal_reached(last_state, goal)
    else:
        reached, dist, speed = False, None, None
    plan_ms = np.array(plan_ms)
    return {
        "log": run.path,
        "complete": run.complete,
        "truncated": not run.complete,
        "cycles": len(cycles),
        "first_cycle": cycles[0].get("cycle"), "last_cycle": cycles[-1].get("cycle"),
        "missing_cycles": _gaps(seen),
        "planned_cycles": planned,
        "overruns": overruns,
        "shifted_commands": shifted,
        "safe_action_cycles": sum(safety.values()),
        "safe_actions": dict(safety),
        "null_state_cycles": null_states,
        "goal": goal,
        "goal_changes": goal_changes,
        "reached_goal": reached,
        "final_distance_m": dist,
        "final_speed_m_s": speed,
        "max_altitude_m": max_alt,
        "flight_cycles": modes.get("Flight", 0),
        "modes": dict(modes),
        "plan_ms": ({"p50": float(np.percentile(plan_ms, 50)), "p99": float(np.percentile(plan_ms, 99)),
                     "max": float(plan_ms.max())} if plan_ms.size else None),
        "duration_s": (t_last - t_first) if n_t > 1 else 0.0,
        "t_wall_last": cycles[-1].get("t_wall"),
        "seed": seed if seed is not None else _metadata_seed(run, cfg),
    }


def missing_cycles(cycles) -> list:
    """Cycle indices absent between the first and last record (dropped by a full log queue)."""
    return _gaps({r["cycle"] for r in cycles if isinstance(r.get("cycle"), int)})


def _gaps(seen: set) -> list:
    if not seen:
        return []
    return [c for c in range(min(seen), max(seen) + 1) if c not in seen]


# ---------------------------------------------------------------------------------- replay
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


def _bits(v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64).view(np.uint64)


def _logged_command(rec) -> np.ndarray:
    cmd = rec.get("command") or {}
    eta = cmd.get("eta_d") or [None, None, None]
    vals = [cmd.get("f"), *eta]
    return np.array([math.nan if v is None else float(v) for v in vals], dtype=np.float64)


def replay_cycles(cycles, cfg, seed: int, planner=None) -> ReplayReport:
    """Re-run a fresh Planner(cfg, seed) over the cycle records and compare every command."""
    from ..planner.planner import Planner
    planner = planner or Planner(cfg, seed=seed)
    rep = ReplayReport(seed=seed, missing_cycles=missing_cycles(cycles))
    estimator = DisturbanceEstimator(cfg) if cfg.disturbance.enabled else None
    prev_seq = None
    for rec in cycles:
        if rec.get("fence"):   # the fence in force (the autopilot's limits were read at run time)
            planner.set_fence(Fence.from_description(rec["fence"]))
        if (rec.get("event") or {}).get("kind") == "resume":   # handed back: a fresh planner
            planner.reset_warm_start()
            prev_seq = None
        rp = rec.get("replay")
        if rp is None:
            rep.skipped_safe += 1
            if estimator is not None:   # as the loop's safe action
                estimator.invalidate()
                _estimator_sent(estimator, rec)
            continue
        rep.planned += 1
        x = _finite_state(rec)
        t_plan = rec.get("t_plan")
        if x is None or not isinstance(t_plan, (int, float)):
            rep.skipped_null += 1
            continue
        change = rec.get("reference_change")
        if change:
            planner.set_reference(reference_to(change["goal"], change["start"], change["t0"], cfg,
                                               planner.obstacles, planner.fence))
        if planner.warm_start_crc() != rp.get("u_prev_crc"):
            rep.crc_mismatches += 1
            if rep.first_crc_mismatch is None:
                rep.first_crc_mismatch = rec.get("cycle")
        stats = rec.get("planner") or {}
        blocks = stats.get("blocks_used")  # anytime planning: the prefix of blocks it scored
        dist = _check_disturbance(estimator, rec, rep)
        plan = planner.plan(x, float(t_plan), int(rp["step"]),
                            blocks=int(blocks) if isinstance(blocks, int) else None,
                            disturbance=dist)
        logged = _logged_command(rec)
        late = None
        if stats.get("overrun"):
            rep.overruns += 1
            if prev_seq is not None:
                if "late" in stats:
                    late = stats["late"]
                else:  # an older log: the shift the loop applied is the row the command matches
                    late = _infer_late(prev_seq, logged)
                    rep.late_inferred += 1
                rep.shifted += late is not None
        expected = sent_input(plan.u, prev_seq, late)   # the loop's rule (decisions.py)
        prev_seq = plan.u_seq
        rep.replayed += 1
        if np.array_equal(_bits(logged), _bits(expected)):
            rep.matched += 1
            continue
        d = np.abs(logged - expected)
        diff = CycleDiff(rec.get("cycle"), float(d[0]), float(np.max(d[1:4])), late)
        rep.differing += 1
        if rep.first_diff is None:
            rep.first_diff = diff.cycle
        rep.max_df = _nanmax(rep.max_df, diff.df)
        rep.max_deta = _nanmax(rep.max_deta, diff.deta)
        if len(rep.diffs) < rep.MAX_DIFFS:
            rep.diffs.append(diff)
    return rep


def _check_disturbance(estimator, rec, rep):
    """The estimate the loop planned with (the logged one), after recomputing it from the
    logged telemetry and comparing the bits; None when the run had none."""
    logged = rec.get("disturbance")
    if estimator is None:
        return None if logged is None else pack_disturbance(logged["ground"], logged["air"])
    try:
        x = CycleRecord.from_dict(rec).measured_state.vector()
        again = estimator.update(x, float(rec["t_sim"])).to_dict()
    except (KeyError, TypeError, ValueError):
        again = None
    rep.disturbance_checked += 1
    if again != logged:   # the floats compare as their bits (JSON round-trips them exactly)
        rep.disturbance_differing += 1
        if rep.first_disturbance_diff is None:
            rep.first_disturbance_diff = rec.get("cycle")
    _estimator_sent(estimator, rec)
    if logged is None:
        return estimator.vector()
    return pack_disturbance(logged["ground"], logged["air"])


def _estimator_sent(estimator, rec):
    command = _logged_command(rec)
    if np.all(np.isfinite(command)):
        estimator.sent(command)


def _nanmax(a, b):
    if math.isnan(b):
        return a
    return max(a, b)


def _infer_late(prev_seq, logged) -> int | None:
    """The row of the previous plan the logged command is (bit for bit), else the closest one."""
    rows = prev_seq[1:]
    if rows.size == 0:
        return None
    exact = np.flatnonzero(np.all(_bits(rows) == _bits(logged), axis=1))
    if exact.size:
        return int(exact[0]) + 1
    err = np.nanmax(np.abs(rows - logged), axis=1)
    return int(np.argmin(err)) + 1


def replay_log(path):
    """(run, summary, report) for one log: read, summarise, re-plan and compare."""
    run = load_log(path)
    cfg = rebuild_config(run)
    summary = log_summary(run, cfg)
    report = replay_cycles(run.cycles, cfg, summary["seed"])
    return run, summary, report


# ---------------------------------------------------------------------------------- output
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


def main_replay(args) -> int:
    """`twdrone replay LOG [--check] [--repair OUT.mcap]`."""
    run = load_log(args.log)
    cfg = rebuild_config(run)
    print(f"{run.path}:")
    if not run.complete:
        print(f"  note: the log has no footer (cut short); {len(run.cycles)} cycle records "
              "recovered up to its last complete chunk")
    if getattr(args, "repair", None):
        res = repair_log(run.path, args.repair)
        print(f"  repaired copy: {res['path']} ({res['cycles']} cycle records, {res['messages']} "
              f"messages, {res['metadata']} metadata records; source "
              f"{'truncated' if res['truncated'] else 'complete'})")
    summary = log_summary(run, cfg)
    print_log_summary(summary)
    print("replay:")
    report = replay_cycles(run.cycles, cfg, summary["seed"])
    print_report(report)
    if getattr(args, "check", False):
        print(f"check: {'OK' if report.ok else 'FAILED'}")
        return 0 if report.ok else 1
    return 0
