"""The live status line, the run summary and `twdrone bench --quick` (session.py, bench.py)."""
from __future__ import annotations

import io
import json
from pathlib import Path
import re

import numpy as np
import pytest

from helpers.clocks import FakeClock
from helpers.inprocess import cycle_record
from twdrone_mav.cli import main as cli_main
from twdrone_mav.control import session
from twdrone_mav.control.loop import LoopResult
from twdrone_mav.control.summary import RunTally, make_summary
from twdrone_mav.evidence.telemetry_figures import ESTIMATED_KEYS


def _planned(cycle, t=1.5):
    x = np.zeros(12)
    x[0:3] = [0.5, -0.25, 0.125]
    return cycle_record(cycle, t, x, plan_ms=7.25)


def _safe(cycle):
    return cycle_record(cycle, None, None, safety="stale telemetry")


def test_status_line_on_a_log_file_prints_a_line_every_2_s(monkeypatch, capsys):
    clock = FakeClock(start=100.0)
    monkeypatch.setattr(session, "time", clock)
    line = session.StatusLine()                  # stderr is captured: not a terminal
    assert not line.tty and line.period == 2.0
    for k in range(250):                         # 5 s of 20 ms cycles
        clock.t = 100.0 + 0.02 * k
        line(_planned(k, 0.02 * k) if k != 100 else _safe(k))
    line.close()
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 3                        # at 0, 2 and 4 s
    assert lines[0] == "t=  0.00s  Flight    xi=(+0.50, -0.25, +0.12)  plan  7.25 ms  cycle 0"
    # a safe-action record: no time, mode or planner; the safety reason in the mode's place
    assert lines[1] == "t=   nans  stale telemetry xi=(-, -, -)  plan   nan ms  cycle 100"
    assert lines[2].endswith("cycle 200")


def test_status_line_on_a_terminal_redraws_one_line(monkeypatch):
    clock = FakeClock(start=100.0)
    monkeypatch.setattr(session, "time", clock)

    class Tty(io.StringIO):
        def isatty(self):
            return True

    err = Tty()
    monkeypatch.setattr(session.sys, "stderr", err)
    line = session.StatusLine(period=0.25)
    for k in range(50):                          # 1 s
        clock.t = 100.0 + 0.02 * k
        line(_planned(k))
    line.close()
    text = err.getvalue()
    assert text.count("\r") == 4 and text.endswith("\n") and text.count("\n") == 1  # every 0.25 s
    assert [part.strip().rsplit(" ", 1)[1] for part in text.split("\r")[1:]] == ["0", "13", "26", "39"]


def _run(cfg, x_last):
    """10 cycles from t = 1.0 s: 9 planned (one overran; plan ms 5, 6, 7, 6 ...; two latency
    compensated, by 4 and 6 ms), the 10th a safe action on stale telemetry at x_last, t = 1.2 s."""
    x = np.zeros(12)
    plan_ms = [5.0, 6.0, 7.0, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0]
    records = [cycle_record(k, 1.0 + 0.02 * k, x, plan_ms=plan_ms[k],
                            latency_s={1: 0.004, 2: 0.006}.get(k, 0.0), overrun=k == 4)
               for k in range(9)]
    records.append(cycle_record(9, 1.2, x_last, safety="stale telemetry"))
    result = LoopResult(jitter_ms=[0.1, 0.2], stopped_by="duration", t_vehicle_start=1.0)
    return RunTally.of(cfg, records), result


def test_summary_from_vehicle_telemetry(cfg, capsys):
    x = np.zeros(12)
    x[0:3] = cfg.scenario.goal
    tally, result = _run(cfg, x)
    s = make_summary(cfg, tally, result, None, {"path": "log.mcap", "cycles_written": 10}, {"rx": 5})
    assert s["source"] == "vehicle telemetry" and s["reached_goal"] is True
    assert s["final_distance_m"] == 0.0 and s["stop"] is None
    # the figures are estimated from the states the planner saw: at the start, then the goal
    assert s["collisions"] == 0 and s["estimated"] == list(ESTIMATED_KEYS)
    assert s["cycles"] == 10 and s["planned_cycles"] == 9 and s["safe_action_cycles"] == 1
    assert s["duration_s"] == pytest.approx(0.2) and s["plan_ms"]["max"] == 7.0
    assert s["latency_compensated_ms"] == {"p50": 5.0, "p99": pytest.approx(5.98)}
    assert s["loop_jitter_ms"]["max"] == 0.2 and s["link"] == {"rx": 5}
    json.dumps(s)  # summary.json can hold it
    buf = io.StringIO()
    session.print_summary(s, "out", file=buf)
    rows = dict(re.split(r"\s{2,}", line.strip(), maxsplit=1) for line in buf.getvalue().splitlines())
    assert rows["reached goal"] == "True" and rows["cycles (overruns)"] == "10 (1)"
    assert rows["min clearance"] == ", ".join(f"{c:+.3f}" for c in s["min_clearance_m"])
    assert rows["stopped by"] == "duration" and rows["output"] == str(Path("out").resolve())


