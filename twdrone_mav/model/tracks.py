"""Things that move, tracked in the range ring's returns (issue 32): a velocity for each.

The occupancy map holds where things were; a person walking at 1.5 m/s is somewhere else by the
time the planner's two seconds reach it. So each ring frame's hits (world NWU, in the ring's
sector order) are split into segments where neighbouring returns lie within SEGMENT_GAP_M of
each other, or than GAP_SECTORS sectors' arc at their range (a 2-D lidar's scan segmentation); a segment at most MAX_WIDTH_M across is an object
that may move (a wall is not tracked: it does not walk). Each is matched to the nearest track
predicted to that frame's time within a gate, else starts one; a track is a constant-velocity
Kalman filter on its centroids. A track is a mover once seen in CONFIRM frames spanning at least
MIN_SPAN_S, found INTO_FREE times and in INTO_FREE_SHARE of its last RECENT frames where the map
had seen free space with no structure beside it (what walks, walks into space seen empty; the
returns of a post or a bar slide over it as the vehicle moves, but stay on it or beside it:
control/sensing.py `_seen_free`), between MIN_SPEED_M_S and MAX_SPEED_M_S (and faster than twice
its speed's uncertainty), and while seen in the last UNSEEN_S of the frames read; the planner
then keeps clear of the column it sweeps at constant velocity over its horizon (`movers`); the
map keeps every return (a false mover must not hide a wall). Tracks unseen for LOST_S are
dropped, so memory stays bounded (at most MAX_TRACKS).

A segment is the side the ring sees: its returns' centroid lies in front of the object's axis
(a cylinder's near side, sampled at even bearings, is 0.80 of its half width in front at 6 m,
0.84 at 2 m, 0.90 at 1 m, 1.0 at 0.6 m), so each centroid is moved AXIS_BEHIND of its half width
away from the ring, onto the axis: else the column planned around sits about 0.2 m
short of a person and follows the side seen as the vehicle moves round it (a velocity it does
not have). The mover's radius is set from the widest segment seen (control/sensing.py
MOVER_SIDE). A binned ring (the nearest of each 5-degree sector, placed at its centre) places
the axis less well than a fine scan: 0.08-0.14 m off at 1-3 m on some bearings, against 0.2 m
and more without the shift.
Pure arithmetic on the frames given: a replay feeding the logged frames gets the same tracks.
"""
from __future__ import annotations

import collections
import math

import numpy as np

SEGMENT_GAP_M = 0.3     # neighbouring returns farther apart than this start a new segment ...
GAP_SECTORS = 2.0       # ... or than this many sectors' arc at their range (a wall seen far off
                        # is sampled sparsely: its returns must still make one wide segment)
MAX_WIDTH_M = 1.0       # a segment wider than this (a wall, a row) is not tracked
GATE2 = 9.21            # a segment within this squared Mahalanobis distance (chi-square, 2
                        # degrees of freedom, 99 %) of a track's prediction continues it
MEASURE_SD_M = 0.1      # m: a centroid's noise (the side the ring sees changes as it moves)
ACCEL_SD = 2.0          # m/s^2: a walker's accelerations, the filter's process noise
START_SPEED_SD = 1.5    # m/s: a new track's velocity, unknown
CONFIRM = 4             # frames before a track may count as a mover
INTO_FREE = 2           # ... of which this many found it where the map had seen free space: a
                        # post, a wall, a bar never stand in space seen free, however their
                        # returns slide as the vehicle moves and tilts
INTO_FREE_SHARE = 0.5   # ... and at least this share of its last RECENT frames (a post's
                        # flickering returns land in the free cells beside it now and then, a
                        # walker's mostly)
RECENT = 10             # frames: the evidence is recent (1 s of the ring's 10 Hz): a walker
                        # whose returns were a post's while it passed the post continues the
                        # post's track, and its seconds as a post must not outvote its walking
MIN_SPAN_S = 0.25       # s its frames must span
MIN_SPEED_M_S = 0.4     # slower is standing (noise on a post's centroid is centimetres)
MAX_SPEED_M_S = 2.0     # faster is a mismatch, not a walker (issue 32's walkers: 1.0-1.5 m/s; a
                        # post row's flickering returns give 2.3-3.8 m/s: docs/sensing.md)
