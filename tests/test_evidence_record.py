"""The typed cycle record (evidence/record.py): its dict is the JSON the logs have always held
(keys, order, values) and its schema is the one the logs carry (twdrone.Cycle)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from helpers.inprocess import realtime_loop, small_config
from twdrone_mav.evidence.record import (CommandRecord, CycleRecord, GoalDecision, PlannerStats,
                                         PlanRecord, ReferenceChange, ReferenceRecord, ReplayKey,
                                         StateRecord, cycle_schema, state_dict, state_from_dict)

# evidence/log.py's CYCLE_SCHEMA literal as it was before the schema was derived from CycleRecord
# (the schema is part of every log written, so it must not change by a byte)
_NUM = {"type": ["number", "null"]}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
LOGGED_SCHEMA = {
    "title": "twdrone.Cycle",
    "description": "One control cycle of twdrone-mav (see twdrone_mav/record.py); world frame NWU z-up",
    "type": "object",
    "required": ["cycle", "t_sim", "t_wall", "state", "mode"],
    "properties": {
        "cycle": {"type": "integer", "minimum": 0},
        "t_sim": _NUM, "t_wall": {"type": "number"}, "t_plan": _NUM,
        "state": {"type": "object", "required": ["xi", "eta", "xi_dot", "eta_dot"],
                  "properties": {k: _VEC3 for k in ("xi", "eta", "xi_dot", "eta_dot")}},
        "reference": {"type": ["object", "null"],
                      "properties": {"xi_d": _VEC3, "xi_dot_d": _VEC3}},
        "mode": {"enum": ["O-Ground", "N-Ground", "Flight", None]},  # null: a safe-action cycle
        "input_space": {"enum": ["ground", "flight", None]},
        "command": {"type": ["object", "null"], "properties": {
            "f": _NUM, "eta_d": _VEC3, "tau": {"oneOf": [_VEC3, {"type": "null"}]},
            "thrust_norm": _NUM}},
        "planner": {"type": ["object", "null"], "properties": {
            "min_cost": _NUM, "mean_cost": _NUM, "ess": _NUM, "lambda": _NUM, "collide_frac": _NUM,
            "plan_ms": _NUM, "blocks_used": {"type": "integer"}, "samples_used": {"type": "integer"},
            "overrun": {"type": "boolean"},
            "cost_terms": {"type": "object", "additionalProperties": _NUM}}},
        "plan": {"type": ["object", "null"],
                 "properties": {"positions": {"type": "array", "items": _VEC3}}},
        "replay": {"type": ["object", "null"], "properties": {
            "seed": {"type": "integer"}, "step": {"type": "integer"}, "u_prev_crc": {"type": "integer"}}},
        "safety": {"type": ["string", "null"]},
        "goals": {"type": ["array", "null"], "items": {"type": "object", "properties": {
            "goal": _VEC3, "accepted": {"type": "boolean"}, "reason": {"type": ["string", "null"]}}}},
        "reference_change": {"type": ["object", "null"], "properties": {
            "start": _VEC3, "goal": _VEC3, "t0": {"type": "number"}}},
    },
}

S3 = {"xi": [1.0, 2.0, 0.5], "eta": [0.3, 0.0, 0.0], "xi_dot": [0.2, 0.0, 0.0], "eta_dot": [0.0, 0.0, 0.0]}
# a planned and a safe-action record as the loop wrote them (dict literals of loop.py before the
# record was typed): keys in this order
PLANNED = {
    "cycle": 7, "t_sim": 1.14, "t_wall": 1.7e9, "t_plan": 0.155,
    "state": S3, "measured": S3, "latency_s": 0.015,
    "reference": {"xi_d": [0.1, 0.2, 0.0], "xi_dot_d": [0.3, 0.4, 0.0]},
    "mode": "N-Ground", "input_space": "ground",
    "command": {"f": 3.5, "eta_d": [0.3, 0.1, 0.0], "tau": None, "thrust_norm": 0.25},
    "planner": {"min_cost": 1.0, "mean_cost": 2.0, "ess": 30.5, "lambda": 4.0, "collide_frac": 0.1,
                "plan_ms": 6.5, "aux_weight": 0.2, "blocks_used": 3, "samples_used": 768,
                "overrun": True, "late": 2, "cost_terms": {"tracking": 1.0, "collision": 0.0},
                "contact_cooled": 1},
    "plan": {"positions": [[1.0, 2.0, 0.5], [1.1, 2.0, 0.5]]},
    "replay": {"seed": 4, "step": 7, "u_prev_crc": 123456},
    "safety": None,
    "goals": [{"goal": [1.0, 0.0, 0.0], "source": [255, 190], "t_wall": 1.7e9 - 1, "accepted": True,
               "reason": None}],
    "reference_change": {"start": [1.0, 2.0, 0.5], "goal": [1.0, 0.0, 0.0], "t0": 0.155},
}
NAN3 = [None, None, None]
SAFE = {
    "cycle": 8, "t_sim": None, "t_wall": 1.7e9 + 0.02, "t_plan": None,
    "state": {"xi": NAN3, "eta": NAN3, "xi_dot": NAN3, "eta_dot": NAN3},
    "reference": None, "mode": None, "input_space": None,
    "command": {"f": 8.5, "eta_d": [0.3, 0.0, 0.0], "tau": [0.0, 0.0, 0.0], "thrust_norm": 0.6},
    "planner": None, "plan": None, "replay": None, "safety": "nan state", "goals": None,
    "reference_change": None,
}


def _bytes(d) -> str:
    return json.dumps(d, separators=(",", ":"))


def test_the_schema_is_derived_and_is_the_logged_one_byte_for_byte():
    assert json.dumps(cycle_schema()) == json.dumps(LOGGED_SCHEMA)


def test_a_planned_record_built_from_its_parts_is_the_logged_dict():
    rec = CycleRecord(
        cycle=7, t_sim=1.14, t_wall=1.7e9, t_plan=0.155, state=StateRecord(**S3),
        measured=StateRecord(**S3), latency_s=0.015,
        reference=ReferenceRecord(xi_d=[0.1, 0.2, 0.0], xi_dot_d=[0.3, 0.4, 0.0]),
        mode="N-Ground", input_space="ground",
        command=CommandRecord(f=3.5, eta_d=[0.3, 0.1, 0.0], tau=None, thrust_norm=0.25),
        planner=PlannerStats(min_cost=1.0, mean_cost=2.0, ess=30.5, lambda_=4.0, collide_frac=0.1,
                             plan_ms=6.5, aux_weight=0.2, blocks_used=3, samples_used=768,
                             overrun=True, late=2,
                             cost_terms={"tracking": 1.0, "collision": 0.0}, contact_cooled=1),
        plan=PlanRecord(positions=[[1.0, 2.0, 0.5], [1.1, 2.0, 0.5]]),
        replay=ReplayKey(seed=4, step=7, u_prev_crc=123456),
        goals=[GoalDecision(goal=[1.0, 0.0, 0.0], source=[255, 190], t_wall=1.7e9 - 1,
                            accepted=True, reason=None)],
        reference_change=ReferenceChange(start=[1.0, 2.0, 0.5], goal=[1.0, 0.0, 0.0], t0=0.155))
    assert _bytes(rec.to_dict()) == _bytes(PLANNED)


def test_a_safe_record_has_no_measured_or_latency_keys():
    rec = CycleRecord(cycle=8, t_sim=None, t_wall=1.7e9 + 0.02, state=StateRecord.unknown(),
                      command=CommandRecord(f=8.5, eta_d=[0.3, 0.0, 0.0], tau=[0.0, 0.0, 0.0],
                                            thrust_norm=0.6),
                      safety="nan state")
    assert _bytes(rec.to_dict()) == _bytes(SAFE)
    assert "measured" not in rec.to_dict() and "latency_s" not in rec.to_dict()


def test_from_dict_reads_back_what_to_dict_wrote_and_old_logs_without_new_keys():
    for d in (PLANNED, SAFE):
        rec = CycleRecord.from_dict(json.loads(json.dumps(d)))
        assert _bytes(rec.to_dict()) == _bytes(d)
    rec = CycleRecord.from_dict(json.loads(json.dumps(PLANNED)))
    assert rec.planner.lambda_ == 4.0 and rec.goals[0].source == [255, 190]
    assert rec.reference_change.t0 == 0.155 and rec.measured_state is rec.measured
    old = json.loads(json.dumps(PLANNED))
    del old["planner"]["late"], old["measured"]          # a log from before they were recorded
    del old["planner"]["contact_cooled"]
    rec = CycleRecord.from_dict(old)
    assert rec.planner.contact_cooled is None
    assert rec.planner.late is None and rec.measured is None and rec.measured_state is rec.state


def test_state_helpers_round_trip():
    x = np.arange(12, dtype=float) / 7.0
    assert np.array_equal(StateRecord.of(x).vector(), x)
    assert np.array_equal(state_from_dict(state_dict(x)), x)
    assert list(state_dict(x)) == ["xi", "eta", "xi_dot", "eta_dot"]
    assert np.all(np.isnan(StateRecord.unknown().vector()))


def test_the_loop_hands_the_logger_the_records_dict(monkeypatch):
    """A real-time run in process: every logged dict reads back into the same bytes, and the
    per-cycle hook gets the CycleRecord that dict was made of."""
    cfg = small_config()
    loop, _, _, rec = realtime_loop(monkeypatch, cfg, duration=0.1)
    typed = []
    loop.status = typed.append
    loop.run()
    assert len(rec.records) == len(typed) == 5
    for d, r in zip(rec.records, typed):
        assert isinstance(r, CycleRecord) and _bytes(r.to_dict()) == _bytes(d)
        assert _bytes(CycleRecord.from_dict(json.loads(_bytes(d))).to_dict()) == _bytes(d)
        # disturbance.enabled (the default) adds its key (absent when off), real time the
        # cycle's timing last (absent in lockstep)
        assert list(d) == [*PLANNED, "disturbance", "timing"]
        assert set(d["disturbance"]) == {"ground", "air", "residual", "frozen"}
        t = d["timing"]
        assert set(t) == {"wake_late", "pre", "prep", "score", "after", "send", "busy", "cpu",
                          "reserve", "prev_log"}
        assert all(v >= 0 for v in t.values()), t
        assert t["prep"] + t["score"] + t["after"] == pytest.approx(d["planner"]["plan_ms"], abs=0.01)
