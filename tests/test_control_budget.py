"""The real-time budget (control/budget.py), the priority (control/priority.py) and anytime
planning's predicted chunk (planner.Planner._score_until): what issue 22 relies on."""
from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np
import pytest

from helpers.inprocess import small_config
from twdrone_mav.control import budget as budget_module
from twdrone_mav.control.budget import (OVERRUN_WINDOW, RESERVE_MARGIN, CycleBudget, calibration,
                                        calibration_text)
from twdrone_mav.control.priority import SWITCH_INTERVAL_S, fifo_priority, realtime_priority
from twdrone_mav.planner.kernels import LANES
from twdrone_mav.planner.planner import Planner


def test_the_reserve_follows_the_work_after_scoring_within_its_floor_and_half_a_cycle():
    cfg = small_config("planner.anytime_reserve=0.002")
    b = CycleBudget(cfg.planner)
    assert b.reserve() == 0.002                       # nothing measured yet: the floor
    for s in [0.001] * 10:
        b.after_scoring(s)
    assert b.reserve() == 0.002                       # 1.3 ms measured: still the floor
    b.after_scoring(0.004)
    b.after_scoring(0.005)                            # a slow machine: the second longest counts
    assert b.reserve() == pytest.approx(RESERVE_MARGIN * 0.004)
    b.after_scoring(0.5)
    b.after_scoring(0.5)
    assert b.reserve() == pytest.approx(0.5 * cfg.planner.dt)   # never more than half a cycle
    for s in [0.001] * budget_module.RESERVE_WINDOW:  # a second of fast cycles forgets them
        b.after_scoring(s)
    assert b.reserve() == 0.002
    assert b.summary()["reserve_ms_max"] == pytest.approx(1e3 * 0.5 * cfg.planner.dt)


def test_persistent_overruns_warn_once_per_interval_and_scattered_ones_do_not():
    b = CycleBudget(small_config().planner)
    scattered = [i % 25 == 0 for i in range(200)]     # 2 in 50: 4 %
    assert all(b.overrun_warning(o, 0.02 * i) is None for i, o in enumerate(scattered))
    b = CycleBudget(small_config().planner)
    warned = [b.overrun_warning(i % 5 == 0, 0.02 * i) for i in range(1000)]   # 20 %, for 20 s
    times = [0.02 * i for i, w in enumerate(warned) if w is not None]
    assert len(times) == 2 and times[0] == pytest.approx(0.02 * (OVERRUN_WINDOW - 1))
    assert times[1] - times[0] >= budget_module.OVERRUN_WARN_EVERY_S
    assert "cannot plan at 50 Hz" in next(w for w in warned if w)


