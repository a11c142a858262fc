"""What the vehicle's range sensors saw, in the planner's map (issue 32, [sensing]).

Each planned cycle takes the range frames that arrived since the last one (link/ranges.py; a
depth camera's images, link/depth_source.py; a rangefinder's DISTANCE_SENSOR readings, one ray
each from sensing.rangefinder_mount), places each with the measured pose of the cycle
(the ring is body-fixed: its rays turn with the whole attitude, so a ring pitched to drive sees
the floor, which the map then clears) and inserts it into the occupancy map
(model/occupancy.py); the planner's kernels read the map's blocked and unknown cells from then on
(Planner.set_map). The frames and poses are logged in the cycle's record (`sensing`; a depth
image as the whole millimetres the map took, model/depth_wire.py), so a replay rebuilds the
very map each plan saw.

Memory: the map's arrays are fixed when it is built; the figures for the summary are sums and
maxima. Off ([sensing] enabled = false): nothing is taken, the planner has no map.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from ..evidence.record import SensingRecord
from ..link.ranges import DistanceReading
from ..model import depth_wire, sensor_rows
from ..model.depth_camera import DepthFrame
from ..model.obstacles import inflation
from ..model.occupancy import OccupancyMap
from ..model.tracks import Tracker
from .map_replan import MapReplanner

log = logging.getLogger(__name__)

STALE_S = 0.25      # s of vehicle time: a frame older than this at its cycle is not placed
MOVER_SIDE = 1.5    # a mover's radius: this times its widest half width seen (tracks.py places
                    # it on its axis; the chord the ring sees of a round thing is short of its
                    # diameter, and the axis is an estimate) ...
MOVER_MIN_M = 0.2   # ... and at least this (a far one is one or two returns), plus the inflation
NO_FRAMES_S = 2.0   # s of vehicle time without any frame: said once
STRUCTURE_L = 2.0   # log-odds: a cell seen occupied this often is structure (_seen_free); a
                    # walker's cells get a hit or two (0.85 each) as it passes


class Sensing:
    """background: the guide's rebuilds on the map run off the control thread (real time);
    say(text, warning): what they could not do as a STATUSTEXT (the loop's link's
    send_statustext; None: stderr only)."""

    def __init__(self, cfg, planner, background: bool = False, say=None):
        s = cfg.sensing
        self.cfg, self.planner = s, planner
        self.map = self.replanner = self.tracker = None
        if s.enabled:
            v = cfg.vehicle
            self.pad = pad = inflation(v.d, v.l) + cfg.planner.obstacle_margin + s.margin
            self.floor_z = s.map.min_hit_z   # what the map calls the floor, the tracker too
            # an 8-voxel window: the kernels compile for the types, not the size
            r = s.map.resolution
            cells = s.inflation == "cells"   # docs/sensing.md, "The beam"
            warm_up(OccupancyMap(dataclasses.replace(s.map, size=(8 * r, 8 * r, 8 * r), below=r,
                                                     recentre_distance=r), pad, whole_cells=cells))
            self.map = OccupancyMap(s.map, pad, center=cfg.scenario.start, whole_cells=cells)
            planner.set_map(self.map.flags, self.map.origin, self.map.resolution)
            planner.set_forward(s.reverse_weight)
            planner.set_unknown(s.unknown_weight, s.unknown_speed)
            if s.replan:
                self.replanner = MapReplanner(cfg, planner, background)
                self.replanner.say = say
                self.replanner.warm_up(self.map)
            if s.track:
                self.tracker = Tracker()
        self.frames = self.points = self.stale = self.movers_max = 0
        self.readings = self.reading_hits = 0   # DISTANCE_SENSOR readings placed, and their hits
        self._t_frame = None        # the last ring frame's vehicle time (movers: where they are then)
        self.update_ms_sum = self.update_ms_max = 0.0
        self._t_first = None        # the first cycle's vehicle time, for the "no frames" warning
        self._said_none = False

    def update(self, range_frames, x, t=None) -> SensingRecord | None:
        """The cycle's frames (link RangeFrames, oldest first) into the map, each placed with the
        measured state x (12,) of vehicle time t; a frame older than STALE_S then (the inbox
        filled while the pilot held the vehicle, or during a safe action) is dropped, counted:
        the pose it would be placed with is not its own. None when sensing is off or nothing
        came."""
        if self.map is None:
            return None
        if t is not None:
            fresh = [f for f in range_frames if t - f.time_usec * 1e-6 <= STALE_S]
            self.stale += len(range_frames) - len(fresh)
            range_frames = fresh
            self._say_if_none(t)
        if not range_frames or not np.all(np.isfinite(x[0:6])):
            return None
        t0 = time.perf_counter()
        # the ring's frames, the depth images (as mm: the map takes what the log holds), then
        # the rangefinders' readings
        depth = [depth_wire.log_row(f, x) for f in range_frames if isinstance(f, DepthFrame)]
        readings = [distance_row(f, x) for f in range_frames if isinstance(f, DistanceReading)]
        rows = [frame_row(f, x) for f in range_frames
                if not isinstance(f, (DepthFrame, DistanceReading))]
        n_points = (self.insert_rows(rows) + self.insert_depth_rows(depth)
                    + self.insert_distance_rows(readings))
        ms = 1e3 * (time.perf_counter() - t0)
        self.update_ms_sum += ms
        self.update_ms_max = max(self.update_ms_max, ms)
        return SensingRecord(frames=rows, points=n_points, update_ms=round(ms, 3),
                             depth_frames=len(depth), depth=depth or None,
                             distances=readings or None)

    def replan(self, sensed, x, t_plan):
        """After the cycle's frames are in: the guide rebuilt where the map blocks its path
        (map_replan.py), said in the cycle's record (sensed, or a new one when no frame came)."""
        if self.replanner is None:
            return sensed
        change, taken = self.replanner.step(self.map, x, t_plan)
        failed = self.replanner.failed_now
        if change is None and not taken and failed is None:
            return sensed
        return _with(sensed, replan=change, map_taken=taken, replan_failed=failed)

    def track(self, sensed, t=None):
        """The tracked movers (model/tracks.py) placed at vehicle time t (default: the last ring
        frame's) for the planner, and written in the cycle's record (sensed, or a new one)."""
        if self.tracker is None or self._t_frame is None:
            return sensed
        movers = self.tracker.movers(self._t_frame if t is None else t)
        self.movers_max = max(self.movers_max, len(movers))
        self.planner.set_movers([(x, y, vx, vy, max(MOVER_SIDE * w, MOVER_MIN_M) + self.pad)
                                 for _, x, y, vx, vy, w in movers])
        if not movers:
            return sensed
        return _with(sensed, tracks=[[float(v) for v in m] for m in movers])

    def replay(self, logged):
        """A log's SensingRecord after its frames are in: its map copy and its rebuilt guide."""
        if self.replanner is not None and logged is not None:
            self.replanner.replay(self.map, bool(logged.map_taken), logged.replan)

    def close(self):
        if self.replanner is not None:
            self.replanner.close()

    def insert_rows(self, rows) -> int:
        """Logged frames (frame_row) into the map, in order: what update() does with the frames
        it takes, and what a replay does with the log's (the same map, bit for bit). Returns the
        points that hit something."""
        n_points = 0
        for row in rows:
            pose, origin, ends, hit, t = sensor_rows.ring_rays(row, self.cfg.ring_height,
                                                                   self.floor_z)
            if self.tracker is not None:   # the ring's tilt from level: acos(cos theta cos phi)
                tilt = math.acos(min(1.0, math.cos(pose[4]) * math.cos(pose[5])))
                self.tracker.update(ends, hit, t, origin, math.radians(row[1]), tilt,
                                    self.floor_z, self._seen_free(ends))
            n_points += self._insert(pose[0:3], origin, ends, hit, t)
            self._t_frame = t
        return n_points

    def insert_depth_rows(self, rows) -> int:
        """Logged depth images (model.depth_wire.log_row: the frame in mm and the pose that
        placed it) into the map, in order, after the cycle's ring frames: what update() does
        with the images it takes and a replay with the log's (SensingRecord.depth). Returns
        the points that hit something."""
        n_points = 0
        for row in rows or ():
            pose, origin, ends, hit, t = sensor_rows.depth_rays(row)
            n_points += self._insert(pose[0:3], origin, ends, hit, t)
        return n_points

    def insert_distance_rows(self, rows) -> int:
        """Logged DISTANCE_SENSOR readings (distance_row: the reading and the pose that placed
        it) into the map, in order, after the cycle's ring frames and depth images: what
        update() does with the readings it takes and a replay with the log's
        (SensingRecord.distances). One ray each, from sensing.rangefinder_mount (the readings
        say nothing of where their sensor sits); below min_distance a reading says nothing and
        is not inserted. Returns the points that hit something."""
        n_points = 0
        for row in rows or ():
            pose, origin, ends, hit, t = sensor_rows.distance_rays(row, self.cfg.rangefinder_mount)
            if len(ends):
                n = self._insert(pose[0:3], origin, ends, hit, t, count=False)
                self.readings += 1
                self.reading_hits += n
                n_points += n
        return n_points

    def _seen_free(self, points) -> np.ndarray:
        """(N,) whether each point lies in a cell the map holds as seen free, with no cell beside
        it (the 3 x 3 around it, at its height) seen occupied again and again (log-odds at least
        STRUCTURE_L), before the frame that saw it there goes in: the tracker's evidence that
        something walked into it. A walker leaves a cell or two a hit or two behind it; a row of
        posts seen for seconds holds the clamp, and the ring's returns off it, placed at their
        sectors' centres, land in the free cells between its posts and slide along it as the
        vehicle moves (a false mover: docs/sensing.md)."""
        m = self.map
        idx = np.floor((np.asarray(points, dtype=float) - m.origin) / m.resolution).astype(np.int64)
        shape = np.array(m.shape)
        inside = np.all((idx >= 0) & (idx < shape), axis=1)
        out = np.zeros(len(idx), dtype=bool)
        i = idx[inside]
        free = m.logodds[i[:, 0], i[:, 1], i[:, 2]] <= m.cfg.free_threshold
        beside = np.zeros(len(i), dtype=bool)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a = np.clip(i[:, 0] + di, 0, shape[0] - 1)
                b = np.clip(i[:, 1] + dj, 0, shape[1] - 1)
                beside |= m.logodds[a, b, i[:, 2]] >= STRUCTURE_L
        out[inside] = free & ~beside
        return out

    def _insert(self, position, origin, ends, hit, t, count=True) -> int:
        """One frame's rays into the map, its window first moved to follow the vehicle at
        position (whole voxels; the planner is given the new corner); the points that hit.
        count: a frame (the ring's, a depth image), not a rangefinder's reading."""
        if self.map.follow(position):
            self.planner.set_map(self.map.flags, self.map.origin, self.map.resolution)
        self.map.insert(origin, ends, hit, t)
        self.frames += count
        self.points += int(hit.sum())
        return int(hit.sum())

    def _say_if_none(self, t):
        """Sensing on and no frame in NO_FRAMES_S of vehicle time: said once (the vehicle may
        not send OBSTACLE_DISTANCE at all, or not from its autopilot's component)."""
        self._t_first = t if self._t_first is None else self._t_first
        if not (self.frames or self.readings) and not self._said_none \
                and t - self._t_first > NO_FRAMES_S:
            self._said_none = True
            log.warning("twdrone: sensing.enabled, but no OBSTACLE_DISTANCE from the vehicle in "
                        "%g s: planning on the config's obstacles only", NO_FRAMES_S)

    def summary(self) -> dict | None:
        """summary.json `sensing`: frames, points (the readings' hits too), map update ms (mean,
        max), DISTANCE_SENSOR readings placed and their hits; None when off."""
        if self.map is None:
            return None
        return {"frames": self.frames, "stale_frames_dropped": self.stale, "points": self.points,
                "update_ms_mean": round(self.update_ms_sum / self.frames, 3) if self.frames else None,
                "update_ms_max": round(self.update_ms_max, 3),
                "map_cells": int(np.prod(self.map.shape)), "resolution": self.map.resolution,
                "distance_readings": self.readings, "distance_hits": self.reading_hits,
                **(self.replanner.summary() if self.replanner is not None else {}),
                **({"movers_max": self.movers_max} if self.tracker is not None else {})}


