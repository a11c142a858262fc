"""`twdrone replay`: bit-for-bit re-planning of lockstep and real-time runs, a tampered log, a
truncated log, a run killed with kill -9, and the errors."""
from __future__ import annotations

import json
from dataclasses import replace as dataclasses_replace
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from helpers.childenv import LOCKSTEP_ARGS, untraced_env
from helpers.clocks import FakeClock
from helpers.inprocess import DrivingVehicle, realtime_loop, small_config, tally
from twdrone_mav.cli import main as cli_main
from twdrone_mav.errors import LogError
from twdrone_mav.evidence.reader import read_cycles
from twdrone_mav.evidence.repair import repair_log
from twdrone_mav.evidence.writer import McapLogger
from twdrone_mav.evidence.record import CYCLE_TOPIC, CycleRecord
from twdrone_mav.tools.replay import (load_log, log_summary, logged_seed, missing_cycles,
                                         print_log_summary, print_report, rebuild_config,
                                         replay_cycles, replay_log)

ROOT = Path(__file__).resolve().parents[1]
SIM_TIMEOUT_S = 120


def _sim(out: Path, *extra, duration=3.0):
    cmd = [sys.executable, "-m", "twdrone_mav.cli", "sim", "--out", str(out), "--quiet", "--no-plots",
           "--set", f"scenario.duration={duration}", *LOCKSTEP_ARGS, *extra]
    t0 = time.monotonic()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=SIM_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-2000:]
    print(f"\n{' '.join(extra) or 'lockstep'} sim of {duration} s took {time.monotonic() - t0:.1f} s")
    return out / "log.mcap", json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    return _sim(tmp_path_factory.mktemp("lockstep"))


# planning steps of these lengths (in periods), in turn: on time, late by one deadline, late
# by two, on time, late by three (the loop skips the deadlines gone by)
PLAN_PERIODS = (0.3, 1.5, 2.6, 0.5, 3.4)


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    """A real-time run of the loop in process, on a clock the test controls: its planning steps
    take PLAN_PERIODS, so it has overruns (and a telemetry dropout) whatever this machine's
    speed. Returns (log, the run's tally of its records)."""
    mp = pytest.MonkeyPatch()
    try:
        cfg = small_config()
        path = tmp_path_factory.mktemp("realtime") / "log.mcap"
        logger = McapLogger.from_config(path, cfg, {"seed": 4, "command": "pytest"}).start()
        vehicle = DrivingVehicle(FakeClock(), dropouts=[(0.9, 1.3)])
        dt = cfg.planner.dt
        loop, _, _, rec = realtime_loop(mp, cfg, vehicle, duration=2.0, logger=logger, seed=4,
                                        plan_time=lambda step: PLAN_PERIODS[step % 5] * dt)
        loop.run()
        logger.close()
        result = tally(cfg, rec.records)   # the run's own summary figures (control/summary.py)
    finally:
        mp.undo()
    assert result.overruns > 10 and result.safe_cycles > 0 and result.planned > 0
    return path, result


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
    assert summary["max_altitude_m"] == max(c.state.xi[2] for c in run.records)


