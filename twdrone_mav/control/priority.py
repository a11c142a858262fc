"""What the OS grants the real-time companion (issue 22).

- A higher scheduling priority (planner.realtime_nice) for every thread of the process: the
  control thread, and the link's reader and the log's writer too, because a thread that holds
  the GIL and is preempted by another process (the SITL, a competing job) makes the control
  thread wait for it (priority inversion through the GIL). Linux sets nice per thread; threads
  started later (numba's workers, a goal's reference builder) inherit their creator's. Lowering
  the nice value needs CAP_SYS_NICE (root, `setcap cap_sys_nice+ep` on the Python binary, or
  LimitNICE= in the service unit); refused, the loop says so and runs at its own.
- A short GIL switch interval: a thread that wants the GIL (the control thread back from a nogil
  kernel, or woken from its sleep) gets it after at most this long, not after Python's default
  5 ms, while the link's reader runs Python.
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading

SWITCH_INTERVAL_S = 0.0005


def _threads() -> list[int]:
    """The native ids of this process's threads (Linux: /proc/self/task), else the caller's."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [threading.get_native_id()]


@contextlib.contextmanager
def realtime_priority(nice: int):
    """Within: the process's threads at `nice` (where allowed) and the short GIL switch interval;
    yields what was granted ({switch_interval_ms, nice, threads, refused}); restores both after."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(min(previous, SWITCH_INTERVAL_S))
    granted = {"switch_interval_ms": round(1e3 * sys.getswitchinterval(), 3), "nice": None,
               "threads": 0, "refused": None}
    before = {}
    if hasattr(os, "setpriority"):
        me = threading.get_native_id()
        for tid in [me] + [t for t in _threads() if t != me]:   # the control thread first
            try:
                before[tid] = os.getpriority(os.PRIO_PROCESS, tid)
            except OSError:
                continue   # a thread that ended meanwhile
            if nice == 0:
                continue
            try:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
                granted["threads"] += 1
            except OSError as exc:
                if tid == me:
                    granted["refused"] = (f"nice {nice} refused ({exc.strerror}): the companion "
                                          f"runs at nice {before[tid]}; grant CAP_SYS_NICE for a "
                                          f"higher priority")
                    break
        granted["nice"] = os.getpriority(os.PRIO_PROCESS, me)
    try:
        yield granted
    finally:
        sys.setswitchinterval(previous)
        for tid, value in before.items():
            with contextlib.suppress(OSError):   # back up to a lower priority: always allowed
                if os.getpriority(os.PRIO_PROCESS, tid) != value:
                    os.setpriority(os.PRIO_PROCESS, tid, value)