LOST_S = 1.0            # s unseen (in frames level enough to see it) before a track is dropped
UNSEEN_S = 1.0          # s unseen in the frames read before a track stops counting as a mover
                        # (it coasts on, kept for LOST_S): a walker missed for a few frames
                        # (the vehicle turning, braking, hopping) is still where it walks; 0.25
                        # while the SITL's ring cast one ray per sector and a thin post's
                        # returns flickered (docs/sensing.md, "False movers")
MAX_TRACKS = 64
MIN_RETURNS = 2         # a segment of one return is a far edge or a floor speck: not tracked
MAX_TILT_RAD = 0.3      # a ring tilted more cuts a bar or the floor in a short sliding segment
                        # that looks like a walker: such frames are not tracked
AXIS_BEHIND = 0.9       # of a segment's half width: its axis behind its centroid (above; the
                        # value at 1 m, where a walker matters)
FLOOR_CLEARANCE_M = 0.0  # hits at most this above the floor (the map's min_hit_z) are not tracked


class Track:
    """A constant-velocity Kalman filter on a segment's centroid: state (x, y, vx, vy)."""

    def __init__(self, ident: int, t: float, xy, width: float):
        self.id = ident
        self.t = t
        self.x = np.array([float(xy[0]), float(xy[1]), 0.0, 0.0])
        self.P = np.diag([MEASURE_SD_M ** 2, MEASURE_SD_M ** 2, START_SPEED_SD ** 2,
                          START_SPEED_SD ** 2])
        self.width = width
        self.seen = 1
        self.t_first = t
        self.recent = collections.deque(maxlen=RECENT)   # its last frames: stood where the
        #                                                  map had seen free space

    def predicted(self, t: float):
        """(state, covariance) at time t under constant velocity, with the process noise."""
        dt = max(t - self.t, 0.0)
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = ACCEL_SD ** 2
        Q = q * np.array([[dt ** 4 / 4, 0, dt ** 3 / 2, 0], [0, dt ** 4 / 4, 0, dt ** 3 / 2],
                          [dt ** 3 / 2, 0, dt ** 2, 0], [0, dt ** 3 / 2, 0, dt ** 2]])
        return F @ self.x, F @ self.P @ F.T + Q

    def distance2(self, t: float, xy) -> float:
        """The squared Mahalanobis distance of a centroid from where the track predicts it."""
        x, P = self.predicted(t)
        d = np.asarray(xy, dtype=float) - x[0:2]
        S = P[0:2, 0:2] + np.eye(2) * MEASURE_SD_M ** 2
        return float(d @ np.linalg.solve(S, d))

    def correct(self, t: float, xy, width: float):
        x, P = self.predicted(t)
        S = P[0:2, 0:2] + np.eye(2) * MEASURE_SD_M ** 2
        K = P[:, 0:2] @ np.linalg.inv(S)
        self.x = x + K @ (np.asarray(xy, dtype=float) - x[0:2])
        self.P = (np.eye(4) - K[:, 0:2] @ np.eye(2, 4)) @ P
        self.t, self.width, self.seen = t, max(self.width, width), self.seen + 1

    def velocity(self) -> tuple[float, float]:
        return float(self.x[2]), float(self.x[3])

    def position(self, t: float) -> tuple[float, float]:
        x, _ = self.predicted(t)
        return float(x[0]), float(x[1])

    def moving(self) -> bool:
        """Seen often and long enough, and its speed clearly above standing still."""
        speed = math.hypot(self.x[2], self.x[3])
        sd = math.sqrt(max(0.5 * (self.P[2, 2] + self.P[3, 3]), 0.0))
        return (self.seen >= CONFIRM and self.t - self.t_first >= MIN_SPAN_S
                and sum(self.recent) >= max(INTO_FREE, INTO_FREE_SHARE * len(self.recent))
                and MIN_SPEED_M_S <= speed <= MAX_SPEED_M_S and speed > 2.0 * sd)