def _with(sensed, **fields) -> SensingRecord:
    """The cycle's record (a new one where no frame came) with fields set."""
    sensed = sensed if sensed is not None else SensingRecord(frames=[])
    for k, v in fields.items():
        setattr(sensed, k, v)
    return sensed


def warm_up(m):
    """Compile the map's kernels (a frame, a later one that decays the first, a move of its
    window) before the vehicle is armed: on the first frame in flight a compile would outlast
    the autopilot's setpoint timeout (measured: a fresh install's first sensed real-time run
    met PX4's offboard-loss failsafe in its first cycles when the decay was left to compile
    there)."""
    ends = np.array([[1.0, 0.0, 0.1], [0.0, 1.0, 0.1]])
    for t in (0.0, 1.0):
        m.insert(np.array([0.0, 0.0, 0.1]), ends, np.array([True, False]), t)
    m.follow((5.0, 5.0, 0.0))


def frame_row(f, x) -> list:
    """One frame as logged: [time_usec, increment_deg, angle_offset_deg, min_cm, max_cm, frame,
    the pose it was placed with (x, y, z, psi, theta, phi), then its distances]."""
    return [f.time_usec, f.increment_deg, f.angle_offset_deg, f.min_cm, f.max_cm, f.frame,
            *(float(v) for v in x[0:6]), *f.distances]


def distance_row(f, x) -> list:
    """One DISTANCE_SENSOR reading as logged: [time_usec, id, orientation, min_cm, max_cm,
    current_cm, signal_quality, the pose it was placed with (x, y, z, psi, theta, phi), then its
    quaternion (w, x, y, z; zeros but for CUSTOM)]."""
    return [f.time_usec, f.sensor_id, f.orientation, f.min_cm, f.max_cm, f.current_cm, f.quality,
            *(float(v) for v in x[0:6]), *(float(v) for v in f.quaternion)]
