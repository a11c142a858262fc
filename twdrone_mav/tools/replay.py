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

import math
from collections import Counter

import os

import numpy as np

from ..control.cycle import ControlCycle
from ..control.disturbance import DisturbanceEstimator
from ..control.goals import reference_to
from ..errors import LogError
from ..evidence.reader import LoggedRun, log_is_complete, read_run, stream_run
from ..evidence.run_folders import segment_index, segments
from ..evidence.repair import repair_log
from ..evidence.record import CycleRecord
from ..model.fence import Fence
from ..planner.packing import pack_disturbance
from ..planner.reference import goal_reached
from .replay_report import (CycleDiff, ReplayReport, print_log_summary,  # noqa: F401 - replay's API
                            print_report)
from ..control.summary import RunTally
from ..evidence.stats import p50_p99_max



# ---------------------------------------------------------------------------------- reading
def load_log(path) -> LoggedRun:
    """Read a complete or truncated twdrone log (evidence.reader.read_run): LogError if it is
    not one, has no cycles or no config."""
    return read_run(path)


def rebuild_config(run: LoggedRun):
    return run.build_config()


def logged_seed(run: LoggedRun, cfg) -> int:
    """The records' seed, else the run's metadata's, else the config's."""
    return run.seed(cfg.planner.seed)


# ---------------------------------------------------------------------------------- summary
def log_summary(run: LoggedRun, cfg) -> dict:
    """The run's summary from the log alone (telemetry the planner saw, not ground truth), in
    one pass over the cycle records; the figures a live run's summary also has come from the
    same tally (control/summary.RunTally)."""
    tally = RunTally(cfg)
    shifted = null_states = count = 0
    modes, safety, seen = Counter(), Counter(), set()
    last_state, max_alt = None, None
    first = last = None
    t_first = t_last = None
    for rec in map(CycleRecord.coerce, run.records):   # one pass: a streamed run is read once here
        tally.add(rec)
        count += 1
        first = rec if first is None else first
        last = rec
        if isinstance(rec.t_sim, (int, float)):
            t_first = rec.t_sim if t_first is None else t_first
            t_last = rec.t_sim
        if rec.replay is not None:
            shifted += rec.planner is not None and rec.planner.late is not None
        x = None if rec.state is None else rec.state.vector()
        if x is None or not np.all(np.isfinite(x)):
            null_states += 1
        else:
            last_state = x
            max_alt = float(x[2]) if max_alt is None else max(max_alt, float(x[2]))
        if rec.mode:
            modes[rec.mode] += 1
        if rec.safety:
            safety[rec.safety] += 1
        if isinstance(rec.cycle, int):
            seen.add(rec.cycle)
    goal = [float(c) for c in tally.goal]
    if last_state is not None:
        reached, dist, speed = goal_reached(last_state, goal)
    else:
        reached, dist, speed = False, None, None
    return {
        "log": run.path,
        "complete": run.complete,
        "truncated": not run.complete,
        "cycles": count,
        "first_cycle": first.cycle, "last_cycle": last.cycle,
        "missing_cycles": _gaps(seen),
        "planned_cycles": tally.planned,
        "overruns": tally.overruns,
        "shifted_commands": shifted,
        "safe_action_cycles": sum(safety.values()),
        "safe_actions": dict(safety),
        "null_state_cycles": null_states,
        "goal": goal,
        "goal_changes": tally.goal_changes,
        "reached_goal": reached,
        "final_distance_m": dist,
        "final_speed_m_s": speed,
        "max_altitude_m": max_alt,
        "flight_cycles": modes.get("Flight", 0),
        "modes": dict(modes),
        "plan_ms": p50_p99_max(tally.plan_ms) if tally.plan_ms else None,
        "duration_s": (t_last - t_first) if t_first is not None else 0.0,
        "t_wall_last": last.t_wall,
        "seed": logged_seed(run, cfg),
    }