def test_summary_without_any_state(cfg):
    s = make_summary(cfg, RunTally(cfg), LoopResult(), None, {}, {})
    assert s["reached_goal"] is False and s["final_distance_m"] is None and s["duration_s"] == 0.0
    assert "latency_compensated_ms" not in s and "loop_jitter_ms" not in s
    assert s["plan_ms"] == {"p50": 0.0, "p99": 0.0, "max": 0.0}
    assert s["collisions"] is None and s["min_clearance_m"] is None and s["estimated"] == []
    assert s["cycles"] == 0 and s["goals_refused"] == 0


def test_twdrone_bench_quick_json(capsys):
    """The command line, as a user runs it (the rows themselves: test_tools_bench.py)."""
    assert cli_main(["bench", "--quick", "--repeats", "2", "--threads", "1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["impl"], r["K"], r["T"]) for r in rows] == [("numba", 500, 50), ("numba", 1500, 50),
                                                          ("numpy", 500, 50)]
    assert all(r["p50_ms"] > 0 for r in rows) and rows[0]["threads"] == 1


def test_bench_quick_prints_a_table(capsys):
    assert cli_main(["bench", "--quick", "--repeats", "1", "--threads", "1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("planning step, float64 lanes, 1 numba threads")
    assert out[1].split() == ["impl", "K", "T", "min", "ms", "p50", "ms", "p99", "ms", "spread",
                              "ns/sample-step"]
    assert [line.split()[:3] for line in out[2:5]] == [["numba", "500", "50"], ["numba", "1500", "50"],
                                                       ["numpy", "500", "50"]]
    assert all(float(v) > 0 for line in out[2:5] for v in line.split()[3:8])
    assert out[5].startswith("numba / numpy speed-up at K=500, T=50: ") and out[5].endswith("x (medians)")


def test_the_printed_summary_says_what_the_map_took_and_why_a_rebuild_found_no_way(cfg):
    """summary.json's sensing in the printed summary: frames, points, the map's update, the
    rebuilds and each failure's reason (none of it silent); no row with sensing off."""
    sensing = {"frames": 150, "points": 9000, "update_ms_mean": 0.75, "update_ms_max": 1.5,
               "replans": 3, "replans_asked": 5, "replans_failed": 2, "replans_through_unseen": 1,
               "replan_failures": {"goal enclosed": 2}, "movers_max": 1}
    line = session._sensing_line(sensing)
    assert line == ("150 frames, 9000 points; map update 0.75 / 1.50 ms mean / max; rebuilds 3 "
                    "of 5 asked, 1 through unseen space (no way: goal enclosed x2); movers at "
                    "most 1")
    quiet = dict(sensing, frames=0, points=0, update_ms_mean=None, replans=0, replans_asked=0,
                 replans_through_unseen=0, replan_failures={}, movers_max=0)
    assert session._sensing_line(quiet) == ("0 frames, 0 points; no map update; rebuilds 0 of 0 "
                                            "asked")
    tally, result = _run(cfg, np.zeros(12))
    s = make_summary(cfg, tally, result, None, {"path": "log.mcap", "cycles_written": 10}, {})

    def rows():
        buf = io.StringIO()
        session.print_summary(s, "out", file=buf)
        return dict(re.split(r"\s{2,}", line.strip(), maxsplit=1)
                    for line in buf.getvalue().splitlines())
    assert s["sensing"] is None and "sensing" not in rows()         # sensing off: no row
    s["sensing"] = sensing
    assert rows()["sensing"] == line
