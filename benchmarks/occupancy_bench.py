"""Occupancy map update time per depth frame (issue 32's target: <= 2 ms per frame).

A D435-like depth camera (87 x 58 deg, 160 x 120 rays by default, --rays 32x24 the SITL's and
the companion's default camera; 0.2-6 m, beyond 6 m a max-range ray that only clears) on a
vehicle driving a loop through a 10 x 8 m room with a few boxes and posts at 15 Hz (0.05 m and
a few degrees of yaw per frame), on the default map (12 x 12 x 3 m at 0.1 m, inflation 0.3 m).
Rays are cast analytically against the room (numpy, not timed). Timed, each the median over the
frames of a pass, then the median of the passes:
    insert     map.insert(...): decay + ray cast + log-odds update + incremental inflation
    decay      the decay pass alone (every cell)
    cast       the ray cast and log-odds update (insert at the same t: no decay)
    rebuild    the inflation from scratch (what the incremental update avoids)
    recentre   map.follow() when the window moves (shift + rebuild)
    open       insert of a frame whose rays all run 6 m (the longest rays there are)
    lookup     150 000 blocked_at + known_at lookups (K = 1500 samples x T = 100 steps: what
               one planning step would ask) at random points in the window, one thread

Run: .venv/bin/python benchmarks/occupancy_bench.py [--frames 150] [--passes 5] [--rays WxH]
     [--json]
"""
import argparse
import json
import math
import platform
import time

import numpy as np

from numba import njit

from twdrone_mav.model.occupancy import OccupancyConfig, OccupancyMap, blocked_at, known_at

from provenance import stamp   # benchmarks/provenance.py: the row says where it was measured

HFOV, VFOV, RMIN, RMAX, HZ = math.radians(87), math.radians(58), 0.2, 6.0, 15.0
FLOOR = -0.14
# axis-aligned boxes (lo, hi): the room's walls and what stands in it
BOXES = np.array([
    [[-5.2, -4.2, FLOOR], [5.2, -4.0, 2.6]], [[-5.2, 4.0, FLOOR], [5.2, 4.2, 2.6]],
    [[-5.2, -4.2, FLOOR], [-5.0, 4.2, 2.6]], [[5.0, -4.2, FLOOR], [5.2, 4.2, 2.6]],
    [[1.0, 1.0, FLOOR], [1.8, 1.6, 0.8]], [[-2.5, -1.0, FLOOR], [-2.2, -0.7, 1.8]],
    [[2.5, -2.0, FLOOR], [2.8, -1.7, 1.8]], [[-1.0, 2.0, FLOOR], [0.2, 2.6, 0.45]],
])


