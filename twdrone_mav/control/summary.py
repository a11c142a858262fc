"""summary.json (docs/design.md 4): one pass over a run's cycle records, then the figures.

`RunTally.add(record)` takes each CycleRecord as the loop makes it (session.per_cycle, on the
control thread: counts, a few floats, the telemetry figures' clearances), so the records need
not be kept; nor does it keep anything per cycle (issue 35: an hour's run takes the memory of
a minute's): its percentiles are streaming.Quantiles (exact up to EXACT_N cycles, within
ALPHA = 0.5 % beyond), its control quality quality.StreamingQuality. `make_summary` builds
summary.json once from the tally, the LoopResult (how the run ended, the loop's jitter), the
SITL's ground truth where there is one (else the figures estimated from telemetry,
telemetry_figures.py, listed under `estimated`) and the counters of the logger, the link and
the live view.
"""
from __future__ import annotations

import math

import numpy as np

from .. import __version__
from ..evidence.quality import StreamingQuality
from ..evidence.stats import p50_p99_max, percentiles, rounded
from ..evidence.record import CycleRecord
from ..evidence.streaming import Quantiles
from ..evidence.telemetry_figures import ESTIMATED_KEYS, TelemetryFigures
from ..planner.reference import goal_reached
from .decisions import AT_REST, NAN_STATE, YIELDED


class RunTally:
    """What the summary needs of a run's cycle records, gathered one record at a time."""

    def __init__(self, cfg):
        self.goal = np.asarray(cfg.scenario.goal, dtype=float)   # the goal flown at the end
        self.figures = TelemetryFigures(cfg)
        self.cycles = self.planned = self.safe_cycles = self.overruns = self.yielded_cycles = 0
        self.rest_cycles = 0
        self.goal_changes = self.goals_refused = 0
        self.contact_cooled = 0         # planned cycles whose weights the contact guard cooled
        v = cfg.vehicle   # of the planned cycles: their commands, altitudes and ESS
        self.quality = StreamingQuality(v.m, v.g, cfg.planner.angle_max)
        self.plan_ms, self.samples_used, self.latency_ms = Quantiles(), Quantiles(), Quantiles()
        self.disturbance = None         # the last cycle's estimate (DisturbanceRecord), if any
        self.disturbance_frozen = 0     # planned cycles whose estimate was frozen
        self.timing = {}                # real time: each TimingRecord part's Quantiles
        self.last_state = None          # the last valid telemetry state (12,)
        self.t_vehicle_end = math.nan   # and its stamp

    @classmethod
    def of(cls, cfg, records) -> "RunTally":
        tally = cls(cfg)
        for rec in records:
            tally.add(rec)
        return tally

    def add(self, rec: CycleRecord) -> None:
        self.cycles += 1
        self.figures.add(rec)
        self.goals_refused += sum(not g.accepted for g in rec.goals or ())
        if rec.reference_change is not None and rec.reference_change.purpose is None:
            self.goal = np.asarray(rec.reference_change.goal, dtype=float)
            self.goal_changes += 1
        measured = rec.measured_state
        if rec.safety != NAN_STATE:   # valid telemetry (a planned cycle, or a stale one)
            self.last_state = measured.vector()
            self.t_vehicle_end = math.nan if rec.t_sim is None else rec.t_sim
        p = rec.planner
        if rec.safety == YIELDED:   # the pilot had the vehicle: not a safe action of ours
            self.yielded_cycles += 1
            return
        if rec.safety == AT_REST:   # set down, at rest before the disarm: not a safe action
            self.rest_cycles += 1
            return
        if p is None:
            self.safe_cycles += 1
            return
        self.planned += 1
        if rec.disturbance is not None:
            self.disturbance = rec.disturbance
            self.disturbance_frozen += rec.disturbance.frozen is not None
        self.overruns += p.overrun
        self.contact_cooled += bool(p.contact_cooled)
        self.plan_ms.add(p.plan_ms)
        self.quality.add((rec.command.f, *rec.command.eta_d), measured.xi[2], p.ess)
        if p.samples_used is not None:   # a log from before the anytime planner has none
            self.samples_used.add(p.samples_used)
        if rec.latency_s:
            self.latency_ms.add(1e3 * rec.latency_s)
        if rec.timing is not None:
            for part, ms in rec.timing.to_dict().items():
                if part not in self.timing:
                    self.timing[part] = Quantiles()
                self.timing[part].add(ms)


