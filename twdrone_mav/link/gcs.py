"""What a ground station exchanges with the companion: goal requests in; the goal report and
status texts out.

SET_POSITION_TARGET_LOCAL_NED addressed to the companion itself (link.system_id,
link.component_id) is taken from any sender (a GCS through the autopilot's routing, a script) and
queued, converted to the world frame, for the loop (``take_goal_requests``). The I/O thread reports
the goal being flown (``set_reported_goal``) as POSITION_TARGET_LOCAL_NED at 2 Hz.
"""
from __future__ import annotations

import collections
import time
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..model import frames
from .transport import Transport

GOAL_REPORT_PERIOD = 0.5                # s between POSITION_TARGET_LOCAL_NED reports of the goal
POSITION_IGNORE = 0b0000_0000_0111      # SET_POSITION_TARGET type_mask bits 0-2: x, y, z ignored
POSITION_ONLY = 0b1101_1111_1000        # ... velocity, acceleration, yaw and yaw rate ignored
GOAL_INBOX = 16                         # goal requests kept until the loop takes them
STATUSTEXT_CHUNKS = 4                   # a long text in at most this many STATUSTEXTs (200 characters)



class GoalRequest(NamedTuple):
    """One goal as received: world frame (NWU, z up), who sent it, what the link found wrong."""
    goal: tuple[float, float, float]
    source: tuple[int, int]          # (system id, component id) of the sender
    t_wall: float                    # time.time() when it arrived
    problem: str | None = None       # e.g. "frame must be LOCAL_NED" (the message itself is unusable)


class GroundStation:
    def __init__(self, transport: Transport):
        self._t = transport
        self._inbox: collections.deque = collections.deque(maxlen=GOAL_INBOX)   # under lock
        self._reported_goal = None      # NWU (3,) or None: what POSITION_TARGET_LOCAL_NED reports
        self._text_id = 0               # the id of the last multi-chunk STATUSTEXT (0: single)
        transport.from_anyone["SET_POSITION_TARGET_LOCAL_NED"] = self._on_goal
        transport.every(GOAL_REPORT_PERIOD, self._send_goal_report)

    def take_goal_requests(self) -> list[GoalRequest]:
        """The goal requests received since the last call, oldest first (never blocks on I/O)."""
        with self._t.lock:
            out = list(self._inbox)
            self._inbox.clear()
        return out

    def set_reported_goal(self, goal_nwu) -> None:
        """The goal the companion flies to, reported as POSITION_TARGET_LOCAL_NED at 2 Hz."""
        with self._t.lock:
            self._reported_goal = np.asarray(goal_nwu, dtype=float).copy()

    def send_statustext(self, text: str, warning: bool = False) -> None:
        """STATUSTEXT, severity INFO or WARNING (broadcast); a text longer than one message's 50
        characters goes in up to STATUSTEXT_CHUNKS chunks (MAVLink 2's id and chunk_seq, which
        QGroundControl and MAVProxy join), the rest cut; never raises."""
        t = self._t
        severity = mavlink.MAV_SEVERITY_WARNING if warning else mavlink.MAV_SEVERITY_INFO
        data = text.encode("ascii", "replace")
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)][:STATUSTEXT_CHUNKS] or [b""]
        self._text_id = self._text_id % 0xFFFF + 1 if len(chunks) > 1 else 0
        try:
            for seq, chunk in enumerate(chunks):
                t.send(t.mav.statustext_encode(severity, chunk, self._text_id, seq))
        except Exception as exc:  # noqa: BLE001 - best effort: a status text must not stop the loop
            t.note_io_error(exc)

    def _send_goal_report(self) -> None:     # I/O thread
        t = self._t
        with t.lock:
            goal = self._reported_goal
        if goal is None:
            return
        x, y, z = frames.vec_nwu_to_ned(goal)
        t_ms = int(1e3 * (time.monotonic() - t.t_open)) & 0xFFFFFFFF
        t.send(t.mav.position_target_local_ned_encode(
            t_ms, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY, float(x), float(y), float(z),
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))

    def _on_goal(self, m, t_wall):          # I/O thread, the transport's cond held; any sender
        t = self._t
        if m.target_system != t.sysid or m.target_component != t.cfg.component_id:
            t.counts["foreign"] += 1         # e.g. a setpoint for the autopilot passing by
            return
        problem = None
        if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            problem = f"frame {m.coordinate_frame} is not LOCAL_NED (1)"
        elif m.type_mask & POSITION_IGNORE:
            problem = "no position (type_mask ignores it)"
        goal = frames.vec_ned_to_nwu((m.x, m.y, m.z))
        self._inbox.append(GoalRequest(tuple(float(c) for c in goal),
                                       (m.get_srcSystem(), m.get_srcComponent()), t_wall, problem))
        t.counts["goal_requests"] += 1