class TimedPlanner:
    """What calibration() reads of a Planner: its timed warm-up steps and block layout."""

    def __init__(self, K, score_s, rest_s, dt=0.02):
        self.K, self.dt = K, dt
        self.block_order = np.arange(-(-K // LANES))
        self.step_timings = [(score_s, rest_s)] * 8
        self.block_s = 0.0


def test_calibration_counts_the_samples_that_fit_three_quarters_of_a_cycle():
    fast = calibration(TimedPlanner(1504, score_s=0.003, rest_s=0.001))
    assert fast["fits"] and fast["samples_fit"] == 1504
    assert fast["us_per_sample"] == pytest.approx(1e6 * 0.003 / 1504, rel=1e-3)
    # 4x slower: 12 ms of scoring for 1504 samples, 4 ms fixed; 15 ms - 4 ms = 11 ms for scoring
    slow_planner = TimedPlanner(1504, score_s=0.012, rest_s=0.004)
    slow = calibration(slow_planner)
    per_block = 0.012 / 94
    assert not slow["fits"]
    assert slow["samples_fit"] == int((0.75 * 0.02 - 0.004) / per_block) * LANES < 1504
    assert slow_planner.block_s == pytest.approx(per_block)   # the anytime prediction's start
    text = calibration_text(slow, 0.02, auto_k=False)
    assert "cannot be scored at 50 Hz" in text and str(slow["samples_fit"]) in text
    assert "auto_k scores at most" in calibration_text(slow, 0.02, auto_k=True)
    assert slow["fit_blocks"] * LANES == slow["samples_fit"]
    assert calibration(_untimed()) is None   # nothing timed (a warm-up stubbed out): nothing said


def test_calibration_takes_the_machine_at_its_second_fastest_step_not_a_busy_moment():
    """Steps timed while something else started beside the planner (the SITL loading its
    kernels) said 15 ms of fixed cost and a fit of 0 samples, which held a run at the minimum:
    the machine is the second fastest of its timed steps."""
    quiet = TimedPlanner(1504, score_s=0.003, rest_s=0.001)
    busy = TimedPlanner(1504, score_s=0.003, rest_s=0.001)
    busy.step_timings = [(0.012, 0.015)] * 6 + [(0.003, 0.001), (0.0031, 0.0011)]
    assert calibration(busy)["samples_fit"] == calibration(quiet)["samples_fit"] == 1504
    one_fast = TimedPlanner(1504, score_s=0.012, rest_s=0.015)
    one_fast.step_timings = [(0.003, 0.001)] + [(0.012, 0.015)] * 7   # one lucky step is not the machine
    assert calibration(one_fast)["samples_fit"] == 0


def _untimed():
    p = TimedPlanner(16, 0.0, 0.0)
    p.step_timings = []
    return p


def test_warmup_times_full_steps_and_restores_the_warm_start():
    p = Planner(small_config())
    crc = p.warm_start_crc()
    p.warmup(3)
    assert len(p.step_timings) == 3 and all(s > 0 and r > 0 for s, r in p.step_timings)
    assert p.warm_start_crc() == crc
    c = calibration(p)
    assert c["K"] == p.K and 0 < c["samples_fit"] <= p.K


def test_anytime_scoring_starts_no_chunk_predicted_to_end_after_the_deadline():
    cfg = small_config("planner.K=1024", "planner.k_aux=200")
    x = np.zeros(12)
    p = Planner(cfg)
    p.warmup()
    p.block_s = 10.0        # a chunk is predicted to take 80 s: after the minimum, none starts
    r = p.plan(x, 0.0, 1, deadline=time.perf_counter() + 5.0)
    assert r.stats["blocks_used"] == p.min_blocks
    p.block_s = 0.0          # nothing predicted: all blocks, the deadline being far
    r = p.plan(x, 0.0, 2, deadline=time.perf_counter() + 5.0)
    assert r.stats["blocks_used"] == len(p.block_order)
    assert p.block_s > 0     # measured while scoring: the next cycle's prediction
    p.max_blocks = p.min_blocks + 10    # planner.auto_k's ceiling: never more, whatever the time
    r = p.plan(x, 0.0, 3, deadline=time.perf_counter() + 5.0)
    assert r.stats["blocks_used"] == p.min_blocks + 10


def test_realtime_priority_raises_and_restores_the_thread_and_the_switch_interval():
    before_switch = sys.getswitchinterval()
    tid = threading.get_native_id()
    before_nice = os.getpriority(os.PRIO_PROCESS, tid)
    with realtime_priority(before_nice + 1) as granted:   # a lower priority: always allowed
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)
        assert granted["nice"] == before_nice + 1 == os.getpriority(os.PRIO_PROCESS, tid)
        assert granted["refused"] is None
    assert sys.getswitchinterval() == before_switch
    assert os.getpriority(os.PRIO_PROCESS, tid) == before_nice


def test_a_refused_priority_is_said_and_the_run_goes_on(monkeypatch):
    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "setpriority", refuse)
    with realtime_priority(-10) as granted:
        assert "refused" in granted["refused"] and "CAP_SYS_NICE" in granted["refused"]
        assert granted["nice"] == os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def test_the_control_thread_alone_runs_at_sched_fifo_and_is_put_back():
    """planner.realtime_fifo: the calling thread at SCHED_FIFO, a thread it starts at the
    ordinary policy (SCHED_RESET_ON_FORK), the ordinary policy back after; where the OS refuses
    (no CAP_SYS_NICE), the refusal is said and the thread keeps its policy."""
    tid = threading.get_native_id()
    seen = {}
    child = threading.Thread(target=lambda: seen.update(policy=os.sched_getscheduler(0)))
    with fifo_priority(5) as granted:
        policy = os.sched_getscheduler(0)
        child.start()
        child.join()
        if granted["fifo"] is None:   # refused here: said, nothing changed
            assert "SCHED_FIFO 5 refused" in granted["fifo_refused"] and policy == os.SCHED_OTHER
        else:
            assert granted["fifo"] == 5 and granted["fifo_refused"] is None
            assert policy & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
            assert os.sched_getparam(tid).sched_priority == 5
        assert seen["policy"] == os.SCHED_OTHER   # its children never run at real-time priority
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    with fifo_priority(0) as granted:   # not asked: nothing changes, nothing refused
        assert granted == {"fifo": None, "fifo_refused": None} and os.sched_getscheduler(0) == os.SCHED_OTHER


