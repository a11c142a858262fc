"""A long run's records thinned for its figures, read once as a stream: memory bounded whatever
the run's length (an hour is 180 000 cycles; its figures need a few thousand points).

Every stride-th record is kept, the stride doubling each time 2 MAX_POINTS are kept, so the
kept ones stay evenly spaced; each record that starts a leg (a goal given at run time), changes
the mode or holds an event is kept too, so no phase of the run is thinned away.
"""
from __future__ import annotations

from .record import CycleRecord

MAX_POINTS = 3000   # records a figure keeps at least (up to twice as many)


def _facts(rec) -> tuple:
    """(mode, has an event, starts a leg) of a record, a CycleRecord or its logged dict (a dict
    is typed only if it is kept: typing is most of the cost of reading a long log)."""
    if isinstance(rec, dict):
        change = rec.get("reference_change")
        return (rec.get("mode"), rec.get("event") is not None,
                isinstance(change, dict) and change.get("purpose") is None)
    change = rec.reference_change
    return rec.mode, rec.event is not None, change is not None and change.purpose is None


def _marks(facts: tuple, previous: tuple | None) -> bool:
    """Whether a record is kept whatever the stride: a new leg, a mode change, an event."""
    return previous is None or facts[0] != previous[0] or facts[1] or facts[2]


def decimate(records, max_points: int = MAX_POINTS) -> list[CycleRecord]:
    """The records (any iterable, read once) thinned to every stride-th, the stride doubling
    each time 2 max_points are kept, plus the marked ones (_marks; once max_points of them are
    kept, the stride thins them too): memory bounded whatever the run's length."""
    kept, stride, previous = [], 1, None   # kept: [(index, marked, record)]
    for i, rec in enumerate(records):
        facts = _facts(rec)
        marked = _marks(facts, previous)
        previous = facts
        if i % stride == 0 or marked:
            kept.append((i, marked, rec))
        while len(kept) >= 2 * max_points:
            stride *= 2
            marks = sum(m for _, m, _ in kept)
            kept = [(j, m, r) for j, m, r in kept
                    if j % stride == 0 or (m and marks < max_points)]
    return [CycleRecord.coerce(r) for _, _, r in kept]
