"""What the range sensors saw and the map they built, as Foxglove point clouds (issue 32).

    /sensing/points  foxglove.PointCloud  the returns that hit, world frame: a cycle's frames
                                          (its SensingRecord rows), every cycle that took some
    /sensing/map     foxglove.PointCloud  the map's occupied cells, their centres, world frame,
                                          every MAP_PERIOD_S of the log's clock (t_wall)

The points are rebuilt from the record's rows with the very functions the map takes them with
(model/sensor_rows.py, which Sensing.insert_rows, insert_depth_rows and insert_distance_rows
call), so they are where the map put them.

Why the map is rebuilt here and not read from the planner's: the writer and the live view get
cycle records, never the map, and reading the planner's map would put work (or a lock) on the
control thread, or read arrays the control thread is writing. Instead each of them keeps a
mirror (SensingTopics), an OccupancyMap built from the run's config and fed every record's
rows in order, on its own thread: the same inserts in the same order as the run's map and as
`twdrone replay`, so the same occupied cells (the mirror has no inflation: it draws `occupied`,
which does not depend on it). Its cost is the map's (about 0.75 ms a ring frame at the default
432k cells, the decay over the window), off the control thread; the cells are listed (a 2 ms
np.nonzero) only every MAP_PERIOD_S. A record the log or the view dropped leaves the mirror
behind the run's map until the cells it held fade or are seen again.
"""
from __future__ import annotations

import base64
import dataclasses

import numpy as np

from ..model import sensor_rows
from ..model.occupancy import OccupancyConfig, OccupancyMap
from .schema import MAP_TOPIC, POINTS_TOPIC

