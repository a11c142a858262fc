"""The planner: `Planner.plan(x, t, step)` is one MPPI step (paper Sec. V-A) over the kernels.

select mode -> input space -> aux rollout -> sample around the priors -> roll out and score
-> temperature -> softmax weights -> weighted update -> smooth -> shift (warm start).
The numba kernels (sampling, rollouts, the update) are in kernels.py; this module holds the
planner's memory and its orchestration. Its parts: anytime.py (scoring until a deadline),
contact.py (the contact guard), result.py (PlanResult), transition.py (the attitude law's
transition), warm_start.py (shift, near_yaw); their names stay importable from here.
"""
from __future__ import annotations

import math
import time

import numba
import numpy as np

from .anytime import BLOCK_COST_GAIN, AnytimeScoring  # noqa: F401
from .contact import CONTACT_COOLING, CONTACT_TRIES, ContactGuard  # noqa: F401
from .prior import FLIGHT_SPACE, GROUND_SPACE, aux_rollout
from .guide import make_reference
from ..model.dynamics import FLIGHT, INSTANT_ATTITUDE, predict_step, select_mode, switch_altitude
from ..model.fence import Fence
from ..model.obstacles import cylinders_first, pack_obstacles
from .result import PlanResult
from .smoothing import SequenceSmoother
from .temperature import TEMPERATURE_RULES, choose_temperature, softmax_weights  # noqa: F401
from .kernels import (ANYTIME_MIN_FRACTION, COLLISION_TERM, LANES, MOVER_COLUMNS, N_TERMS, NO_MAP, NO_MAP_GEOM, TERM_NAMES,
                      interleaved_blocks, noise_offsets, noise_pool, sample_inputs, score_samples,
                      weighted_update)
from .packing import (PHYS_E, PHYS_REST_SPEED, REF_XI, W_REVERSE, W_UNKNOWN,
                      W_UNKNOWN_SPEED, pack_disturbance, pack_fence,
                      pack_noise, pack_phys, pack_reference, pack_weights)
from .transition import attitude_transition, expm2  # noqa: F401
from .warm_start import near_yaw, shift


