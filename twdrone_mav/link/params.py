"""The parameter protocol (PARAM_REQUEST_READ / PARAM_SET, answered by PARAM_VALUE) and the check
before arming of the parameters the autopilot's dialect names.

`check()` reads each rule's parameter; each one that is wrong is either set
(link.configure_autopilot) or named in a VehicleRefused, so the companion never arms a vehicle
that its autopilot would disarm, or fly on after, in the middle of a run. Values travel as the
dialect encodes them (PX4: integers bytewise, encoding.py; ArduPilot: C-cast).
"""
from __future__ import annotations

from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import LinkTimeout, TwdroneError, VehicleRefused
from .encoding import param_name
from .transport import AUTOPILOT_COMPONENT, Transport

PARAM_TIMEOUT = 0.5                     # s per try of a parameter read or set
PARAM_RETRIES = 2


class Parameters:
    def __init__(self, transport: Transport, dialect):
        self._t = transport
        self._dialect = dialect
        self._params: dict[str, tuple[float, int, int]] = {}   # name -> (raw value, type, arrivals)
        self.changed: list[tuple[str, float, float]] = []   # (name, before, set) by prepare_autopilot
        # journal(pending): called with what is changed and not restored each time that
        # changes, before the PARAM_SET (control/param_journal.py: a kill -9 leaves the record)
        self.journal: Callable[[list], None] = lambda pending: None
        self.failed: list[tuple[str, float, float]] = []   # restores tried that failed: on record
        transport.handlers["PARAM_VALUE"] = self._on_param_value

    def read_param(self, name: str, *, timeout: float = PARAM_TIMEOUT,
                   retries: int = PARAM_RETRIES) -> float | None:
        """PARAM_REQUEST_READ by name; the value, or None when the autopilot never answers."""
        t = self._t
        got = self._exchange(name, lambda: t.send(t.mav.param_request_read_encode(
            t.sysid, AUTOPILOT_COMPONENT, name.encode(), -1)), timeout, retries)
        return None if got is None else got[0]

    def set_param(self, name: str, value: float, *, timeout: float = PARAM_TIMEOUT,
                  retries: int = PARAM_RETRIES) -> float:
        """PARAM_SET (with the type the autopilot reported); returns the echoed value.
        LinkTimeout when no echo comes."""
        t = self._t
        with t.lock:
            known = self._params.get(name)
        ptype = known[1] if known else mavlink.MAV_PARAM_TYPE_REAL32
        raw = self._dialect.param_to_wire(value, ptype)
        got = self._exchange(name, lambda: t.send(t.mav.param_set_encode(
            t.sysid, AUTOPILOT_COMPONENT, name.encode(), raw, ptype)), timeout, retries)
        if got is None:
            raise LinkTimeout(f"no PARAM_VALUE echo for {name} from system {t.sysid} on {t.url} "
                              f"after {retries + 1} tries{t.diagnosis()}")
        return got[0]

    def prepare_autopilot(self) -> list[str]:
        """Before arming: the parameters the dialect's rules name, set where
        link.configure_autopilot allows, else VehicleRefused naming each one and its value.
        Returns what was changed, in words."""
        t = self._t
        try:
            return check(self._dialect.rules, self.read_param, self.set_param, self.configures(),
                         f"vehicle {t.sysid} on {t.url}", record=self.changed,
                         on_record=lambda pending: self.journal(pending + self.failed))
        except VehicleRefused as exc:
            with t.lock:
                rejected = t.counts.get("signature_rejected", 0)
            if not rejected:
                raise
            # what the vehicle sent was signed, and this end cannot check it: that is the cause
            raise VehicleRefused(f"{exc}. The vehicle signs its messages and this link has no "
                                 f"key for them ({rejected} rejected): set link.signing_key_file "
                                 f"to the vehicle's key") from None

    def unrestored(self, why: str) -> list[dict]:
        """The parameters still changed, none tried (a lost link): restore()'s rows, restored
        false, error why. They stay for a later restore()."""
        return [{"name": n, "value": before, "set": was_set, "read_back": None, "restored": False,
                 "error": why} for n, before, was_set in reversed(self.changed)]

    def restore(self) -> list[dict]:
        """Put back every parameter prepare_autopilot() changed (newest first), read each back:
        [{name, value (before the run), set (by the companion), read_back, restored}]. Never
        raises: a parameter that could not be set or read back says so (restored false, error).
        One that could not be put back stays on record (the journal) and is tried again by the
        next restore()."""
        out = []
        # what an earlier restore could not put back is tried again (its first "before" wins)
        names = {n for n, _, _ in self.changed}
        self.changed[:0] = [u for u in self.failed if u[0] not in names]
        self.failed = []
        while self.changed:
            name, before, was_set = self.changed[-1]
            row = self.put_back(name, before, was_set)
            self.changed.pop()
            if not row["restored"]:
                self.failed.append((name, before, was_set))
            # after the read-back: a kill before it keeps it; a failed one stays on record
            self.journal(self.changed + self.failed)
            out.append(row)
        return out

    def put_back(self, name: str, before: float, was_set: float) -> dict:
        """Set name back to before and read it back: a restore row {name, value, set,
        read_back, restored[, error]}; never raises (a dead link is the row's error)."""
        row = {"name": name, "value": before, "set": was_set, "read_back": None, "restored": False}
        try:
            self.set_param(name, before)
            row["read_back"] = self.read_param(name)
            row["restored"] = row["read_back"] is not None and row["read_back"] == before
        except TwdroneError as exc:   # a dead link: say so, go on with the others
            row["error"] = str(exc)
        return row

    def configures(self) -> bool:
        """Whether prepare_autopilot() sets a wrong parameter (link.configure_autopilot, "auto":
        the dialect's default) rather than refusing."""
        setting = self._t.cfg.configure_autopilot
        return self._dialect.configure_by_default if setting == "auto" else bool(setting)

    def _exchange(self, name: str, send, timeout: float, retries: int):
        """Send (and resend) until a PARAM_VALUE for name arrives; (value, type) or None."""
        t = self._t
        for _ in range(retries + 1):
            with t.lock:
                before = self._params.get(name, (0.0, 0, 0))[2]
            send()
            if t.wait_for(lambda: self._params.get(name, (0.0, 0, 0))[2] > before, timeout):
                with t.lock:
                    raw, ptype, _ = self._params[name]
                return self._dialect.param_from_wire(raw, ptype), ptype
        return None

    def _on_param_value(self, m, now):     # I/O thread, the transport's cond held
        name = param_name(m.param_id)
        count = self._params.get(name, (0.0, 0, 0))[2]
        self._params[name] = (float(m.param_value), int(m.param_type), count + 1)


