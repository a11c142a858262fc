"""The cyclic garbage collector in real time: the start-up heap frozen, every pause timed.

A full collection walks every container object the process holds, and after start-up that is
numba's and llvmlite's compiled kernels, the guide, the config: a gen-2 pass took 0.2-0.3 s
here (benchmarks/long_run.py), 10-15 control cycles holding the GIL, and under load long enough
for PX4's setpoint-loss failsafe (COM_OF_LOSS_T). So once the kernels are compiled and the
checks done (arming.prepare), in real time, the heap is collected once and frozen (gc.freeze:
the collector never walks it again; what dies in it is still freed by its reference count), and
each collection during the run is timed (gc.callbacks) for the summary's realtime.gc. The run's
end (ending.finish) thaws it. Lockstep leaves the collector alone: no deadline to miss.
"""
from __future__ import annotations

import gc
import time


class HeapWatch:
    """freeze() once before the run's cycles, thaw() after: the pauses in between, per generation."""

    def __init__(self):
        self.count, self.max_ms, self.total_ms = [0, 0, 0], [0.0, 0.0, 0.0], 0.0
        self.frozen = 0           # objects frozen at the start
        self._t = None
        self._on = False

    def freeze(self) -> None:
        gc.collect()
        gc.freeze()
        self.frozen = gc.get_freeze_count()
        gc.callbacks.append(self._timed)
        self._on = True

    def thaw(self) -> dict | None:
        """Back to the ordinary collector; the pauses seen, or None if it was never frozen."""
        if not self._on:
            return None
        self._on = False
        gc.callbacks.remove(self._timed)
        gc.unfreeze()
        return {"frozen_objects": self.frozen, "collections": list(self.count),
                "max_ms": [round(m, 3) for m in self.max_ms], "total_ms": round(self.total_ms, 1)}

    def _timed(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t = time.perf_counter()
        elif self._t is not None:
            ms = 1e3 * (time.perf_counter() - self._t)
            gen = info["generation"]
            self.count[gen] += 1
            self.max_ms[gen] = max(self.max_ms[gen], ms)
            self.total_ms += ms
            self._t = None
