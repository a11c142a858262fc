"""The guide's path shaping (guide.py, step 3): the grid's path resampled and smoothed (its lift
kept where smoothing would cut a corner), and the lifts joined by climbs and descents."""
from __future__ import annotations

import numpy as np

from .guide_search import BLOCKED

RESAMPLE_M = 0.02         # spacing of the smoothed path's points
SMOOTH_WINDOW_M = 0.3     # moving-average window over the path (straightens the grid's zig-zag)
SMOOTH_LIFT_JUMP_M = 0.1  # smoothing that lifts a point more than this is undone there


def resample(points, spacing: float):
    """Points every `spacing` metres along the polyline (both ends kept)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, k]) for k in range(points.shape[1])], axis=1)


def smooth(points, window: int, passes: int = 2):
    """Moving average over `window` points (ends held), `passes` times."""
    p = points.copy()
    half = window // 2
    if half < 1 or len(p) < 3:
        return p
    for _ in range(passes):
        padded = np.concatenate([np.repeat(p[:1], half, 0), p, np.repeat(p[-1:], half, 0)])
        kernel = np.ones(2 * half + 1) / (2 * half + 1)
        p = np.stack([np.convolve(padded[:, k], kernel, mode="valid")
                      for k in range(p.shape[1])], axis=1)
        p[0], p[-1] = points[0], points[-1]
    return p


def smooth_keeping_lift(points, lift_at, window: int):
    """(points, lift): the path smoothed (smooth), except where smoothing takes a point the grid
    drove to off the ground or into a wall (a corner cut into a table's leg: the drone would fly
    over the table it could drive under: a jump of more than SMOOTH_LIFT_JUMP_M); those points,
    and `window` either side, stay where the grid put them. lift: lift_at of the points kept."""
    smoothed = smooth(points, window)
    ground = lambda p: np.column_stack([p[:, 0], p[:, 1], np.zeros(len(p))])
    lift_raw, lift_smooth = lift_at(ground(points)), lift_at(ground(smoothed))
    # higher than the grid's path needs anywhere near (crossing a bar's edge a point earlier
    # is not a cut corner), or blocked where the grid's was not
    near = np.lib.stride_tricks.sliding_window_view(
        np.pad(np.where(lift_raw == BLOCKED, np.inf, lift_raw), window // 2, mode="edge"), window)
    worse = (lift_smooth > near.max(axis=1) + SMOOTH_LIFT_JUMP_M) | \
        ((lift_smooth == BLOCKED) & (lift_raw != BLOCKED))
    if not worse.any():
        return smoothed, lift_smooth
    # those points and `window` either side (a sliding any: np.convolve's "same" would return
    # the kernel's length on a path shorter than it)
    keep = np.lib.stride_tricks.sliding_window_view(
        np.pad(worse, window), 2 * window + 1).any(axis=1)
    out = np.where(keep[:, None], points, smoothed)
    return out, np.where(keep, lift_raw, lift_smooth)


def ramp(lift: np.ndarray, s: np.ndarray, slope: float) -> np.ndarray:
    """max over s' of lift(s') - slope |s - s'|: each lift approached and left along the slope."""
    return np.max(lift[None, :] - slope * np.abs(s[:, None] - s[None, :]), axis=1)
