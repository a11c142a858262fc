"""pymavlink's MAVLink 2 dialect module, whatever imported mavutil first (the SITL speaks MAVLink 2
only: signing needs it)."""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # the SITL speaks MAVLink 2 only (signing needs it)
from pymavlink import mavutil  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # mavutil was imported before, as MAVLink 1
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect(mavutil.current_dialect)
mavlink = mavutil.mavlink

AUTOPILOT_COMPONENT = 1          # MAV_COMP_ID_AUTOPILOT1
