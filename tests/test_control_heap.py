"""The collector in real time (control/heap.py): the start-up heap frozen before the cycles, each
pause timed, thawed at the end; lockstep leaves it alone."""
from __future__ import annotations

import gc

from helpers.inprocess import realtime_loop, small_config
from twdrone_mav.control.heap import HeapWatch


def test_a_frozen_heap_is_not_walked_and_its_pauses_are_counted():
    watch = HeapWatch()
    assert watch.thaw() is None   # never frozen: nothing to say
    junk = [[i] for i in range(50_000)]   # containers a full collection would walk
    watch.freeze()
    try:
        assert watch.frozen == gc.get_freeze_count() >= len(junk)
        gc.collect()
    finally:
        pauses = watch.thaw()
    assert gc.get_freeze_count() == 0
    assert pauses["collections"][2] == 1 and pauses["max_ms"][2] > 0 and pauses["frozen_objects"] >= 50_000
    del junk


def test_a_real_time_run_freezes_its_heap_and_reports_the_pauses(monkeypatch):
    loop, link, clock, rec = realtime_loop(monkeypatch, small_config(), duration=0.5)
    res = loop.run()
    gc_seen = res.realtime["gc"]
    assert gc_seen["frozen_objects"] > 10_000   # numba's, the planner's: frozen before the cycles
    assert len(gc_seen["collections"]) == 3 and gc_seen["total_ms"] >= 0
    assert gc.get_freeze_count() == 0            # thawed by the run's end