def missing_cycles(cycles) -> list:
    """Cycle indices absent between the first and last record (dropped by a full log queue)."""
    return _gaps({r.cycle for r in map(CycleRecord.coerce, cycles) if isinstance(r.cycle, int)})


def _gaps(seen: set) -> list:
    if not seen:
        return []
    return [c for c in range(min(seen), max(seen) + 1) if c not in seen]


# ---------------------------------------------------------------------------------- replay
def _bits(v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64).view(np.uint64)


def _logged_command(rec: CycleRecord) -> np.ndarray:
    cmd = rec.command
    vals = [None] * 4 if cmd is None else [cmd.f, *(cmd.eta_d or [None, None, None])]
    return np.array([math.nan if v is None else float(v) for v in vals], dtype=np.float64)


def _planned_from(rec: CycleRecord):
    """(x, t_plan) the loop planned from, or None where the record's state or t_plan has nulls."""
    x = None if rec.state is None else rec.state.vector()
    if x is None or not np.all(np.isfinite(x)) or not isinstance(rec.t_plan, (int, float)):
        return None
    return x, float(rec.t_plan)


def replay_cycles(cycles, cfg, seed: int, planner=None) -> ReplayReport:
    """Re-run a fresh Planner(cfg, seed) over the cycle records (CycleRecords or their logged
    dicts) through the loop's own cycle (control/cycle.py) and compare every command."""
    from ..planner.planner import Planner
    cycle = ControlCycle(planner or Planner(cfg, seed=seed), cfg,
                         DisturbanceEstimator(cfg) if cfg.disturbance.enabled else None)
    planner = cycle.planner
    rep = ReplayReport(seed=seed)
    seen = set()
    for rec in map(CycleRecord.coerce, cycles):   # one at a time: a streamed run is never held
        if isinstance(rec.cycle, int):
            seen.add(rec.cycle)
        if rec.fence is not None:   # the fence in force (the autopilot's limits were read at run time)
            planner.set_fence(Fence.from_description(rec.fence.to_dict()))
        if rec.event is not None and rec.event.kind == "resume":   # handed back: a fresh planner
            cycle.restart()
        logged = _logged_command(rec)
        if rec.replay is None:   # the loop did not plan: it held what it sent (the log says what)
            rep.skipped_safe += 1
            cycle.held(logged if np.all(np.isfinite(logged)) else None)
            continue
        rep.planned += 1
        planned_from = _planned_from(rec)
        if planned_from is None:
            rep.skipped_null += 1
            if rec.sensing is not None:   # its frames went into the map all the same
                cycle.sensing.insert_rows(rec.sensing.frames)
                cycle.sensing.insert_depth_rows(rec.sensing.depth)
                cycle.sensing.insert_distance_rows(rec.sensing.distances)
            continue
        x, t_plan = planned_from
        change = rec.reference_change
        if change is not None:
            planner.set_reference(reference_to(change.goal, change.start, change.t0, cfg,
                                               planner.obstacles, planner.fence))
        if planner.warm_start_crc() != rec.replay.u_prev_crc:
            rep.crc_mismatches += 1
            if rep.first_crc_mismatch is None:
                rep.first_crc_mismatch = rec.cycle
        dist = _check_disturbance(cycle, rec, rep)
        stats = rec.planner
        blocks = None if stats is None else stats.blocks_used   # anytime: the prefix it scored
        shift = {}

        def late_of(prev_seq, stats=stats, shift=shift):
            """The shift the loop applied, as logged; an older log without planner.late: the
            row of the previous plan the logged command is."""
            if stats is None or not stats.overrun:
                return False, None
            rep.overruns += 1
            late = stats.late
            if prev_seq is not None and late is None:   # the loop always logs one here
                late = _infer_late(prev_seq, logged)
                rep.late_inferred += 1
            rep.shifted += late is not None
            shift["late"] = late
            return True, late

        expected = cycle.plan(x, t_plan, int(rec.replay.step), dist=dist,
                              blocks=int(blocks) if isinstance(blocks, int) else None,
                              late_of=late_of, flown=logged,
                              logged_sensing=rec.sensing if rec.sensing is not None else False,
                              t_measured=rec.t_sim).u
        rep.replayed += 1
        if np.array_equal(_bits(logged), _bits(expected)):
            rep.matched += 1
            continue
        d = np.abs(logged - expected)
        diff = CycleDiff(rec.cycle, float(d[0]), float(np.max(d[1:4])), shift.get("late"))
        rep.differing += 1
        if rep.first_diff is None:
            rep.first_diff = diff.cycle
        rep.max_df = _nanmax(rep.max_df, diff.df)
        rep.max_deta = _nanmax(rep.max_deta, diff.deta)
        if len(rep.diffs) < rep.MAX_DIFFS:
            rep.diffs.append(diff)
    rep.missing_cycles = _gaps(seen)
    return rep


