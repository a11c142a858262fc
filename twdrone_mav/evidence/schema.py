"""What a twdrone log holds: its topics, their schema names and the twdrone JSON schemas.

Topics (every message JSON-encoded, ``message_encoding = "json"``, ``schema encoding = "jsonschema"``):

    /twdrone/cycle    twdrone.Cycle            one record per control cycle (record.py), as given
    /mavlink/rx       twdrone.MavlinkRaw       raw MAVLink bytes received, base64 in ``data``
    /mavlink/tx       twdrone.MavlinkRaw       raw MAVLink bytes sent
    /scene/obstacles  foxglove.SceneUpdate     the obstacles (once, at start)
    /tf               foxglove.FrameTransform  world -> base_link, every cycle
    /vehicle/pose     foxglove.PoseInFrame     the state the planner saw, every cycle
    /reference/pose   foxglove.PoseInFrame     the reference xi_d, every cycle
    /planner/path     foxglove.PosesInFrame    the optimal trajectory (record["plan"]["positions"])

Time: every message's log_time and publish_time is its ``t_wall`` (time.time() of the cycle, or
of the MAVLink send/receive) in integer nanoseconds, and the Foxglove messages carry the same
stamp, so the raw traffic and the cycles share one clock. The vehicle time is ``t_sim`` in the
cycle record. Metadata records: ``twdrone.config`` ({"json": resolved config}), ``twdrone.versions``
and ``twdrone.run`` (the logger's ``metadata`` argument) at the start, ``twdrone.stats`` at close.

The Foxglove schemas are Foxglove's own files (foxglove.py); the two twdrone ones are below. Old
logs replay only while these names, topics and keys stay as they are.
"""
from __future__ import annotations

MAVLINK_TOPICS = {"rx": "/mavlink/rx", "tx": "/mavlink/tx"}
SCENE_TOPIC, TF_TOPIC = "/scene/obstacles", "/tf"
POSE_TOPIC, REFERENCE_TOPIC, PATH_TOPIC = "/vehicle/pose", "/reference/pose", "/planner/path"
CYCLE_SCHEMA_NAME, MAVLINK_SCHEMA_NAME = "twdrone.Cycle", "twdrone.MavlinkRaw"
FOXGLOVE_TOPICS = {SCENE_TOPIC: "foxglove.SceneUpdate", TF_TOPIC: "foxglove.FrameTransform",
                   POSE_TOPIC: "foxglove.PoseInFrame", REFERENCE_TOPIC: "foxglove.PoseInFrame",
                   PATH_TOPIC: "foxglove.PosesInFrame"}
PROFILE = "twdrone"

_NUM = {"type": ["number", "null"]}  # NaN and inf are written as null (JSON has neither)
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
CYCLE_SCHEMA = {
    "title": CYCLE_SCHEMA_NAME,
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
MAVLINK_SCHEMA = {
    "title": MAVLINK_SCHEMA_NAME,
    "description": "Raw MAVLink bytes as sent or received (one read or write); header fields are "
                   "those of the first packet in data, null when data does not start with one",
    "type": "object",
    "required": ["t_wall", "data"],
    "properties": {
        "t_wall": {"type": "number"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "len": {"type": "integer"},
        "mavlink": {"enum": [1, 2, None]},
        "msgid": {"type": ["integer", "null"]}, "name": {"type": ["string", "null"]},
        "sysid": {"type": ["integer", "null"]}, "compid": {"type": ["integer", "null"]},
        "seq": {"type": ["integer", "null"]},
    },
}