def check(rules, read: Callable[[str], float | None], write: Callable[[str, float], float],
          configure: bool, who: str, record: list | None = None,
          on_record: Callable[[list], None] | None = None) -> list[str]:
    """Read each rule's parameter; set the wrong ones when `configure`, else raise VehicleRefused
    naming every wrong parameter and the value it needs. Returns what was changed, in words;
    record (a list) gets (name, value before, value set) of each change before it is made
    (then on_record(record)), and the value the autopilot echoed after.
    A parameter the autopilot does not answer for is a refusal too: it cannot be checked."""
    changed, problems = [], []
    for rule in rules:
        value = read(rule.name)
        if value is None:
            problems.append(f"{rule.name} could not be read (no PARAM_VALUE), so auto-disarm and "
                            f"setpoint-loss settings cannot be checked")
            continue
        if rule.ok(value):
            continue
        if not configure:
            problems.append(f"{rule.name} = {value:g}: {rule.why}; set {rule.name} = {rule.fix(value):g} "
                            f"(needs {rule.need})")
            continue
        if record is not None:
            record.append((rule.name, value, rule.fix(value)))
            if on_record is not None:
                on_record(list(record))
        new = write(rule.name, rule.fix(value))
        if record is not None and new != record[-1][2]:   # the autopilot rounded it
            record[-1] = (rule.name, value, new)
            if on_record is not None:
                on_record(list(record))
        if not rule.ok(new):
            problems.append(f"{rule.name} stayed {new:g} after setting {rule.fix(value):g} (needs {rule.need})")
            continue
        changed.append(f"{rule.name} {value:g} -> {new:g}")
    if problems:
        hint = "" if configure else " (or let the companion set them: link.configure_autopilot = true)"
        raise VehicleRefused(f"refusing to arm {who}: " + "; ".join(problems) + hint)
    return changed
