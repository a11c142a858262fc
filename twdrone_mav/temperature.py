"""The softmax temperature of MPPI's weights, one rule per step (`planner.temperature`).

- "fixed": the paper's lambda. With costs of order 1e5 and lambda = 10 the weights are one-hot
  (ESS = 1): the update is the single best sample, i.e. random shooting.
- "ess": lambda chosen in each step so that the effective sample size ESS = (sum w)^2 / sum w^2
  hits a target (`planner.ess_target` x K), by bisection on log lambda within
  [lambda_min, lambda_max]. ESS grows monotonically with lambda (d log ESS / d(1/lambda) =
  2 (E_2b[d] - E_b[d]) <= 0), so the bisection is exact up to its resolution and deterministic.
  lambda_max caps the temperature so that a sample that collides once (w_obs = 1e6) is never
  averaged in with the others.
- "spread": lambda = `planner.lambda_spread` x (median cost - min cost), a cost normalisation
  robust to the colliding outliers that a min-max normalisation would let set the scale.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

TEMPERATURE_RULES = ("fixed", "ess", "spread")
FIXED, ESS, SPREAD = 0, 1, 2
LOG_RESOLUTION = 1e-3  # the bisection on log lambda stops at a bracket this narrow (0.1 %)


@njit(cache=True, nogil=True)
def softmax_weights(costs, lam, weights):
    """w_k = exp(-(S_k - min S) / lambda) / sum: finite even when every sample collides."""
    cmin = costs[0]
    for k in range(costs.shape[0]):
        cmin = min(cmin, costs[k])
    total = 0.0
    for k in range(costs.shape[0]):
        weights[k] = math.exp(-(costs[k] - cmin) / lam)
        total += weights[k]
    for k in range(costs.shape[0]):
        weights[k] /= total
    return cmin


@njit(cache=True, nogil=True)
def effective_sample_size(costs, cmin, lam):
    """ESS = (sum w)^2 / sum w^2 of the unnormalised weights exp(-(S - cmin) / lambda)."""
    return _ess_of_excess(costs - cmin, 1.0 / lam)


@njit(cache=True, nogil=True)
def _ess_of_excess(d, inv_lam):
    """effective_sample_size from the excess costs d = S - min S and 1 / lambda (the search's
    inner loop: a multiply instead of a divide per sample)."""
    s1 = 0.0
    s2 = 0.0
    for k in range(d.shape[0]):
        w = math.exp(-d[k] * inv_lam)
        s1 += w
        s2 += w * w
    return s1 * s1 / s2


@njit(cache=True, nogil=True)
def ess_temperature(costs, target, lam_min, lam_max):
    """The lambda in [lam_min, lam_max] whose ESS is target (the nearest bound when out of reach)."""
    cmin = costs[0]
    for k in range(costs.shape[0]):
        cmin = min(cmin, costs[k])
    d = costs - cmin
    if _ess_of_excess(d, 1.0 / lam_max) <= target:
        return lam_max
    if _ess_of_excess(d, 1.0 / lam_min) >= target:
        return lam_min
    lo, hi = math.log(lam_min), math.log(lam_max)
    while hi - lo > LOG_RESOLUTION:   # a fixed sequence of midpoints: deterministic
        mid = 0.5 * (lo + hi)
        if _ess_of_excess(d, math.exp(-mid)) < target:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


@njit(cache=True, nogil=True)
def spread_temperature(costs, scale, lam_min, lam_max):
    """lambda = scale (median S - min S), within [lam_min, lam_max]."""
    spread = np.median(costs) - np.min(costs)
    return min(max(scale * spread, lam_min), lam_max)


@njit(cache=True, nogil=True)
def choose_temperature(costs, rule, lam_fixed, ess_target, spread_scale, lam_min, lam_max):
    """The step's lambda by the configured rule (FIXED, ESS or SPREAD)."""
    if rule == ESS:
        return ess_temperature(costs, ess_target, lam_min, lam_max)
    if rule == SPREAD:
        return spread_temperature(costs, spread_scale, lam_min, lam_max)
    return lam_fixed
