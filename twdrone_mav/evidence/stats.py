"""The percentile summaries the run summary, replay, bench and sweep report."""
from __future__ import annotations

import numpy as np


def percentiles(values, qs=(50, 99)) -> dict:
    """{"p50": ..., "p99": ...}: np.percentile (linear interpolation) of values at each q, as floats."""
    a = np.asarray(values)
    return {f"p{q}": float(np.percentile(a, q)) for q in qs}
