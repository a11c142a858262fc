"""The live status line, the run summary and `twdrone bench --quick` (session.py, bench.py)."""
from __future__ import annotations

import io
import json
import math
import re

import numpy as np
import pytest

from twdrone_mav.control import session
from twdrone_mav.cli import main as cli_main
from twdrone_mav.control.loop import LoopResult


class Clock:
    def __init__(self):
        self.t = 100.0

    def monotonic(self):
        return self.t


def _planned(cycle, t=1.5):
    return {"cycle": cycle, "t_sim": t, "mode": "Flight", "safety": None,
            "state": {"xi": [0.5, -0.25, 0.125]}, "planner": {"plan_ms": 7.25}}


def _safe(cycle):
    return {"cycle": cycle, "t_sim": None, "mode": None, "safety": "stale telemetry",
            "state": {"xi": [None, None, None]}, "planner": None}


def test_status_line_on_a_log_file_prints_a_line_every_2_s(monkeypatch, capsys):
    clock = Clock()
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
    clock = Clock()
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


def _result(**kw):
    r = LoopResult(cycles=10, planned=9, overruns=1, safe_cycles=1, plan_ms=[5.0, 6.0, 7.0],
                   jitter_ms=[0.1, 0.2], latency_ms=[4.0, 6.0], stopped_by="duration",
                   t_vehicle_start=1.0, t_vehicle_end=1.2)
    for k, v in kw.items():
        setattr(r, k, v)
    return r


def test_summary_from_vehicle_telemetry(cfg, capsys):
    x = np.zeros(12)
    x[0:3] = cfg.scenario.goal
    s = session.make_summary(cfg, _result(last_state=x), None, {"path": "log.mcap", "cycles_written": 10},
                             {"rx": 5})
    assert s["source"] == "vehicle telemetry" and s["reached_goal"] is True
    assert s["final_distance_m"] == 0.0 and s["collisions"] is None and s["stop"] is None
    assert s["duration_s"] == pytest.approx(0.2) and s["plan_ms"]["max"] == 7.0
    assert s["latency_compensated_ms"] == {"p50": 5.0, "p99": pytest.approx(5.98)}
    assert s["loop_jitter_ms"]["max"] == 0.2 and s["link"] == {"rx": 5}
    json.dumps(s)  # summary.json can hold it
    buf = io.StringIO()
    session.print_summary(s, "out", file=buf)
    rows = dict(re.split(r"\s{2,}", line.strip(), maxsplit=1) for line in buf.getvalue().splitlines())
    assert rows["reached goal"] == "True" and rows["cycles (overruns)"] == "10 (1)"
    assert rows["min clearance"] == "-" and rows["stopped by"] == "duration" and rows["output"] == "out"


def test_summary_without_any_state(cfg):
    s = session.make_summary(cfg, _result(t_vehicle_end=math.nan, latency_ms=[], jitter_ms=[], plan_ms=[]),
                             None, {}, {})
    assert s["reached_goal"] is False and s["final_distance_m"] is None and s["duration_s"] == 0.0
    assert "latency_compensated_ms" not in s and "loop_jitter_ms" not in s
    assert s["plan_ms"] == {"p50": 0.0, "p99": 0.0, "max": 0.0}


def test_twdrone_bench_quick_json(capsys):
    """The command line, as a user runs it (the rows themselves: test_bench.py)."""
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
