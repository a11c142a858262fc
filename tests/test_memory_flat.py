"""A long run's companion memory is flat (issue 35, part 1): `twdrone sim` in this process (the
SITL its child, as a user runs it), lockstep for CYCLES cycles, and tracemalloc's count of the
memory still held that was allocated between cycle FROM and the last one.

Before issue 35 the summary's tally kept every planned cycle's plan time, command, altitude,
ESS and samples, and the link's probe a float per telemetry message (up to 36 864 of them):
520-540 kB per 1 000 cycles here (2-core VM), 2-9 kB after. The MCAP writer's chunk index (a
ChunkIndex per chunk, one every log.flush_interval, kept to write the file's summary when it
closes: 50-180 kB per 1 000 lockstep cycles, by wall time) is left out of the count and
printed: the log's segments (issue 35, part 2) bound it. Real time adds each cycle's timing and wake-up lateness:
the tally's part is counted on hand-made records below (the others are streaming.Quantiles,
tests/test_evidence_streaming.py).
"""
from __future__ import annotations

import gc
import json
import time
import tracemalloc

import numpy as np
import pytest

from helpers.childenv import LOCKSTEP_ARGS
from helpers.inprocess import cycle_record
from helpers.polling import wait_until
from twdrone_mav.cli import main as cli_main
from twdrone_mav.control import session
from twdrone_mav.control.result import LoopResult
from twdrone_mav.control.summary import RunTally, make_summary
from twdrone_mav.evidence.record import TimingRecord
from twdrone_mav.evidence.streaming import ALPHA
from twdrone_mav.settings import load_config

CYCLES = 3000           # 60 s of flight at 50 Hz, most of it parked at the goal
START, FROM = 500, 1000  # tracing from cycle START (warm), growth counted from FROM to the end
EVERY = 250             # cycles between two counts
# bytes; measured 1-9 kB alone (2-core VM, 3.8 kB with both cores busy), 35 kB once inside the
# whole suite on a VM running at half speed (54-byte objects at the planner's numba call sites
# and the writer's zstd buffers); before issue 35 520-540 kB: the limit keeps 9x below that
GROWTH_PER_1000_MAX = 60_000
SMALL = ("planner.K=256", "planner.k_aux=64")   # the loop, not the planner, is measured
# the MCAP writer's, and the log times (encoding.t_ns) its index holds
LOG_INDEX = ("*/mcap/*", "*/twdrone_mav/evidence/encoding.py")


def _held(snapshot, index=False) -> int:
    """Bytes held by the traced allocations but the log index's (index: only those)."""
    if index:
        parts = [snapshot.filter_traces([tracemalloc.Filter(True, f)]) for f in LOG_INDEX]
    else:
        parts = [_without_index(snapshot)]
    return sum(s.size for part in parts for s in part.statistics("filename"))


def _without_index(snapshot):
    return snapshot.filter_traces([tracemalloc.Filter(False, f) for f in
                                   (*LOG_INDEX, tracemalloc.__file__)])


def slope_per_1000(cycles, held) -> float:
    """Bytes per 1000 cycles: the median of the pairwise slopes (Theil-Sen), which a transient
    at one count (the log's queue, a receive buffer: up to ~100 kB) does not move."""
    return 1000 * float(np.median([(held[j] - held[i]) / (cycles[j] - cycles[i])
                                   for i in range(len(cycles)) for j in range(i + 1, len(cycles))]))


def test_the_slope_ignores_one_transient():
    cycles = list(range(0, 3001, 250))
    held = [10 * c + (100_000 if c == 1500 else 0) for c in cycles]
    assert slope_per_1000(cycles, held) == 10_000


def test_a_long_lockstep_run_holds_no_memory_per_cycle(tmp_path, monkeypatch):
    counts, loggers = {}, []   # cycle -> a snapshot; the run's logger
    per_cycle = session.per_cycle

    class Logger(session.McapLogger):
        def start(self):
            loggers.append(self)
            return super().start()

    def written():   # the log's writer has caught up (its queue is a transient, however long)
        stats = loggers[0].stats()
        return stats["cycles_written"] == stats["cycles_offered"]

    def probing(*hooks):
        call = per_cycle(*hooks)

        def probe(record):
            call(record)
            if record.cycle == START:
                tracemalloc.start()
            elif record.cycle >= FROM and (record.cycle % EVERY == 0 or record.cycle == CYCLES - 1):
                wait_until(written)   # lockstep: the SITL waits for the next setpoint meanwhile
                gc.collect()          # garbage is not growth
                counts[record.cycle] = tracemalloc.take_snapshot()
        return probe

    monkeypatch.setattr(session, "McapLogger", Logger)
    monkeypatch.setattr(session, "per_cycle", probing)
    t0 = time.monotonic()
    try:
        rc = cli_main(["sim", "--out", str(tmp_path), "--quiet", "--no-plots", *LOCKSTEP_ARGS,
                       "--set", f"scenario.duration={CYCLES * 0.02}",
                       *(a for kv in SMALL for a in ("--set", kv))])
    finally:
        tracemalloc.stop()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert rc == 0 and summary["cycles"] == CYCLES and summary["stopped_by"] == "duration"
    cycles = sorted(counts)
    per_1000 = slope_per_1000(cycles, [_held(counts[c]) for c in cycles])
    index = slope_per_1000(cycles, [_held(counts[c], index=True) for c in cycles])
    top = _without_index(counts[cycles[-1]]).compare_to(_without_index(counts[cycles[0]]),
                                                         "lineno")[:8]
    print(f"{CYCLES} cycles in {time.monotonic() - t0:.1f} s: {per_1000 / 1e3:.1f} kB held per "
          f"1000 cycles (the MCAP writer's index: {index / 1e3:.1f} kB)", *top, sep="\n  ")
    assert per_1000 < GROWTH_PER_1000_MAX, "\n".join(map(str, top))


def test_the_tally_of_real_time_cycles_holds_nothing_per_cycle():
    cfg = load_config()
    tally = RunTally(cfg)
    x = np.zeros(12)

    def add(k):
        rec = cycle_record(k, 0.02 * k, x, f=5.0 + 0.01 * (k % 7), plan_ms=3.0 + k % 11,
                           latency_s=0.004 + 1e-5 * (k % 5))
        rec.timing = TimingRecord(wake_late=0.1 * (k % 3), pre=0.2, prep=0.5, score=2.0 + k % 4,
                                  after=0.3, send=0.05, busy=3.5, cpu=3.0, reserve=1.0, prev_log=0.2)
        tally.add(rec)

    for k in range(FROM):
        add(k)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for k in range(FROM, 3 * FROM):
            add(k)
        held = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    print(f"the tally held {held} B over {2 * FROM} real-time cycles")
    assert held < 2_000, held   # a few objects, not a few per cycle (before issue 35: 1.3 MB)
    assert tally.planned == 3 * FROM and len(tally.timing["score"]) == 3 * FROM
    timing = make_summary(cfg, tally, LoopResult(realtime={}), None, {}, {})["realtime"]["timing_ms"]
    assert list(timing) == list(TimingRecord.__dataclass_fields__)   # each part, in order
    assert timing["score"]["p50"] == pytest.approx(3.5, rel=ALPHA) and timing["score"]["p99"] <= 5.0
