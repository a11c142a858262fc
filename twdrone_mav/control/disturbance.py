"""The online disturbance estimate (issue 23, docs/design.md 3.6): integral action for the MPPI.

The planner's model knows no rolling resistance, wind, slope or payload, so near the goal, where
it asks for a small push, the vehicle does not move and the remaining error never justifies
more. Each cycle this module compares the velocity the planner's own model F predicted for the
last interval (from the last telemetry, under the command flown over it, with no disturbance)
with the velocity the telemetry now shows; the difference over the interval is the unmodelled
acceleration. It is low-pass filtered (time constant disturbance.tau) into two estimates kept
apart, one on the ground (x, y) and one in the air (x, y, z), which the planner's model adds
(model.dynamics.transition). Frozen (not updated, kept) across a touchdown or take-off and
disturbance.hold_s after it (the impulse of the wheels is not a force that lasts), on bad
telemetry and on an interval far from planner.dt. "On the ground" is the telemetry's altitude
within disturbance.ground_band (its noise would otherwise flip the state every cycle). Each cycle's residual is clipped to
+-disturbance.clamp before it enters the filter, so the estimate stays within it too.

Pure and deterministic: `update` depends only on its arguments and the estimator's state, so a
replay recomputes the same bits from the logged telemetry, stamps and commands.
"""
from __future__ import annotations

import collections
import math

import numpy as np

from ..evidence.record import DisturbanceRecord, vec
from ..model.dynamics import INSTANT_ATTITUDE, predict_step
from ..planner.packing import pack_disturbance
from ..planner.planner import attitude_transition

# why an estimate was not updated (DisturbanceRecord.frozen)
FIRST, BAD_TELEMETRY, INTERVAL, TOUCHDOWN, TAKEOFF, SETTLING = (
    "first sample", "bad telemetry", "interval", "touchdown", "take-off", "settling")


class DisturbanceEstimator:
    """The companion's estimate: `update(x, t)` once per planned cycle (before it plans),
    `invalidate()` on a cycle that does not plan (bad telemetry), `sent(u)` after every command
    sent (the logged ones: a replay feeds the same), `vector()` what the planner gets."""

    def __init__(self, cfg):
        d, v, p = cfg.disturbance, cfg.vehicle, cfg.planner
        self.tau, self.clamp, self.hold_s = d.tau, d.clamp, d.hold_s
        self.band = d.ground_band
        self.dt = p.dt
        self.m, self.g, self.e = v.m, v.g, v.e
        self.rest_speed = v.g * p.dt
        self.second_order = p.attitude_model == "second_order"
        self.k_eta, self.k_eta_dot = cfg.attitude.k_eta, cfg.attitude.k_eta_dot
        self._att_dt = self._attitude(self.dt)
        # the command flown over the telemetry's last interval: model.delay_s behind the newest
        self.lag = int(round(cfg.model.delay_s / p.dt))
        self.history = collections.deque(maxlen=self.lag + 1)   # the commands sent, newest last
        self.ground = np.zeros(2)
        self.air = np.zeros(3)
        self._prev = None          # (x, t) of the last good sample
        self._no_prev = FIRST      # why there is none
        self._hold_until = -math.inf

    def on_ground(self, x) -> bool:
        """On the wheels: the telemetry's altitude within disturbance.ground_band (its noise)."""
        return x[2] <= self.band

    def vector(self) -> np.ndarray:
        return pack_disturbance(self.ground, self.air)

    def invalidate(self):
        """A cycle without usable telemetry: the next update has no interval to judge."""
        self._prev, self._no_prev = None, BAD_TELEMETRY

    def sent(self, u):
        """The command [f, eta_d] sent this cycle (flown until the next)."""
        self.history.append(np.array(u, dtype=float))

    def update(self, x, t) -> DisturbanceRecord:
        """Fold in the interval from the last good sample to (x, t) (the telemetry's state and
        stamp, s). Returns the cycle's record."""
        x = np.asarray(x, dtype=float)
        prev, self._prev = self._prev, (x.copy(), float(t))
        residual, frozen = None, self._why_frozen(prev, x, t)
        if frozen is None:
            x0, t0 = prev
            residual = self._residual(x0, x, t - t0)
            alpha = 1.0 - math.exp(-(t - t0) / self.tau)
            if self.on_ground(x):
                self.ground += alpha * (residual[0:2] - self.ground)
            else:
                self.air += alpha * (residual - self.air)
        return DisturbanceRecord(ground=vec(self.ground), air=vec(self.air),
                                 residual=None if residual is None else vec(residual),
                                 frozen=frozen)

    def _why_frozen(self, prev, x, t) -> str | None:
        if prev is None:
            return self._no_prev
        if len(self.history) <= self.lag:
            return FIRST
        x0, t0 = prev
        h = t - t0
        if not (0.5 * self.dt <= h <= 2.0 * self.dt):
            return INTERVAL
        if self.on_ground(x0) != self.on_ground(x):
            self._hold_until = t + self.hold_s
            return TOUCHDOWN if self.on_ground(x) else TAKEOFF
        if t < self._hold_until:
            return SETTLING
        return None

    def _attitude(self, h):
        return (attitude_transition(self.k_eta, self.k_eta_dot, h) if self.second_order
                else INSTANT_ATTITUDE)

    def _residual(self, x0, x, h) -> np.ndarray:
        """(v_measured - v_predicted) / h, clipped to +-clamp; v_predicted by F with no disturbance."""
        x0 = x0.copy()
        if self.on_ground(x0):   # on the constraint manifold (the planner's O-Ground)
            x0[2] = 0.0
            x0[8] = max(x0[8], 0.0)
        u = self.history[0]   # model.delay_s behind the newest: what acted over the interval
        att = self._att_dt if abs(h - self.dt) < 1e-9 else self._attitude(h)
        pred = np.empty(12)
        # dist None, not omitted: the signature Planner.warmup compiles
        predict_step(x0, u, att, self.m, self.g, self.e, h, self.rest_speed, pred, None)
        return np.clip((x[6:9] - pred[6:9]) / h, -self.clamp, self.clamp)
