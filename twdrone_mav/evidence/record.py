"""The per-cycle record: what the control loop hands the logger once per control cycle.

`CycleRecord` (below) is the one description of a record: its fields say the JSON keys, their
order and their types, `to_dict()` makes the JSON dict the log holds, `CycleRecord.from_dict`
reads one back, and `cycle_schema()` derives the log's JSON schema (twdrone.Cycle) from the
same fields. All vectors are in the paper's world frame (NWU, z up; angles eta = [psi, theta,
phi]); a vector is a list of 3 floats, NaN written as null.

The schema is part of every log written, so it stays as logs have carried it so far: the fields
marked ``in_schema=False`` (``measured``, ``latency_s``, ``planner.aux_weight``,
``planner.late``, ``planner.contact_cooled``, a goal's ``source`` and ``t_wall``, ``event``, ``battery``, ``fence``,
``disturbance``) are logged but not described in it.
"""
from __future__ import annotations

import dataclasses
import functools
import types
import typing
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np

from ..model.dynamics import MODE_NAMES
from ..planner.kernels import SPACE_NAMES

CYCLE_TOPIC = "/twdrone/cycle"
CYCLE_SCHEMA_NAME = "twdrone.Cycle"
SCHEMA_DESCRIPTION = ("One control cycle of twdrone-mav (see twdrone_mav/record.py); "
                      "world frame NWU z-up")   # as logs have carried it (the module has moved)

Vec3 = Annotated[list, "vec3"]   # [x, y, z] (floats; NaN written as null)


def spec(*, key=None, required=False, finite=False, nullable=False, in_schema=True, enum=None,
         minimum=None, default=dataclasses.MISSING):
    """A record field's JSON facts: key (when the attribute cannot be named so: "lambda"),
    required / finite (a number that is never NaN) / nullable (the schema admits null) /
    enum / minimum as the schema says them, in_schema=False for a field the schema omits."""
    meta = {"key": key, "required": required, "finite": finite, "nullable": nullable,
            "in_schema": in_schema, "enum": enum, "minimum": minimum}
    return field(default=default, metadata=meta)


class Record:
    """to_dict / from_dict for the record dataclasses, driven by their fields."""

    def to_dict(self) -> dict:
        omit = self._omitted()
        return {key: _to_json(getattr(self, name))
                for name, key, _, _ in _layout(type(self)) if name not in omit}

    @classmethod
    def from_dict(cls, d: dict):
        """The record of a logged dict; a key the log lacks (an older log) reads as None."""
        return cls(**{name: _from_json(tp, d.get(key)) for name, key, tp, _ in _layout(cls)})

    def _omitted(self) -> tuple:
        return ()


@dataclass(kw_only=True)
class StateRecord(Record):
    xi: Vec3 = spec(required=True)
    eta: Vec3 = spec(required=True)
    xi_dot: Vec3 = spec(required=True)
    eta_dot: Vec3 = spec(required=True)

    @classmethod
    def of(cls, x) -> "StateRecord":
        x = np.asarray(x, dtype=float)
        return cls(xi=vec(x[0:3]), eta=vec(x[3:6]), xi_dot=vec(x[6:9]), eta_dot=vec(x[9:12]))

    @classmethod
    def unknown(cls) -> "StateRecord":
        """A state with nothing finite in it (a safe action on a NaN state)."""
        nan3 = [None, None, None]
        return cls(xi=nan3, eta=nan3, xi_dot=nan3, eta_dot=nan3)

    def vector(self) -> np.ndarray:
        """x (12,); None (null) reads as NaN."""
        return np.array([np.nan if v is None else v
                         for v in (*self.xi, *self.eta, *self.xi_dot, *self.eta_dot)], dtype=float)


@dataclass(kw_only=True)
class ReferenceRecord(Record):
    """The reference at t_plan."""
    xi_d: Vec3
    xi_dot_d: Vec3


@dataclass(kw_only=True)
class CommandRecord(Record):
    """What was sent: f (N), eta_d, the last torque (output = torque, lockstep) and the
    normalised thrust on the wire."""
    f: float
    eta_d: Vec3
    tau: Vec3 | None = None
    thrust_norm: float


