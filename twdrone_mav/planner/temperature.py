"""The softmax temperature of MPPI's weights, one rule per step (`planner.temperature`).

- "fixed": the paper's lambda. With costs of order 1e5 and lambda = 10 the weights are one-hot
  (ESS = 1): the update is the single best sample, i.e. random shooting.
- "ess": lambda chosen in each step so that the effective sample size ESS = (sum w)^2 / sum w^2
  hits a target (`planner.ess_target` x K), by a safeguarded Newton search on log lambda within
  [lambda_min, lambda_max]. ESS grows monotonically with lambda (d log ESS / d(1/lambda) =
  2 (E_2b[d] - E_b[d]) <= 0), so the search is exact up to its resolution and deterministic.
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
LOG_RESOLUTION = 1e-3  # the search on log lambda stops at a step or bracket this narrow (0.1 %)
MAX_SEARCH_STEPS = 60  # a bound only (a real run: 5 evaluations per step p50, 8 at most)

# exp_nonpositive: exp(x) = 2^n exp(r), n = round(x / ln 2), |r| <= ln 2 / 2, exp(r) by Taylor
ROUND_SHIFT = 6755399441055744.0   # 1.5 * 2^52: (y + ROUND_SHIFT) - ROUND_SHIFT rounds y
LOG2E = 1.4426950408889634
LN2_HI = 0.6931471803691238        # ln 2 in two parts: n * LN2_HI is exact for |n| < 2^21
LN2_LO = 1.9082149292705877e-10
EXP_FLOOR = -708.0                 # exp below it (< 2.3e-308) is taken as 0: see exp_nonpositive
EXPONENT_BIAS = 1023 << 52
INV_FACTORIAL = tuple(1.0 / math.factorial(i) for i in range(14))  # degree 13: error < 1e-17


@njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
def exp_nonpositive(x, scratch, out):
    """out = exp(x) for x <= 0, within 2 ulp of libm, 0 below EXP_FLOOR; scratch: (len(x),).

    Arithmetic in three loops with no calls, so each compiles to SIMD code (libm's exp is a call
    per element: ~4x slower here); fused multiply-adds allowed ("contract"), nothing reordered.
    2^n is built in the exponent bits (an int64 view of the rounding sums). Flushing
    exp(x < -708) to 0 changes no sum of weights: the best sample has weight 1, and K terms
    below 2.3e-308 cannot reach half an ulp of it.
    """
    n = x.shape[0]
    for k in range(n):
        scratch[k] = max(x[k], EXP_FLOOR) * LOG2E + ROUND_SHIFT   # n in the low mantissa bits
    bits_in, bits_out = scratch.view(np.int64), out.view(np.int64)
    for k in range(n):
        bits_out[k] = (bits_in[k] << 52) + EXPONENT_BIAS          # the double 2^n
    c = INV_FACTORIAL
    for k in range(n):
        y = max(x[k], EXP_FLOOR)
        m = scratch[k] - ROUND_SHIFT
        r = (y - m * LN2_HI) - m * LN2_LO
        e = ((((((((((((c[13] * r + c[12]) * r + c[11]) * r + c[10]) * r + c[9]) * r + c[8])
                    * r + c[7]) * r + c[6]) * r + c[5]) * r + c[4]) * r + c[3]) * r + c[2])
              * r + c[1]) * r + c[0]
        out[k] = 0.0 if x[k] < EXP_FLOOR else e * out[k]


@njit(cache=True, nogil=True)
def softmax_weights(costs, lam, weights):
    """w_k = exp(-(S_k - min S) / lambda) / sum: finite even when every sample collides."""
    cmin = costs[0]
    for k in range(costs.shape[0]):
        cmin = min(cmin, costs[k])
    x = np.empty(costs.shape[0])
    inv_lam = 1.0 / lam
    for k in range(costs.shape[0]):
        x[k] = (cmin - costs[k]) * inv_lam
    exp_nonpositive(x, np.empty(costs.shape[0]), weights)
    total = 0.0
    for k in range(costs.shape[0]):
        total += weights[k]
    inv_total = 1.0 / total
    for k in range(costs.shape[0]):
        weights[k] *= inv_total
    return cmin


@njit(cache=True, nogil=True)
def effective_sample_size(costs, cmin, lam):
    """ESS = (sum w)^2 / sum w^2 of the unnormalised weights exp(-(S - cmin) / lambda)."""
    d = costs - cmin
    n = d.shape[0]
    return math.exp(log_ess(d, math.log(lam), np.empty(n), np.empty(n), np.empty(n))[0])


@njit(cache=True, nogil=True)
def log_ess(d, u, x, scratch, w):
    """(log ESS, d log ESS / d u) at lambda = e^u, for the excess costs d = S - min S >= 0
    (x, scratch, w: work arrays of len(d)). With w = exp(-d / lambda), S1 = sum w, S2 = sum w^2,
    log ESS = 2 log S1 - log S2 and its slope is 2 (E_w[d] - E_w2[d]) / lambda >= 0."""
    inv_lam = math.exp(-u)
    for k in range(d.shape[0]):
        x[k] = -d[k] * inv_lam
    exp_nonpositive(x, scratch, w)
    s1 = s2 = m1 = m2 = 0.0
    for k in range(d.shape[0]):
        s1 += w[k]
        s2 += w[k] * w[k]
        m1 += d[k] * w[k]
        m2 += d[k] * w[k] * w[k]
    return 2.0 * math.log(s1) - math.log(s2), 2.0 * inv_lam * (m1 / s1 - m2 / s2)


@njit(cache=True, nogil=True)
def ess_temperature(costs, target, lam_min, lam_max):
    """The lambda in [lam_min, lam_max] whose ESS is target (the nearest bound when out of reach).

    Newton's method on g(u) = log ESS(e^u) - log target, which increases with u, kept inside
    the bracket [a, b] (g(a) < 0 < g(b)) that every evaluation narrows: a step that would leave
    it, or a flat slope, bisects instead. It starts from the secant of the bounds' values and
    stops when a step or the bracket is below LOG_RESOLUTION (on a real run 5 evaluations of ESS
    per step, median, 8 at most, where the plain bisection took 16). Deterministic: a fixed sequence of arithmetic."""
    cmin = costs[0]
    for k in range(costs.shape[0]):
        cmin = min(cmin, costs[k])
    d = costs - cmin
    n = d.shape[0]
    x, scratch, w = np.empty(n), np.empty(n), np.empty(n)
    a, b = math.log(lam_min), math.log(lam_max)
    log_target = math.log(target)
    ga = log_ess(d, a, x, scratch, w)[0] - log_target
    if ga >= 0.0:
        return lam_min
    gb = log_ess(d, b, x, scratch, w)[0] - log_target
    if gb <= 0.0:
        return lam_max
    u = a - ga * (b - a) / (gb - ga)
    for _ in range(MAX_SEARCH_STEPS):
        g, slope = log_ess(d, u, x, scratch, w)
        g -= log_target
        if g == 0.0:
            return math.exp(u)
        if g < 0.0:
            a = u
        else:
            b = u
        step = g / slope if slope > 0.0 else math.inf
        nxt = u - step
        if not (a < nxt < b):
            nxt = 0.5 * (a + b)
        if abs(nxt - u) < LOG_RESOLUTION or b - a < LOG_RESOLUTION:
            return math.exp(nxt)
        u = nxt
    return math.exp(u)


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