class Planner(AnytimeScoring, ContactGuard):
    """MPPI planner built once from the config; `plan()` then only computes.

    State x (12,) = [xi, eta, xi_dot, eta_dot], t = the reference time (s since the run's start),
    step = the planning-step index (selects the noise; replay passes the logged one).
    threads: numba threads instead of planner.threads (0 = every core; same results either way).
    """

    def __init__(self, cfg, seed: int | None = None, threads: int | None = None):
        p, v = cfg.planner, cfg.vehicle
        self.cfg = cfg
        self.K, self.k_aux, self.T, self.dt = p.K, p.k_aux, p.horizon, p.dt
        self.lam = p.lambda_
        self.seed = p.seed if seed is None else seed
        self.z_switch = v.alpha * switch_altitude(v.d, v.l)
        self.m, self.g = v.m, v.g
        self.obstacles = cylinders_first(pack_obstacles(cfg.scenario.obstacles, v.d, v.l,
                                                        p.obstacle_margin))
        self.map_grid, self.map_geom = NO_MAP, NO_MAP_GEOM   # no sensed map (set_map)
        self.movers = np.zeros((0, MOVER_COLUMNS))            # no tracked movers (set_movers)
        self.set_fence(Fence.from_config(cfg.safety))
        sigma = np.asarray(p.sigma, dtype=float)
        self.std = np.sqrt(sigma)
        self.noise_ground = pack_noise(self.std, p.noise_corr)
        self.noise_flight = pack_noise(np.sqrt(np.asarray(p.sigma_flight, dtype=float)),
                                       p.noise_corr)
        self.noise = self.noise_ground
        # a rebound slower than g dt would touch down again within one step: it rests instead
        self.phys = pack_phys(v, p, self.lam, sigma)
        self.w = pack_weights(p)
        self.reverse_weight = 0.0   # set_forward
        self.temperature = TEMPERATURE_RULES.index(p.temperature)
        self.ess_target = p.ess_target * p.K
        self.lam_bounds = (p.lambda_min, p.lambda_max)
        self.lam_spread = p.lambda_spread
        self.smoother = None
        if p.smoothing_window:
            self.smoother = SequenceSmoother(p.horizon, p.smoothing_window, p.smoothing_order,
                                             history=p.smoothing_window // 2)
        self.k_xi = np.asarray(cfg.aux.k_xi, dtype=float)
        self.k_xi_dot = np.asarray(cfg.aux.k_xi_dot, dtype=float)
        self.thrust = (p.thrust_min, p.thrust_max)
        self.angle_max, self.yaw_step = p.angle_max, p.yaw_step_max
        if p.attitude_model == "second_order":
            self.att = attitude_transition(cfg.attitude.k_eta, cfg.attitude.k_eta_dot, p.dt)
        else:
            self.att = INSTANT_ATTITUDE.copy()
        self._no_disturbance = pack_disturbance()
        self.ft = np.float32 if p.precision == "float32" else np.float64   # the lanes' type
        self.pool = noise_pool(self.seed, p.noise_pool)
        self.span = p.noise_pool - 4 * self.T * LANES
        self.K_pad = -(-self.K // LANES) * LANES
        self._costs = np.empty(self.K_pad)
        self._terms = np.empty((self.K_pad, N_TERMS))
        self.block_order = interleaved_blocks(self.K_pad, self.k_aux)
        self.min_blocks = max(1, int(math.ceil(ANYTIME_MIN_FRACTION * len(self.block_order))))
        self.block_s = 0.0   # measured s per scored block (anytime planning's prediction)
        self.max_blocks = len(self.block_order)   # anytime planning's ceiling (planner.auto_k)
        self.step_timings = []   # warmup(timed_steps): full steps timed on this machine
        self.costs = self._costs[:self.K]
        self.terms = self._terms[:self.K]
        self.weights = np.empty(self.K)
        self.u_aux = np.zeros((self.T, 4))
        self.u_prev = np.zeros((self.T, 4))  # first warm start: no thrust, level (it rests)
        self.u_last = np.zeros(4)             # the planner's last command (rate term)
        n_hist = self.smoother.history if self.smoother else 0
        self.past = np.zeros((n_hist, 4))     # its last commands, oldest first (smoothing)
        threads = p.threads if threads is None else threads
        self.threads = min(threads, numba.config.NUMBA_NUM_THREADS) if threads else \
            numba.config.NUMBA_NUM_THREADS

    # -- the steps of one cycle -------------------------------------------------------------
    def input_space(self, x):
        mode = select_mode(x[2], self.z_switch)
        return mode, (FLIGHT_SPACE if mode == FLIGHT else GROUND_SPACE)

    def limits(self, x, space):
        """Input bounds (4,) lo, hi; a component fixed by the input space has lo = hi = 0."""
        a = self.angle_max
        lo = np.array([self.thrust[0], x[3] - self.yaw_step, -a, -a])
        hi = np.array([self.thrust[1], x[3] + self.yaw_step, a, a])
        if space == FLIGHT_SPACE:
            lo[1] = hi[1] = 0.0
        else:
            lo[3] = hi[3] = 0.0
        return lo, hi

    def set_fence(self, fence: Fence):
        """Plan inside fence (the companion's, tightened by the autopilot's before the run:
        control/fence.py) and fly the scenario's reference built inside it."""
        self.fence = fence
        self.fence_edges, self.fence_bounds = pack_fence(fence)
        sc = self.cfg.scenario
        self.reference = make_reference(sc.start, sc.goal, sc, self.cfg.planner, self.obstacles,
                                        fence=fence)

    def _sensed_geom(self):
        """The kernels' grid_geom: the map's corner and voxel size, then the movers' rows."""
        if not len(self.movers):
            return self.map_geom
        return np.concatenate([self.map_geom, self.movers.ravel()])

    def set_map(self, grid, origin, resolution):
        """Plan around the sensed map from the next plan() on (model.occupancy's `flags`, uint8
        (nx, ny, nz): blocked and unknown cells; its world corner and voxel size; kept by
        reference: the map updates it in place between plans); set_map(None, ...) plans
        without one."""
        if grid is None:
            self.map_grid, self.map_geom = NO_MAP, NO_MAP_GEOM
            return
        self.map_grid = grid
        self.map_geom = np.array([*np.asarray(origin, dtype=float), float(resolution)])

    def set_unknown(self, weight: float, speed: float):
        """Slow down in the map's unknown space (sensing on): a step in a cell neither seen free
        nor occupied at a speed v above `speed` (m/s) costs weight (v - speed)^2
        (kernels.unknown_cost). weight 0: nothing (the default)."""
        if not (weight >= 0 and speed >= 0):
            raise ValueError(f"unknown weight and speed must be >= 0 (got {weight}, {speed})")
        self.w[W_UNKNOWN], self.w[W_UNKNOWN_SPEED] = float(weight), float(speed)

    def set_forward(self, reverse_weight: float):
        """Drive where a forward sensor looks (sensing on): on the ground a step driven backwards
        at v costs reverse_weight v^2 (kernels.reverse_cost), and the prior turns toward a demand
        behind instead of reversing (prior.aux_input). 0: neither (the default)."""
        if not reverse_weight >= 0:
            raise ValueError(f"reverse weight must be >= 0 (got {reverse_weight})")
        self.reverse_weight = float(reverse_weight)

    def set_movers(self, rows):
        """Plan around tracked movers from the next plan() on: rows (M, MOVER_COLUMNS) [x, y at
        the plan's start, vx, vy, radius with the vehicle's inflation] (model/tracks.py); each
        is a vertical column moving at constant velocity over the horizon."""
        self.movers = np.asarray(rows, dtype=float).reshape(-1, MOVER_COLUMNS)

    def set_reference(self, reference):
        """Fly to another reference from the next plan() on (a goal given at run time); it needs
        only sample(t) -> (len(t), 6) [xi_d, xi_dot_d]. The warm start is kept."""
        self.reference = reference

    def horizon_reference(self, t):
        """(T+1, 7): [xi_d, xi_dot_d] at the horizon's steps and 1 where xi_d is on the ground."""
        return pack_reference(self.reference.sample(t + self.dt * np.arange(self.T + 1)))

    def plan(self, x, t, step: int, deadline: float | None = None,
             blocks: int | None = None, disturbance=None) -> PlanResult:
        """One planning step. Anytime planning: with `deadline` (a time.perf_counter() value) the
        sample blocks are scored in `block_order`, ANYTIME_CHUNK at a time, until the deadline
        (at least min_blocks); with `blocks` exactly that many (replay). By default all K.
        stats["blocks_used"] and stats["samples_used"] say how many were used.
        disturbance: (N_DIST,) the external acceleration the model adds (pack_disturbance; the
        companion's estimate, control/disturbance.py), None for none."""
        t0 = time.perf_counter()
        numba.set_num_threads(self.threads)  # per calling thread; the result does not depend on it
        x = np.asarray(x, dtype=float).copy()
        mode, space = self.input_space(x)
        if mode == 0:  # O-Ground: the state lies on the constraint manifold
            x[2] = 0.0
            x[8] = max(x[8], 0.0)
        lo, hi = self.limits(x, space)
        ref = self.horizon_reference(t)
        # the flight noise where the vehicle flies, or the reference already does (the samples
        # that take off from rest toward a goal in the air are hovering ones)
        airborne = space == FLIGHT_SPACE or ref[0, REF_XI + 2] > self.z_switch
        self.noise = self.noise_flight if airborne else self.noise_ground
        dist = self._no_disturbance if disturbance is None else np.asarray(disturbance, dtype=float)
        u_prev = np.clip(near_yaw(self.u_prev, x[3]), lo, hi)
        u_last = near_yaw(self.u_last, x[3])
        forward = space == GROUND_SPACE and self.reverse_weight > 0
        self.w[W_REVERSE] = self.reverse_weight if forward else 0.0
        aux_rollout(x, ref, self.k_xi, self.k_xi_dot, space, self.att, self.m, self.g,
                    self.phys[PHYS_E], self.dt, self.phys[PHYS_REST_SPEED], lo, hi, self.u_aux,
                    dist, forward)
        offsets = noise_offsets(self.seed, step, self.K_pad, self.span)
        args = (x, self.u_aux, u_prev, self.k_aux, self.pool, offsets, self.noise, u_last, lo, hi,
                ref, self.w, self.obstacles, self.map_grid, self._sensed_geom(), self.fence_edges,
                self.fence_bounds, self.phys, self.att, dist, self._costs, self._terms)
        n_blocks = len(self.block_order) if blocks is None else int(blocks)
        t_score = time.perf_counter()
        if deadline is None or blocks is not None:
            score_samples(*args, self.block_order[:n_blocks], self.ft)
        else:
            n_blocks = self._score_until(args, deadline)
        t_scored = time.perf_counter()
        used = self._used_samples(n_blocks)
        costs = self.costs if used is None else self.costs[used]
        lam = choose_temperature(costs, self.temperature, self.lam, self.ess_target * len(costs)
                                 / self.K, self.lam_spread, *self.lam_bounds)
        cmin = self._weigh(costs, used, lam)
        u_star = np.empty((self.T, 4))
        weighted_update(self.weights, self.u_aux, u_prev, self.k_aux, self.pool, offsets,
                        self.noise, lo, hi, u_star, self.ft)
        self._drawn = (u_prev, offsets, lo, hi)
        u_star, traj, lam, cooled = self._keep_contact(x, costs, used, lam, u_star, dist, lo, hi)
        self.u_prev = shift(u_star)
        self.u_last = u_star[0].copy()
        if len(self.past):
            self.past = np.concatenate([self.past[1:], u_star[:1]])
        terms = self.terms if used is None else self.terms[used]
        best_row = terms[int(np.argmin(costs))]
        stats = {
            "min_cost": float(cmin),
            "mean_cost": float(costs.mean()),
            "ess": float(1.0 / np.sum(self.weights ** 2)),
            "lambda": float(lam),
            "contact_cooled": cooled,
            "blocks_used": n_blocks,
            "samples_used": len(costs),
            "collide_frac": float(np.mean(terms[:, COLLISION_TERM] > 0.0)),
            "aux_weight": float(self.weights[:self.k_aux].sum()),
            "cost_terms": {n: float(best_row[i]) for i, n in enumerate(TERM_NAMES)},
            "plan_ms": 1e3 * (time.perf_counter() - t0),
            # where the step's time went: before scoring, scoring, after it (update, smoothing,
            # the prediction, these figures): the loop's budget reserves the last
            "prep_ms": 1e3 * (t_score - t0),
            "score_ms": 1e3 * (t_scored - t_score),
        }
        stats["after_ms"] = stats["plan_ms"] - stats["prep_ms"] - stats["score_ms"]
        return PlanResult(u_star[0].copy(), mode, space, u_star, traj, stats)

    def _weigh(self, costs, used, lam) -> float:
        """self.weights: the softmax of the scored samples' costs at lam (used: their indices,
        None for all); the samples not scored get weight 0 exactly (the update skips them).
        Returns the least cost."""
        if used is None:
            return softmax_weights(self.costs, lam, self.weights)
        w_used = np.empty(len(costs))
        cmin = softmax_weights(costs, lam, w_used)
        self.weights[:] = 0.0
        self.weights[used] = w_used
        return cmin

    def scored_inputs(self) -> np.ndarray:
        """(K, T, 4): every sample's inputs in the last plan(), drawn again (tests, analysis)."""
        u_prev, offsets, lo, hi = self._drawn
        out = np.empty((self.K, self.T, 4))
        for k in range(self.K):
            sample_inputs(self.u_aux, u_prev, self.k_aux, self.pool, offsets, self.noise, lo, hi,
                          k, out[k], self.ft)
        return out

    def _memory(self):
        return self.u_prev.copy(), self.u_last.copy(), self.past.copy()

    def warmup(self, timed_steps: int = 0):
        """Compile (or load from numba's cache) every kernel with one throwaway step in each
        input space, then time `timed_steps` more full steps: self.step_timings, [(s scoring,
        s the rest)] (control/budget.py's calibration). The warm start is restored, so the first
        real step is unaffected."""
        saved = self._memory()
        x = np.zeros(12)
        timings = []
        for i in range(2 + timed_steps):
            x[2] = float(i % 2)   # both input spaces
            t0 = time.perf_counter()
            s = self.plan(x, 0.0, i).stats
            score = 1e-3 * s["score_ms"]
            timings.append((score, time.perf_counter() - t0 - score))
        self.step_timings = timings[2:]
        self.u_prev, self.u_last, self.past = saved
        # the companion's one-step predictions (the disturbance estimate's without an external
        # term, the latency prediction's with one) compile here, not in a run's first cycles: a
        # compile there outlasts the vehicle's setpoint timeout on a slow machine
        v, a = self.cfg.vehicle, self.cfg.attitude
        att = attitude_transition(a.k_eta, a.k_eta_dot, self.cfg.planner.dt)
        # (callers pass dist = None, never omit it: to numba an omitted argument is another
        # signature, which a cold cache would compile mid-run)
        for dist in (None, self._no_disturbance):
            predict_step(np.zeros(12), np.zeros(4), att, v.m, v.g, v.e, self.cfg.planner.dt,
                         v.g * self.cfg.planner.dt, np.empty(12), dist)

    def reset_warm_start(self):
        """Forget the plans so far (the companion takes the vehicle back from a pilot): the next
        step starts from the same memory as a new planner's first step."""
        self.u_prev = np.zeros((self.T, 4))
        self.u_last = np.zeros(4)
        self.past = np.zeros_like(self.past)

    def warm_start_crc(self) -> int:
        """A checksum of the planner's memory (warm start, last commands), logged so a replay can
        tell where it diverged."""
        import zlib
        memory = np.concatenate([self.u_prev.ravel(), self.u_last, self.past.ravel()])
        return zlib.crc32(np.ascontiguousarray(memory).tobytes())
