"""Savitzky-Golay smoothing of the optimal input sequence (as Nav2's MPPI applies after its update).

The filter is a least-squares polynomial fit of degree `order` over a sliding window of `window`
steps, evaluated at the window's centre; near the ends the window is held inside the sequence
and the fit evaluated off-centre, so every polynomial of degree <= order passes through unchanged
(constant and linear sequences included), also at the ends. The planner smooths
[its last applied commands, u*] so that u*[0] continues the commands already flown.
"""
from __future__ import annotations

import numpy as np


def savgol_matrix(n: int, window: int, order: int) -> np.ndarray:
    """(n, n) matrix S: S @ seq is seq smoothed (each column of a (n, m) seq independently)."""
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window must be a positive odd number (got {window})")
    if not 0 <= order < window:
        raise ValueError(f"order must be in [0, window) (got {order} for window {window})")
    if n < window:
        raise ValueError(f"sequence of {n} steps is shorter than the window ({window})")
    S = np.zeros((n, n))
    half = window // 2
    powers = np.arange(order + 1)
    for r in range(n):
        start = min(max(r - half, 0), n - window)
        t = np.arange(start, start + window) - r        # sample positions relative to r
        V = t[:, None].astype(float) ** powers[None, :]  # Vandermonde (window, order + 1)
        # row 0 of the pseudo-inverse: the fitted polynomial's value at t = 0
        S[r, start:start + window] = np.linalg.pinv(V)[0]
    return S


class SequenceSmoother:
    """Smooths u* (T, 4) together with the `history` commands that preceded it."""

    def __init__(self, T: int, window: int, order: int, history: int):
        self.history = history
        self.S = savgol_matrix(T + history, window, order)[history:]  # rows of u* only

    def __call__(self, past: np.ndarray, u: np.ndarray) -> np.ndarray:
        """past (history, 4) oldest first, u (T, 4) -> the smoothed (T, 4)."""
        return self.S @ np.concatenate([past, u], axis=0)