@dataclass(kw_only=True)
class PlannerStats(Record):
    """The planning step's figures (best sample's cost terms). late: on an overrun, the row of
    the previous plan that was sent instead (None: the plan's own first input)."""
    min_cost: float
    mean_cost: float
    ess: float
    lambda_: float = spec(key="lambda")
    collide_frac: float
    plan_ms: float
    aux_weight: float = spec(in_schema=False)
    blocks_used: int
    samples_used: int
    overrun: bool
    late: int | None = spec(in_schema=False, default=None)
    cost_terms: dict[str, float]   # tracking, velocity, input, control, collision, terminal
    # the contact guard's coolings this step (Planner._keep_contact: 0 none, CONTACT_TRIES + 1
    # the best sample itself); None in logs before it was recorded
    contact_cooled: int | None = spec(in_schema=False, default=None)


@dataclass(kw_only=True)
class PlanRecord(Record):
    positions: list[Vec3]   # the optimal trajectory over the horizon


@dataclass(kw_only=True)
class ReplayKey(Record):
    """What a replay needs to re-run the step."""
    seed: int
    step: int
    u_prev_crc: int


@dataclass(kw_only=True)
class GoalDecision(Record):
    """A goal received at run time and decided on this cycle (control/goals.py)."""
    goal: Vec3
    source: list[int] = spec(in_schema=False)   # [sysid, compid]
    t_wall: float = spec(in_schema=False)
    accepted: bool
    reason: str | None = None


@dataclass(kw_only=True)
class ReferenceChange(Record):
    """From this cycle on the planner flies goals.reference_to(goal, start, t0). purpose:
    "set down" where the run is ending and the goal is the spot the companion chose (the run's
    goal stays what it was); "map" for the guide rebuilt on the sensed map (SensingRecord.replan,
    control/map_replan.py); no key otherwise."""
    start: Vec3
    goal: Vec3
    t0: float = spec(finite=True)
    purpose: str | None = spec(in_schema=False, default=None)
    velocity: Vec3 | None = spec(in_schema=False, default=None)   # "map": the vehicle's, taken over in motion

    def _omitted(self):
        return tuple(k for k in ("purpose", "velocity") if getattr(self, k) is None)


@dataclass(kw_only=True)
class EventRecord(Record):
    """Something that happened to the run this cycle (control/decisions.py): "takeover" (the
    pilot took the vehicle: mode, disarmed, or an RC kill), "resume" (handed back: the planner
    starts afresh from this cycle), "telemetry_lost" / "bad_telemetry" / "estimator_bad" /
    "overruns" (the escalations that end the run), "fence_breach" (outside the fence: held or
    landed, safety.fence_breach)."""
    kind: str
    text: str                  # in words, as summary.json's stopped_by says it
    mode: str | None = None    # the vehicle's mode from its HEARTBEAT (takeover, resume)
    t_wall: float              # time.time() when the loop decided


@dataclass(kw_only=True)
class BatteryRecord(Record):
    """The vehicle's battery as last reported when the cycle ran (link BatterySample); a field
    the vehicle does not report is None."""
    voltage: float | None = None     # V, the pack's
    current: float | None = None     # A
    remaining: float | None = None   # fraction 0..1

    @classmethod
    def of(cls, sample) -> "BatteryRecord | None":
        if sample is None:
            return None
        return cls(voltage=sample.voltage, current=sample.current, remaining=sample.remaining)


@dataclass(kw_only=True)
class FenceRecord(Record):
    """The fence in force (model.fence.Fence.describe), logged on the first planned cycle where
    there is one: the autopilot's limits are read at run time, so replay needs them."""
    polygon: list[list[float]] | None = None   # [[x, y], ...] (safety.fence)
    circle: list[float] | None = None          # [cx, cy, r] (GF_MAX_HOR_DIST around home)
    ceiling_m: float | None = None
    margin_m: float = 0.0
    sources: list[str] = field(default_factory=list)


@dataclass(kw_only=True)
class DisturbanceRecord(Record):
    """The disturbance estimate the planner used this cycle (control/disturbance.py), m/s^2,
    world frame: ground (x, y), air (x, y, z); the cycle's residual (None when frozen) and why
    the estimate was frozen (None when it was updated)."""
    ground: list[float]
    air: Vec3
    residual: Vec3 | None = None
    frozen: str | None = None


