"""sensing.png: what the range sensors saw, over the path flown (a run with [sensing] only).

Two panels: the top view (x-y) and the side view (x-z) of every return that hit, coloured by
height (the floor's, below sensing.map.min_hit_z, in grey: the map takes them as floor, and a
ring pitched to drive sees much of it), rebuilt from the log's SensingRecord rows with the map's own functions
(foxglove_sensing.frame_rays), with the vehicle's path on top. plots.write_plots passes its
records through SeenPoints.collect before decimating them, so every frame counts, not only
those of the records drawn; the points are kept one per PLOT_CELL cube (the first seen there),
so an hour's millions of returns stay a picture's worth of memory.
"""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..model.occupancy_settings import OccupancyConfig
from ..settings_sensing import SensingConfig
from .foxglove_sensing import seen_points

PLOT_CELL = 0.05        # m
_MERGE_EVERY = 200_000  # points gathered before they are merged into one per cell


def _get(obj, key):
    return obj.get(key) if isinstance(obj, dict) else getattr(obj, key, None)


def ring_height(config) -> float:
    """sensing.ring_height of a config dict or Config (the default for anything else)."""
    value = _get(_get(config, "sensing"), "ring_height")
    return SensingConfig.ring_height if value is None else float(value)


def rangefinder_mount(config) -> tuple:
    """sensing.rangefinder_mount of a config dict or Config (the default for anything else)."""
    value = _get(_get(config, "sensing"), "rangefinder_mount")
    return SensingConfig.rangefinder_mount if value is None else tuple(float(v) for v in value)


def floor_z(config) -> float:
    """sensing.map.min_hit_z: below it a hit is the floor's (the default for anything else)."""
    value = _get(_get(_get(config, "sensing"), "map"), "min_hit_z")
    return OccupancyConfig.min_hit_z if value is None else float(value)


class SeenPoints:
    """The returns that hit in a stream of cycle records (CycleRecords or their dicts)."""

    def __init__(self, config):
        self.ring_height, self.floor_z = ring_height(config), floor_z(config)
        self.mount = rangefinder_mount(config)
        self._cells = np.zeros((0, 3), dtype=np.int64)
        self._points = np.zeros((0, 3))
        self._new: list[np.ndarray] = []
        self._pending = 0

    def collect(self, records):
        """Yield the records unchanged, taking each one's points on the way."""
        for r in records:
            sensing = r.get("sensing") if isinstance(r, dict) else getattr(r, "sensing", None)
            if sensing:
                p = seen_points(sensing, self.ring_height, self.mount, self.floor_z)
                p = p[np.all(np.isfinite(p), axis=1)]
                if len(p):
                    self._new.append(p)
                    self._pending += len(p)
                    if self._pending >= _MERGE_EVERY:
                        self._merge()
            yield r

    def _merge(self):
        if not self._new:
            return
        points = np.concatenate([self._points, *self._new])
        cells = np.floor(points / PLOT_CELL).astype(np.int64)
        _, first = np.unique(cells, axis=0, return_index=True)
        first.sort()   # the order they were seen in
        self._points = points[first]
        self._new, self._pending = [], 0

    def points(self) -> np.ndarray:
        """(N, 3) world NWU, one per PLOT_CELL cube."""
        self._merge()
        return self._points

    def __len__(self):
        return len(self._points) + self._pending


def sensing_figure(points, xi, floor: float = OccupancyConfig.min_hit_z) -> Figure:
    """Top and side views of points (N, 3) under the path xi (M, 3); below floor: grey."""
    fig = Figure(figsize=(13, 5.5))
    xi = np.asarray(xi, dtype=float).reshape(-1, 3)
    low = points[:, 2] < floor
    above = points[~low]
    z = above[:, 2]
    lo, hi = (float(np.min(z)), float(np.max(z))) if len(z) else (0.0, 1.0)
    sc = None
    for i, (plane, title) in enumerate((((0, 1), "Seen from above (x-y)"), ((0, 2), "Seen from the side (x-z)"))):
        ax = fig.add_subplot(1, 2, i + 1)
        a, b = plane
        ax.scatter(points[low, a], points[low, b], s=1, color="0.75", linewidths=0,
                   label=f"the floor's (z < {floor:g} m)")
        sc = ax.scatter(above[:, a], above[:, b], c=z, s=3, cmap="viridis", vmin=lo,
                        vmax=max(hi, lo + 1e-3), linewidths=0, label="returns that hit")
        ax.plot(xi[:, a], xi[:, b], color="tab:red", lw=1.5, label="path")
        ax.set_xlabel(f"{'xyz'[a]} [m]")
        ax.set_ylabel(f"{'xyz'[b]} [m]")
        ax.set_title(title)
        if i == 0:   # the side view keeps its own scales: z spans a few metres at most
            ax.set_aspect("equal", adjustable="datalim")
            ax.legend(loc="best", fontsize="small", markerscale=4)
        ax.grid(True, alpha=0.3)
    fig.colorbar(sc, ax=fig.axes, label="z [m]", shrink=0.8)
    fig.suptitle(f"What the range sensors saw: {len(points)} points (one per {PLOT_CELL * 100:g} cm cell)")
    return fig