def test_a_refused_sched_fifo_is_said(monkeypatch):
    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with fifo_priority(10) as granted:
        assert granted["fifo"] is None
        assert "SCHED_FIFO 10 refused" in granted["fifo_refused"] and "CAP_SYS_NICE" in granted["fifo_refused"]


def _dispatchers():
    """Every numba function of the planner's and the model's modules, by name."""
    import importlib
    from numba.core.registry import CPUDispatcher
    out = {}
    for name in ("twdrone_mav.model.dynamics", "twdrone_mav.model.attitude", "twdrone_mav.planner.kernels",
                 "twdrone_mav.planner.prior", "twdrone_mav.planner.temperature"):
        module = importlib.import_module(name)
        for attr, value in vars(module).items():
            if isinstance(value, CPUDispatcher):
                out[f"{name}.{attr}"] = value
    return out


def test_a_real_time_run_compiles_nothing_after_its_warm_up(monkeypatch):
    """A cold numba cache compiles a kernel in about a second: one first met in a cycle outlasts
    the vehicle's setpoint timeout (0.5 s) and the autopilot lands it. The warm-up must compile
    every signature the cycles call (the disturbance estimate's and the latency prediction's
    one-step predictions included)."""
    from helpers.inprocess import realtime_loop
    cfg = small_config()
    loop, _, _, _ = realtime_loop(monkeypatch, cfg, duration=0.3)
    assert loop.disturbance is not None   # on by default: its prediction is called each cycle
    real_warmup, seen = loop.planner.warmup, {}

    def warmup(*steps):
        real_warmup(*steps)
        seen.update({n: len(d.signatures) for n, d in _dispatchers().items()})
    loop.planner.warmup = warmup
    loop.run()
    after = {n: len(d.signatures) for n, d in _dispatchers().items()}
    assert seen and after == seen, {n: (seen.get(n), after[n]) for n in after if after[n] != seen.get(n)}


def test_the_ceiling_backs_off_on_repeated_overruns_and_recovers_a_chunk_after_clean_cycles():
    b = CycleBudget(small_config().planner)
    ceiling = 94
    ceiling = b.adapt_ceiling(True, ceiling, 24, 94, 8)
    assert ceiling == 94                                  # a lone overrun: a preemption
    for _ in range(budget_module.OVERRUN_RECENT - 1):
        ceiling = b.adapt_ceiling(False, ceiling, 24, 94, 8)
    ceiling = b.adapt_ceiling(True, ceiling, 24, 94, 8)
    assert ceiling == 94                                  # the last one has left the window
    ceiling = b.adapt_ceiling(True, ceiling, 24, 94, 8)
    assert ceiling == int(0.75 * 94)                      # two within OVERRUN_RECENT: the machine
    for _ in range(10):
        ceiling = b.adapt_ceiling(True, ceiling, 24, 94, 8)
    assert ceiling == 24                                  # never below the anytime minimum
    seen = [b.adapt_ceiling(False, ceiling, 24, 94, 8) for _ in range(budget_module.RECOVER_AFTER)]
    assert seen[:-1] == [24] * (budget_module.RECOVER_AFTER - 1) and seen[-1] == 32
    ceiling = 90
    for _ in range(budget_module.RECOVER_AFTER):
        ceiling = b.adapt_ceiling(False, ceiling, 24, 94, 8)
    assert ceiling == 94                                  # never above the calibration's fit
