"""The SITL's world: what is really there, which need not be what the companion was told.

`[[sitl.world]]` entries (the keys of `[[scenario.obstacles]]`, plus `waypoints`, `speed` and
`delay` for one that moves) are known to the SITL only; `sitl.hide_scenario_obstacles = true`
moves the scenario's obstacles into the world when the config loads (`companion_view`), so the
companion is told none and any course becomes an unknown-world course. The truth the SITL
simulates, counts collisions against and writes is `world_obstacles(cfg)`: the scenario's
(what the companion knows, still there) and the world's.

A moving obstacle goes from waypoints[0] through the others and back, at `speed` m/s along
the polyline, after `delay` s of vehicle time (sim time: a lockstep run meets it at the same
plant step every time); its shape keeps its orientation. `Motion.center(t)` is the rule,
`WorldMotion.update(rows, t)` moves the packed rows (model.obstacles) a plant collides with.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from twdrone_mav.settings import ConfigError, Obstacle, Vec3


@dataclass(frozen=True)
class WorldObstacle(Obstacle):
    """One [[sitl.world]] entry: an obstacle of the scenario's kinds (no map), which may move.
    A moving one's center may be left out: it starts at waypoints[0]."""
    waypoints: tuple[Vec3, ...] = ()
    speed: float = 0.0       # m/s along the waypoints, back and forth
    delay: float = 0.0       # s of vehicle time before it starts

    def plain_keys(self) -> tuple[str, ...]:
        extra = tuple(k for k in ("waypoints", "speed", "delay")
                      if getattr(self, k) != getattr(WORLD_DEFAULT, k))
        return super().plain_keys() + extra

    @property
    def moves(self) -> bool:
        return len(self.waypoints) >= 2 and self.speed > 0

    def shape(self) -> Obstacle:
        """The obstacle as the scenario's kind, where it starts."""
        base = {f.name: getattr(self, f.name) for f in dataclasses.fields(Obstacle)}
        if self.waypoints and base["center"] is None:
            base["center"] = tuple(self.waypoints[0])
        return Obstacle(**base)

    def check(self, key="sitl.world[]"):
        if self.type == "map":
            raise ConfigError(f"{key}: a map cannot be a world obstacle yet; put it in "
                              f"[[scenario.obstacles]] and set sitl.hide_scenario_obstacles = true")
        self.shape().check(key)
        if self.waypoints or self.speed or self.delay:
            if len(self.waypoints) < 2:
                raise ConfigError(f"{key}.waypoints: a moving obstacle needs two or more points "
                                  f"(got {len(self.waypoints)})")
            if not (math.isfinite(self.speed) and self.speed > 0):
                raise ConfigError(f"{key}.speed must be > 0 m/s for an obstacle with waypoints "
                                  f"(got {self.speed})")
            if not (math.isfinite(self.delay) and self.delay >= 0):
                raise ConfigError(f"{key}.delay must be >= 0 s (got {self.delay})")
            if Motion(self.waypoints, self.speed).length < 1e-6:
                raise ConfigError(f"{key}.waypoints: the points are all the same")
            if self.center is not None and math.dist(self.center, self.waypoints[0]) > 1e-9:
                raise ConfigError(f"{key}.center must be waypoints[0] for a moving obstacle (or be "
                                  f"left out): it starts there")


WORLD_DEFAULT = WorldObstacle()


class Motion:
    """Back and forth along a polyline at a constant speed."""

    def __init__(self, waypoints, speed: float, delay: float = 0.0):
        self.points = np.asarray(waypoints, dtype=float)
        self.speed, self.delay = float(speed), float(delay)
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self.cum[-1])

    def center(self, t: float) -> np.ndarray:
        s = self.speed * max(0.0, t - self.delay) % (2.0 * self.length)
        if s > self.length:            # on the way back
            s = 2.0 * self.length - s
        i = min(int(np.searchsorted(self.cum, s, side="right")) - 1, len(self.points) - 2)
        seg = self.cum[i + 1] - self.cum[i]
        a = 0.0 if seg <= 0 else (s - self.cum[i]) / seg
        return self.points[i] + a * (self.points[i + 1] - self.points[i])

    def velocity(self, t: float) -> np.ndarray:
        """Its velocity at t (m/s; the truth's, for the log and the tests)."""
        h = 1e-4
        return (self.center(t + h) - self.center(max(t - h, 0.0))) / (t + h - max(t - h, 0.0))


def world_obstacles(cfg) -> tuple:
    """What the SITL simulates: the scenario's obstacles (those the companion was told), then
    the world's, each as the scenario's kind at its start."""
    return tuple(cfg.scenario.obstacles) + tuple(ob.shape() for ob in cfg.sitl.world)


class WorldMotion:
    """The moving obstacles of world_obstacles(cfg), by row index."""

    def __init__(self, cfg):
        first = len(cfg.scenario.obstacles)
        self.moving = [(first + i, Motion(ob.waypoints, ob.speed, ob.delay))
                       for i, ob in enumerate(cfg.sitl.world) if ob.moves]

    def update(self, rows: np.ndarray, t: float) -> None:
        """Move each moving obstacle's packed row (model.obstacles) to where it is at t."""
        from twdrone_mav.model.obstacles import OB_CENTER   # numba: not when a config loads
        for i, motion in self.moving:
            rows[i, OB_CENTER:OB_CENTER + 3] = motion.center(t)

    def where(self, t: float) -> list[dict]:
        """The moving obstacles at t, for the truth file."""
        return [{"index": i, "center": motion.center(t).round(4).tolist(),
                 "velocity": motion.velocity(t).round(4).tolist()} for i, motion in self.moving]


def companion_view(cfg):
    """sitl.hide_scenario_obstacles: the scenario's obstacles become the world's, the companion
    is told none (applied once, when the config loads; a config dumped after it loads the same)."""
    if not cfg.sitl.hide_scenario_obstacles or not cfg.scenario.obstacles:
        return cfg
    hidden = tuple(WorldObstacle(**{f.name: getattr(ob, f.name) for f in dataclasses.fields(Obstacle)})
                   for ob in cfg.scenario.obstacles)
    return cfg.replace(scenario=dataclasses.replace(cfg.scenario, obstacles=()),
                       sitl=dataclasses.replace(cfg.sitl, world=hidden + tuple(cfg.sitl.world)))