@dataclass(kw_only=True)
class SensingRecord(Record):
    """The range frames the map took this cycle (control/sensing.py), each as frame_row logs it
    ([time_usec, increment, angle_offset, min_cm, max_cm, frame, x, y, z, psi, theta, phi, the
    distances]), then its depth images as model/depth_wire.log_row logs them (intrinsics, pose,
    the ranges as base64 uint16 mm; null without one): a replay inserts them again, in that
    order; update_ms is this machine's, not replayed."""
    frames: list[list[float]]
    points: int = 0
    update_ms: float | None = None
    depth_frames: int = 0     # depth images the map took too (the rows in `depth`)
    depth: list[list] | None = None
    map_taken: bool = False   # the map was copied for the guide's rebuild (control/map_replan.py)
    replan: ReferenceChange | None = None   # the guide rebuilt on the map flown from this cycle
    replan_failed: str | None = None   # why a rebuild done this cycle found no path (the old flies on)
    tracks: list[list[float]] | None = None   # the movers planned around: [id, x, y, vx, vy, half width]
    distances: list[list[float]] | None = None   # DISTANCE_SENSOR readings (sensing.distance_row)


@dataclass(kw_only=True)
class TimingRecord(Record):
    """Where a real-time cycle's wall time went, ms (control/loop.py; benchmarks/loop_profile.py):
    woken late after its deadline; from waking to the plan (telemetry, checks, estimate,
    latency prediction, goals); the planning step's parts (before scoring, scoring, after);
    from the plan to the command sent; the control thread's CPU time over the cycle (busy wall
    minus cpu: waiting for the GIL or a core); the reserve after scoring; the previous cycle's
    record building and hand-off to the log."""
    wake_late: float
    pre: float
    prep: float
    score: float
    after: float
    send: float
    busy: float
    cpu: float
    reserve: float
    prev_log: float


@dataclass(kw_only=True)
class CycleRecord(Record):
    """One control cycle (one record per cycle, none skipped). A safe-action cycle (``safety``:
    "stale telemetry", "nan state", "estimator bad") has no t_plan, reference, mode, planner, plan or replay, and
    its dict no ``measured`` / ``latency_s`` keys."""
    cycle: int = spec(required=True, minimum=0)
    t_sim: float | None = spec(required=True)      # vehicle time of the state (sim time in lockstep)
    t_wall: float = spec(required=True, finite=True)   # time.time() when the cycle started
    t_plan: float | None = None    # the reference time the planner used (s since the run's start)
    state: StateRecord = spec(required=True)       # the state the planner saw
    # the telemetry's state, when latency compensation predicted `state` from it (else None),
    # and the delay it compensated (0 when none)
    measured: StateRecord | None = spec(in_schema=False, default=None)
    latency_s: float | None = spec(in_schema=False, default=None)
    reference: ReferenceRecord | None = None
    mode: str | None = spec(required=True, enum=MODE_NAMES, default=None)   # eq. 4
    input_space: str | None = spec(enum=SPACE_NAMES, default=None)          # eq. 11
    command: CommandRecord = spec(nullable=True)   # always sent; the logged schema admits null
    planner: PlannerStats | None = None
    plan: PlanRecord | None = None
    replay: ReplayKey | None = None
    safety: str | None = None      # the safe action in force this cycle
    goals: list[GoalDecision] | None = None
    reference_change: ReferenceChange | None = None
    # logged only on the cycles it happens (no key otherwise: the logs' bytes stay as they were)
    event: EventRecord | None = spec(in_schema=False, default=None)
    # where the vehicle reports a battery (older logs, and vehicles without one: no key)
    battery: BatteryRecord | None = spec(in_schema=False, default=None)
    fence: FenceRecord | None = spec(in_schema=False, default=None)   # likewise (the first planned)
    # with disturbance.enabled only (no key otherwise)
    disturbance: DisturbanceRecord | None = spec(in_schema=False, default=None)
    timing: TimingRecord | None = spec(in_schema=False, default=None)   # real-time planned cycles
    sensing: SensingRecord | None = spec(in_schema=False, default=None)   # frames the map took

    def _omitted(self):
        omit = () if self.planner is not None else ("measured", "latency_s")
        omit = omit if self.timing is not None else (*omit, "timing")
        omit = omit if self.fence is not None else (*omit, "fence")
        omit = omit if self.disturbance is not None else (*omit, "disturbance")
        omit = omit if self.event is not None else (*omit, "event")
        omit = omit if self.sensing is not None else (*omit, "sensing")
        return omit if self.battery is not None else (*omit, "battery")

    @classmethod
    def coerce(cls, rec) -> "CycleRecord":
        """`rec` itself when it is a CycleRecord, else the record of its logged dict (from_dict:
        an older log's missing keys read as None; keys the record has no field for are ignored)."""
        return rec if isinstance(rec, cls) else cls.from_dict(rec)

    @property
    def measured_state(self) -> StateRecord:
        """The telemetry's state: `measured` where the planner's state was predicted from it."""
        return self.measured if self.measured is not None else self.state


