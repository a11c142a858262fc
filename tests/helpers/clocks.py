"""A clock the test moves by hand, for code that reads time: the control loop and its output (as
their `time` module: run_loop_on), the status line (likewise) and the SITL server (its
`clock=`, given `.monotonic`)."""
from __future__ import annotations

import time as _time


class FakeClock:
    """Stands in for the `time` module inside twdrone_mav.control.loop (monotonic, time, sleep).
    sleep() returns at once, having moved the clock on; advance() is work that took time."""

    def __init__(self, start=1000.0, epoch=1.7e9):
        self.t = float(start)
        self._epoch = epoch - start
        self.sleeps = []

    def monotonic(self):
        return self.t

    @staticmethod
    def perf_counter():
        """Real: the planner's anytime budget (perf_counter + what is left of the fake cycle) is
        checked against the planner's own, real clock."""
        return _time.perf_counter()

    def time(self):
        return self._epoch + self.t

    @staticmethod
    def thread_time():
        """Real: the cycle's CPU time (TimingRecord.cpu) is the thread's own."""
        return _time.thread_time()

    def sleep(self, seconds):
        self.sleeps.append(seconds)
        self.t += max(float(seconds), 0.0)

    def advance(self, seconds):
        self.t += seconds


LOOP_MODULES = ("twdrone_mav.control.loop", "twdrone_mav.control.output",   # what reads `time`
                "twdrone_mav.control.pacing")


def run_loop_on(monkeypatch, clock: FakeClock) -> FakeClock:
    """The control loop and its output (the pacing, the torque thread) on the fake clock."""
    for module in LOOP_MODULES:
        monkeypatch.setattr(f"{module}.time", clock)
    return clock
