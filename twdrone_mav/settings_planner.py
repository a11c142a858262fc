"""The planner's config sections: [planner] (the MPPI sampler, its costs, temperature, guide and
real-time budget) and [aux] (the auxiliary prior's gains). Part of settings.Config; re-exported
by settings.py, where the rest of the companion's sections are.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .planner.temperature import TEMPERATURE_RULES
from .settings_loader import ConfigError, Vec3, Vec4, all_nonneg, all_positive, in_range, positive

PRECISIONS = ("float64", "float32")   # the rollout lanes' float type (planner.kernels.score_block)


@dataclass(frozen=True)
class PlannerConfig:
    K: int = 1500
    k_aux: int = 300
    horizon: int = 100
    dt: float = 0.02
    lambda_: float = 10.0
    sigma: Vec4 = (2.25, 0.03, 0.03, 0.03)
    sigma_flight: Vec4 = (1.0, 0.03, 0.001, 0.001)
    w_xi: Vec3 = (9000.0, 12000.0, 3000.0)
    w_xi_dot: Vec3 = (9000.0, 12000.0, 1500.0)
    w_xi_term: Vec3 = (7500.0, 10000.0, 2750.0)
    w_xi_dot_term: Vec3 = (2500.0, 2500.0, 1250.0)
    w_u: Vec4 = (3.2, 1.6, 1.6, 1.6)
    w_obs: float = 1.0e6
    thrust_min: float = 0.0
    thrust_max: float = 18.4
    angle_max: float = 0.6
    yaw_step_max: float = 0.6
    seed: int = 0
    noise_pool: int = 1 << 22
    attitude_model: str = "second_order"
    obstacle_margin: float = 0.02
    threads: int = 0
    realtime_threads: int = 1
    precision: str = "float64"
    temperature: str = "ess"
    ess_target: float = 0.05
    lambda_min: float = 1.0
    lambda_max: float = 2.0e4
    lambda_spread: float = 0.1
    noise_corr: float = 0.95
    smoothing_window: int = 15
    smoothing_order: int = 2
    w_du: Vec4 = (0.0, 0.0, 0.0, 0.0)
    w_energy: float = 1000.0
    guide: bool = True
    guide_clearance: float = 0.1
    guide_slope: float = 1.0
    guide_max_height: float = 1.0
    guide_fly_cost: float = 2.0
    guide_range: float = 15.0
    guide_ceiling: float = 2.0
    anytime: bool = True
    anytime_reserve: float = 0.002      # s, the least reserve after scoring (control/budget.py)
    realtime_nice: int = -10            # the control thread's nice value in real time (priority.py)
    realtime_fifo: int = 0              # the control thread's SCHED_FIFO priority while it cycles (0: none; priority.py)
    auto_k: bool = True                 # real time: K is a ceiling; score at most what fits (budget.py)
    max_consecutive_overruns: int = 25   # this many overruns in a row end the run (land, disarm)
    resume_on_grid: bool = True         # real time: after a late cycle wait for the next deadline ahead (loop.py)

    def check(self):
        positive(self, "planner", "K", "horizon", "dt", "lambda_", "angle_max", "yaw_step_max",
                  "thrust_max", "max_consecutive_overruns")
        if not 0 <= self.k_aux <= self.K:
            raise ConfigError(f"planner.k_aux must be in [0, planner.K = {self.K}] (got {self.k_aux})")
        all_positive("planner.sigma", self.sigma)
        all_positive("planner.sigma_flight", self.sigma_flight)
        for name in ("w_xi", "w_xi_dot", "w_xi_term", "w_xi_dot_term", "w_u"):
            all_nonneg(f"planner.{name}", getattr(self, name))
        if self.w_obs < 0:
            raise ConfigError(f"planner.w_obs must be >= 0 (got {self.w_obs})")
        if not 0 <= self.thrust_min < self.thrust_max:
            raise ConfigError("planner.thrust_min must be in [0, planner.thrust_max)")
        for name in ("angle_max", "yaw_step_max"):
            if getattr(self, name) >= math.pi / 2:
                raise ConfigError(f"planner.{name} must be < pi/2 (got {getattr(self, name)})")
        if self.seed < 0:
            raise ConfigError(f"planner.seed must be >= 0 (got {self.seed})")
        if self.threads < 0:
            raise ConfigError(f"planner.threads must be >= 0, 0 meaning every core (got {self.threads})")
        if self.realtime_threads < 0:
            raise ConfigError("planner.realtime_threads must be >= 0, 0 meaning planner.threads "
                              f"(got {self.realtime_threads})")
        if not 0.0 <= self.obstacle_margin < 1.0:
            raise ConfigError(f"planner.obstacle_margin must be in [0, 1) m (got {self.obstacle_margin})")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"planner.precision must be one of {', '.join(PRECISIONS)} "
                              f"(got {self.precision!r})")
        if self.attitude_model not in ("second_order", "instant"):
            raise ConfigError("planner.attitude_model must be \"second_order\" or \"instant\" "
                              f"(got {self.attitude_model!r})")
        if self.noise_pool < 4 * self.horizon * 16 + 16:  # a block of 16 lanes' window (planner.kernels)
            raise ConfigError("planner.noise_pool must hold at least 64 * planner.horizon + 16 "
                              "numbers")
        if self.temperature not in TEMPERATURE_RULES:
            raise ConfigError(f"planner.temperature must be one of {', '.join(TEMPERATURE_RULES)} "
                              f"(got {self.temperature!r})")
        if not 0.0 < self.ess_target <= 1.0:
            raise ConfigError(f"planner.ess_target must be in (0, 1], a fraction of planner.K "
                              f"(got {self.ess_target})")
        if not 0.0 < self.lambda_min < self.lambda_max:
            raise ConfigError("planner.lambda_min and lambda_max must satisfy 0 < lambda_min < "
                              f"lambda_max (got {self.lambda_min}, {self.lambda_max})")
        positive(self, "planner", "lambda_spread", "guide_slope", "guide_max_height")
        if not 0.0 <= self.noise_corr < 1.0:
            raise ConfigError(f"planner.noise_corr must be in [0, 1) (got {self.noise_corr})")
        if self.smoothing_window != 0:
            if self.smoothing_window < 3 or self.smoothing_window % 2 == 0 \
                    or self.smoothing_window > self.horizon:
                raise ConfigError("planner.smoothing_window must be 0 (off) or an odd number in "
                                  f"[3, planner.horizon] (got {self.smoothing_window})")
            if not 0 <= self.smoothing_order < self.smoothing_window:
                raise ConfigError("planner.smoothing_order must be in [0, smoothing_window) "
                                  f"(got {self.smoothing_order})")
        all_nonneg("planner.w_du", self.w_du)
        if self.w_energy < 0:
            raise ConfigError(f"planner.w_energy must be >= 0 (got {self.w_energy})")
        in_range("planner.realtime_nice", self.realtime_nice, -20, 19)
        in_range("planner.realtime_fifo", self.realtime_fifo, 0, 99)
        if not 0.0 <= self.anytime_reserve < self.dt:
            raise ConfigError(f"planner.anytime_reserve must be in [0, planner.dt) s "
                              f"(got {self.anytime_reserve})")
        if self.guide_fly_cost < 0:
            raise ConfigError(f"planner.guide_fly_cost must be >= 0 (got {self.guide_fly_cost})")
        if self.guide_clearance < 0:
            raise ConfigError(f"planner.guide_clearance must be >= 0 (got {self.guide_clearance})")
        if not self.guide_ceiling >= self.guide_max_height:
            raise ConfigError(f"planner.guide_ceiling must be >= planner.guide_max_height "
                              f"({self.guide_max_height:g}; got {self.guide_ceiling})")
        if not 1.5 <= self.guide_range <= 100.0:  # 1.5: the guide's first grid (guide.GRID_MARGIN_M)
            raise ConfigError(f"planner.guide_range must be in [1.5, 100] m (got {self.guide_range})")


@dataclass(frozen=True)
class Aux:
    k_xi: Vec3 = (1.0, 1.0, 1.0)
    k_xi_dot: Vec3 = (1.0, 1.0, 1.0)

    def check(self):
        all_nonneg("aux.k_xi", self.k_xi)
        all_nonneg("aux.k_xi_dot", self.k_xi_dot)
