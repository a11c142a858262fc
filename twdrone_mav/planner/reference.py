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
    """

    def __init__(self, start, goal, accel: float, vmax: float, t0: float = 0.0):
        self.t0 = float(t0)
        self.start = np.asarray(start, dtype=float)
        self.goal = np.asarray(goal, dtype=float)
        delta = self.goal - self.start
        self.length = float(np.linalg.norm(delta))
        self.direction = delta / self.length if self.length > 0 else np.zeros(3)
        self.accel = accel
        self.vmax = vmax
        self.vpeak = min(vmax, math.sqrt(accel * self.length))
        self.t_ramp = self.vpeak / accel
        d_ramp = 0.5 * accel * self.t_ramp ** 2
        self.t_cruise = (self.length - 2 * d_ramp) / self.vpeak if self.vpeak > 0 else 0.0
        self.t_end = 2 * self.t_ramp + self.t_cruise

    def start_at(self, t0: float) -> "TrapezoidReference":
        """Start the profile at t0 (s) instead: a reference built ahead of time takes over then."""
        self.t0 = float(t0)
        return self

    def arc(self, t):
        """Distance s(t) and speed v(t) along the line, vectorised over t."""
        t = np.clip(np.asarray(t, dtype=float) - self.t0, 0.0, self.t_end)
        a, v, tr, tc = self.accel, self.vpeak, self.t_ramp, self.t_cruise
        t2 = t - tr - tc
        s = np.where(t < tr, 0.5 * a * t ** 2,
                     np.where(t < tr + tc, 0.5 * a * tr ** 2 + v * (t - tr),
                              self.length - 0.5 * a * (tr - t2) ** 2))
        speed = np.where(t < tr, a * t, np.where(t < tr + tc, v, a * (tr - t2)))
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
