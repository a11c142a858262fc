"""What the OS grants the real-time companion (issue 22).

- A higher scheduling priority (planner.realtime_nice) for every thread of the process: the
  control thread, and the link's reader and the log's writer too, because a thread that holds
  the GIL and is preempted by another process (the SITL, a competing job) makes the control
  thread wait for it (priority inversion through the GIL). Linux sets nice per thread; threads
  started later (numba's workers, a goal's reference builder) inherit their creator's. Lowering
  the nice value needs CAP_SYS_NICE (root, `setcap cap_sys_nice+ep` on the Python binary, or
  LimitNICE= in the service unit); refused, the loop says so and runs at its own.
- The control thread alone at SCHED_FIFO while it cycles (planner.realtime_fifo, a low
  real-time priority; 0: not asked; fifo_priority): no thread at an ordinary priority (the SITL,
  a competing job, the companion's own reader and writer) preempts it while it scores, and it
  runs the moment its timer fires. Entered after the threads the run needs are started (the
  attitude loop keeps planner.realtime_nice); with SCHED_RESET_ON_FORK a thread it starts later
  (a goal's reference builder) runs at the ordinary policy and nice 0, never at real-time
  priority. The kernel's real-time throttling (sched_rt_runtime_us, 95 % by default) still
  leaves the rest of the machine a share should it never sleep. Needs CAP_SYS_NICE or an
  RLIMIT_RTPRIO of at least the priority (`twdrone service`'s unit: LimitRTPRIO=); refused, the
  loop says so and the control thread stays at planner.realtime_nice.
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


@contextlib.contextmanager
def fifo_priority(priority: int):
    """Within: the calling thread at SCHED_FIFO `priority` (> 0; where allowed), the threads it
    starts reset to the ordinary policy; yields {fifo: the priority or None, fifo_refused: why
    not or None}; the ordinary policy back after (the thread's nice is kept)."""
    granted = {"fifo": None, "fifo_refused": None}
    if priority > 0:
        if not hasattr(os, "sched_setscheduler"):
            granted["fifo_refused"] = "SCHED_FIFO is not offered by this OS: the control thread runs at its nice"
        else:
            try:   # pid 0: the calling thread (Linux schedules threads, not processes)
                os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
                granted["fifo"] = priority
            except OSError as exc:
                granted["fifo_refused"] = (f"SCHED_FIFO {priority} refused ({exc.strerror}): the control "
                                           f"thread runs at its nice; grant CAP_SYS_NICE or LimitRTPRIO for real-time priority")
    try:
        yield granted
    finally:
        if granted["fifo"] is not None:
            try:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            except OSError:   # granted by RLIMIT_RTPRIO, not CAP_SYS_NICE: the flag must stay
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(0, os.SCHED_OTHER | os.SCHED_RESET_ON_FORK, os.sched_param(0))
