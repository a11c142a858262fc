"""The companion computer that boots into the controller: the systemd unit, the config it reads,
the run folders and their cap, and a run that waits for a serial flight controller appearing
later (a pty pair stands in for the UART; the bundled SITL is the flight controller)."""
from __future__ import annotations

import configparser
import json
import os
import shutil
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest

from tests.helpers.childenv import untraced_env
from tests.helpers.mavlink_peers import Sitl
from twdrone_mav.cli import main
from twdrone_mav.evidence.run_folders import new_run_folder, prune_runs, run_folder
from twdrone_mav.settings import ConfigError, load_config
from twdrone_mav.tools.service import setup_text, unit_text


def test_the_unit_runs_the_controller_once_per_boot_waiting_for_the_vehicle(tmp_path):
    text = unit_text("/etc/twdrone/vehicle.toml", "/dev/ttyAMA0:921600", "pilot", "/opt/venv/bin/twdrone")
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.read_string(text)
    svc = unit["Service"]
    assert svc["ExecStart"].split() == ["/opt/venv/bin/twdrone", "run", "--config", "/etc/twdrone/vehicle.toml",
                                        "--connect", "/dev/ttyAMA0:921600", "--wait-vehicle", "0"]
    assert svc["Restart"] == "on-failure" and svc["User"] == "pilot"
    assert svc["KillSignal"] == "SIGINT"          # the session lands, disarms and closes the log
    # the control thread's SCHED_FIFO (planner.realtime_fifo) is allowed a non-root service user
    assert int(svc["Nice"]) <= load_config().planner.realtime_nice
    assert int(svc["LimitRTPRIO"]) >= load_config().planner.realtime_fifo
    assert "dialout" in svc["SupplementaryGroups"]
    assert unit["Install"]["WantedBy"] == "multi-user.target"
    if shutil.which("systemd-analyze"):           # systemd's own parser, where the machine has it
        path = tmp_path / "twdrone.service"
        path.write_text(unit_text("/etc/twdrone/vehicle.toml", "/dev/ttyAMA0:921600", "root", sys.executable))
        out = subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True, text=True)
        assert "twdrone.service:" not in out.stderr, out.stderr


def test_the_printed_setup_is_a_config_that_loads(tmp_path):
    path = tmp_path / "vehicle.toml"
    path.write_text(setup_text("/dev/ttyTHS1:921600"))
    cfg = load_config(path)
    assert cfg.link.connection == "/dev/ttyTHS1:921600" and cfg.link.autopilot == "px4"
    assert cfg.log.keep_mb == 2000 and cfg.log.dir.endswith("/runs/{time}")
    assert "MAV_1_CONFIG  = 102" in path.read_text() and "SER_TEL2_BAUD = 921600" in path.read_text()


def test_a_cap_needs_a_folder_per_run():
    with pytest.raises(ConfigError, match="log.keep_mb"):
        load_config(None, ['log.dir="runs/latest"', "log.keep_mb=100"])
    with pytest.raises(ConfigError, match="last part"):
        load_config(None, ['log.dir="runs/{time}/x"'])


def _fake_run(parent: Path, name: str, mb: float, age_s: float) -> Path:
    d = parent / name
    d.mkdir()
    (d / "log.mcap").write_bytes(b"\0" * int(mb * 1e6))
    t = time.time() - age_s
    os.utime(d, (t, t))
    return d


def test_old_runs_are_deleted_down_to_the_cap_newest_first_kept(tmp_path):
    template = str(tmp_path / "runs" / "{time}")
    runs = tmp_path / "runs"
    runs.mkdir()
    oldest = _fake_run(runs, "20261201-100000", 3, 300)
    middle = _fake_run(runs, "20261202-100000", 3, 200)
    newest = _fake_run(runs, "20261203-100000", 3, 100)
    stranger = runs / "notes"                     # not a run folder: never touched
    stranger.mkdir()
    (stranger / "log.mcap").write_bytes(b"\0" * 5_000_000)
    said = []
    deleted = prune_runs(template, keep_mb=6.5, report=said.append)
    assert deleted == [oldest] and not oldest.exists() and middle.exists() and newest.exists()
    assert stranger.exists() and "deleted the old run" in said[0]
    assert prune_runs(template, keep_mb=0.001, report=said.append) == [middle]   # newest stays
    assert newest.exists()
    first = run_folder(template, now=1_800_000_000)
    first.mkdir()
    assert run_folder(template, now=1_800_000_000).name == first.name + "-2"   # same second


def test_sim_writes_each_run_into_its_own_folder(tmp_path):
    cfg = load_config(None, [f'log.dir="{tmp_path}/runs/{{time}}"'])
    a = new_run_folder(None, cfg)
    a.mkdir(parents=True)
    assert new_run_folder(None, cfg) != a and new_run_folder(tmp_path / "given", cfg) == tmp_path / "given"


