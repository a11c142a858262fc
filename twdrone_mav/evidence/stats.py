"""The percentile summaries the run summary, replay, bench and sweep report."""
from __future__ import annotations

import numpy as np


def percentiles(values, qs=(50, 99)) -> dict:
    """{"p50": ..., "p99": ...}: np.percentile (linear interpolation) of values at each q, as floats."""
    a = np.asarray(values)
    return {f"p{q}": float(np.percentile(a, q)) for q in qs}


def p50_p99_max(values) -> dict:
    """{"p50", "p99", "max"} of values, as floats (summary.json's plan_ms, replay's, jitter)."""
    a = np.asarray(values)
    return {**percentiles(a), "max": float(a.max())}


def rounded(summary: dict, digits: int = 3) -> dict:
    """A percentile summary rounded (ms to the microsecond)."""
    return {k: round(v, digits) for k, v in summary.items()}