def test_realtime_run_replays_bit_for_bit_with_overruns(realtime_run, capsys):
    log, result = realtime_run
    rc, out, _ = _replay(capsys, log, "--check")
    assert rc == 0, out
    assert "check: OK" in out
    run, summary, report = replay_log(log)
    assert summary["complete"] and not summary["truncated"] and summary["seed"] == 4
    assert summary["cycles"] == result.cycles and summary["planned_cycles"] == result.planned
    assert summary["safe_action_cycles"] == result.safe_cycles == report.skipped_safe
    assert summary["shifted_commands"] == result.overruns == report.shifted
    assert summary["plan_ms"]["p50"] == pytest.approx(result.plan_ms.percentile(50))
    assert report.replayed == report.planned == result.planned == report.matched
    assert report.crc_mismatches == 0 and report.differing == 0 and report.ok
    # the overrun cycles sent the previous plan shifted by the deadlines the step overran
    lates = [c.planner.late for c in run.records if c.planner and c.planner.overrun]
    assert len(set(lates)) >= 2 and min(lates) >= 1 and len(lates) == result.overruns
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
    run = load_log(tampered)
    cfg = rebuild_config(run)
    report = replay_cycles(run.records[:target + 10], cfg, logged_seed(run, cfg))
    assert not report.ok
    assert report.first_diff == target and report.differing == 1 and report.replayed == target + 10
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
    n = len(run.records)
    assert 0 < n < len(full)
    assert [r.to_dict() for r in run.records] == full[:n]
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
    assert fixed.complete and fixed.records == run.records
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
           "--realtime", "--set", "scenario.duration=20", "--set", "planner.K=500",
           "--set", "planner.k_aux=100"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, env=untraced_env())  # its own process group: the SITL child too
    pgid = proc.pid
    try:
        deadline = time.monotonic() + 60
        while not log.exists():
            assert proc.poll() is None and time.monotonic() < deadline, "the sim did not start"
            time.sleep(0.1)
        seen_before_kill = 0
        while seen_before_kill < 100:  # until 100 cycles are on disk (the log is flushed by time)
            assert proc.poll() is None and time.monotonic() < deadline + 60, (
                "no cycles were logged: " + _why_it_ended(out, proc))
            try:
                seen_before_kill = len(read_cycles(log))
            except LogError:
                pass
            time.sleep(0.1)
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
    cycles = run.records
    assert [c.cycle for c in cycles] == list(range(len(cycles)))
    with capsys.disabled():
        print(f"\nkill -9: {len(cycles)} cycles recovered ({seen_before_kill} on disk before the kill)")
    rc, text, _ = _replay(capsys, log, "--check")
    assert rc == 0, text
    assert "no footer" in text and "check: OK" in text
    assert len(cycles) >= seen_before_kill  # what was on disk before the kill is still there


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


# -- divergence diagnoses: each cause of a failed replay is named ---------------------------------
def _first_cycles(log, n=40):
    run = load_log(log)
    cfg = rebuild_config(run)
    return run, cfg, [r.to_dict() for r in run.records[:n]]


def test_a_changed_config_or_seed_is_diagnosed_at_the_first_cycle(lockstep_run):
    import dataclasses
    run, cfg, cycles = _first_cycles(lockstep_run[0])
    seed = logged_seed(run, cfg)
    assert replay_cycles(cycles, cfg, seed).ok   # the unchanged replay reproduces every command
    other_cfg = cfg.replace(planner=dataclasses.replace(cfg.planner, lambda_=cfg.planner.lambda_ * 2))
    for rep in (replay_cycles(cycles, other_cfg, seed), replay_cycles(cycles, cfg, seed + 1)):
        d = rep.first_diff
        assert not rep.ok and d is not None and d < 20 and rep.matched == d  # identical until d
        assert rep.first_crc_mismatch == d + 1   # the same warm start up to the first difference
        assert rep.diagnosis().startswith(f"the first differing command is at cycle {d}; the "
                                          f"planner's output differs at cycle {d} from the same warm start")
        assert f"the warm start differs from cycle {d + 1} on" in rep.diagnosis()


def test_the_replay_plans_each_record_as_it_is_read(lockstep_run):
    """replay_cycles consumes its records one at a time (a streamed run folder is never held
    whole): the first plan is made before the second record is read."""
    from twdrone_mav.planner.planner import Planner
    run, cfg, cycles = _first_cycles(lockstep_run[0], n=12)
    events = []

    def reading():
        for i, c in enumerate(cycles):
            events.append(("read", i))
            yield c

    class Watched(Planner):
        def plan(self, x, t, step, **kw):
            events.append(("plan", step))
            return super().plan(x, t, step, **kw)

    seed = logged_seed(run, cfg)
    assert replay_cycles(reading(), cfg, seed, planner=Watched(cfg, seed=seed)).ok
    first_plan = next(i for i, e in enumerate(events) if e[0] == "plan")
    assert sum(e[0] == "read" for e in events[:first_plan]) <= 2, events[:first_plan + 1]


def test_a_changed_planner_is_diagnosed(lockstep_run):
    from twdrone_mav.planner.planner import Planner
    run, cfg, cycles = _first_cycles(lockstep_run[0])

    class Changed(Planner):  # a different build: its output moves by one ulp from cycle 10 on
        def plan(self, x, t, step, **kw):
            res = super().plan(x, t, step, **kw)
            if step >= 10:
                res.u[0] = np.nextafter(res.u[0], np.inf)
            return res

    rep = replay_cycles(cycles, cfg, logged_seed(run, cfg), planner=Changed(cfg, seed=logged_seed(run, cfg)))
    assert not rep.ok and rep.first_diff == 10 and rep.differing == len(cycles) - 10
    assert rep.crc_mismatches == 0 and rep.max_df > 0 and rep.max_deta == 0.0
    assert "the warm start matches the log at every cycle" in rep.diagnosis()
    assert [d.cycle for d in rep.diffs] == list(range(10, 10 + rep.MAX_DIFFS))


