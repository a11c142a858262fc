"""Percentiles of a stream in memory fixed when it starts (summary.json of an hour-long run).

`Quantiles.add(v)` takes one value at a time (a cycle's plan time, its ESS, its wake-up
lateness, ...); count, min and max are exact, and a percentile is np.percentile's (linear
interpolation) of all the values added:

- exactly, while at most EXACT_N values came: they are kept in a buffer allocated at the start,
  so a run of up to EXACT_N cycles (41 s at 50 Hz) reports what it did when the values were
  kept in lists;
- beyond, from a histogram of logarithmic bins, allocated at the start too: bin i of |v| holds
  [LO g^i, LO g^(i+1)) with g = (1 + ALPHA) / (1 - ALPHA) and stands for 2 LO g^(i+1) / (1 + g),
  which is within ALPHA (0.5 %) of anything in the bin, relatively. np.percentile interpolates
  between the two order statistics its rank falls between; here each of the two is its bin's
  value (clamped to the exact min and max, which only brings it closer), so the percentile is
  a convex combination of two estimates each within ALPHA: for values of one sign with |v| in
  [LO, HI) it is within ALPHA of np.percentile's. |v| < LO counts as 0 (an absolute error below
  LO: 1e-4 ms, 0.1 us, for the times); |v| >= HI goes to the last bin (the max stays exact).

NaN is not counted. Memory: EXACT_N + 2 NB + 1 numbers (about 53 kB), whatever the run's length.
"""
from __future__ import annotations

import math

import numpy as np

EXACT_N = 2048
ALPHA = 0.005                 # relative error of a percentile beyond EXACT_N values
LO, HI = 1e-4, 1e6            # the range of |v| the bound holds for
GAMMA = (1.0 + ALPHA) / (1.0 - ALPHA)
_LOG_G = math.log(GAMMA)
NB = math.ceil(math.log(HI / LO) / _LOG_G)      # bins of each sign (2303)
# each bin's value, in sorted order: the negative bins (largest |v| first), 0, the positive ones
_MID = 2.0 * LO * GAMMA ** np.arange(1, NB + 1) / (1.0 + GAMMA)
_VALUES = np.concatenate((-_MID[::-1], [0.0], _MID))


def bin_of(v: float) -> int:
    """The histogram's bin of v (index into the sorted bins)."""
    a = abs(v)
    if a < LO:
        return NB
    i = int(min(math.log(a / LO) / _LOG_G, NB - 1))
    return NB + 1 + i if v > 0 else NB - 1 - i


class Quantiles:
    """Count, min, max and percentiles of the values added (see the module's docstring)."""

    def __init__(self):
        self.n = 0
        self.min, self.max = math.inf, -math.inf
        self._exact = np.empty(EXACT_N)
        self._bins = np.zeros(2 * NB + 1, dtype=np.int64)

    def __len__(self) -> int:
        return self.n

    def add(self, v: float) -> None:
        v = float(v)
        if v != v:   # NaN
            return
        if self.n < EXACT_N:
            self._exact[self.n] = v
        self._bins[bin_of(v)] += 1
        self.n += 1
        self.min, self.max = min(self.min, v), max(self.max, v)

    def percentile(self, q: float) -> float:
        """np.percentile(values, q) (linear interpolation): exact up to EXACT_N values, within
        ALPHA beyond; NaN of no values."""
        if self.n <= EXACT_N:
            return float(np.percentile(self._exact[:self.n], q)) if self.n else math.nan
        h = (self.n - 1) * q / 100.0          # np.percentile's rank, between two order statistics
        j = int(h)
        cum = np.cumsum(self._bins)
        lo, hi = (min(max(float(_VALUES[np.searchsorted(cum, r, side="right")]), self.min), self.max)
                  for r in (j, min(j + 1, self.n - 1)))
        return lo + (h - j) * (hi - lo)
