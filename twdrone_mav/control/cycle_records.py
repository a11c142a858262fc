"""The CycleRecord each kind of cycle makes (evidence/record.py is the format; this is what the
loop puts in it). One record a cycle, planned or not, goes to the log and the per-cycle hook."""
from __future__ import annotations

import math

import numpy as np

from ..evidence.record import (CycleRecord, PlannerStats, PlanRecord, ReferenceRecord, ReplayKey,
                               StateRecord, vec)
from ..model.dynamics import MODE_NAMES
from ..planner.kernels import SPACE_NAMES


def finite_or_none(v):
    return float(v) if v is not None and math.isfinite(v) else None


def state_of(x) -> StateRecord:
    """The telemetry as logged: unknown when it is not finite."""
    return StateRecord.of(x) if x is not None and np.all(np.isfinite(x)) else StateRecord.unknown()


def unplanned(step, sample, t_wall, command, safety, event=None) -> CycleRecord:
    """A cycle that did not plan: the safe action, a standby (command sent), a silent takeover
    (command None)."""
    return CycleRecord(cycle=step, t_sim=finite_or_none(sample.t_vehicle), t_wall=t_wall,
                       state=state_of(sample.x), command=command, safety=safety, event=event)


def planned(step, sample, t_wall, *, x, delay, t_plan, result, reference_at, command, seed, crc,
            goals, reference_change, fence, estimate, timing) -> CycleRecord:
    """A planned cycle. x: the state planned from (measured, or predicted by delay s);
    result: cycle.Planned; reference_at: the reference sample (xi_d, xi_dot_d, ...) at t_plan."""
    plan, s = result.plan, result.plan.stats
    return CycleRecord(
        cycle=step, t_sim=sample.t_vehicle, t_wall=t_wall, t_plan=t_plan,
        state=StateRecord.of(x), measured=StateRecord.of(sample.x) if delay else None,
        latency_s=delay,
        reference=ReferenceRecord(xi_d=vec(reference_at[0:3]), xi_dot_d=vec(reference_at[3:6])),
        mode=MODE_NAMES[plan.mode], input_space=SPACE_NAMES[plan.space], command=command,
        planner=PlannerStats(min_cost=s["min_cost"], mean_cost=s["mean_cost"], ess=s["ess"],
                             lambda_=s["lambda"], collide_frac=s["collide_frac"],
                             plan_ms=s["plan_ms"], aux_weight=s["aux_weight"],
                             blocks_used=s["blocks_used"], samples_used=s["samples_used"],
                             overrun=result.overrun, late=result.late, cost_terms=s["cost_terms"],
                             contact_cooled=s["contact_cooled"]),
        plan=PlanRecord(positions=plan.trajectory.round(4).tolist()),
        replay=ReplayKey(seed=seed, step=step, u_prev_crc=crc),
        goals=goals, reference_change=reference_change, fence=fence, disturbance=estimate,
        timing=timing, sensing=result.sensed)