def camera_rays(W=160, H=120):
    """(H W, 3) unit directions in the camera's body frame (FLU: x forward, y left, z up)."""
    u = (2 * (np.arange(W) + 0.5) / W - 1) * math.tan(HFOV / 2)
    v = (2 * (np.arange(H) + 0.5) / H - 1) * math.tan(VFOV / 2)
    uu, vv = np.meshgrid(u, v)
    d = np.column_stack([np.ones(uu.size), -uu.ravel(), -vv.ravel()])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def ranges(origin, dirs):
    """Distance along each ray to the floor or the nearest box (inf: none)."""
    best = np.full(len(dirs), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        tf = (FLOOR - origin[2]) / dirs[:, 2]
        best = np.where(tf > 0, tf, best)
        inv = 1.0 / dirs
        for lo, hi in BOXES:
            t1, t2 = (lo - origin) * inv, (hi - origin) * inv
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tx = np.nanmin(np.maximum(t1, t2), axis=1)
            ok = (tx >= np.maximum(tn, 0))
            best = np.where(ok & (tn > 0) & (tn < best), tn, best)
    return best


def frame(k, dirs_body, rng):
    """(sensor origin, ends, hit, vehicle position, t) of frame k on the loop."""
    s = 0.05 * k
    a = s / 3.0
    pos = np.array([3.0 * math.cos(a), 2.5 * math.sin(a), 0.0])
    yaw = a + math.pi / 2 + 0.4 * math.sin(0.3 * k)
    c, sn = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
    origin = pos + np.array([0.0, 0.0, 0.25])
    dirs = dirs_body @ R.T
    r = ranges(origin, dirs)
    r = r + rng.normal(0.0, 1.0, r.shape) * 0.002 * np.minimum(r, RMAX) ** 2
    hit = (r <= RMAX) & (r >= RMIN)
    r = np.where(hit, r, RMAX)
    return origin, origin + dirs * r[:, None], hit, pos, k / HZ


@njit   # not cached: a cache would keep an older blocked_at inlined (numba tracks one file)
def lookups(blocked, known, origin, res, pts):
    n = 0
    for m in range(pts.shape[0]):
        x, y, z = pts[m, 0], pts[m, 1], pts[m, 2]
        n += blocked_at(blocked, origin, res, x, y, z) + known_at(known, origin, res, x, y, z)
    return n


def timed(fn, *args):
    t0 = time.perf_counter()
    fn(*args)
    return (time.perf_counter() - t0) * 1e3


def one_pass(n_frames, dirs, rng):
    m = OccupancyMap(OccupancyConfig(), 0.3)
    frames = [frame(k, dirs, rng) for k in range(n_frames)]
    m.insert(*frames[0][:3], frames[0][4])                 # compile / load the cache
    out = {"insert": [], "decay": [], "cast": [], "rebuild": [], "recentre": [], "open": [],
           "lookup": []}
    for k, (o, p, h, pos, t) in enumerate(frames):
        t0 = time.perf_counter()
        if m.follow(pos):
            out["recentre"].append((time.perf_counter() - t0) * 1e3)
        if k % 2 == 0:
            out["insert"].append(timed(m.insert, o, p, h, t))
        else:
            out["decay"].append(timed(m.decay_to, t))
            out["cast"].append(timed(m.insert, o, p, h, t))
        if k % 10 == 0:
            out["rebuild"].append(timed(m.rebuild_blocked))
    pts = rng.uniform(m.origin, m.origin + np.array(m.shape) * m.resolution, (150_000, 3))
    lookups(m.blocked, m.known, m.origin, m.resolution, pts)
    for _ in range(10):
        out["lookup"].append(timed(lookups, m.blocked, m.known, m.origin, m.resolution, pts))
    stats = {"occupied_cells": int(m.occupied.sum()), "blocked_cells": int(m.blocked.sum()),
             "known_cells": int(m.known.sum())}
    for k in range(20):                                    # the window moved by 1.1 m each time
        shift = np.array([1.1 * (k + 1), 0.0, 0.0]) + frames[-1][3]
        out["recentre"].append(timed(m.follow, shift))
    o = m.origin + np.array(m.shape) * m.resolution / 2
    openp = o + dirs * RMAX
    for k in range(10):
        out["open"].append(timed(m.insert, o, openp, np.zeros(len(dirs), bool), 100.0 + k / HZ))
    return {k: float(np.median(v)) for k, v in out.items()}, stats


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--rays", default="160x120", help="WxH: the camera's rays across and down")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    try:
        w, h = (int(v) for v in args.rays.lower().split("x"))
        if w < 2 or h < 2:
            raise ValueError
    except ValueError:
        ap.error(f"--rays must be WxH, both at least 2 (got {args.rays!r})")
    rng = np.random.default_rng(0)
    dirs = camera_rays(w, h)
    passes = [one_pass(args.frames, dirs, rng) for _ in range(args.passes)]
    medians = {k: float(np.median([p[0][k] for p in passes])) for k in passes[0][0]}
    hits = frame(args.frames // 2, dirs, rng)[2]
    row = {"ms": medians, "frames": args.frames, "passes": args.passes, "rays": len(dirs),
           "camera": [w, h],
           "hits_in_a_frame": int(hits.sum()), **passes[-1][1], "machine": platform.node(),
           "cpus": __import__("os").cpu_count()}
    if args.json:
        print(json.dumps(stamp(row), indent=1))
        return
    for k, v in medians.items():
        print(f"{k:>9}: {v:7.3f} ms")
    print(f"({len(dirs)} rays a frame, {row['hits_in_a_frame']} hits; {args.passes} passes of "
          f"{args.frames} frames; {row['occupied_cells']} occupied, {row['blocked_cells']} "
          f"blocked, {row['known_cells']} known cells after the loop)")


if __name__ == "__main__":
    main()