def cycle_schema() -> dict:
    """The log's JSON schema of a cycle record (twdrone.Cycle), derived from CycleRecord."""
    return {"title": CYCLE_SCHEMA_NAME, "description": SCHEMA_DESCRIPTION,
            **_schema(CycleRecord, {})}


def vec(a) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=float).ravel()]


def state_dict(x) -> dict:
    return StateRecord.of(x).to_dict()


def state_from_dict(d) -> np.ndarray:
    return np.array(d["xi"] + d["eta"] + d["xi_dot"] + d["eta_dot"], dtype=float)


# ---------------------------------------------------------------------------------- machinery
_NUM = {"type": ["number", "null"]}   # NaN and inf are written as null (JSON has neither)
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}


@functools.cache
def _layout(cls) -> tuple:
    """(attribute, JSON key, type, metadata) of each field, in order."""
    hints = typing.get_type_hints(cls, include_extras=True)
    return tuple((f.name, f.metadata.get("key") or f.name, hints[f.name], f.metadata)
                 for f in dataclasses.fields(cls))


def _optional(tp):
    """(the type inside `X | None`, whether None was allowed)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0], len(args) < len(typing.get_args(tp))
    return tp, False


def _is_record(tp) -> bool:
    return typing.get_origin(tp) is None and isinstance(tp, type) and issubclass(tp, Record)


def _to_json(v):
    if isinstance(v, Record):
        return v.to_dict()
    if isinstance(v, list) and v and isinstance(v[0], Record):
        return [x.to_dict() for x in v]
    return v


def _from_json(tp, v):
    tp, _ = _optional(tp)
    if isinstance(v, dict) and _is_record(tp):
        return tp.from_dict(v)
    if isinstance(v, list) and typing.get_origin(tp) is list:
        (item,) = typing.get_args(tp)
        if _is_record(item):
            return [item.from_dict(x) if isinstance(x, dict) else x for x in v]
    return v


def _schema(tp, meta) -> dict:
    tp, nullable = _optional(tp)
    nullable = nullable or meta.get("nullable", False)
    if tp == Vec3:
        return {"oneOf": [_VEC3, {"type": "null"}]} if nullable else _VEC3
    if meta.get("enum"):
        return {"enum": [*meta["enum"], *([None] if nullable else [])]}
    if _is_record(tp):
        out = {"type": ["object", "null"] if nullable else "object"}
        required = [key for _, key, _, m in _layout(tp) if m.get("required")]
        if required:
            out["required"] = required
        out["properties"] = {key: _schema(t, m) for _, key, t, m in _layout(tp)
                             if m.get("in_schema", True)}
        return out
    if tp is float:
        return {"type": "number"} if meta.get("finite") else _NUM
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer", **({} if meta.get("minimum") is None else {"minimum": meta["minimum"]})}
    if tp is str:
        return {"type": ["string", "null"] if nullable else "string"}
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list:
        return {"type": ["array", "null"] if nullable else "array", "items": _schema(args[0], {})}
    if origin is dict:
        return {"type": "object", "additionalProperties": _schema(args[1], {})}
    raise TypeError(f"no JSON schema for {tp!r}")
