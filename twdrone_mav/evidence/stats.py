"""The percentile summaries the run summary, replay, bench and sweep report."""
from __future__ import annotations

import numpy as np

from .streaming import Quantiles


def percentiles(values, qs=(50, 99)) -> dict:
    """{"p50": ..., "p99": ...}: np.percentile (linear interpolation) of values at each q, as
    floats; values a sequence, or a streaming.Quantiles (a long run's: within its ALPHA)."""
    if isinstance(values, Quantiles):
        return {f"p{q}": values.percentile(q) for q in qs}
    a = np.asarray(values)
    return {f"p{q}": float(np.percentile(a, q)) for q in qs}


def p50_p99_max(values) -> dict:
    """{"p50", "p99", "max"} of values, as floats (summary.json's plan_ms, replay's, jitter)."""
    if isinstance(values, Quantiles):
        return {**percentiles(values), "max": float(values.max)}
    a = np.asarray(values)
    return {**percentiles(a), "max": float(a.max())}


def rounded(summary: dict, digits: int = 3) -> dict:
    """A percentile summary rounded (ms to the microsecond)."""
    return {k: round(v, digits) for k, v in summary.items()}
