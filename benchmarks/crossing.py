"""A person crossing the paper scenario's path (issue 32, "things that move"): configs for a sweep.

    python benchmarks/crossing.py --seed 0 --n 20 --out DIR     # then: twdrone sweep --scenarios DIR

Each config extends the paper scenario, hides its obstacles from the companion
(sitl.hide_scenario_obstacles) and adds to the SITL's world a person-sized post (radius 0.25 m,
1.8 m high, standing on the ground) that walks across the straight start-goal line along y, from
one side to the other (the side drawn), at 1.0-1.5 m/s, reaching the line at a time drawn in
[2, 7] s, at x drawn in [0.8, 2.6] m (sitl/world.py then walks it back, HALF_WIDTH beyond). The companion is told nothing: it sees the post with its
ring and camera. Draws come from --seed alone (numpy's default_rng), so a set is the same on any
machine. Tuned on --seed 100; the figures in docs/results.md are --seed 0 (held out).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

RADIUS, HEIGHT = 0.25, 1.8    # m: the person-sized post
GROUND_Z = -0.14              # m: the paper's ground plane (d/2 below the CoG on the ground)
HALF_WIDTH = 15.0             # m: the walk starts (at most) and ends this far either side of the
                              # line: back at t_cross + 20 s at the earliest, after the run
START, GOAL = np.array([0.0, 0.0]), np.array([3.0, 0.5])   # config/paper.toml's
DURATION = 20.0               # s: told nothing, the companion explores (about 12 s without the
                              # walker, test_control_sensing.py), and may wait for it to pass


def crossing(rng) -> dict:
    x = rng.uniform(0.8, 2.6)
    y_line = START[1] + (GOAL[1] - START[1]) * (x - START[0]) / (GOAL[0] - START[0])
    speed = rng.uniform(1.0, 1.5)
    t_cross = rng.uniform(2.0, 7.0)
    side = 1.0 if rng.random() < 0.5 else -1.0   # +1: from the left (+y) side
    z = GROUND_Z + 0.5 * HEIGHT
    d0 = min(HALF_WIDTH, speed * t_cross)   # it starts walking at once, closer, when t_cross is early
    a, b = (x, y_line + side * d0, z), (x, y_line - side * HALF_WIDTH, z)
    return {"x": x, "speed": speed, "t_cross": t_cross, "from": a, "to": b,
            "delay": t_cross - d0 / speed}


def config_text(i: int, seed: int, c: dict) -> str:
    fmt = lambda p: "[" + ", ".join(f"{v:.3f}" for v in p) + "]"   # noqa: E731
    return (f"# benchmarks/crossing.py --seed {seed}: crossing {i}: a post r {RADIUS} m, "
            f"{HEIGHT} m high, crosses the line at x {c['x']:.2f} m, {c['speed']:.2f} m/s, "
            f"at t {c['t_cross']:.2f} s.\n"
            'extends = "paper"\n\n'
            "[scenario]\n"
            f"duration = {DURATION}\n\n"
            "[sitl]\n"
            "hide_scenario_obstacles = true\n\n"
            "[[sitl.world]]\n"
            'type = "cylinder"\n'
            "axis = [0.0, 0.0, 1.0]\n"
            f"radius = {RADIUS}\n"
            f"length = {HEIGHT}\n"
            f"waypoints = [{fmt(c['from'])}, {fmt(c['to'])}]\n"
            f"speed = {c['speed']:.3f}\n"
            f"delay = {c['delay']:.3f}\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    for i in range(args.n):
        c = crossing(rng)
        (out / f"crossing_{i:02d}.toml").write_text(config_text(i, args.seed, c))
        print(f"crossing_{i:02d}: x {c['x']:.2f} m, {c['speed']:.2f} m/s, at {c['t_cross']:.2f} s")


if __name__ == "__main__":
    main()