WORLD_FRAME = "world"
MAP_PERIOD_S = 1.0
FLOAT32 = 7   # foxglove.NumericType
POINT_FIELDS = [{"name": n, "offset": 4 * i, "type": FLOAT32} for i, n in enumerate("xyz")]
POINT_STRIDE = 12
_ORIGIN_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def point_cloud(points, t_ns: int) -> dict:
    """foxglove.PointCloud of (N, 3) world points: x, y, z float32 little-endian, base64,
    rounded to 1 mm: a picture (the exact frames are in the cycle record), and float32s of whole
    mm compress to 60 % of the unrounded ones in the zstd log (a depth camera's points: a
    quarter of a sensed run's log unrounded)."""
    p = np.round(np.asarray(points, dtype=float).reshape(-1, 3), 3)
    p = np.ascontiguousarray(p, dtype="<f4")
    return {"timestamp": {"sec": int(t_ns // 1_000_000_000), "nsec": int(t_ns % 1_000_000_000)},
            "frame_id": WORLD_FRAME, "pose": _ORIGIN_POSE, "point_stride": POINT_STRIDE,
            "fields": POINT_FIELDS, "data": base64.b64encode(p.tobytes()).decode("ascii")}


def cloud_points(msg: dict) -> np.ndarray:
    """(N, 3) float32 points of a point_cloud message (its inverse, for readers and tests)."""
    return np.frombuffer(base64.b64decode(msg["data"]), dtype="<f4").reshape(-1, 3)


def frame_rays(sensing, ring_height: float, rangefinder_mount=(0.0, 0.0, 0.1),
               floor_z: float = OccupancyConfig.min_hit_z):
    """Every frame of a cycle's SensingRecord (its dict or the record) as model/sensor_rows.py
    gives it (pose, origin, ends, hit, t), floor_z the map's min_hit_z:
    its ring frames, its depth images, then its rangefinder readings (the order the map takes
    them in)."""
    get = sensing.get if isinstance(sensing, dict) else lambda k: getattr(sensing, k, None)
    for row in get("frames") or ():
        yield sensor_rows.ring_rays(row, ring_height, floor_z)
    for row in get("depth") or ():
        yield sensor_rows.depth_rays(row)
    for row in get("distances") or ():
        rays = sensor_rows.distance_rays(row, rangefinder_mount)
        if len(rays[2]):   # a reading that says nothing is not inserted (Sensing does the same)
            yield rays


def seen_points(sensing, ring_height: float, rangefinder_mount=(0.0, 0.0, 0.1),
                floor_z: float = OccupancyConfig.min_hit_z) -> np.ndarray:
    """(N, 3) the returns that hit, world NWU, of a cycle's SensingRecord."""
    hits = [ends[hit] for _, _, ends, hit, _ in frame_rays(sensing, ring_height,
                                                          rangefinder_mount, floor_z)]
    return np.concatenate(hits) if hits else np.zeros((0, 3))


def cell_centres(occupied, origin, resolution: float) -> np.ndarray:
    """(N, 3) world centres of the nonzero cells of a C-ordered (nx, ny, nz) grid."""
    idx = np.argwhere(np.asarray(occupied) != 0)
    return np.asarray(origin, dtype=float) + (idx + 0.5) * float(resolution)


def map_cloud(occupancy_map, t_ns: int) -> dict:
    """foxglove.PointCloud of a map's occupied cells (anything with occupied, origin, resolution)."""
    m = occupancy_map
    return point_cloud(cell_centres(m.occupied, m.origin, m.resolution), t_ns)


class SensingTopics:
    """The sensing topics of one run, from its cycle records in order (the writer's thread or
    the live view's). config: the run's config as a dict (cfg.to_dict(), the log's metadata);
    without [sensing] enabled it makes nothing."""

    def __init__(self, config: dict | None, map_period_s: float = MAP_PERIOD_S):
        sensing = (config or {}).get("sensing") or {}
        self.enabled = bool(sensing.get("enabled"))
        self.ring_height = float(sensing.get("ring_height", 0.1))
        self.mount = tuple(sensing.get("rangefinder_mount", (0.0, 0.0, 0.1)))
        self.map_period_ns = int(map_period_s * 1e9)
        self.map = None
        self.errors = 0          # records whose rows could not be rebuilt (left out)
        self._next_map = None    # t_ns the next map message is due at
        if self.enabled:
            fields = {f.name for f in dataclasses.fields(OccupancyConfig)}
            cfg = OccupancyConfig(**{k: tuple(v) if isinstance(v, list) else v
                                     for k, v in (sensing.get("map") or {}).items() if k in fields})
            start = ((config.get("scenario") or {}).get("start")) or (0.0, 0.0, 0.0)
            # control/sensing.py's window; no planner reads it: no flags pass per frame
            self.map = OccupancyMap(cfg, 0.0, center=start, planner_flags=False)

    def take(self, rec: dict) -> np.ndarray | None:
        """One cycle record's frames into the mirror; the points that hit (None: no frames)."""
        sensing = rec.get("sensing") if self.enabled else None
        if not sensing:
            return None
        hits = []
        try:
            for pose, origin, ends, hit, t in frame_rays(sensing, self.ring_height, self.mount,
                                                         self.map.cfg.min_hit_z):
                self.map.follow(pose[0:3])   # what Sensing._insert does, in its order
                self.map.insert(origin, ends, hit, t)
                hits.append(ends[hit])
        except (TypeError, ValueError, IndexError, KeyError):   # a bad row: the rest goes on
            self.errors += 1
        return np.concatenate(hits) if hits else None

    def map_due(self, t_ns: int) -> bool:
        """Whether the map is due at t_ns (the first cycle, then every map period)."""
        if self.map is None or (self._next_map is not None and t_ns < self._next_map):
            return False
        self._next_map = t_ns + self.map_period_ns
        return True

    def messages(self, rec: dict, t_ns: int, before=()):
        """(topic, message) pairs for one cycle record: those of before (the writer's other
        topics, still lazy: built as they are written), its points, the map when due."""
        yield from before
        points = self.take(rec)
        if points is not None and len(points):
            yield POINTS_TOPIC, point_cloud(points, t_ns)
        if self.map_due(t_ns):
            yield MAP_TOPIC, map_cloud(self.map, t_ns)
