"""`twdrone goal X Y Z --connect URL`: send a running companion a goal, in the world frame.

X Y Z are the paper's world frame (NWU, z up, metres), converted to local NED by frames.py and
sent as SET_POSITION_TARGET_LOCAL_NED (position only, MAV_FRAME_LOCAL_NED) to the companion's
system and component (link.system_id / link.component_id: 1 and 191 by default). Any link that
reaches the companion will do: the autopilot's (it routes the message), or the companion's own.

We send our HEARTBEAT first (a router or an autopilot listening with udpin learns our address from
it), then the goal, again every RESEND_S until the companion reports it (POSITION_TARGET_LOCAL_NED,
which it sends at 2 Hz) or refuses it (STATUSTEXT "goal refused: ..."), or --timeout passes. The
companion ignores a goal equal to the one it flies, so the repeats are harmless.
Exit 0: the companion reports the goal; 1: refused, or no answer within the timeout.
"""
from __future__ import annotations

import math
import sys
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..model import frames
from ..errors import LinkError
from ..link.connection import DEFAULT_SERIAL_BAUD, POSITION_ONLY, parse_connection

RESEND_S = 0.5
SAME_GOAL_M = 0.01          # the reported goal is ours when within this (float32 on the wire)
GCS_COMPONENT = 190         # MAV_COMP_ID_MISSIONPLANNER


def main_goal(args) -> int:
    goal_nwu = (args.x, args.y, args.z)
    if not all(math.isfinite(c) for c in goal_nwu):
        raise LinkError(f"the goal must be finite (got {goal_nwu})")  # the companion would refuse it
    target = (args.system_id, args.component_id)
    outcome, said = send_goal(args.connect, goal_nwu, target, args.source_system, args.timeout)
    where = ", ".join(f"{c:g}" for c in goal_nwu)
    who = f"{target[0]}:{target[1]} over {args.connect}"
    if outcome == "accepted":
        print(f"goal ({where}) sent to {who}: accepted (the companion reports it)")
        return 0
    if outcome == "refused":
        print(f"goal ({where}) sent to {who}: {said}", file=sys.stderr)
        return 1
    print(f"goal ({where}) sent to {who}: no report from the companion within {args.timeout:g} s "
          f"(is it running, and does this link reach it both ways?)", file=sys.stderr)
    return 1


def send_goal(url: str, goal_nwu, target, source_system: int = 255, timeout: float = 5.0):
    """Send the goal until the companion answers; ("accepted" | "refused" | "no answer", text)."""
    a = parse_connection(url)
    try:
        conn = mavutil.mavlink_connection(a.device, baud=a.baud or DEFAULT_SERIAL_BAUD,
                                          source_system=source_system, autoreconnect=False, retries=0)
    except (OSError, ValueError) as exc:
        raise LinkError(f"cannot open {url}: {exc}") from None
    mav = mavlink.MAVLink(conn, srcSystem=source_system, srcComponent=GCS_COMPONENT)
    mav.robust_parsing = True
    ned = [float(c) for c in frames.vec_nwu_to_ned(goal_nwu)]
    goal_msg = mav.set_position_target_local_ned_encode(
        0, target[0], target[1], mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY, *ned,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    deadline = time.monotonic() + timeout
    next_send = 0.0
    try:
        while time.monotonic() < deadline:
            if time.monotonic() >= next_send:
                mav.send(mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                              0, 0, mavlink.MAV_STATE_ACTIVE))
                mav.send(goal_msg)
                next_send = time.monotonic() + RESEND_S
            if not conn.select(0.05):
                continue
            data = conn.recv(4096)
            for msg in (mav.parse_buffer(data) or ()) if data else ():
                if (msg.get_srcSystem(), msg.get_srcComponent()) != tuple(target):
                    continue
                kind = msg.get_type()
                if kind == "POSITION_TARGET_LOCAL_NED" and \
                        max(abs(msg.x - ned[0]), abs(msg.y - ned[1]), abs(msg.z - ned[2])) < SAME_GOAL_M:
                    return "accepted", None
                if kind == "STATUSTEXT" and msg.text.startswith("goal refused"):
                    return "refused", msg.text
    finally:
        conn.close()
    return "no answer", None
