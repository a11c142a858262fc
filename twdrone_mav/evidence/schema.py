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
    /sensing/points   foxglove.PointCloud      the range returns that hit, each cycle with frames
    /sensing/map      foxglove.PointCloud      the map's occupied cell centres, at 1 Hz (both:
                                               [sensing] enabled; foxglove_sensing.py)

Time: every message's log_time and publish_time is its ``t_wall`` (time.time() of the cycle, or
of the MAVLink send/receive) in integer nanoseconds, and the Foxglove messages carry the same
stamp, so the raw traffic and the cycles share one clock. The vehicle time is ``t_sim`` in the
cycle record. Metadata records: ``twdrone.config`` ({"json": resolved config}), ``twdrone.versions``
and ``twdrone.run`` (the logger's ``metadata`` argument) at the start, ``twdrone.stats`` at close.

The Foxglove schemas are Foxglove's own files (foxglove.py); the two twdrone ones are below. Old
logs replay only while these names, topics and keys stay as they are.
"""
from __future__ import annotations

from .record import CYCLE_SCHEMA_NAME, cycle_schema  # noqa: F401  (the name is exported from here too)

MAVLINK_TOPICS = {"rx": "/mavlink/rx", "tx": "/mavlink/tx"}
SCENE_TOPIC, TF_TOPIC = "/scene/obstacles", "/tf"
POSE_TOPIC, REFERENCE_TOPIC, PATH_TOPIC = "/vehicle/pose", "/reference/pose", "/planner/path"
POINTS_TOPIC, MAP_TOPIC = "/sensing/points", "/sensing/map"
MAVLINK_SCHEMA_NAME = "twdrone.MavlinkRaw"
FOXGLOVE_TOPICS = {SCENE_TOPIC: "foxglove.SceneUpdate", TF_TOPIC: "foxglove.FrameTransform",
                   POSE_TOPIC: "foxglove.PoseInFrame", REFERENCE_TOPIC: "foxglove.PoseInFrame",
                   PATH_TOPIC: "foxglove.PosesInFrame", POINTS_TOPIC: "foxglove.PointCloud",
                   MAP_TOPIC: "foxglove.PointCloud"}
PROFILE = "twdrone"

# The cycle record's schema is derived from the dataclass that the loop fills (record.py).
CYCLE_SCHEMA = cycle_schema()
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
