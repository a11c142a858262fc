"""A long run's records thinned for its figures, read once as a stream: memory bounded whatever
the run's length (an hour is 180 000 cycles; its figures need a few thousand points).

Every stride-th record is kept, the stride doubling each time 2 MAX_POINTS are kept, so the
kept ones stay evenly spaced; each record that starts a leg (a goal given at run time), changes
the mode or holds an event is kept too, so no phase of the run is thinned away.
"""
from __future__ import annotations

from .record import CycleRecord

MAX_POINTS = 3000   # records a figure keeps at least (up to twice as many)


def _marks(rec: CycleRecord, previous: CycleRecord | None) -> bool:
    """Whether a record is kept whatever the stride: a new leg, a mode change, an event."""
    return (previous is None or rec.mode != previous.mode or rec.event is not None
            or (rec.reference_change is not None and rec.reference_change.purpose is None))


def decimate(records, max_points: int = MAX_POINTS) -> list[CycleRecord]:
    """The records (any iterable, read once) thinned to every stride-th, the stride doubling
    each time 2 max_points are kept, plus the marked ones (_marks; once max_points of them are
    kept, the stride thins them too): memory bounded whatever the run's length."""
    kept, stride, previous = [], 1, None   # kept: [(index, marked, record)]
    for i, rec in enumerate(records):
        rec = CycleRecord.coerce(rec)
        marked = _marks(rec, previous)
        previous = rec
        if i % stride == 0 or marked:
            kept.append((i, marked, rec))
        while len(kept) >= 2 * max_points:
            stride *= 2
            marks = sum(m for _, m, _ in kept)
            kept = [(j, m, r) for j, m, r in kept
                    if j % stride == 0 or (m and marks < max_points)]
    return [r for _, _, r in kept]