def _check_disturbance(cycle, rec: CycleRecord, rep):
    """The estimate the loop planned with (the logged one), after recomputing it from the
    logged telemetry (cycle.estimate) and comparing the bits; None when the run had none."""
    logged = rec.disturbance
    if cycle.disturbance is None:
        return None if logged is None else pack_disturbance(logged.ground, logged.air)
    try:
        again, vector = cycle.estimate(rec.measured_state.vector(), float(rec.t_sim))
        again = again.to_dict()
    except (AttributeError, TypeError, ValueError):
        again, vector = None, cycle.disturbance.vector()
    rep.disturbance_checked += 1
    if again != (None if logged is None else logged.to_dict()):   # floats compare as their bits
        rep.disturbance_differing += 1
        if rep.first_disturbance_diff is None:
            rep.first_disturbance_diff = rec.cycle
    return vector if logged is None else pack_disturbance(logged.ground, logged.air)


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
    """(run, summary, report) for one log or run folder: summarise, re-plan and compare, in two
    passes over its records (streamed: none held)."""
    run = stream_run(path)
    cfg = rebuild_config(run)
    summary = log_summary(run, cfg)
    report = replay_cycles(run.records, cfg, summary["seed"])
    return run, summary, report


def _segments_beside(path) -> list[str]:
    """The segments of the run folder that the log file ``path`` is one of ([] for another file)."""
    folder = os.path.dirname(os.path.abspath(path))
    if segment_index(os.path.basename(path)) is None:
        return []
    return segments(folder)


def main_replay(args) -> int:
    """`twdrone replay LOG [--check] [--repair OUT.mcap]`: the records streamed twice (the
    summary's pass, the replay's), so an hour's log replays in bounded memory."""
    run = stream_run(args.log)
    cfg = rebuild_config(run)
    print(f"{run.path}:")
    if getattr(args, "repair", None) and os.path.isdir(run.path):
        bad = [f for f in segments(run.path) if not log_is_complete(f)]
        raise LogError(f"{run.path}: --repair takes one segment's file; "
                       + (f"the one cut short: {bad[0]}" if bad else "every segment is complete"))
    summary = log_summary(run, cfg)
    if not run.complete:
        print(f"  note: the log has no footer (cut short); {summary['cycles']} cycle records "
              "recovered up to its last complete chunk")
    if os.path.isdir(run.path):
        print(f"  segments: {', '.join(os.path.basename(f) for f in segments(run.path))}")
    elif len(siblings := _segments_beside(run.path)) > 1:
        print(f"  note: one segment of {len(siblings)}; give the folder for the whole run "
              f"(a later segment alone does not replay from its warm start)")
    if getattr(args, "repair", None):
        res = repair_log(run.path, args.repair)
        print(f"  repaired copy: {res['path']} ({res['cycles']} cycle records, {res['messages']} "
              f"messages, {res['metadata']} metadata records; source "
              f"{'truncated' if res['truncated'] else 'complete'})")
    print_log_summary(summary)
    print("replay:")
    report = replay_cycles(run.records, cfg, summary["seed"])
    print_report(report)
    if getattr(args, "check", False):
        print(f"check: {'OK' if report.ok else 'FAILED'}")
        return 0 if report.ok else 1
    return 0
