"""`twdrone courses`: procedurally generated courses nobody tuned on, as scenario files.

    twdrone courses --seed S --n N --out DIR

writes DIR/course_III_KIND.toml (N of them) and DIR/courses.json. Each file `extends` the
bundled paper config (by name, so DIR can be anywhere) and sets the start, the goal, the
duration, the obstacles and `[expect]`; `twdrone sim --config FILE` flies one, `twdrone sweep
--scenarios DIR` all of them. Course i is of kind KINDS[i % len(KINDS)]:

- posts:      2-12 vertical posts (infinite) scattered about the start-goal line;
- wall:       a row of posts 0.3 m apart (no passage between them) across the line, 16 m long about it,
              its only opening (post centres 1.2 m apart) anywhere within +-4 m of the line;
- bars_over:  1-2 lying bars across the line low enough that their inflated region reaches the
              ground (fly over), and 0-3 posts;
- bars_under: 1-3 lying bars whose underside is 0.55-0.9 m up (drive under), and 0-4 posts;
- oblique:    1-2 bars at 25-65 degrees to the line in plan, tilted up to 0.4 in z, some finite,
              and 1-3 posts;
- air_goal:   a goal 0.3 m up to goals.max_altitude, 1-4 posts and maybe a bar to fly over;
- forest:     20-200 posts over a square of about 1.5 m^2 per post around the course;
- boxes:      2-8 boxes standing on the ground at any yaw (0.2-1.2 m a side, 0.3-2 m high) about
              the line: crates and cupboards to go round (or over, where they are low);
- box_wall:   a wall of two boxes (2.2-3 m high, above planner.guide_ceiling, 0.1-0.3 m thick) across the line, 16 m long
              about it, its only opening (0.9-1.4 m) anywhere within +-4 m of the line;
- table:      a table on the line (its top 0.6-0.9 m up, 1.2-2 m a side, four legs) to drive
              under, and 0-3 boxes;
- step:       a step across the line (a box 0.1-0.4 m high, 0.3-1.5 m deep, 3-16 m wide, maybe
              turned up to 30 degrees) to fly over, and 0-3 posts. The plant's ground is z = 0
              only, so a course never ends on top of a step.

Every course is certified before it is written: planner/guide.py's search (the run's own
reference, from the file as written) found a path; its length, highest point and the least
clearance of its points from the inflated obstacles go into the file's header, with build_ms
into DIR/courses.json. A draw with no path is redrawn (counted in courses.json `redrawn`), an
obstacle whose inflated region (plus the guide's clearance) holds the start or the goal is left
out. The expectation is the guide's: "drive" when its path never leaves the ground, "fly"
otherwise (evidence/expectations.py judges it). Deterministic: course i draws from
numpy's default_rng([seed, i, attempt]); the TOML files depend on nothing else.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from ..model.obstacles import clearance, pack_obstacles
from ..planner.guide import make_reference
from ..settings import ConfigError, Obstacle, load_config

KINDS = ("posts", "wall", "bars_over", "bars_under", "oblique", "air_goal", "forest", "boxes",
         "box_wall", "table", "step")
BASE = "paper"              # the bundled config every course extends
MAX_ATTEMPTS = 20           # draws per course before giving up (an error, never a silent gap)
SETTLE_S = 5.0              # s of the run after the reference's end (to stop, or hover, at the goal)
WALL_HALF_LENGTH_M = 8.0
WALL_SPACING_M = 0.3        # post centres: closer than twice the inflation, no passage
WALL_OPENING_M = 1.2        # post centres either side of the opening
OPENING_RANGE_M = 4.0       # the opening's centre within this of the start-goal line


def _post(x, y, r):
    return {"type": "cylinder", "center": [x, y, 0.0], "axis": [0.0, 0.0, 1.0], "radius": r,
            "length": 0.0}


def _bar(x, y, z, axis, r, length=0.0):
    return {"type": "cylinder", "center": [x, y, z], "axis": list(axis), "radius": r,
            "length": length}


def _box(x, y, size, yaw, z=None):
    """A box at yaw; standing on the ground unless its centre height z is given."""
    return {"type": "box", "center": [x, y, size[2] / 2 if z is None else z], "size": list(size),
            "yaw": yaw}


class _Line:
    """The start-goal line in plan: points at a fraction of it, its heading and its normal."""

    def __init__(self, goal):
        self.goal = np.asarray(goal, dtype=float)
        self.heading = math.atan2(self.goal[1], self.goal[0])
        self.normal = (-math.sin(self.heading), math.cos(self.heading))

    def at(self, frac, offset=0.0):
        return (frac * self.goal[0] + offset * self.normal[0],
                frac * self.goal[1] + offset * self.normal[1])


def _posts_about(rng, line, n, spread=0.6):
    out = []
    for _ in range(n):
        x, y = line.at(rng.uniform(0.2, 0.85), rng.normal(0.0, spread))
        out.append(_post(x, y, rng.uniform(0.03, 0.15)))
    return out


def draw(kind: str, rng, max_altitude: float):
    """(goal, obstacles) of one course of `kind`; start is the origin."""
    length = rng.uniform(3.0, 7.0)
    goal = [length, rng.uniform(-1.0, 1.0), 0.0]
    line = _Line(goal)
    across = (line.normal[0], line.normal[1], 0.0)
    obs = []
    if kind == "posts":
        obs = _posts_about(rng, line, int(rng.integers(2, 13)))
    elif kind == "wall":
        frac = rng.uniform(1.5, length - 1.5) / length if length > 3.0 else 0.5
        opening = rng.uniform(-OPENING_RANGE_M, OPENING_RANGE_M)
        below = np.arange(opening - WALL_OPENING_M / 2, -WALL_HALF_LENGTH_M - 1e-9, -WALL_SPACING_M)
        above = np.arange(opening + WALL_OPENING_M / 2, WALL_HALF_LENGTH_M + 1e-9, WALL_SPACING_M)
        obs = [_post(*line.at(frac, off), 0.05) for off in (*below[::-1], *above)]
    elif kind == "bars_over":
        fracs = [rng.uniform(0.3, 0.7)] if rng.random() < 0.5 else [rng.uniform(0.2, 0.4),
                                                                    rng.uniform(0.6, 0.8)]
        for f in fracs:
            r = rng.uniform(0.03, 0.15)
            obs.append(_bar(*line.at(f), rng.uniform(0.1, 0.35), across, r))
        obs += _posts_about(rng, line, int(rng.integers(0, 4)))
    elif kind == "bars_under":
        for f in np.sort(rng.uniform(0.2, 0.8, int(rng.integers(1, 4)))):
            r = rng.uniform(0.03, 0.1)
            obs.append(_bar(*line.at(f), rng.uniform(0.55, 0.9) + r, across, r))
        obs += _posts_about(rng, line, int(rng.integers(0, 5)))
    elif kind == "oblique":
        for f in ([0.5] if rng.random() < 0.5 else [0.35, 0.7]):
            a = line.heading + math.copysign(math.radians(rng.uniform(25, 65)), rng.uniform(-1, 1))
            axis = (math.cos(a), math.sin(a), rng.uniform(-0.4, 0.4))
            finite = rng.random() < 0.5
            obs.append(_bar(*line.at(f + rng.uniform(-0.05, 0.05)), rng.uniform(0.1, 0.4), axis,
                            rng.uniform(0.03, 0.1), rng.uniform(2.0, 6.0) if finite else 0.0))
        obs += _posts_about(rng, line, int(rng.integers(1, 4)))
    elif kind == "air_goal":
        goal[2] = rng.uniform(0.3, max_altitude)
        obs = _posts_about(rng, line, int(rng.integers(1, 5)))
        if rng.random() < 0.5:
            obs.append(_bar(*line.at(rng.uniform(0.3, 0.6)), rng.uniform(0.1, 0.3), across, 0.05))
    elif kind == "forest":
        n = int(rng.integers(20, 201))
        side = max(math.sqrt(1.5 * n), length + 2.0)
        mid = line.at(0.5)
        for _ in range(n):
            obs.append(_post(mid[0] + rng.uniform(-side / 2, side / 2),
                             mid[1] + rng.uniform(-side / 2, side / 2), rng.uniform(0.03, 0.1)))
    elif kind == "boxes":
        for _ in range(int(rng.integers(2, 9))):
            x, y = line.at(rng.uniform(0.2, 0.8), rng.normal(0.0, 0.8))
            obs.append(_box(x, y, (rng.uniform(0.2, 1.2), rng.uniform(0.2, 1.2),
                                   rng.uniform(0.3, 2.0)), rng.uniform(-math.pi, math.pi)))
    elif kind == "box_wall":
        frac = rng.uniform(1.5, length - 1.5) / length
        opening, width = rng.uniform(-OPENING_RANGE_M, OPENING_RANGE_M), rng.uniform(0.9, 1.4)
        height, thick = rng.uniform(2.2, 3.0), rng.uniform(0.1, 0.3)
        for lo, hi in ((-WALL_HALF_LENGTH_M, opening - width / 2),
                       (opening + width / 2, WALL_HALF_LENGTH_M)):
            if hi - lo > 0.05:
                x, y = line.at(frac, (lo + hi) / 2)
                obs.append(_box(x, y, (thick, hi - lo, height), line.heading))
    elif kind == "table":
        x, y = line.at(rng.uniform(0.35, 0.65), rng.uniform(-0.2, 0.2))
        top, yaw = rng.uniform(0.6, 0.9), rng.uniform(-math.pi, math.pi)
        a, b, leg = rng.uniform(1.2, 2.0), rng.uniform(1.2, 2.0), 0.05
        obs.append(_box(x, y, (a, b, 0.04), yaw, z=top + 0.02))
        c, s_ = math.cos(yaw), math.sin(yaw)
        for u, v in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            du, dv = u * (a / 2 - leg / 2), v * (b / 2 - leg / 2)
            obs.append(_box(x + c * du - s_ * dv, y + s_ * du + c * dv, (leg, leg, top), yaw))
        for _ in range(int(rng.integers(0, 4))):
            bx, by = line.at(rng.uniform(0.2, 0.8), rng.normal(0.0, 1.0))
            obs.append(_box(bx, by, (rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8),
                                     rng.uniform(0.3, 1.5)), rng.uniform(-math.pi, math.pi)))
    elif kind == "step":
        x, y = line.at(rng.uniform(0.35, 0.65))
        size = (rng.uniform(0.3, 1.5), rng.uniform(3.0, 16.0), rng.uniform(0.1, 0.4))
        obs.append(_box(x, y, size, line.heading + math.radians(rng.uniform(-30, 30))))
        obs += _posts_about(rng, line, int(rng.integers(0, 4)))
    else:
        raise ConfigError(f"unknown course kind {kind!r} (kinds: {', '.join(KINDS)})")
    return goal, obs


def _f(v: float) -> str:
    return f"{round(float(v), 3) + 0.0:.3f}"   # + 0.0: never "-0.000"


def _vec(v) -> str:
    return "[" + ", ".join(_f(c) for c in v) + "]"


def course_toml(header: list[str], goal, duration, obs, behaviour, description) -> str:
    lines = [f"# {h}" for h in header] + [
        f'extends = "{BASE}"', "", "[expect]", f'behaviour = "{behaviour}"',
        f'description = "{description}"', "", "[scenario]", "start = [0.0, 0.0, 0.0]",
        f"goal = {_vec(goal)}", f"duration = {duration:.1f}"]
    for ob in obs:
        lines += ["", "[[scenario.obstacles]]", f'type = "{ob["type"]}"']
        for key, value in ob.items():
            if key == "type" or (key == "length" and value == 0):
                continue
            lines.append(f"{key} = {_vec(value) if isinstance(value, list) else _f(value)}")
    return "\n".join(lines) + "\n"


def _keep_ends_free(base, goal, obs):
    """The obstacles (as written: rounded) whose inflated region plus the guide's clearance
    holds neither the start nor the goal."""
    v, p = base.vehicle, base.planner
    ends = [(0.0, 0.0, 0.0), tuple(round(float(c), 3) for c in goal)]
    packed = pack_obstacles([_as_obstacle(ob) for ob in obs], v.d, v.l, p.obstacle_margin)
    return [ob for ob, row in zip(obs, packed)
            if all(clearance(e[0], e[1], e[2], row) >= p.guide_clearance for e in ends)]


def _as_obstacle(ob):
    r = {k: (tuple(round(float(c), 3) for c in v) if isinstance(v, list) else round(float(v), 3))
         for k, v in ob.items() if k != "type"}
    return Obstacle(type=ob["type"], **r)


def certify(cfg) -> dict:
    """The guide's search on the course exactly as the run builds it: found, reason, build_ms,
    path length, highest point and least clearance of its points from the inflated obstacles."""
    v, p = cfg.vehicle, cfg.planner
    packed = pack_obstacles(cfg.scenario.obstacles, v.d, v.l, p.obstacle_margin)
    ref = make_reference(cfg.scenario.start, cfg.scenario.goal, cfg.scenario, p, packed)
    search = ref.search
    out = {"found": search.found, "reason": search.reason, "build_ms": round(search.build_ms, 1)}
    if search.found:
        pts = ref.path
        least = min((clearance(q[0], q[1], q[2], ob) for q in pts for ob in packed), default=math.inf)
        out.update({"path_length_m": round(float(ref.s_path[-1]), 3),
                    "max_height_m": round(float(pts[:, 2].max()), 3),
                    "min_clearance_m": round(float(least), 3) if math.isfinite(least) else None,
                    "t_end_s": float(ref.t_end)})
    return out


def make_course(seed: int, i: int, out: Path, base) -> dict:
    kind = KINDS[i % len(KINDS)]
    name = f"course_{i:03d}_{kind}"
    path = out / f"{name}.toml"
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([seed, i, attempt])
        goal, obs = draw(kind, rng, base.goals.max_altitude)
        obs = _keep_ends_free(base, goal, obs)
        if len(obs) < 2:
            continue
        path.write_text(course_toml([], goal, 10.0, obs, "", ""))
        cert = certify(load_config(path))
        if not cert["found"]:
            continue
        behaviour = "fly" if cert["max_height_m"] > 1e-6 else "drive"
        duration = math.ceil(2.0 * (cert["t_end_s"] + SETTLE_S)) / 2.0
        header = [f"twdrone courses --seed {seed}: course {i} ({kind}), draw {attempt}, "
                  f"{len(obs)} obstacles.",
                  f"Certificate: the guide (planner/guide.py) found a path of "
                  f"{cert['path_length_m']:.2f} m, highest point {cert['max_height_m']:.2f} m, its "
                  f"points {cert['min_clearance_m']} m from the inflated obstacles at the least.",
                  f"Expectation: {behaviour} (the guide's path "
                  f"{'leaves' if behaviour == 'fly' else 'never leaves'} the ground)."]
        description = f"{kind}: {len(obs)} obstacles, goal {_vec(goal)}"
        path.write_text(course_toml(header, goal, duration, obs, behaviour, description))
        load_config(path)   # what was written is a valid config
        cert.pop("t_end_s")
        return {"name": name, "kind": kind, "draw": attempt, "obstacles": len(obs),
                "goal": [round(float(c), 3) for c in goal], "duration_s": duration,
                "expect": behaviour, "certificate": cert}
    path.unlink(missing_ok=True)
    raise ConfigError(f"course {i} ({kind}, seed {seed}): no certified draw in {MAX_ATTEMPTS}")


def main_courses(args) -> int:
    if args.n < 1:
        raise ConfigError(f"--n must be >= 1 (got {args.n})")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_config(BASE)
    certify(base)   # compiles the guide's kernels, so build_ms below is a run's own time
    courses = []
    for i in range(args.n):
        c = make_course(args.seed, i, out, base)
        courses.append(c)
        print(f"{c['name']}: {c['obstacles']} obstacles, expect {c['expect']}, guide "
              f"{c['certificate']['build_ms']:.0f} ms, draw {c['draw']}", file=sys.stderr)
    (out / "courses.json").write_text(json.dumps(
        {"seed": args.seed, "n": args.n, "base": BASE, "redrawn": sum(c["draw"] for c in courses),
         "courses": courses}, indent=1) + "\n")
    print(f"{args.n} courses in {out} ({sum(c['expect'] == 'drive' for c in courses)} drive, "
          f"{sum(c['expect'] == 'fly' for c in courses)} fly)")
    return 0


def add_arguments(p):
    p.add_argument("--seed", type=_seed, required=True, help="the courses' seed (0 or more)")
    p.add_argument("--n", type=int, required=True, help="how many courses")
    p.add_argument("--out", required=True, help="folder for the TOML files and courses.json")


def _seed(text: str) -> int:
    """argparse's type for --seed: numpy's generators take no negative seed."""
    import argparse
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative: the seed must be 0 or more")
    return value