def make_summary(cfg, tally: RunTally, result, truth, log_stats, link_counters,
                 live_stats=None) -> dict:
    """summary.json: truth is the SITL's ground truth dict or None (then the figures are
    estimated from telemetry); live_stats the live view's counters (None: no live view)."""
    if truth:
        x = np.asarray(truth["state"], dtype=float)
        outcome = {"source": "sitl ground truth", "sitl_plant": truth.get("plant", "paper"),
                   "collisions": int(truth["collisions"]), "collided": truth["collisions"] > 0,
                   "min_clearance_m": truth["min_clearance"], "max_altitude_m": truth["max_altitude"],
                   "flight_time_s": truth["flight_time"], "ground_time_s": truth["ground_time"],
                   "crashed": truth.get("crashed"),   # tipped over / diverged (sitl/vehicle.py)
                   "crash_seen": result.crashed}      # what the companion saw of it (ending.py)
    else:
        x = np.full(12, np.nan) if tally.last_state is None else tally.last_state
        estimates = tally.figures.summary()
        outcome = {"source": "vehicle telemetry", **{k: estimates[k] for k in ESTIMATED_KEYS},
                   "estimated": [k for k in ESTIMATED_KEYS if estimates[k] is not None],
                   "crashed": result.crashed}   # the vehicle's word or its attitude (ending.py)
    reached, dist, speed = goal_reached(x, tally.goal)
    plan = tally.plan_ms if tally.plan_ms else np.zeros(1)
    summary = {
        **outcome,
        "goal": [float(c) for c in tally.goal],
        "goal_changes": tally.goal_changes,
        "goals_refused": tally.goals_refused + result.references_failed,
        "reached_goal": reached,
        "final_distance_m": dist if math.isfinite(dist) else None,
        "final_speed_m_s": speed if math.isfinite(speed) else None,
        "duration_s": (tally.t_vehicle_end - result.t_vehicle_start)
        if math.isfinite(tally.t_vehicle_end) and math.isfinite(result.t_vehicle_start) else 0.0,
        "cycles": tally.cycles,
        "planned_cycles": tally.planned,
        "safe_action_cycles": tally.safe_cycles,
        "plan_ms": p50_p99_max(plan),
        "overruns": tally.overruns,
        "overruns_in_a_row_max": result.overruns_in_a_row_max,
        "bad_telemetry_fraction_max": result.bad_fraction_max,
        "yielded_cycles": tally.yielded_cycles,
        "events": [e.to_dict() for e in result.events],
        "stopped_by": result.stopped_by,
        "battery": result.battery,
        "guide": result.guide,
        "fence": result.fence,
        "stop": _stop_report(result.stop_report),
        "params_restored": result.params_restored,
        "params_left_behind": result.params_left_behind,
        "set_down": result.set_down,
        "at_rest": result.at_rest,
        "sensing": result.sensing,
        "seed": cfg.planner.seed,
        "log": {k: log_stats.get(k) for k in ("path", "segments", "cycles_written", "cycles_dropped",
                                               "mavlink_dropped", "bytes", "catch_ups",
                                               "sensing_rows_undrawn")},
        "link": link_counters,
        "version": __version__,
        "config": cfg.to_dict(),
        **tally.quality.figures(),
    }
    if tally.samples_used:
        used = tally.samples_used
        summary["samples_used"] = {"p50": used.percentile(50), "min": int(used.min),
                                   "K": cfg.planner.K}
        # the contact guard (planner.py _keep_contact) changed the weights in these cycles
        summary["contact_cooled_cycles"] = tally.contact_cooled
    if tally.latency_ms:
        summary["latency_compensated_ms"] = percentiles(tally.latency_ms)
    if result.jitter_ms:
        summary["loop_jitter_ms"] = p50_p99_max(result.jitter_ms)
    if result.realtime is not None:   # real time: calibration, priority, reserve, where time went
        summary["realtime"] = {**result.realtime, **_timing_summary(tally.timing, tally.planned,
                                                                   tally.overruns)}
    if truth and truth.get("cpu_s") is not None and truth.get("cpu_sim_s"):
        summary["sitl_cpu_per_sim_s"] = round(truth["cpu_s"] / truth["cpu_sim_s"], 4)
    if tally.disturbance is not None:   # disturbance.enabled (control/disturbance.py)
        summary["disturbance"] = {"ground": tally.disturbance.ground, "air": tally.disturbance.air,
                                  "frozen_cycles": tally.disturbance_frozen}
    if live_stats is not None:
        summary["live"] = live_stats
    return summary


def _timing_summary(timing: dict, planned: int, overruns: int) -> dict:
    """p50 / p99 of each part of a planned cycle's time (TimingRecord), ms."""
    out = {"overrun_fraction": round(overruns / planned, 5) if planned else None}
    if timing:
        out["timing_ms"] = {k: rounded(percentiles(q)) for k, q in timing.items()}
    return out


def _stop_report(report):
    """land_and_disarm()'s outcome (None where the run did not land: lockstep sims)."""
    if report is None:
        return None
    return {"landed": bool(report.landed), "disarmed": bool(report.disarmed),
            "problems": list(report.problems)}
