"""`twdrone replay`: bit-for-bit re-planning of lockstep and real-time runs, a tampered log, a
truncated log, a run killed with kill -9, and the errors."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from twdrone_mav.cli import main as cli_main
from twdrone_mav.errors import LogError
from twdrone_mav.log import McapLogger, read_cycles, repair_log
from twdrone_mav.record import CYCLE_TOPIC
from twdrone_mav.replay import load_log, replay_log

ROOT = Path(__file__).resolve().parents[1]
SIM_TIMEOUT_S = 120


def _sim(out: Path, *extra, duration=3.0):
    cmd = [sys.executable, "-m", "twdrone_mav.cli", "sim", "--out", str(out), "--quiet", "--no-plots",
           "--set", f"scenario.duration={duration}", *extra]
    t0 = time.monotonic()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=SIM_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-2000:]
    print(f"\n{' '.join(extra) or 'lockstep'} sim of {duration} s took {time.monotonic() - t0:.1f} s")
    return out / "log.mcap", json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    return _sim(tmp_path_factory.mktemp("lockstep"))


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    # a planner far too slow for the 20 ms period (about 44 ms a step on one thread here), so
    # the run has overruns for certain and the replay of shifted commands is always exercised
    return _sim(tmp_path_factory.mktemp("realtime"), "--realtime", "--set", "planner.K=12000",
                "--set", "planner.k_aux=2400", "--set", "planner.threads=1")


def _replay(capsys, *argv):
    """`twdrone replay ...` in this process: (exit status, stdout, stderr)."""
    capsys.readouterr()
    rc = cli_main(["replay", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _rewrite(src: Path, dst: Path, edit):
    """Copy an MCAP log; edit(cycle_record) may change a cycle record in place."""
    repair_log(src, dst, edit_cycle=edit)


def _check_against_summary(summary, run_summary, report):
    assert summary["complete"] and not summary["truncated"]
    assert summary["cycles"] == run_summary["cycles"]
    assert summary["planned_cycles"] == run_summary["planned_cycles"]
    assert summary["safe_action_cycles"] == run_summary["safe_action_cycles"]
    assert summary["shifted_commands"] == run_summary["overruns"]
    assert summary["plan_ms"]["p50"] == pytest.approx(run_summary["plan_ms"]["p50"])
    assert summary["plan_ms"]["p99"] == pytest.approx(run_summary["plan_ms"]["p99"])
    assert summary["reached_goal"] == run_summary["reached_goal"]
    assert report.replayed == report.planned == summary["planned_cycles"] > 0
    assert report.matched == report.replayed and report.differing == 0
    assert report.crc_mismatches == 0 and report.max_df == 0.0 and report.max_deta == 0.0
    assert report.ok


def test_lockstep_run_replays_bit_for_bit(lockstep_run, capsys):
    log, run_summary = lockstep_run
    t0 = time.monotonic()
    rc, out, _ = _replay(capsys, log, "--check")
    assert rc == 0, out
    assert "check: OK" in out and "150 / 150" in out
    print(f"lockstep replay --check: {time.monotonic() - t0:.1f} s")
    run, summary, report = replay_log(log)
    _check_against_summary(summary, run_summary, report)
    assert summary["overruns"] == report.overruns == 0
    assert summary["max_altitude_m"] == max(c["state"]["xi"][2] for c in run.cycles)


def test_realtime_run_replays_bit_for_bit_with_overruns(realtime_run, capsys):
    log, run_summary = realtime_run
    rc, out, _ = _replay(capsys, log, "--check")
    assert rc == 0, out
    assert "check: OK" in out
    run, summary, report = replay_log(log)
    _check_against_summary(summary, run_summary, report)
    assert report.shifted == run_summary["overruns"]
    with capsys.disabled():
        print(f"\nreal-time run: {summary['cycles']} cycles, {summary['overruns']} overruns "
              f"({report.shifted} sent the previous plan shifted), {summary['safe_action_cycles']} "
              f"safe-action cycles; all {report.replayed} planned commands reproduced")


def test_overrun_shift_is_inferred_from_logs_without_late(realtime_run, tmp_path):
    log, _ = realtime_run
    old = tmp_path / "no_late.mcap"
    _rewrite(log, old, lambda rec: (rec.get("planner") or {}).pop("late", None))
    assert all("late" not in (c.get("planner") or {}) for c in read_cycles(old))
    _, summary, report = replay_log(old)
    assert report.ok
    assert summary["overruns"] > 0 and report.shifted > 0
    assert report.late_inferred == report.shifted


def test_a_command_one_ulp_off_fails_the_check(lockstep_run, tmp_path, capsys):
    log, _ = lockstep_run
    target = 60
    tampered = tmp_path / "tampered.mcap"
    logged = {}

    def edit(rec):
        if rec["cycle"] == target:
            logged["f"] = rec["command"]["f"]
            rec["command"]["f"] = float(np.nextafter(rec["command"]["f"], np.inf))
    _rewrite(log, tampered, edit)
    assert "f" in logged
    rc, out, _ = _replay(capsys, tampered, "--check")
    assert rc == 1
    assert "check: FAILED" in out and f"cycle {target}" in out
    rc, _, _ = _replay(capsys, tampered)  # without --check a replay reports and exits 0
    assert rc == 0
    _, _, report = replay_log(tampered)
    assert not report.ok
    assert report.first_diff == target and report.differing == 1
    assert report.max_df == float(np.spacing(logged["f"])) and report.max_deta == 0.0
    assert report.crc_mismatches == 0  # the planner never diverged: the record was edited
    assert "edited record" in report.diagnosis()


def test_a_truncated_log_replays_its_cycles_and_repairs(lockstep_run, tmp_path, capsys):
    log, _ = lockstep_run
    full = read_cycles(log)
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(0.6 * len(data))])
    run = load_log(cut)
    assert not run.complete
    n = len(run.cycles)
    assert 0 < n < len(full)
    assert run.cycles == full[:n]
    rc, out, _ = _replay(capsys, cut, "--check", "--repair", tmp_path / "fixed.mcap")
    assert rc == 0, out
    assert "no footer" in out and f"{n} of {n} planned" in out
    with open(tmp_path / "fixed.mcap", "rb") as f:
        summ = make_reader(f).get_summary()
    assert summ is not None
    counts = {ch.topic: summ.statistics.channel_message_counts.get(cid, 0)
              for cid, ch in summ.channels.items()}
    assert counts[CYCLE_TOPIC] == n
    fixed = load_log(tmp_path / "fixed.mcap")
    assert fixed.complete and fixed.cycles == run.cycles
    rc, out, _ = _replay(capsys, tmp_path / "fixed.mcap", "--check")
    assert rc == 0 and "no footer" not in out


def _running_with(text: str) -> list[int]:
    """Running processes whose command line contains text."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if text in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace") \
                        and (d / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                    found.append(int(d.name))
            except OSError:
                continue
    return found


def _group_alive(pgid: int) -> list[int]:
    """Processes of the group that are still running (not gone, not zombies)."""
    alive = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            alive.append(int(d.name))
    return alive


def _why_it_ended(out, proc):
    """For a failure message: how the sim ended, from its summary (if it wrote one)."""
    try:
        s = json.loads((out / "summary.json").read_text())
        return f"exit {proc.poll()}, stopped_by={s['stopped_by']!r}, cycles={s['cycles']}"
    except (OSError, ValueError, KeyError):
        return f"exit {proc.poll()}, no summary"


def test_kill_9_of_a_realtime_run_is_recovered_and_replays(tmp_path, capsys):
    out = tmp_path / "killed"
    log = out / "log.mcap"
    cmd = [sys.executable, "-m", "twdrone_mav.cli", "sim", "--out", str(out), "--quiet", "--no-plots",
           "--realtime", "--set", "scenario.duration=20"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # its own process group: the SITL child too
    pgid = proc.pid
    try:
        deadline = time.monotonic() + 60
        while not log.exists():
            assert proc.poll() is None and time.monotonic() < deadline, "the sim did not start"
            time.sleep(0.1)
        t_log = time.monotonic()
        while True:  # ~4 s after the log appeared, once cycles are being written
            assert proc.poll() is None and time.monotonic() < deadline, (
                "no cycles were logged: " + _why_it_ended(out, proc))
            if time.monotonic() - t_log >= 4.0:
                try:
                    if read_cycles(log):
                        break
                except LogError:
                    pass
            time.sleep(0.25)
        t_kill = time.time()
        os.killpg(pgid, signal.SIGKILL)  # the controller, outright
        proc.wait(10)
        # the SITL child runs in its own process group (a terminal's Ctrl-C must not kill it
        # before the controller has landed); it notices its parent is gone and exits
        for _ in range(50):
            if not _group_alive(pgid) and not _running_with(str(out)):
                break
            time.sleep(0.1)
        assert not _group_alive(pgid), "the controller outlived the kill"
        assert not _running_with(str(out)), "the SITL child outlived its killed parent"
    finally:
        if proc.poll() is None or _group_alive(pgid):
            try:
                os.killpg(pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(10)
        for pid in _running_with(str(out)):  # never leave a real-time SITL behind
            os.kill(pid, signal.SIGKILL)
    run = load_log(log)
    assert not run.complete
    cycles = run.cycles
    assert [c["cycle"] for c in cycles] == list(range(len(cycles)))
    lag = t_kill - cycles[-1]["t_wall"]
    with capsys.disabled():
        print(f"\nkill -9: {len(cycles)} cycles recovered, the last {lag:.2f} s before the kill")
    assert lag < 1.0
    rc, text, _ = _replay(capsys, log, "--check")
    assert rc == 0, text
    assert "no footer" in text and "check: OK" in text


def _safe_record(i, cfg):
    f = 0.85 * cfg.vehicle.m * cfg.vehicle.g
    return {"cycle": i, "t_sim": 0.02 * i, "t_wall": 1.7e9 + 0.02 * i, "t_plan": None,
            "state": {"xi": [0.0, 0.0, 0.0], "eta": [0.0] * 3, "xi_dot": [0.0] * 3, "eta_dot": [0.0] * 3},
            "reference": None, "mode": None, "input_space": None,
            "command": {"f": f, "eta_d": [0.0] * 3, "tau": None, "thrust_norm": f / cfg.vehicle.thrust_max},
            "planner": None, "plan": None, "replay": None, "safety": "stale telemetry"}


def test_errors_and_logs_without_planned_cycles(tmp_path, cfg, capsys):
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n" * 10)
    rc, _, err = _replay(capsys, text, "--check")
    assert rc == 1 and "LogError" in err and "notes.mcap" in err and "not an MCAP file" in err
    with pytest.raises(LogError, match="missing.mcap"):
        load_log(tmp_path / "missing.mcap")
    empty = tmp_path / "empty.mcap"
    McapLogger(empty, cfg.to_dict(), {}, ()).start().close()
    rc, _, err = _replay(capsys, empty)
    assert rc == 1 and "no /twdrone/cycle records" in err
    safe = tmp_path / "safe.mcap"
    logger = McapLogger(safe, cfg.to_dict(), {}, ()).start()
    for i in range(5):
        assert logger.log_cycle(_safe_record(i, cfg))
    logger.close()
    rc, out, _ = _replay(capsys, safe, "--check")
    assert rc == 1 and "no planned cycles" in out and "safe-action cycles   5" in out
    rc, _, _ = _replay(capsys, safe)
    assert rc == 0
