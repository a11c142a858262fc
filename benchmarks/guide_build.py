"""How long the guide reference takes to build (planner/guide.py; issue 18): median of runs, in
one process after a warm-up build (numba compiled), on

- `posts`: a 20 x 20 m course with 200 random vertical posts (radius 0.05-0.15 m, none within
  1 m of the start (0, 10) or the goal (20, 10)), one course per seed;
- `mixed`: the same square with 200 obstacles of every kind: 110 posts, 60 boxes standing on
  the ground at any yaw (0.3-1.5 m a side, 0.3-2.2 m high: crates to fly over, cupboards to go
  round), 30 lying bars 1-4 m long at 0.1-0.9 m (over or under): the 3-D profile search runs;
- `room`: config/maps/room.toml (a mesh, 14 merged boxes);
- `wall`: tests/data/wall_opening.toml, a wall whose only opening is 3 m to the side (the grid
  grows once, 1.5 -> 3 m);
- `blocked`: the same wall with no opening, 40 m long: proven blocked only when the grid reaches
  planner.guide_range (15 m), the slowest refusal.

    python benchmarks/guide_build.py [--runs 7] [--seeds 5] [--json FILE] [--md FILE]
"""
import argparse
import dataclasses
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from provenance import stamp
from report import write_json

from twdrone_mav.model.obstacles import pack_obstacles
from twdrone_mav.planner.guide import make_reference
from twdrone_mav.settings import Obstacle, load_config

REPO = Path(__file__).resolve().parent.parent


def random_posts(seed: int, n: int = 200):
    rng = np.random.default_rng(seed)
    posts = []
    while len(posts) < n:
        x, y = rng.uniform(0.0, 20.0, 2)
        if min(np.hypot(x - 0.0, y - 10.0), np.hypot(x - 20.0, y - 10.0)) < 1.0:
            continue
        posts.append(Obstacle(center=(float(x), float(y), 0.0), axis=(0.0, 0.0, 1.0),
                              radius=float(rng.uniform(0.05, 0.15))))
    return tuple(posts)


def mixed_course(seed: int, n_posts: int = 110, n_boxes: int = 60, n_bars: int = 30):
    rng = np.random.default_rng([seed, 18])
    out = []

    def place():
        while True:
            x, y = rng.uniform(0.0, 20.0, 2)
            if min(np.hypot(x - 0.0, y - 10.0), np.hypot(x - 20.0, y - 10.0)) >= 1.5:
                return float(x), float(y)
    for _ in range(n_posts):
        x, y = place()
        out.append(Obstacle(center=(x, y, 0.0), axis=(0.0, 0.0, 1.0),
                            radius=float(rng.uniform(0.05, 0.15))))
    for _ in range(n_boxes):
        x, y = place()
        size = (float(rng.uniform(0.3, 1.5)), float(rng.uniform(0.3, 1.5)), float(rng.uniform(0.3, 2.2)))
        out.append(Obstacle(type="box", center=(x, y, size[2] / 2), size=size,
                            yaw=float(rng.uniform(-np.pi, np.pi))))
    for _ in range(n_bars):
        x, y = place()
        a = rng.uniform(-np.pi, np.pi)
        out.append(Obstacle(center=(x, y, float(rng.uniform(0.1, 0.9))),
                            axis=(float(np.cos(a)), float(np.sin(a)), 0.0),
                            radius=float(rng.uniform(0.03, 0.1)), length=float(rng.uniform(1.0, 4.0))))
    return tuple(out)


def build_ms(cfg, obstacles, start, goal, runs):
    """(median ms, found, reason) of `runs` builds of the reference."""
    p, v = cfg.planner, cfg.vehicle
    rows = pack_obstacles(obstacles, v.d, v.l, p.obstacle_margin)
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        ref = make_reference(start, goal, cfg.scenario, p, rows)
        times.append(1e3 * (time.perf_counter() - t))
    return statistics.median(times), ref.search.found, ref.search.reason


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--json", default=None)
    ap.add_argument("--md", default=None, help="the table as markdown (docs/results.md quotes it)")
    args = ap.parse_args()
    cfg = load_config(None, [])
    wall = load_config(str(REPO / "tests/data/wall_opening.toml"), [])
    build_ms(wall, wall.scenario.obstacles, wall.scenario.start, wall.scenario.goal, 1)  # compile
    rows = []
    for seed in range(args.seeds):
        ms, found, why = build_ms(cfg, random_posts(seed), (0.0, 10.0, 0.0), (20.0, 10.0, 0.0), args.runs)
        rows.append(stamp({"case": f"posts seed {seed}", "median_ms": ms, "found": found, "reason": why}, cfg))
    for seed in range(args.seeds):
        ms, found, why = build_ms(cfg, mixed_course(seed), (0.0, 10.0, 0.0), (20.0, 10.0, 0.0), args.runs)
        rows.append(stamp({"case": f"mixed seed {seed}", "median_ms": ms, "found": found, "reason": why}, cfg))
    room = load_config(str(REPO / "config/maps/room.toml"), [])
    ms, found, why = build_ms(room, room.scenario.obstacles, room.scenario.start, room.scenario.goal,
                              args.runs)
    rows.append(stamp({"case": "room (mesh, 14 boxes)", "median_ms": ms, "found": found, "reason": why}, room))
    ms, found, why = build_ms(wall, wall.scenario.obstacles, wall.scenario.start, wall.scenario.goal,
                              args.runs)
    rows.append(stamp({"case": "wall, opening 3 m aside", "median_ms": ms, "found": found, "reason": why}, wall))
    closed = tuple(Obstacle(center=(3.0, round(-20 + 0.3 * k, 2), 0.0), axis=(0.0, 0.0, 1.0),
                            radius=0.05) for k in range(134))
    ms, found, why = build_ms(wall, closed, wall.scenario.start, wall.scenario.goal, max(1, args.runs // 2))
    rows.append(stamp({"case": "wall 40 m, no opening", "median_ms": ms, "found": found, "reason": why},
                      wall.replace(scenario=dataclasses.replace(wall.scenario, obstacles=closed))))
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}")
    for r in rows:
        print(f"  {r['case']:<26} {r['median_ms']:8.1f} ms  found={r['found']}  {r['reason'] or ''}")
    if args.json:
        write_json(args.json, {"runs": args.runs, "rows": rows})
    if args.md:
        lines = ["| course | build ms (median) | found | reason |", "|---|---|---|---|"]
        lines += [f"| {r['case']} | {r['median_ms']:.1f} | {r['found']} | {r['reason'] or '-'} |"
                  for r in rows]
        lines.append(f"\nThe whole reference (grid search, smoothing, lift, 3-D profile), median of "
                     f"{args.runs} builds (the 40 m wall: {max(1, args.runs // 2)}), one process, "
                     "after a compiling build.")
        Path(args.md).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
