"""The record of autopilot changes a companion leaves if it is killed (control/param_journal.py):
written before each change, gone after a full restore, found and restored by the next run.
The end-to-end case (kill -9 against the real-time SITL) is in test_control_set_down.py."""
from __future__ import annotations

import json
import os
import subprocess
import sys

from twdrone_mav.control import param_journal
from twdrone_mav.link.params import Parameters, check


class Rule:
    def __init__(self, name, want):
        self.name, self.want = name, want
        self.why, self.need = "auto-disarm", str(want)

    def ok(self, value):
        return value == self.want

    def fix(self, value):
        return self.want


def test_each_change_is_on_disk_before_it_is_made(tmp_path):
    journal = param_journal.Journal(tmp_path / "run", "udpin:x", 1)
    params = {"COM_DISARM_LAND": 2.0, "COM_DISARM_PRFLT": 10.0}
    on_disk_at_write = []

    def write(name, value):
        # what a kill -9 at this instant would leave
        on_disk_at_write.append(json.loads(journal.paths[1].read_text())["changes"])
        params[name] = value
        return value
    record = []
    check([Rule("COM_DISARM_LAND", -1.0), Rule("COM_DISARM_PRFLT", -1.0)], params.get, write,
          True, "vehicle 1", record=record, on_record=journal.write)
    assert [c[-1]["name"] for c in on_disk_at_write] == ["COM_DISARM_LAND", "COM_DISARM_PRFLT"]
    assert on_disk_at_write[1] == [{"name": "COM_DISARM_LAND", "before": 2.0, "set": -1.0},
                                   {"name": "COM_DISARM_PRFLT", "before": 10.0, "set": -1.0}]
    for path in journal.paths:   # beside the log and in the state folder, the same
        assert json.loads(path.read_text())["changes"] == on_disk_at_write[1]
    journal.write([])
    assert not any(p.exists() for p in journal.paths)


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _leave(tmp_path, pid, changes, sysid=1):
    """A record as a companion killed with pid would have left it."""
    journal = param_journal.Journal(tmp_path / f"run{pid}", "udpin:x", sysid)
    journal.head.update(pid=pid, process_start=param_journal.process_start(pid))
    journal.write(changes)
    return journal


class FakeParams:
    """A vehicle's parameters; put back as link.params puts them back."""
    put_back = Parameters.put_back

    def __init__(self, values, answers=True):
        self.values, self.answers, self.sets = dict(values), answers, []

    def read_param(self, name):
        return self.values.get(name) if self.answers else None

    def set_param(self, name, value):
        self.sets.append((name, value))
        self.values[name] = value
        return value


def test_a_dead_companions_changes_are_restored_and_its_record_removed(tmp_path):
    pid = _dead_pid()
    left = _leave(tmp_path, pid, [("COM_DISARM_LAND", 2.0, -1.0), ("COM_DISARM_PRFLT", 10.0, -1.0)])
    assert len(param_journal.left_behind(1)) == 1 and param_journal.left_behind(2) == []
    assert "ended without restoring COM_DISARM_LAND = -1 (was 2)" in \
        param_journal.describe(param_journal.left_behind(1)[0][1])
    vehicle = FakeParams({"COM_DISARM_LAND": -1.0, "COM_DISARM_PRFLT": -1.0})
    said = []
    rows = param_journal.restore_left_behind(vehicle, 1, lambda text, warning: said.append(text))
    assert vehicle.values == {"COM_DISARM_LAND": 2.0, "COM_DISARM_PRFLT": 10.0}
    assert [r["name"] for r in rows] == ["COM_DISARM_PRFLT", "COM_DISARM_LAND"]   # newest first
    assert all(r["restored"] and r["left_by"] == pid for r in rows)
    assert any(f"pid {pid}" in s for s in said)
    assert not any(p.exists() for p in left.paths)
    assert param_journal.left_behind(1) == []