def test_missing_cycles_are_reported_and_diagnosed(lockstep_run, capsys):
    run, cfg, cycles = _first_cycles(lockstep_run[0])
    gap = [c for c in cycles if c["cycle"] not in (20, 21, 22)]
    rep = replay_cycles(gap, cfg, logged_seed(run, cfg))
    assert rep.missing_cycles == [20, 21, 22]
    assert not rep.ok and rep.first_crc_mismatch == 23 and rep.first_diff == 23
    assert "the warm start already differs at cycle 23 (a missing record" in rep.diagnosis()
    assert missing_cycles(gap) == [20, 21, 22] and missing_cycles([]) == []
    summary = log_summary(dataclasses_replace(run, records=[CycleRecord.from_dict(c) for c in gap]), cfg)
    assert summary["missing_cycles"] == [20, 21, 22] and summary["cycles"] == len(gap)
    capsys.readouterr()
    print_log_summary(summary)
    assert "(cycle 0 .. 39, 3 missing)" in capsys.readouterr().out


def test_null_states_are_not_replayed_and_fail_the_check(lockstep_run, capsys):
    run, cfg, cycles = _first_cycles(lockstep_run[0], 12)
    cycles = json.loads(json.dumps(cycles))
    cycles[5]["state"]["xi"] = [None, None, None]
    cycles[7]["t_plan"] = None
    rep = replay_cycles(cycles, cfg, logged_seed(run, cfg))
    assert rep.skipped_null == 2 and rep.planned == 12 and rep.replayed == 10 and not rep.ok
    assert "2 planned records have null states and could not be replayed" in rep.diagnosis()
    capsys.readouterr()
    print_report(rep)
    out = capsys.readouterr().out
    assert "10 of 12 planned cycles (skipped: 0 safe-action, 2 null state)" in out


def test_the_seed_comes_from_the_records_then_the_metadata_then_the_config(lockstep_run):
    run, cfg, cycles = _first_cycles(lockstep_run[0], 3)
    assert logged_seed(run, cfg) == cycles[0]["replay"]["seed"]
    no_replay = dataclasses_replace(run, records=[CycleRecord.from_dict({**c, "replay": None}) for c in cycles])
    assert logged_seed(dataclasses_replace(no_replay, metadata={"twdrone.run": {"seed": "17"}}), cfg) == 17
    assert logged_seed(dataclasses_replace(no_replay, metadata={}), cfg) == cfg.planner.seed


def test_a_log_whose_config_does_not_rebuild_is_a_log_error(lockstep_run, tmp_path):
    run = load_log(lockstep_run[0])
    bad = dataclasses_replace(run, config={**run.config, "planner": {**run.config["planner"], "K": -1}})
    with pytest.raises(LogError, match="the logged config does not rebuild: .*planner.K"):
        rebuild_config(bad)


def test_a_run_with_the_disturbance_estimate_replays_and_a_changed_estimate_is_caught(tmp_path,
                                                                                      capsys):
    """disturbance.enabled (realistic profile, carpet-like ground): the estimate is recomputed
    from the logged telemetry and commands bit for bit; one ulp off in one cycle's logged
    estimate fails the check at that cycle."""
    log, summary = _sim(tmp_path / "run", "--set", 'sitl.profile="realistic"', "--set",
                        "sitl.rolling_resistance=0.06", "--set", "disturbance.enabled=true")
    assert len(summary["disturbance"]["ground"]) == 2 and summary["disturbance"]["frozen_cycles"] >= 1
    run = load_log(log)
    cfg = rebuild_config(run)
    report = replay_cycles(run.records, cfg, logged_seed(run, cfg))
    assert report.ok and report.disturbance_checked == report.replayed > 0
    assert any(r.disturbance.ground != [0.0, 0.0] for r in run.records)
    target = 80
    tampered = tmp_path / "tampered.mcap"

    def edit(rec):
        if rec["cycle"] == target:
            g = rec["disturbance"]["ground"]
            g[0] = float(np.nextafter(g[0], np.inf))
    _rewrite(log, tampered, edit)
    rc, out, _ = _replay(capsys, tampered, "--check")
    assert rc == 1 and "disturbance estimate recomputed from the log differs" in out
    run = load_log(tampered)
    report = replay_cycles(run.records, cfg, logged_seed(run, cfg))
    assert report.first_disturbance_diff == target and report.disturbance_differing == 1
