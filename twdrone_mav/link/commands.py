"""The command protocol: COMMAND_LONG to the autopilot, resent until its COMMAND_ACK comes.

The vehicle's STATUSTEXTs are kept here too: a refusal quotes what the vehicle said about it.
"""
from __future__ import annotations

import collections
import re
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkTimeout, VehicleRefused
from .transport import AUTOPILOT_COMPONENT, Transport

ACK_TIMEOUT = 0.5                       # s per try
ACK_RETRIES = 2                         # resends after the first try


def enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum}({value})"


# what an autopilot says when its vehicle crashed (the SITL, PX4's "Crash detected" / "Free fall
# detected", ArduPilot's "Crash: Disarming")
CRASH_WORDS = re.compile(r"\bcrash|tipped over|free.?fall|flip", re.IGNORECASE)

PREFLIGHT_FAIL = re.compile(r"preflight fail|prearm|pre-arm|arming denied", re.IGNORECASE)


class Commands:
    """COMMAND_LONG with ack and retries, one command in flight at a time."""

    def __init__(self, transport: Transport):
        self._t = transport
        self._cmd_lock = threading.Lock()
        self._acks: dict[int, int] = {}                         # under transport.lock
        self._texts: collections.deque = collections.deque(maxlen=16)
        self.crash_text: str | None = None   # the vehicle's first STATUSTEXT that says it crashed
        self._text_count = 0
        transport.handlers.update(COMMAND_ACK=self._on_command_ack, STATUSTEXT=self._on_statustext)

    def command(self, command: int, params=(), *, ack_timeout: float = ACK_TIMEOUT,
                retries: int = ACK_RETRIES) -> int:
        """Send COMMAND_LONG to the autopilot and wait for its COMMAND_ACK; return MAV_RESULT.

        The same command is resent (confirmation 1, 2, ...) when no ACK comes within
        ack_timeout; IN_PROGRESS extends the wait. One command in flight at a time.
        LinkTimeout when no ACK comes at all.
        """
        t = self._t
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        name = enum_name("MAV_CMD", command)
        with self._cmd_lock:
            for attempt in range(retries + 1):
                with t.lock:
                    self._acks.pop(command, None)
                t.send(t.mav.command_long_encode(t.sysid, AUTOPILOT_COMPONENT, command, attempt, *p))
                result = self._await_ack(command, ack_timeout)
                if result is not None:
                    return result
        raise LinkTimeout(
            f"no COMMAND_ACK for {name} from system {t.sysid} on {t.url} after "
            f"{retries + 1} tries of {ack_timeout:.2g} s; is the vehicle running and answering "
            f"commands?{t.diagnosis()}")

    def _await_ack(self, command: int, ack_timeout: float) -> int | None:
        deadline = time.monotonic() + ack_timeout
        cond = self._t.cond
        with cond:
            while True:
                result = self._acks.pop(command, None)
                if result == mavlink.MAV_RESULT_IN_PROGRESS:
                    deadline = time.monotonic() + ack_timeout
                elif result is not None:
                    return result
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                cond.wait(remaining)

    def command_ok(self, what: str, command: int, params=(), **kw) -> None:
        """command(), and VehicleRefused (with the result's name and what the vehicle said since)
        unless it is ACCEPTED."""
        t = self._t
        with t.lock:
            n_before = self._text_count
        result = self.command(command, params, **kw)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            with t.lock:
                new = min(self._text_count - n_before, len(self._texts), 3)
                texts = list(self._texts)[len(self._texts) - new:] if new else []
            said = f"; it said: {' | '.join(texts)}" if texts else ""
            raise VehicleRefused(f"vehicle {t.sysid} on {t.url} refused to {what}: "
                                 f"{enum_name('MAV_RESULT', result)}{said}")

    # Handlers run in the I/O thread with the transport's cond held.

    def prearm_report(self, wait: float = 0.3) -> tuple[int | None, list[str]]:
        """MAV_CMD_RUN_PREARM_CHECKS: (its MAV_RESULT or None when unanswered, the vehicle's
        "Preflight Fail" STATUSTEXTs within `wait` s after the ack: PX4 says each failed check
        so; an autopilot that does not know the command answers UNSUPPORTED)."""
        t = self._t
        with t.lock:
            n_before = self._text_count
        try:
            result = self.command(mavlink.MAV_CMD_RUN_PREARM_CHECKS, ack_timeout=0.5, retries=1)
        except LinkTimeout:
            return None, []
        time.sleep(wait)
        with t.lock:
            new = min(self._text_count - n_before, len(self._texts))
            texts = list(self._texts)[len(self._texts) - new:] if new else []
        return result, [x.strip("\x00 ") for x in texts if PREFLIGHT_FAIL.search(x)]

    def _on_command_ack(self, m, now):
        if m.target_system not in (0, self._t.sysid) or m.target_component not in (0, self._t.cfg.component_id):
            self._t.counts["foreign"] += 1
            return
        self._acks[m.command] = m.result

    def _on_statustext(self, m, now):
        text = m.text.decode("utf-8", "replace") if isinstance(m.text, bytes) else str(m.text)
        self._texts.append(text)
        self._text_count += 1
        if CRASH_WORDS.search(text) and self.crash_text is None:   # kept: 16 more may follow
            self.crash_text = text.strip("\x00 ")
