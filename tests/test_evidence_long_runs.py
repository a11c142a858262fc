"""The figures of a long run (issue 35): drawn from a decimated stream of the log's records, never
the whole run in memory; time in minutes past plots.LONG_S; each leg marked; a run folder's
segments plotted as one run.
"""
from __future__ import annotations

import argparse
import os

import numpy as np

from helpers.log_synthetic import make_record
from twdrone_mav.evidence.decimation import decimate
from twdrone_mav.evidence.plots import LONG_S, _arrays, _position
from twdrone_mav.tools.plot import main_plot
from twdrone_mav.evidence.writer import McapLogger
from twdrone_mav.settings import load_config


def _stream(n, legs=(), period=0.02):
    """n synthetic records (a generator: nothing held), t_sim every period s; a new goal at each
    index of legs."""
    for i in range(n):
        rec = make_record(i, n)
        rec["t_sim"] = i * period
        if i in legs:
            rec["reference_change"] = {"start": [0.0, 0.0, 0.0], "goal": [1.0, 0.0, 0.0], "t0": i * period}
        yield rec


def test_decimation_is_bounded_evenly_spaced_and_keeps_every_leg_and_mode_change():
    n, legs = 6000, (777, 3001, 5999)
    kept = decimate(_stream(n, legs), max_points=200)
    cycles = [r.cycle for r in kept]
    modes = [r["mode"] for r in _stream(n)]
    changes = [i for i in range(1, n) if modes[i] != modes[i - 1]]
    assert cycles == sorted(set(cycles)) and cycles[0] == 0
    assert set(legs) <= set(cycles) and set(changes) <= set(cycles)
    plain = [c for c in cycles if c not in legs and c not in changes]
    stride = plain[1] - plain[0]
    assert stride >= n // 400 and all(c % stride == 0 for c in plain)   # one stride, all through
    assert len(kept) < 2 * 200 + len(legs) + len(changes)
    assert len(decimate(_stream(300), max_points=200)) == 300   # a short run: every record


def test_marks_past_the_bound_are_thinned_too():
    """A mode that flips every cycle would keep every record as a mark: the bound holds anyway."""
    def flipping():
        for i, rec in enumerate(_stream(4000)):
            rec["mode"] = "Flight" if i % 2 else "O-Ground"
            yield rec
    assert len(decimate(flipping(), max_points=100)) <= 2 * 100 * 2


def test_a_long_run_is_drawn_in_minutes_with_its_legs_marked():
    n = 800
    records = decimate(_stream(n, legs=(400,), period=1.0), max_points=1000)   # 800 s
    d = _arrays(records)
    assert d["t_label"] == "t [min]" and d["t"][-1] == (n - 1) / 60.0 and (n - 1) > LONG_S
    assert d["legs"] == [400]
    fig = _position(d)
    marks = [ln for ln in fig.axes[0].lines if ln.get_linestyle() == ":"]
    assert len(marks) == 1 and marks[0].get_xdata()[0] == 400 / 60.0
    assert fig.axes[-1].get_xlabel() == "t [min]"
    short = _arrays(decimate(_stream(100)))
    assert short["t_label"] == "t [s]" and short["legs"] == []


def test_a_run_folder_is_plotted_whole_from_its_segments(tmp_path, capsys):
    cfg = load_config(None, [])
    logger = McapLogger(tmp_path / "log.mcap", cfg.to_dict(), {}, cfg.scenario.obstacles).start()
    for i, rec in enumerate(_stream(400)):
        if i in (150, 300):
            logger.roll(f"leg at {i}")
        assert logger.log_cycle(rec)
    assert logger.close()["segments"] == ["log.mcap", "log.0002.mcap", "log.0003.mcap"]
    assert main_plot(argparse.Namespace(log=str(tmp_path), out=None)) == 0
    printed = capsys.readouterr().out.split()
    assert str(tmp_path / "position.png") in printed and os.path.getsize(tmp_path / "position.png") > 0
    # every segment's records are in it: the drawn x runs to the last record's
    from twdrone_mav.evidence.reader import iter_cycle_records
    d = _arrays(decimate(iter_cycle_records(tmp_path)))
    assert len(d["t"]) == 400 and np.isclose(d["t"][-1], 399 * 0.02)



def _synthetic_folder(folder, n, legs=(), roll_every=500):
    cfg = load_config(None, [])
    logger = McapLogger(folder / "log.mcap", cfg.to_dict(), {}, cfg.scenario.obstacles).start()
    for i, rec in enumerate(_stream(n, legs)):
        if i and i % roll_every == 0:
            logger.roll("size")
        assert logger.log_cycle(rec)
    logger.close()
    return folder


def test_a_replays_summary_streams_the_folder_in_bounded_memory(tmp_path):
    """`twdrone replay FOLDER` summarises from a stream (reader.stream_run): its peak memory does not
    grow with the run's length (read whole, an hour's log took 4.4 GB), and it counts what the
    whole read counts."""
    import tracemalloc
    from twdrone_mav.evidence.reader import read_run, stream_run
    from twdrone_mav.tools.replay import log_summary

    def peak(run_of, folder):
        tracemalloc.start()
        try:
            run = run_of(folder)
            summary = log_summary(run, run.build_config())
            return summary, tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    (tmp_path / "short").mkdir(), (tmp_path / "long").mkdir()
    short = _synthetic_folder(tmp_path / "short", 500)
    long = _synthetic_folder(tmp_path / "long", 4000, legs=(1200, 3100))
    (s_short, p_short), (s_long, p_long) = peak(stream_run, short), peak(stream_run, long)
    whole, p_whole = peak(read_run, long)
    assert s_long["cycles"] == whole["cycles"] == 4000 and s_long["goal_changes"] == 2
    assert s_long == whole
    print(f"\npeak: {p_short / 1e6:.1f} MB (500 records), {p_long / 1e6:.1f} MB (4000), read whole {p_whole / 1e6:.1f} MB")
    assert p_long < 1.5 * p_short + 2e6, (p_short, p_long)   # 8x the records, about the same peak
    assert p_whole > 3 * p_long, (p_long, p_whole)           # what the whole read holds (the test can fail)