class Tracker:
    def __init__(self):
        self.tracks: list[Track] = []
        self._next_id = 0
        self._t_read = -math.inf   # the last frame read (level enough)

    def update(self, ends, hit, t: float, origin=None, increment: float = 0.0, tilt: float = 0.0,
               floor_z: float = -math.inf, was_free=None) -> None:
        """One ring frame: its ray ends (N, 3) world NWU in sector order, which hit, its time,
        the ring's origin (3,) and sector increment (rad), its tilt from level (rad) and the
        floor's height (hits near it are not tracked); was_free (N,): whether each end lay in
        space the map had seen free before this frame (None: all did). A tilted frame is not read, and its tracks coast on at their velocity: it drops no track
        either."""
        if abs(tilt) > MAX_TILT_RAD:
            return
        self._t_read = t
        ends = np.asarray(ends, dtype=float)
        self.tracks = [k for k in self.tracks if t - k.t <= LOST_S]   # unseen for too long
        hit = np.asarray(hit, dtype=bool) & (ends[:, 2] > floor_z + FLOOR_CLEARANCE_M)
        gap = np.full(len(ends), SEGMENT_GAP_M)
        if origin is not None:
            gap = np.maximum(gap, GAP_SECTORS * increment * np.linalg.norm(ends - origin, axis=1))
        taken = set()
        for centroid, width, rays in segments(ends, hit, gap):
            if origin is not None:   # onto the axis behind the side seen
                ray = centroid - np.asarray(origin, dtype=float)[0:2]
                centroid = centroid + AXIS_BEHIND * 0.5 * width * ray / max(np.hypot(*ray), 1e-9)
            best, best_d = None, GATE2
            for k in self.tracks:
                if k.id in taken:
                    continue
                d = k.distance2(t, centroid)
                if d < best_d:
                    best, best_d = k, d
            if best is None:
                if len(self.tracks) >= MAX_TRACKS:
                    continue
                best = Track(self._next_id, t, centroid, width)
                self._next_id += 1
                self.tracks.append(best)
            else:
                best.correct(t, centroid, width)
            best.recent.append(bool(was_free is None or np.any(np.asarray(was_free)[rays])))
            taken.add(best.id)

    def movers(self, t: float) -> list[tuple]:
        """(id, x, y, vx, vy, half width) of the moving tracks seen in the last UNSEEN_S of the
        frames read, placed at time t."""
        out = []
        for k in self.tracks:
            if k.moving() and k.t >= self._t_read - UNSEEN_S:
                x, y = k.position(t)
                vx, vy = k.velocity()
                out.append((k.id, x, y, vx, vy, 0.5 * k.width))
        return out


def segments(ends, hit, gap=None):
    """[(centroid (2,), width, their ray indices)] of the runs of MIN_RETURNS or more neighbouring hits at most
    MAX_WIDTH_M across (the ring wraps round: a run across its first and last sector is one);
    gap (N,): how far apart two neighbours may lie, by the farther one's (default SEGMENT_GAP_M)."""
    idx = np.flatnonzero(hit)
    if len(idx) == 0:
        return []
    xy = ends[idx, 0:2]
    limit = np.full(len(idx), SEGMENT_GAP_M) if gap is None else np.asarray(gap)[idx]
    gaps = np.hypot(*(np.diff(xy, axis=0).T)) > np.maximum(limit[1:], limit[:-1])
    runs = np.split(np.arange(len(idx)), np.flatnonzero(gaps) + 1)
    wraps = (len(runs) > 1 and idx[0] == 0 and idx[-1] == len(hit) - 1
             and math.hypot(*(xy[0] - xy[-1])) <= max(limit[0], limit[-1]))
    if wraps:
        runs = [np.concatenate([runs[-1], runs[0]])] + runs[1:-1]
    out = []
    for r in runs:
        if len(r) < MIN_RETURNS:
            continue
        p = xy[r]
        width = float(np.max(np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))))
        if width <= MAX_WIDTH_M:
            out.append((p.mean(axis=0), max(width, 0.0), idx[r]))
    return out