def test_a_value_set_since_is_not_overwritten_and_an_unreadable_one_stays_recorded(tmp_path):
    pid = _dead_pid()
    left = _leave(tmp_path, pid, [("COM_DISARM_LAND", 2.0, -1.0), ("COM_DISARM_PRFLT", 10.0, -1.0)])
    vehicle = FakeParams({"COM_DISARM_LAND": 5.0, "COM_DISARM_PRFLT": -1.0})   # a GCS set 5
    rows = param_journal.restore_left_behind(vehicle, 1, lambda *a: None)
    by = {r["name"]: r for r in rows}
    assert vehicle.values["COM_DISARM_LAND"] == 5.0 and not by["COM_DISARM_LAND"]["restored"]
    assert "changed since" in by["COM_DISARM_LAND"]["error"]
    assert by["COM_DISARM_PRFLT"]["restored"]
    assert not left.paths[1].exists()   # nothing of it left that restoring could mend

    left = _leave(tmp_path, pid, [("COM_DISARM_LAND", 2.0, -1.0)])
    rows = param_journal.restore_left_behind(FakeParams({}, answers=False), 1, lambda *a: None)
    assert rows[0]["restored"] is False and rows[0]["error"] == "no PARAM_VALUE"
    assert json.loads(left.paths[1].read_text())["changes"][0]["name"] == "COM_DISARM_LAND"


def test_a_running_companions_record_is_its_own(tmp_path):
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        _leave(tmp_path, live.pid, [("COM_DISARM_LAND", 2.0, -1.0)])
        _leave(tmp_path, os.getpid(), [("COM_DISARM_LAND", 2.0, -1.0)])
        assert param_journal.left_behind(1) == []
    finally:
        live.kill()
        live.wait()
    assert len(param_journal.left_behind(1)) == 1   # dead now: left behind


def test_an_unreadable_record_is_named_and_skipped(tmp_path, caplog):
    folder = param_journal.state_dir() / "pending"
    folder.mkdir(parents=True)
    (folder / "x-1.json").write_text("{not json")
    assert param_journal.left_behind(1) == []
    assert "unreadable record of autopilot changes" in caplog.text


def test_a_pid_reused_by_another_process_is_not_the_companion(tmp_path):
    """After a power cut the next run may get the same pid, or another process may hold it: the
    record's start time (and boot) say it is not the companion that wrote it."""
    j = _leave(tmp_path, os.getpid(), [("COM_DISARM_LAND", 2.0, -1.0)])
    assert param_journal.left_behind(1) == []                    # this very process: its own
    j.head["process_start"] = "1"                                # same pid, another start
    j.write([("COM_DISARM_LAND", 2.0, -1.0)])
    assert len(param_journal.left_behind(1)) == 1
    j.head.update(process_start=param_journal.process_start(os.getpid()), boot="another boot")
    j.write([("COM_DISARM_LAND", 2.0, -1.0)])
    assert len(param_journal.left_behind(1)) == 1 or param_journal.boot_id() is None


def test_a_record_of_another_link_or_host_is_left_alone(tmp_path, caplog):
    """The SITL and a real vehicle are both system 1: a record is restored over its own link."""
    j = _leave(tmp_path, _dead_pid(), [("COM_DISARM_LAND", 2.0, -1.0)])
    assert param_journal.left_behind(1, "udpin:x") and param_journal.left_behind(1, "udpin:other") == []
    assert "not this link's udpin:other" in caplog.text
    vehicle = FakeParams({"COM_DISARM_LAND": 2.0})
    assert param_journal.restore_left_behind(vehicle, 1, lambda *a: None, "udpin:other") == []
    assert vehicle.sets == [] and j.paths[1].exists()
    j.head["host"] = "elsewhere"
    j.write([("COM_DISARM_LAND", 2.0, -1.0)])
    assert param_journal.left_behind(1) == [] and "from host elsewhere" in caplog.text
