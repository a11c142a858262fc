"""The reference trajectory: a trapezoidal speed profile along the straight line start -> goal."""
from __future__ import annotations

import math

import numpy as np

GOAL_DISTANCE_M = 0.1   # "reached the goal": within this of it ...
GOAL_SPEED_M_S = 0.05   # ... and below this speed (docs/design.md 4, summary.json)


def goal_reached(x, goal) -> tuple[bool, float, float]:
    """(reached, distance, speed) of the 12-state x against the goal position."""
    dist = float(np.linalg.norm(np.asarray(x[0:3], dtype=float) - np.asarray(goal, dtype=float)))
    speed = float(np.linalg.norm(np.asarray(x[6:9], dtype=float)))
    return bool(dist <= GOAL_DISTANCE_M and speed < GOAL_SPEED_M_S), dist, speed


class TrapezoidReference:
    """xi_d(t), xi_dot_d(t): accelerate at `accel` to `vmax`, cruise, decelerate to rest at the goal.

    When the distance is too short to reach vmax the profile is triangular. t0 is the time the
    profile starts at (s on the caller's clock): a goal given at run time starts a new reference
    from where the vehicle is, at the time it arrived; before t0 the reference rests at start.
    velocity: the vehicle's (3,) where the reference takes over in motion (the guide rebuilt on
    the sensed map, control/map_replan.py): the profile starts at its speed along the path, not
    at rest (a rebuild every few metres would otherwise brake the vehicle each time).
    """

    def __init__(self, start, goal, accel: float, vmax: float, t0: float = 0.0,
                 velocity=None):
        self.t0 = float(t0)
        self.start = np.asarray(start, dtype=float)
        self.goal = np.asarray(goal, dtype=float)
        delta = self.goal - self.start
        self.length = float(np.linalg.norm(delta))
        self.direction = delta / self.length if self.length > 0 else np.zeros(3)
        self.accel = accel
        self.vmax = vmax
        self._set_speeds(0.0 if velocity is None else float(np.dot(velocity, self.direction)))

    def _set_speeds(self, v0: float):
        """The profile over self.length from speed v0 (the vehicle's along the path where a
        reference takes over in motion; at most vmax, and what still stops at the goal)."""
        a, length = self.accel, self.length
        self.v0 = min(max(v0, 0.0), self.vmax, math.sqrt(2.0 * a * length))
        self.vpeak = min(self.vmax, math.sqrt(a * length + 0.5 * self.v0 ** 2))
        self.t_up = (self.vpeak - self.v0) / a
        self.t_ramp = self.vpeak / a     # the ramp down (and up, from rest)
        d_up = 0.5 * a * self.t_up ** 2 + self.v0 * self.t_up
        d_down = 0.5 * a * self.t_ramp ** 2
        self.t_cruise = (length - (d_up + d_down)) / self.vpeak if self.vpeak > 0 else 0.0
        self.t_end = self.t_up + self.t_cruise + self.t_ramp

    def start_at(self, t0: float) -> "TrapezoidReference":
        """Start the profile at t0 (s) instead: a reference built ahead of time takes over then."""
        self.t0 = float(t0)
        return self

    def arc(self, t):
        """Distance s(t) and speed v(t) along the line, vectorised over t."""
        t = np.clip(np.asarray(t, dtype=float) - self.t0, 0.0, self.t_end)
        a, v, v0, tu, tr, tc = self.accel, self.vpeak, self.v0, self.t_up, self.t_ramp, self.t_cruise
        t2 = t - tu - tc
        s = np.where(t < tu, 0.5 * a * t ** 2 + v0 * t,
                     np.where(t < tu + tc, 0.5 * a * tu ** 2 + v0 * tu + v * (t - tu),
                              self.length - 0.5 * a * (tr - t2) ** 2))
        speed = np.where(t < tu, v0 + a * t, np.where(t < tu + tc, v, a * (tr - t2)))
        return s, np.maximum(speed, 0.0)

    def sample(self, t):
        """(len(t), 6) array of [xi_d, xi_dot_d] at the times t."""
        s, v = self.arc(np.atleast_1d(t))
        out = np.empty((len(s), 6))
        out[:, 0:3] = self.start + s[:, None] * self.direction
        out[:, 3:6] = v[:, None] * self.direction
        return out

    def heading(self) -> float:
        """Yaw of the line (the drone's natural heading on the ground)."""
        return math.atan2(self.direction[1], self.direction[0])
