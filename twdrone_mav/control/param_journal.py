"""What a companion changed on the autopilot, on disk before it is changed: a companion killed
with -9 (or the power cut) leaves the file, and the next `twdrone run` restores it, `twdrone
check` names it.

The companion sets auto-disarm off (COM_DISARM_LAND, COM_DISARM_PRFLT -1) so that driving is
not taken for landing; left like that, a vehicle set down by its pilot stays armed for ever.
Each change is written *before* its PARAM_SET (write-ahead: a kill between the two leaves a
record of a change that may not have happened, which restoring undoes harmlessly), to two
places: `autopilot_changes.json` in the run's log folder (for the person reading the log) and
one file per companion process in the state folder ($TWDRONE_STATE_DIR, else
$XDG_STATE_HOME/twdrone, else ~/.local/state/twdrone), where the next run finds it whatever
its --out. Restored in full, both files go; what could not be restored stays written. A record
counts as left behind when its companion is no longer running (same host, same boot, its pid
alive and started when the record says: a pid reused is not it), and is restored only over
the connection it was written on (the same system id on another link is another vehicle).
"""
from __future__ import annotations

import json
import logging
import os
import socket
import time
import uuid
from pathlib import Path

log = logging.getLogger(__name__)

FILE_NAME = "autopilot_changes.json"
STATE_ENV = "TWDRONE_STATE_DIR"


def state_dir() -> Path:
    if os.environ.get(STATE_ENV):
        return Path(os.environ[STATE_ENV])
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "twdrone"


class Journal:
    """The record of one run's autopilot changes. write(pending) with Parameters' pending list
    [(name, value before, value set)] each time it changes; [] deletes the files."""

    def __init__(self, log_dir: Path, connection: str, sysid: int):
        log_dir = Path(log_dir).resolve()   # a later run from another folder finds its copy
        self.paths = [log_dir / FILE_NAME, state_dir() / "pending" / f"{uuid.uuid4().hex}.json"]
        self.head = {"pid": os.getpid(), "host": socket.gethostname(), "boot": boot_id(),
                     "process_start": process_start(os.getpid()), "connection": connection,
                     "system_id": sysid, "log_dir": str(log_dir),
                     "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
        self.problem: str | None = None   # a write that failed: said once, the run goes on

    def write(self, pending) -> None:
        changes = [{"name": n, "before": before, "set": was_set} for n, before, was_set in pending]
        for path in self.paths:
            try:
                if not changes:
                    path.unlink(missing_ok=True)
                    continue
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(path.name + ".tmp")
                with open(tmp, "w") as f:
                    json.dump({**self.head, "changes": changes}, f, indent=1)
                    f.flush()
                    os.fsync(f.fileno())
                os.replace(tmp, path)   # never half a file, whenever the kill comes
            except OSError as exc:
                if self.problem is None:
                    self.problem = f"cannot write {path}: {exc}"
                    log.warning("twdrone: %s (a kill -9 now would leave the autopilot's "
                                "changes unrecorded)", self.problem)


def boot_id() -> str | None:
    """This boot of this machine (Linux), so that a pid from before a reboot is not alive."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None


def process_start(pid: int) -> str | None:
    """When process pid started (Linux: /proc/PID/stat's starttime), so that a pid reused by
    another process is not taken for the one that wrote the record."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _alive(record: dict) -> bool:
    """The companion that wrote the record still runs: same host, same boot, its pid alive and
    started when the record says (a pid reused after a reboot or by another process is not it)."""
    pid = int(record["pid"])
    if record.get("host") != socket.gethostname():
        return False
    if record.get("boot") and boot_id() and record["boot"] != boot_id():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # someone else's process: its start time says whose
        pass
    return record.get("process_start") is None or process_start(pid) == record["process_start"]


def left_behind(sysid: int, connection: str | None = None) -> list[tuple[Path, dict]]:
    """The records of companions of this host no longer running that left changes on system
    sysid over the same connection (None: any): [(state file, record)]. A record that cannot be
    read is named in the log, skipped; one of another connection is named, left alone (another
    vehicle with the same system id: the SITL and a real one are both 1)."""
    folder = state_dir() / "pending"
    if not folder.is_dir():
        return []
    found = []
    for path in sorted(folder.glob("*.json")):
        try:
            record = json.loads(path.read_text())
            pid, host = int(record["pid"]), record["host"]
            changes = [(c["name"], float(c["before"]), float(c["set"])) for c in record["changes"]]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("twdrone: unreadable record of autopilot changes %s: %s", path, exc)
            continue
        if record.get("system_id") != sysid or (pid == os.getpid() and _alive(record)):
            continue
        if host != socket.gethostname():
            log.warning("twdrone: %s is from host %s: left alone", path, host)
            continue
        if _alive(record):
            log.info("twdrone: %s is a running companion's (pid %d): its own to restore", path, pid)
            continue
        if connection is not None and record.get("connection") != connection:
            log.warning("twdrone: %s: %s, on %s, not this link's %s: left alone", path,
                        describe({**record, "changes": changes}), record.get("connection"),
                        connection)
            continue
        record["changes"] = changes
        found.append((path, record))
    return found


def describe(record: dict) -> str:
    changes = ", ".join(f"{n} = {s:g} (was {b:g})" for n, b, s in record["changes"])
    return (f"a companion (pid {record['pid']}, log {record.get('log_dir')}) ended without "
            f"restoring {changes}")


def restore_left_behind(params, sysid: int, say, connection: str | None = None) -> list[dict]:
    """Before this run changes anything: put back what dead companions left changed on the
    vehicle (params: link.params), so that this run's "before" is the vehicle's own. A parameter
    someone set since (it no longer reads what was set) is left as it is, and named. Returns rows
    like Parameters.restore's, with `left_by` (the record's pid); say(text, warning) tells the
    pilot. Each record is removed once nothing of it is left to restore."""
    rows = []
    for path, record in left_behind(sysid, connection):
        say(f"twdrone: {describe(record)}", True)
        left = []
        for name, before, was_set in reversed(record["changes"]):
            now = params.read_param(name)
            if now is None or now != was_set:   # unreadable, or changed by someone since
                row = {"name": name, "value": before, "set": was_set, "read_back": now,
                       "restored": now == before,
                       "error": "no PARAM_VALUE" if now is None else
                       None if now == before else f"it reads {now:g}, changed since"}
            else:
                row = params.put_back(name, before, was_set)   # what an end-of-run restore does
            if now is None or (now == was_set and not row["restored"]):
                left.append((name, before, was_set))   # still to put back: the record stays
            row["left_by"] = record["pid"]
            rows.append(row)
            say(f"twdrone: restored {name} = {before:g} (left by pid {record['pid']})"
                if row["restored"] else f"twdrone: {name} left by pid {record['pid']} NOT "
                f"restored: {row['error'] or 'read back ' + str(row['read_back'])}", not row["restored"])
        _settle(path, record, left)
    return rows


def _settle(path: Path, record: dict, left) -> None:
    """The record after a restore: gone when nothing is left, else rewritten with what is."""
    try:
        if not left:
            path.unlink(missing_ok=True)
            log_copy = Path(record.get("log_dir") or "") / FILE_NAME
            if record.get("log_dir") and log_copy.is_file():
                log_copy.unlink()
            return
        record = {**record, "changes": [{"name": n, "before": b, "set": s} for n, b, s in left]}
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(record, indent=1))
        os.replace(tmp, path)   # never half a record
    except OSError as exc:
        log.warning("twdrone: cannot update %s: %s", path, exc)