def test_run_with_no_vehicle_says_what_it_waits_for_and_stops_cleanly(tmp_path):
    """Started with nothing connected: it names the missing device, and SIGTERM ends it with a
    summary that says so (and nothing sent)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "twdrone_mav.cli", "run", "--connect", f"{tmp_path}/ttyFC:921600",
         "--wait-vehicle", "0", "--set", f'log.dir="{tmp_path}/runs/{{time}}"'],
        stderr=subprocess.PIPE, text=True, env=untraced_env())
    line = _read_until(proc, "not present", 120)
    assert f"waiting for {tmp_path}/ttyFC: not present" in line
    proc.terminate()
    assert proc.wait(timeout=60) == 0
    (summary,) = (tmp_path / "runs").glob("*/summary.json")
    assert json.loads(summary.read_text())["stopped_by"] == "stopped while waiting for the vehicle"


def test_run_gives_up_after_wait_vehicle_naming_the_device(tmp_path, capsys):
    code = main(["run", "--connect", f"{tmp_path}/ttyFC:921600", "--wait-vehicle", "0.5",
                 "--quiet", "--set", f'log.dir="{tmp_path}/runs/{{time}}"'])
    assert code == 1
    assert f"{tmp_path}/ttyFC did not appear within --wait-vehicle 0.5 s" in capsys.readouterr().err


def _read_until(proc, text, timeout):
    """Lines of proc's stderr until one contains text (read on a thread: never blocks the test)."""
    found = []
    lines = []

    def reader():
        for line in proc.stderr:
            lines.append(line)
            if text in line:
                found.append(line)
                return
    t = threading.Thread(target=reader, daemon=True)
    t.start()
    t.join(timeout)
    assert found, f"no {text!r} on stderr within {timeout} s: {''.join(lines)[-2000:]}"
    return found[0]


def _bridge(a: int, b: int, stop: threading.Event):
    """Copy bytes both ways between two pty masters: the wire between the two UARTs."""
    import select
    while not stop.is_set():
        ready, _, _ = select.select([a, b], [], [], 0.1)
        for fd in ready:
            try:
                data = os.read(fd, 65536)
            except OSError:
                continue
            os.write(b if fd == a else a, data)


def test_a_flight_controller_plugged_in_later_is_flown(tmp_path):
    """The companion starts first; the flight controller's serial device appears 3 s later (a
    link to one end of a pty pair; the bundled SITL on the other): it is found, armed and flown."""
    companion_master, companion_slave = os.openpty()
    fc_master, fc_slave = os.openpty()
    for fd in (companion_slave, fc_slave):
        tty.setraw(fd)
    stop = threading.Event()
    wire = threading.Thread(target=_bridge, args=(companion_master, fc_master, stop), daemon=True)
    wire.start()
    device = tmp_path / "ttyFC"
    proc = subprocess.Popen(
        [sys.executable, "-m", "twdrone_mav.cli", "run", "--connect", f"{device}:921600",
         "--wait-vehicle", "120", "--duration", "3", "--set", f'log.dir="{tmp_path}/runs/{{time}}"',
         "--set", "log.keep_mb=500"],
        stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=untraced_env())
    sitl = None
    try:
        _read_until(proc, "not present", 120)
        sitl = Sitl(load_config(), listen=(f"{os.ttyname(fc_slave)}:921600",))
        time.sleep(3.0)
        device.symlink_to(os.ttyname(companion_slave))
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
        stop.set()
        if sitl is not None:
            sitl.stop()
    assert proc.returncode == 0, err[-3000:]
    (summary_path,) = (tmp_path / "runs").glob("*/summary.json")
    summary = json.loads(summary_path.read_text())
    assert summary["cycles"] > 100 and summary["stopped_by"] == "duration"
    assert (summary_path.parent / "log.mcap").stat().st_size > 10_000


FULL_DISK = """
import os, resource, sys, time
resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))   # the card is full at 300 kB
from twdrone_mav.settings import load_config
from twdrone_mav.evidence.writer import McapLogger
log = McapLogger.from_config(sys.argv[1], load_config(), {}).start()
for i in range(3000):
    log.log_cycle({"cycle": i, "t_wall": time.time(), "pad": os.urandom(300).hex()})
    time.sleep(0.0005)
stats = log.close()
print(stats["cycles_dropped"], stats["error"])
"""


def test_a_full_disk_costs_log_records_never_the_run(tmp_path):
    """Python ignores SIGXFSZ, so a file-size limit makes writes fail as a full card does."""
    out = subprocess.run([sys.executable, "-c", FULL_DISK, str(tmp_path / "log.mcap")],
                         capture_output=True, text=True, timeout=120, env=untraced_env())
    assert out.returncode == 0, out.stderr
    dropped, error = out.stdout.split(" ", 1)
    assert int(dropped) > 0 and "File too large" in error
    assert (tmp_path / "log.mcap").stat().st_size <= 300_000
