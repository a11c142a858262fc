"""identify's air drag refuses a fit from too little flight (issue 31: half a log gave
drag_area = 2.76, R^2 0.976, from 0.4 s of flight; the SITL's is 0) and still fits a log with
enough of it. The synthetic flight is the fit's own model, integrated at 1 ms: level flight at
1 m (thrust m g / cos theta, no roll, no yaw), pitched back and forth along x, with quadratic drag
1/2 rho CdA |v| v and a steady wind force."""
from __future__ import annotations

import math

import numpy as np
import pytest

from twdrone_mav.evidence.fits import (MIN_DRAG_SPAN, MIN_DRAG_WINDOWS, MIN_FLIGHT_WINDOWS,
                                       THRUST_WINDOW, contiguous_starts, identify_air_drag)

DT, SUB, M, G, RHO = 0.02, 20, 0.938, 9.81, 1.225
WIND = (0.05, -0.03)   # N, the steady force a wind adds


def flight(seconds, pitch, cda=0.1):
    """(t, x, f) of `seconds` of flight; pitch(t) -> theta (rad, held over each cycle)."""
    n = int(round(seconds / DT))
    t, x, f = np.arange(n) * DT, np.zeros((n, 12)), np.zeros(n)
    v = np.zeros(2)
    h, c = DT / SUB, 0.5 * RHO * cda
    for i in range(n):
        th = pitch(t[i])
        f[i] = M * G / math.cos(th)
        x[i, 2], x[i, 4], x[i, 6:8] = 1.0, th, v
        for _ in range(SUB):
            force = np.array([f[i] * math.sin(th), 0.0]) - c * math.hypot(*v) * v + WIND
            v = v + h * force / M
    return t, x, f


def fit(t, x, f):
    return identify_air_drag(t, x, f, DT, M, 1.0, 0.0, RHO)


def swinging(t):   # about +-1 m/s along x
    return 0.15 * math.cos(2.0 * math.pi * t / 4.0) + 0.04 * math.sin(2.0 * math.pi * t / 1.3)


def test_a_long_flight_at_changing_speed_fits_the_drag_area():
    t, x, f = flight(6.0, swinging)
    assert np.ptp(x[:, 6]) > 1.5 * MIN_DRAG_SPAN, np.ptp(x[:, 6])
    got = fit(t, x, f)
    assert not isinstance(got, str), got
    area, r2, windows = got
    assert area == pytest.approx(0.1, rel=0.1) and r2 > 0.9
    assert windows == (len(t) - THRUST_WINDOW - 2) // THRUST_WINDOW + 1   # 6 s: 29 separate ones


def test_a_short_flight_is_refused_naming_the_minimum():
    t, x, f = flight(6.0, swinging)
    short = slice(0, int(0.4 / DT))   # 0.4 s: the half log
    # the old count: 9 overlapping windows, over its minimum of 5, and a fit came out
    assert len(contiguous_starts(t[short], DT, THRUST_WINDOW + 1, x[short, 2] > 0.03)) >= \
        MIN_FLIGHT_WINDOWS
    assert fit(t[short], x[short], f[short]) == (
        f"air drag needs at least {MIN_DRAG_WINDOWS} separate windows of 0.20 s in flight "
        "(found 1)")
    # 10 separate windows need 102 samples (contiguous_starts wants one past each window's
    # end): one short of them is refused; without the thrust command none counts
    assert fit(t[:101], x[:101], f[:101]).endswith("in flight (found 9)")
    assert fit(t, x, np.full_like(f, np.nan)).endswith("in flight with a thrust command (found 0)")


def test_a_long_flight_at_a_steady_speed_is_refused_the_wind_takes_up_the_drag():
    # cruising (0.62..0.74 m/s after a kick; the paper scenario's flight: 0.44..0.57 m/s): the
    # drag is a steady force like the wind's, the two cannot be told apart in a real log
    cruise = 0.5 * RHO * 0.1 * 0.25 - WIND[0]          # thrust's x force that holds 0.5 m/s
    th0 = math.atan(cruise / (M * G))
    t, x, f = flight(8.0, lambda s: th0 + (0.2 if s < 0.35 else 0.0) + 0.005 * math.sin(3.0 * s))
    got = fit(t[int(1.0 / DT):], x[int(1.0 / DT):], f[int(1.0 / DT):])
    assert isinstance(got, str) and got.startswith(
        f"air drag needs the velocity in flight to span at least {MIN_DRAG_SPAN:g} m/s along x "
        "or y (found 0."), got
