"""Streaming statistics (evidence/streaming.py, quality.StreamingQuality, link/probe.Arrivals):
the figures of a run's stream without keeping it, against numpy on the whole of it."""
from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from twdrone_mav.evidence.quality import StreamingQuality, control_quality
from twdrone_mav.evidence.stats import p50_p99_max, percentiles
from twdrone_mav.evidence.streaming import ALPHA, EXACT_N, Quantiles
from twdrone_mav.link.probe import ARRIVALS_KEPT, Arrivals

QS = (0, 1, 10, 25, 50, 75, 90, 99, 99.9, 100)
rng = np.random.default_rng(35)
# (name, values): one sign each, |v| within [LO, HI), as the summary's ms, ESS and samples are
DISTRIBUTIONS = [
    ("lognormal ms", rng.lognormal(1.0, 1.0, 30_000)),
    ("exponential ms", 0.2 + rng.exponential(5.0, 30_000)),
    ("uniform", rng.uniform(0.5, 40.0, 30_000)),
    ("integer samples", rng.integers(1, 1537, 30_000).astype(float)),
    ("bimodal with a gap", np.concatenate([rng.normal(2.0, 0.1, 20_000), rng.normal(30.0, 1.0, 300)])),
    ("negative", -rng.lognormal(0.0, 2.0, 30_000)),
    ("heavy tail", rng.pareto(1.5, 30_000) + 1e-3),
]


def filled(values) -> Quantiles:
    q = Quantiles()
    for v in values:
        q.add(v)
    return q


@pytest.mark.parametrize("name,values", DISTRIBUTIONS, ids=[d[0] for d in DISTRIBUTIONS])
def test_beyond_the_exact_buffer_percentiles_are_within_alpha_of_numpys(name, values):
    q = filled(rng.permutation(values))
    assert len(q) == len(values) > EXACT_N
    assert q.min == values.min() and q.max == values.max()
    for p in QS:
        want = np.percentile(values, p)
        assert abs(q.percentile(p) - want) <= ALPHA * abs(want) * (1 + 1e-9), (p, q.percentile(p), want)


@pytest.mark.parametrize("n", [1, 2, 7, EXACT_N])
def test_up_to_the_exact_buffer_percentiles_are_numpys_exactly(n):
    values = rng.lognormal(0.0, 1.0, n)
    q = filled(values)
    assert percentiles(q, QS) == percentiles(values, QS)
    assert p50_p99_max(q) == p50_p99_max(values)


def test_zero_tiny_nan_and_huge_values():
    q = filled([0.0, 1e-9, -1e-9, float("nan"), 5.0, 2e7])
    assert len(q) == 5 and q.min == -1e-9 and q.max == 2e7   # NaN not counted
    big = filled([0.0] * (EXACT_N + 10))
    assert big.percentile(50) == 0.0 and big.percentile(99) == 0.0
    assert math.isnan(Quantiles().percentile(50)) and not Quantiles()


def test_adding_allocates_nothing_that_stays():
    q = filled(rng.lognormal(0.0, 1.0, 10))
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for v in rng.lognormal(0.0, 1.0, 3 * EXACT_N):
            q.add(v)
        assert tracemalloc.get_traced_memory()[0] - before < 1000
    finally:
        tracemalloc.stop()


def commands(n):
    u = np.column_stack([rng.uniform(-1, 12, n), rng.uniform(-4, 4, n),   # f, psi_d (wraps)
                         rng.uniform(-0.7, 0.7, n), rng.uniform(-0.7, 0.7, n)])
    u[::7, 2] = 0.6                                                        # at the angle limit
    return u


@pytest.mark.parametrize("n", [0, 1, 2, 500, EXACT_N + 500])
def test_streaming_quality_is_control_quality(n):
    u, z, ess = commands(n), rng.choice([0.0, 5e-4, 0.3, np.nan], n), rng.uniform(1, 500, n)
    m, g, angle_max = 1.2, 9.81, 0.6
    sq = StreamingQuality(m, g, angle_max)
    for row, zi, e in zip(u, z, ess):
        sq.add(row, zi, e)
    got, want = sq.figures(), control_quality(u, z, ess, m, g, angle_max)
    assert got.keys() == want.keys()
    for key in ("roughness", "saturated_fraction", "energy_vs_hover", "ground_fraction"):
        assert got[key] == pytest.approx(want[key], rel=1e-12, abs=1e-15), key
    if n == 0:
        assert got["ess"] == want["ess"] == {"p50": None, "min": None}
    else:   # the median: exact up to EXACT_N cycles, within ALPHA beyond
        assert got["ess"]["min"] == want["ess"]["min"]
        assert got["ess"]["p50"] == pytest.approx(want["ess"]["p50"], rel=1e-12 if n <= EXACT_N else ALPHA)


def test_arrivals_keep_the_last_ones_oldest_first():
    a = Arrivals()
    assert a.times().tolist() == []
    for t in range(3):
        a.append(float(t))
    assert a.times().tolist() == [0.0, 1.0, 2.0]
    for t in range(3, ARRIVALS_KEPT + 5):
        a.append(float(t))
    assert a.times().tolist() == [float(t) for t in range(5, ARRIVALS_KEPT + 5)]
