"""The planner against first principles (cost and weight math, the prediction model F, the
auxiliary controller, input-space switching, the NumPy oracle, determinism, the closed loop)."""
import dataclasses
import hashlib
import math
import os
import subprocess
import sys

import numba
import numpy as np
import pytest

from twdrone_mav.planner.prior import FLIGHT_SPACE, GROUND_SPACE, aux_input, aux_rollout
from twdrone_mav.tools.harness import run_closed_loop
from twdrone_mav.model.dynamics import (FLIGHT, GROUND_TOLERANCE, INSTANT_ATTITUDE, N_GROUND,
                                        O_GROUND, angle_trig, predict_step, sincos_small)
from twdrone_mav.planner.kernels import (COLLISION_TERM, LANES, N_TERMS, N_WEIGHTS, NO_MAP, NO_MAP_GEOM, noise_offsets,
                                         rollout_cost, sample_noise, sample_inputs, score_samples)
from twdrone_mav.planner.temperature import softmax_weights
from twdrone_mav.planner.planner import Planner, attitude_transition, expm2, shift
from twdrone_mav.model.obstacles import inflation, pack_obstacles
from twdrone_mav.model.occupancy_kernels import FLAG_UNKNOWN
from twdrone_mav.model.fence import Fence
from twdrone_mav.planner.packing import (PHYS_E, PHYS_REST_SPEED, pack_fence, pack_noise, pack_phys,
                                         pack_reference, pack_weights)
from twdrone_mav.settings import Obstacle

from test_planner_oracle import plan_against_the_oracle

M, G, E, DT = 0.938, 9.81, 0.1, 0.02
REST = G * DT
Z_SWITCH = 1.5 * (math.hypot(0.14, 0.175) - 0.14)  # alpha xi_z,sw of the paper (0.1261 m)


def state(**kw):
    idx = {"x": 0, "y": 1, "z": 2, "psi": 3, "theta": 4, "phi": 5, "vx": 6, "vy": 7, "vz": 8,
           "psi_dot": 9, "theta_dot": 10, "phi_dot": 11}
    x = np.zeros(12)
    for k, v in kw.items():
        x[idx[k]] = v
    return x


def step(x, u, att=INSTANT_ATTITUDE):
    out = np.empty(12)
    predict_step(x, np.asarray(u, dtype=float), att, M, G, E, DT, REST, out)
    return out


def with_planner(cfg, **changes):
    return cfg.replace(planner=dataclasses.replace(cfg.planner, **changes))


# -- 1. softmax weights -----------------------------------------------------------------------

def test_softmax_weights_hand_computed():
    w = np.empty(3)
    cmin = softmax_weights(np.array([0.0, 10.0, 20.0]), 10.0, w)
    expect = np.exp([0.0, -1.0, -2.0])
    np.testing.assert_allclose(w, expect / expect.sum(), rtol=1e-15)
    assert cmin == 0.0
    # shifting every cost by a constant (1e6: every sample collides) changes no weight
    w2 = np.empty(3)
    assert softmax_weights(np.array([1e6, 1e6 + 10.0, 1e6 + 20.0]), 10.0, w2) == 1e6
    np.testing.assert_allclose(w2, w, rtol=1e-12)


@pytest.mark.parametrize("costs", [
    np.random.default_rng(1).uniform(1e6, 1e8, 1500),   # all samples collide
    np.full(1500, 1e8),                                  # huge, equal
    np.full(7, 1e300),                                   # exp(-S/lambda) alone would underflow
    np.array([3e8, 1e6, 5e7, 1e6 + 1e-3]),
])
def test_softmax_weights_finite_when_all_collide(costs):
    w = np.empty(len(costs))
    softmax_weights(costs, 10.0, w)
    assert np.all(np.isfinite(w)) and not np.any(np.isnan(w))
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    ess = 1.0 / np.sum(w ** 2)
    assert 1.0 - 1e-12 <= ess <= len(costs) + 1e-9
    assert w[np.argmin(costs)] == w.max()
    if np.all(costs == costs[0]):
        np.testing.assert_allclose(w, 1.0 / len(costs), rtol=1e-14)


# -- 2. cost terms on a hand-computed case ----------------------------------------------------

T_SMALL = 6
W_XI, W_XI_DOT = [2.0, 3.0, 5.0], [7.0, 11.0, 13.0]
W_TERM, W_DTERM = [17.0, 19.0, 23.0], [29.0, 31.0, 37.0]
W_U, W_OBS = [0.5, 41.0, 43.0, 47.0], 1e6
LAM, SIGMA = 10.0, np.array([2.25, 0.03, 0.03, 0.03])
CTL = LAM / (2 * SIGMA)


def score(x0, u_aux, u_prev, k_aux, obstacles, att=INSTANT_ATTITUDE, w_energy=0.0,
          w_du=(0.0, 0.0, 0.0, 0.0), u_last=np.zeros(4), drive=1.0, fence=Fence(), dist=np.zeros(5),
          grid=NO_MAP, grid_geom=NO_MAP_GEOM, w_reverse=0.0, w_unknown=0.0, v_unknown=0.0):
    """score_samples with no noise (std = 0) for one block of LANES samples; ref fixed at (1, 0, 0).
    fence: a model.fence.Fence (default none); grid, grid_geom: a sensed map (default none)."""
    edges, bounds = pack_fence(fence)
    T = len(u_aux)
    ref = np.zeros((T + 1, 7))
    ref[:, 0] = 1.0
    ref[:, 6] = drive   # 1: the reference drives, the energy term applies
    w = np.array([*W_XI, *W_XI_DOT, *W_TERM, *W_DTERM, *W_U, W_OBS, w_energy, *w_du, w_reverse,
                  w_unknown, v_unknown])
    assert len(w) == N_WEIGHTS
    phys = np.array([M, G, E, DT, REST, *CTL, 1.0 / (M * G)])
    lo = np.array([0.0, -1.0, -0.6, 0.0])
    hi = np.array([2 * M * G, 1.0, 0.6, 0.0])
    pool = np.random.default_rng(0).standard_normal(4 * T * LANES + LANES).astype(np.float32)
    offsets = np.arange(LANES, dtype=np.int64)   # one block at the pool's start
    costs, terms = np.empty(LANES), np.empty((LANES, N_TERMS))
    noise = np.array([0.0, 0.0, 0.0, 0.0, 0.9, math.sqrt(1 - 0.81)])   # std = 0: no noise
    score_samples(x0, u_aux, u_prev, k_aux, pool, offsets, noise, u_last, lo, hi, ref, w, obstacles,
                  grid, grid_geom, edges, bounds, phys, att, dist, costs, terms,
                  np.zeros(1, dtype=np.int64))
    drawn = np.empty((LANES, T, 4))
    for k in range(LANES):
        sample_inputs(u_aux, u_prev, k_aux, pool, offsets, noise, lo, hi, k, drawn[k])
    np.testing.assert_array_equal(drawn[:k_aux], np.broadcast_to(np.clip(u_aux, lo, hi),
                                                                 (k_aux, T, 4)))
    # the scalar rollout (predict_trajectory's model) gives the same terms for each prior
    for k, prior in ((0, u_aux), (LANES - 1, u_prev)):
        t1 = np.empty(N_TERMS)
        c1 = rollout_cost(x0, prior, np.zeros((T, 4)), u_last, lo, hi, ref, w, obstacles, grid,
                          grid_geom, edges, bounds, phys, att, dist, t1, np.zeros((0, 3)))
        np.testing.assert_allclose(t1, terms[k], rtol=1e-12, atol=1e-12)
        assert c1 == pytest.approx(costs[k], rel=1e-12)
    return costs, terms


def test_cost_terms_at_rest_and_with_constant_thrust():
    T, f = T_SMALL, 4.0  # f < m g: the drone stays on the ground
    x0 = state()
    zero = np.zeros((T, 4))
    thrust = np.zeros((T, 4))
    thrust[:, 0] = f
    k_aux = 5  # samples 0..4 around u_aux (zero), 5..15 around u_prev (thrust)
    costs, terms = score(x0, zero, thrust, k_aux, np.zeros((0, 9)))
    at_rest = [T * W_XI[0] * 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, W_TERM[0] * 1.0]
    pushed = [T * W_XI[0], 0.0, T * W_U[0] * f * f, T * LAM / (2 * SIGMA[0]) * f * f, 0.0, 0.0,
              0.0, W_TERM[0]]
    for k in range(LANES):
        expect = at_rest if k < k_aux else pushed
        np.testing.assert_allclose(terms[k], expect, rtol=1e-14)
        assert costs[k] == pytest.approx(sum(expect), rel=1e-14)


def test_where_the_reference_flies_the_thrust_costs_from_hover():
    """Reference in the air (drive 0): the input and control terms measure the thrust from m g,
    so hovering under a flying reference costs no thrust effort, and f costs (f - m g)^2."""
    T, f = T_SMALL, 4.0     # f < m g: it stays on the ground
    thrust = np.zeros((T, 4))
    thrust[:, 0] = f
    costs, terms = score(state(), np.zeros((T, 4)), thrust, 5, np.zeros((0, 9)), drive=0.0)
    hover = M * G
    rest = [T * W_XI[0], 0.0, T * W_U[0] * hover ** 2, T * CTL[0] * hover ** 2, 0.0, 0.0, 0.0,
            W_TERM[0]]
    pushed = [T * W_XI[0], 0.0, T * W_U[0] * (f - hover) ** 2, T * CTL[0] * (f - hover) ** 2,
              0.0, 0.0, 0.0, W_TERM[0]]
    for k in range(LANES):
        np.testing.assert_allclose(terms[k], rest if k < 5 else pushed, rtol=1e-12)


def test_collision_term_counts_every_running_step():
    T = T_SMALL
    obstacles = pack_obstacles([Obstacle(center=(0.0, 0.0, 0.0), axis=(0, 0, 1), radius=0.05)],
                               0.28, 0.35)
    costs, terms = score(state(), np.zeros((T, 4)), np.zeros((T, 4)), 16, obstacles)
    np.testing.assert_allclose(terms[:, COLLISION_TERM], T * W_OBS, rtol=0)
    np.testing.assert_allclose(costs, T * W_OBS + T * W_XI[0] + W_TERM[0], rtol=1e-15)
    # just outside the inflated cylinder: no collision
    clear = 0.05 + inflation(0.28, 0.35) + 1e-6
    costs, terms = score(state(y=clear), np.zeros((T, 4)), np.zeros((T, 4)), 16, obstacles)
    assert np.all(terms[:, COLLISION_TERM] == 0.0)


@pytest.mark.parametrize("psi, vx, vy, backwards", [
    (0.0, -0.5, 0.0, 0.5), (0.0, 0.5, 0.0, 0.0), (0.9, -0.5 * math.cos(0.9), -0.5 * math.sin(0.9), 0.5),
    (-0.9, 0.5 * math.cos(0.9), -0.5 * math.sin(0.9), 0.0)])
def test_driving_backwards_costs_w_reverse_times_its_speed_squared(psi, vx, vy, backwards):
    """On the ground with no thrust and level, the vehicle rolls on at constant velocity: each
    running step's velocity term is w_xi_dot vx^2 plus w_reverse (the speed backwards along the
    heading)^2, in both kernels (score() checks they agree); forwards it adds nothing."""
    T, w_rev = T_SMALL, 100.0
    x0 = state(psi=psi, vx=vx, vy=vy)
    u = np.zeros((T, 4))
    u[:, 1] = psi                 # hold the heading
    _, terms = score(x0, u, u, 16, np.zeros((0, 9)), w_reverse=w_rev)
    _, plain = score(x0, u, u, 16, np.zeros((0, 9)))
    extra = terms[:, 1] - plain[:, 1]
    np.testing.assert_allclose(extra, T * w_rev * backwards ** 2, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.delete(terms, 1, axis=1), np.delete(plain, 1, axis=1), rtol=0)


@pytest.mark.parametrize("vx, vy, unseen", [(0.9, 0.0, True), (0.3, -0.4, True), (0.3, 0.0, True),
                                             (0.9, 0.0, False)])
def test_speed_in_unseen_space_costs_w_unknown_times_its_excess_squared(vx, vy, unseen):
    """On the ground with no thrust the vehicle rolls on at constant velocity v: each running
    step in a cell of the sensed map flagged unknown adds w_unknown max(|v| - v_unknown, 0)^2 to
    the velocity term, in both kernels (score() checks they agree); at or below v_unknown, or in
    a cell seen free, nothing; and no other term changes."""
    T, w_unk, v_unk = T_SMALL, 300.0, 0.4
    grid = np.zeros((40, 40, 4), dtype=np.uint8)          # seen free everywhere ...
    geom = np.array([-2.0, -2.0, -0.2, 0.1])
    if unseen:
        grid[:] = FLAG_UNKNOWN                              # ... or nowhere
    x0 = state(vx=vx, vy=vy)
    u = np.zeros((T, 4))
    _, terms = score(x0, u, u, 16, np.zeros((0, 9)), grid=grid, grid_geom=geom, w_unknown=w_unk,
                     v_unknown=v_unk)
    _, plain = score(x0, u, u, 16, np.zeros((0, 9)), grid=grid, grid_geom=geom)
    speed = math.hypot(vx, vy)
    expect = T * w_unk * max(speed - v_unk, 0.0) ** 2 if unseen else 0.0
    np.testing.assert_allclose(terms[:, 1] - plain[:, 1], expect, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.delete(terms, 1, axis=1), np.delete(plain, 1, axis=1), rtol=0)
    assert np.all(terms[:, COLLISION_TERM] == 0.0)        # unknown is not blocked


def test_a_blocked_cell_of_the_sensed_map_costs_as_an_obstacle_does():
    """The sensed map (issue 32): a state in a blocked voxel counts the collision term at every
    running step, as one inside an obstacle does, in both kernels (score() checks they agree);
    the next voxel over, and any map without that cell blocked, counts nothing."""
    T = T_SMALL
    none = pack_obstacles([], 0.28, 0.35)
    grid = np.zeros((10, 10, 10), dtype=np.uint8)
    geom = np.array([-0.5, -0.5, -0.5, 0.1])   # voxel (i, j, k) spans origin + [i, i + 1) * 0.1
    grid[5, 5, 5] = 1                          # holds (0, 0, 0): [0, 0.1)^3
    costs, terms = score(state(), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid=grid,
                         grid_geom=geom)
    np.testing.assert_allclose(terms[:, COLLISION_TERM], T * W_OBS, rtol=0)
    costs, terms = score(state(x=0.1001), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid=grid,
                         grid_geom=geom)
    assert np.all(terms[:, COLLISION_TERM] == 0.0)
    costs, terms = score(state(x=-0.0001), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid=grid,
                         grid_geom=geom)
    assert np.all(terms[:, COLLISION_TERM] == 0.0)
    costs, terms = score(state(x=6.0), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid=grid,
                         grid_geom=geom)   # outside the window: not blocked
    assert np.all(terms[:, COLLISION_TERM] == 0.0)


def test_above_the_sensed_maps_top_every_step_costs_as_an_obstacle_does():
    """The map's window never moves vertically (model/occupancy.py), so what lies above its top
    no sensor has mapped: a state there counts the collision term at every running step, in
    both kernels (score() checks they agree), beside the window too (the top is a ceiling); the
    same state under the top of a taller window, inside or beside it, counts nothing (unknown
    beside it, as before)."""
    T = T_SMALL
    none = pack_obstacles([], 0.28, 0.35)
    low = np.zeros((10, 10, 4), dtype=np.uint8)     # z from -0.5 to its top at -0.1: under z 0
    geom = np.array([-0.5, -0.5, -0.5, 0.1])
    _, terms = score(state(), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid=low, grid_geom=geom)
    np.testing.assert_allclose(terms[:, COLLISION_TERM], T * W_OBS, rtol=0)
    tall = np.zeros((10, 10, 10), dtype=np.uint8)   # its top at 0.5
    _, terms = score(state(), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid=tall, grid_geom=geom)
    assert np.all(terms[:, COLLISION_TERM] == 0.0)
    _, terms = score(state(x=6.0), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid=tall,
                     grid_geom=geom)                # beside it, under its top: unknown, not blocked
    assert np.all(terms[:, COLLISION_TERM] == 0.0)
    _, terms = score(state(x=6.0), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid=low,
                     grid_geom=geom)                # above the top is a ceiling beside it too
    np.testing.assert_allclose(terms[:, COLLISION_TERM], T * W_OBS, rtol=0)


def test_a_tracked_mover_costs_where_it_will_be_not_where_it_is():
    """A tracked mover (issue 32: grid_geom's rows after the map's) is a column moving at
    constant velocity: the collision term counts exactly the steps j whose time j dt puts it
    within its radius of the state (here at rest at the origin), in both kernels; one walking
    away, or the same one with no velocity where it stands now, counts nothing."""
    T = 40
    none = pack_obstacles([], 0.28, 0.35)
    x0, r = -0.35, 0.3
    toward = np.array([*NO_MAP_GEOM, x0, 0.0, 1.0, 0.0, r])   # at x -0.35 walking +x at 1 m/s
    costs, terms = score(state(), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid_geom=toward)
    steps = sum(1 for j in range(T) if (x0 + 1.0 * j * DT) ** 2 < r * r)
    assert 0 < steps < T
    np.testing.assert_allclose(terms[:, COLLISION_TERM], steps * W_OBS, rtol=0)
    away = toward.copy()
    away[6] = -1.0
    costs, terms = score(state(), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid_geom=away)
    assert np.all(terms[:, COLLISION_TERM] == 0.0)
    standing = toward.copy()
    standing[6] = 0.0
    costs, terms = score(state(), np.zeros((T, 4)), np.zeros((T, 4)), 16, none, grid_geom=standing)
    assert np.all(terms[:, COLLISION_TERM] == 0.0)


def test_cost_terms_driving_forward_by_hand():
    """Pitch theta and thrust f on the ground along heading psi: forward Euler by hand."""
    T, f, th, psi = T_SMALL, 4.0, 0.3, 0.5
    x0 = state(psi=psi, theta=th)
    u = np.tile([f, psi, th, 0.0], (T, 1))
    costs, terms = score(x0, u, u, 16, np.zeros((0, 9)))
    a = f * math.sin(th) / M
    h = np.array([math.cos(psi), math.sin(psi)])
    track = vel = 0.0
    for j in range(T):
        p = a * DT * DT * j * (j - 1) / 2 * h
        v = a * DT * j * h
        track += W_XI[0] * (p[0] - 1) ** 2 + W_XI[1] * p[1] ** 2
        vel += W_XI_DOT[0] * v[0] ** 2 + W_XI_DOT[1] * v[1] ** 2
    p, v = a * DT * DT * T * (T - 1) / 2 * h, a * DT * T * h
    term = W_TERM[0] * (p[0] - 1) ** 2 + W_TERM[1] * p[1] ** 2 + W_DTERM[0] * v[0] ** 2 + W_DTERM[1] * v[1] ** 2
    inp = T * (W_U[0] * f * f + W_U[1] * psi * psi + W_U[2] * th * th)
    ctl = T * (CTL[0] * f * f + CTL[1] * psi * psi + CTL[2] * th * th)
    np.testing.assert_allclose(terms, np.tile([track, vel, inp, ctl, 0.0, 0.0, 0.0, term],
                                              (LANES, 1)), rtol=1e-11)


def test_energy_and_rate_terms_by_hand():
    """Energy w_e (f / m g)^1.5 per step (hover = w_e); rate sum w_du (u_j - u_{j-1})^2 from the
    last command: a thrust ramp 0, 1, 2 ... N after a last command of 3 N."""
    T, w_e, w_du = T_SMALL, 1000.0, (2.0, 3.0, 5.0, 7.0)
    u = np.zeros((T, 4))
    u[:, 0] = np.arange(T, dtype=float)       # f = 0 .. 5 N, all below m g: stays on the ground
    u[:, 2] = 0.1 * np.arange(T) ** 2         # pitch 0, 0.1, 0.4 ... clipped at 0.6
    last = np.array([3.0, 0.2, 0.0, 0.0])
    costs, terms = score(state(), u, u, 16, np.zeros((0, 9)), w_energy=w_e, w_du=w_du,
                         u_last=last)
    f = u[:, 0]
    energy = w_e * np.sum((f / (M * G)) ** 1.5)
    th = np.minimum(u[:, 2], 0.6)
    seq = np.column_stack([f, np.zeros(T), th, np.zeros(T)])
    d = np.diff(np.vstack([last, seq]), axis=0)
    rate = float(np.sum(d ** 2 @ np.array(w_du)))
    np.testing.assert_allclose(terms[:, 4], energy, rtol=1e-12)
    np.testing.assert_allclose(terms[:, 5], rate, rtol=1e-12)
    assert energy == pytest.approx(w_e * sum((k / (M * G)) ** 1.5 for k in range(T)))
    # where the reference flies (the guide's climb) the flight's energy is not charged
    _, flying = score(state(), u, u, 16, np.zeros((0, 9)), w_energy=w_e, w_du=w_du, u_last=last,
                      drive=0.0)
    assert np.all(flying[:, 4] == 0.0)
    np.testing.assert_allclose(flying[:, 5], rate, rtol=1e-12)


# -- 3. the prediction model F against physics ------------------------------------------------

def test_ground_drive_is_exact_euler_and_stays_down():
    f, th, psi = 6.0, 0.4, -0.8
    assert f * math.cos(th) < M * G
    x = state(psi=psi, theta=th)
    u = [f, psi, th, 0.0]
    a = f * math.sin(th) / M
    h = np.array([math.cos(psi), math.sin(psi)])
    for n in range(1, 80):
        x = step(x, u)
        assert x[2] == 0.0 and x[8] == 0.0
        np.testing.assert_allclose(x[6:8], n * a * DT * h, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(x[0:2], a * DT * DT * n * (n - 1) / 2 * h, rtol=1e-12, atol=1e-15)


def test_ground_yaw_rate_turns_the_velocity():
    """The A_xi-dot term: yaw rate w at speed v gives the centripetal dv = w v dt along n."""
    v, w = 0.8, 1.5
    x = state(vx=v, psi_dot=w)
    x1 = step(x, [0.0, 0.0, 0.0, 0.0])
    assert x1[6] == pytest.approx(v, abs=1e-15)
    assert x1[7] == pytest.approx(w * v * DT, rel=1e-12)
    assert x1[2] == 0.0 and x1[8] == 0.0


def test_lift_off_when_vertical_thrust_exceeds_weight():
    th = 0.3
    below = M * G / math.cos(th) * 0.999
    x = state(theta=th)
    for _ in range(20):
        x = step(x, [below, 0.0, th, 0.0])
        assert x[2] == 0.0 and x[8] == 0.0
    f = M * G / math.cos(th) * 1.2
    x = step(state(theta=th), [f, 0.0, th, 0.0])
    az = f * math.cos(th) / M - G
    assert x[2] == 0.0 and x[8] == pytest.approx(az * DT, rel=1e-12)
    x = step(x, [f, 0.0, th, 0.0])
    assert x[2] == pytest.approx(az * DT * DT, rel=1e-12)
    assert x[8] == pytest.approx(2 * az * DT, rel=1e-12)


def test_free_fall_is_forward_euler():
    z0 = 1.0
    x = state(z=z0)
    n = 0
    while x[2] + x[8] * DT > 0.0:
        x = step(x, [0.0, 0.0, 0.0, 0.0])
        n += 1
        assert x[2] == pytest.approx(z0 - G * DT * DT * n * (n - 1) / 2, abs=1e-12)
        assert x[8] == pytest.approx(-G * DT * n, rel=1e-12)
    assert n == max(k for k in range(100) if z0 - G * DT * DT * k * (k - 1) / 2 > 0)


@pytest.mark.parametrize("vz, bounce", [(-3.0, 0.3), (-1.0, 0.0)])  # 0.1 < g dt: rests
def test_touchdown_lands_at_zero_removes_lateral_and_bounces(vz, bounce):
    psi, z = 0.7, 0.01
    h = np.array([math.cos(psi), math.sin(psi), 0.0])
    n = np.array([-math.sin(psi), math.cos(psi), 0.0])
    v = 0.6 * h + 0.4 * n + [0.0, 0.0, vz]
    x = state(x=0.2, y=-0.1, z=z, psi=psi, theta=0.1, phi=0.25, vx=v[0], vy=v[1], vz=v[2],
              phi_dot=2.0)
    u = [5.0, psi + 0.05, 0.2, 0.3]
    x1 = step(x, u)
    hc = -z / vz
    assert x1[2] == 0.0
    np.testing.assert_allclose(x1[0:2], [0.2 + v[0] * hc, -0.1 + v[1] * hc], rtol=1e-14)
    assert x1[6:9] @ n == pytest.approx(0.0, abs=1e-12)
    assert x1[6:9] @ h == pytest.approx(0.6, rel=1e-12)
    assert x1[8] == pytest.approx(bounce, abs=1e-15)
    assert x1[5] == 0.0 and x1[11] == 0.0          # roll and roll rate vanish (T3)
    assert x1[3] == u[1] and x1[4] == u[2]
    assert x1[9] == pytest.approx(0.05 / hc, rel=1e-12)   # (eta_d - eta) / dt_bar
    assert x1[10] == pytest.approx(0.1 / hc, rel=1e-12)


def analytic_pd(k, kd, e0, v0, t):
    """e(t), e_dot(t) of e_dd = -k e - kd e_dot (complex roots allowed)."""
    disc = kd * kd - 4 * k
    if disc == 0:
        r = -kd / 2
        c = v0 - r * e0
        return (e0 + c * t) * math.exp(r * t), (c + r * (e0 + c * t)) * math.exp(r * t)
    sq = np.sqrt(complex(disc))
    r1, r2 = (-kd + sq) / 2, (-kd - sq) / 2
    a, b = (r2 * e0 - v0) / (r2 - r1), -(r1 * e0 - v0) / (r2 - r1)
    e = a * np.exp(r1 * t) + b * np.exp(r2 * t)
    ed = a * r1 * np.exp(r1 * t) + b * r2 * np.exp(r2 * t)
    return e.real, ed.real


def test_second_order_attitude_matches_analytic_response():
    k, kd = [400.0, 20.0, 100.0], [40.0, 10.0, 4.0]  # critically, over- and under-damped
    att = attitude_transition(k, kd, DT)
    eta0, rate0 = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.0, -1.0])
    eta_d = np.array([0.4, 0.25, -0.2])
    x = state(z=50.0, psi=eta0[0], theta=eta0[1], phi=eta0[2], psi_dot=rate0[0],
              theta_dot=rate0[1], phi_dot=rate0[2])
    for n in range(1, 61):
        x = step(x, [M * G, *eta_d], att)
        for i in range(3):
            e, ed = analytic_pd(k[i], kd[i], eta0[i] - eta_d[i], rate0[i], n * DT)
            assert x[3 + i] == pytest.approx(eta_d[i] + e, abs=1e-12)
            assert x[9 + i] == pytest.approx(ed, abs=1e-11)


def test_expm2_against_closed_forms():
    for wt in (0.3, 2.0, 40.0):
        c, s = math.cos(wt), math.sin(wt)
        np.testing.assert_allclose(expm2(np.array([[0.0, -wt], [wt, 0.0]])), [[c, -s], [s, c]],
                                   atol=1e-12)
    for kd, t in ((40.0, 0.02), (10.0, 0.5), (4.0, 3.0)):
        k, r = kd * kd / 4, -kd / 2   # double root r: expm = e^{rt} (I + (A - rI) t)
        got = expm2(np.array([[0.0, 1.0], [-k, -kd]]) * t)
        expect = math.exp(r * t) * np.array([[1 - r * t, t], [-r * r * t, 1 + r * t]])
        np.testing.assert_allclose(got, expect, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(expm2(np.zeros((2, 2))), np.eye(2))


# -- 4. series trig ---------------------------------------------------------------------------

def test_sincos_small_and_angle_trig_accuracy():
    worst = 0.0
    for a in np.linspace(-math.pi / 2, math.pi / 2, 4001):
        s, c = sincos_small(a)
        worst = max(worst, abs(s - math.sin(a)), abs(c - math.cos(a)))
    assert worst < 1e-9
    worst = 0.0
    for ref in (0.0, 1.0, -2.5, 3.1, 40.0):
        cr, sr = math.cos(ref), math.sin(ref)
        for d in np.linspace(-1.0, 1.0, 801):   # the planner's range: |psi - psi0| <= yaw limit
            c, s = angle_trig(ref + d, ref, cr, sr)
            worst = max(worst, abs(c - math.cos(ref + d)), abs(s - math.sin(ref + d)))
    assert worst < 1e-13
    worst = 0.0
    for d in np.linspace(-2 * math.pi, 2 * math.pi, 2001):  # the documented range
        c, s = angle_trig(1.0 + d, 1.0, math.cos(1.0), math.sin(1.0))
        worst = max(worst, abs(c - math.cos(1.0 + d)), abs(s - math.sin(1.0 + d)))
    assert worst < 5e-9   # the d/4 series' 7e-10 grows by the two double-angle steps


# -- 5. the auxiliary controller alone ---------------------------------------------------------

def aux_only(cfg, x, ref, space, att, seconds):
    kx, kd = np.asarray(cfg.aux.k_xi, float), np.asarray(cfg.aux.k_xi_dot, float)
    u = np.empty(4)
    path = []
    for _ in range(int(round(seconds / DT))):
        aux_input(x, ref, kx, kd, space, M, G, u)
        u[0] = min(max(u[0], 0.0), 2 * M * G)
        u[1] = min(max(u[1], x[3] - 0.6), x[3] + 0.6) if space == GROUND_SPACE else u[1]
        u[2:] = np.clip(u[2:], -0.6, 0.6)
        x = step(x, u, att)
        path.append(x.copy())
    return np.array(path)


def attitude_models(cfg):
    return {"instant": INSTANT_ATTITUDE.copy(),
            "second_order": attitude_transition(cfg.attitude.k_eta, cfg.attitude.k_eta_dot, DT)}


@pytest.mark.parametrize("model", ["instant", "second_order"])
def test_aux_controller_flies_to_reference(cfg, model):
    ref = np.array([0.5, -0.3, 1.2, 0.0, 0.0, 0.0])
    path = aux_only(cfg, state(z=1.0), ref, FLIGHT_SPACE, attitude_models(cfg)[model], 15.0)
    assert np.linalg.norm(path[-1, 0:3] - ref[0:3]) < 0.005
    assert np.linalg.norm(path[-1, 6:9]) < 0.005
    assert np.all(path[:, 2] > 0.9)                       # never near the ground
    assert np.all(path[:, 3] == 0.0)                      # yaw locked in Flight
    assert np.max(np.abs(path[:, 4:6])) < 0.1             # gentle tilt, well inside +-0.6
    # the PD's direction: the first move is toward the reference
    assert path[25, 0] > 0 and path[25, 1] < 0 and path[25, 2] > 1.0


@pytest.mark.parametrize("model", ["instant", "second_order"])
def test_aux_controller_on_ground_steers_toward_reference(cfg, model):
    """What the ground law gets right: roll 0, yaw turns toward the reference, drives at it."""
    ref = np.array([1.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    path = aux_only(cfg, state(), ref, GROUND_SPACE, attitude_models(cfg)[model], 2.0)
    assert np.all(path[:, 5] == 0.0)
    bearing = math.atan2(0.5, 1.0)
    assert 0.0 < path[10, 3] < bearing + 0.3        # turned left, toward the reference
    d = np.hypot(path[:, 0] - 1.0, path[:, 1] - 0.5)
    assert d[-1] < 0.6 * math.hypot(1.0, 0.5)


def test_aux_ground_law_steers_the_heading_and_compensates_gravity():
    """Ground space: roll 0; the heading turns toward the horizontal demand (reversing when it lies
    behind); the pitch acts along the heading; the thrust is the paper's m |mu + g e_z|, so with
    the heading aligned the vertical thrust balances gravity exactly."""
    u = np.empty(4)
    kx = kd = np.ones(3)
    # demand straight ahead: no turn, f cos(theta_d) = m g exactly
    aux_input(state(), np.array([1.0, 0, 0, 0, 0, 0.0]), kx, kd, GROUND_SPACE, M, G, u)
    assert u[1] == 0.0 and u[3] == 0.0
    assert u[0] * math.cos(u[2]) == pytest.approx(M * G, rel=1e-12)
    assert u[2] == pytest.approx(math.atan(1.0 / G), rel=1e-12)
    # demand to the left: turn left by atan2(0.5, 1)
    aux_input(state(), np.array([1.0, 0.5, 0, 0, 0, 0.0]), kx, kd, GROUND_SPACE, M, G, u)
    assert u[1] == pytest.approx(math.atan2(0.5, 1.0), abs=1e-12)
    assert u[0] == pytest.approx(M * math.sqrt(1.25 + G * G), rel=1e-12)
    # demand behind and slightly right: reverse (pitch back), small turn, not a U-turn
    aux_input(state(), np.array([-1.0, -0.2, 0, 0, 0, 0.0]), kx, kd, GROUND_SPACE, M, G, u)
    assert u[1] == pytest.approx(math.atan2(-0.2, -1.0) + math.pi, abs=1e-12)
    assert u[2] < 0.0
    # no demand: hold the yaw, hover thrust
    aux_input(state(psi=0.7), np.array([0, 0, 0, 0, 0, 0.0]), kx, kd, GROUND_SPACE, M, G, u)
    assert u[1] == 0.7 and u[2] == 0.0 and u[0] == pytest.approx(M * G, rel=1e-12)


@pytest.mark.parametrize("model", ["instant", "second_order"])
def test_aux_controller_drives_to_reference_on_ground(cfg, model):
    ref = np.array([1.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    path = aux_only(cfg, state(), ref, GROUND_SPACE, attitude_models(cfg)[model], 30.0)
    # the lateral demand lifts it a little while the heading turns (the paper's thrust), never
    # out of N-Ground, and it ends on the ground
    assert np.max(path[:, 2]) < 0.5 * Z_SWITCH
    assert path[-1, 2] <= GROUND_TOLERANCE
    assert np.hypot(path[-1, 0] - 1.0, path[-1, 1] - 0.5) < 0.05
    assert np.hypot(path[-1, 6], path[-1, 7]) < 0.05


# -- 6. input-space switching ------------------------------------------------------------------

@pytest.fixture(scope="module")
def planner(cfg):
    p = Planner(cfg)
    p.warmup()
    return p


def sampled_inputs(p, x, u_prev, step_):
    """The warm-start samples (K - k_aux, T, 4) as drawn with NumPy: clip(prior + coloured noise)."""
    mode, space = p.input_space(x)
    lo, hi = p.limits(x, space)
    offs = noise_offsets(p.seed, step_, p.K_pad, p.span)[:p.K]
    prior = np.clip(u_prev, lo, hi)
    idx = offs[:, None] + LANES * np.arange(4 * p.T)[None, :]
    n = p.pool[idx].astype(float).reshape(p.K, p.T, 4)
    a = p.cfg.planner.noise_corr
    # each input space samples with its own noise (planner.sigma, planner.sigma_flight)
    sigma = p.cfg.planner.sigma_flight if space == FLIGHT_SPACE else p.cfg.planner.sigma
    std = np.sqrt(np.asarray(sigma, dtype=float))
    noise = p.noise_flight if space == FLIGHT_SPACE else p.noise_ground
    eps = np.empty_like(n)
    eps[:, 0] = n[:, 0]
    for j in range(1, p.T):
        eps[:, j] = a * eps[:, j - 1] + math.sqrt(1 - a * a) * n[:, j]
    one = np.empty((p.T, 4))
    for k in (0, p.K - 1):   # sample_noise, the readable form, draws the same noise
        sample_noise(p.pool, offs[k], noise, p.T, one)
        np.testing.assert_allclose(one, eps[k] * std, rtol=1e-12, atol=1e-15)
    return np.clip(prior[None] + eps * std, lo, hi)[p.k_aux:]


def test_mode_selector_picks_the_input_space(planner):
    assert planner.input_space(state(z=0.0)) == (O_GROUND, GROUND_SPACE)
    assert planner.input_space(state(z=0.1)) == (N_GROUND, GROUND_SPACE)
    assert planner.input_space(state(z=0.2)) == (FLIGHT, FLIGHT_SPACE)


@pytest.mark.parametrize("z, space", [(0.0, GROUND_SPACE), (0.1, GROUND_SPACE), (0.6, FLIGHT_SPACE)])
def test_input_space_fixes_the_right_component(cfg, z, space):
    p = Planner(cfg)
    psi = 0.4
    x = state(x=1.0, z=z, psi=psi, vx=0.3)
    p.u_prev = np.tile([9.0, 0.2, 0.1, 0.15], (p.T, 1))   # a warm start with every component set
    U = sampled_inputs(p, x, p.u_prev, 3)
    res = p.plan(x, 2.0, 3)
    np.testing.assert_allclose(p.scored_inputs()[p.k_aux:p.K], U, rtol=0, atol=1e-12)  # what it scored
    assert res.space == space
    fixed, free = (3, 1) if space == GROUND_SPACE else (1, 3)
    assert np.all(U[:, :, fixed] == 0.0) and np.all(res.u_seq[:, fixed] == 0.0)
    assert np.all(p.u_aux[:, fixed] == 0.0)
    sigma = cfg.planner.sigma_flight if space == FLIGHT_SPACE else cfg.planner.sigma
    assert np.std(U[:, :, free]) > 0.5 * math.sqrt(sigma[free])   # sampled, with that noise
    assert np.any(res.u_seq[:, free] != 0.0)
    if space == GROUND_SPACE:   # yaw limited relative to the current heading
        assert np.all(np.abs(U[:, :, 1] - psi) <= p.yaw_step + 1e-15)
    assert np.all(np.abs(U[:, :, 2:]) <= p.angle_max)
    assert np.all((U[:, :, 0] >= p.thrust[0]) & (U[:, :, 0] <= p.thrust[1]))


# -- 7. the kernel against the NumPy oracle ----------------------------------------------------

ORACLE_STATES = [
    (state(), 0.0),                                                   # at rest, start
    (state(x=0.9, y=0.1, psi=0.2, theta=0.05, vx=0.45, vy=0.08), 2.5),  # driving
    (state(x=1.2, y=0.15, z=0.1, psi=0.1, vx=0.4, vz=-0.3, phi=0.05), 3.0),  # N-Ground, landing
    (state(x=1.7, y=0.2, z=0.45, theta=0.1, phi=-0.05, vx=0.5, vz=0.1), 4.0),  # flight, cylinder
]


@pytest.mark.parametrize("model, temperature", [("second_order", "ess"), ("instant", "ess"),
                                                ("second_order", "fixed"),
                                                ("second_order", "spread")])
def test_kernel_matches_numpy_oracle(cfg, model, temperature):
    p = Planner(with_planner(cfg, attitude_model=model, temperature=temperature,
                             w_du=(0.5, 1.0, 2.0, 3.0)), seed=5)
    seen = plan_against_the_oracle(p, ORACLE_STATES)
    assert np.all(seen)   # every term (collision, energy, rate included) was non-zero somewhere


# -- 8. determinism ----------------------------------------------------------------------------

def plan_bytes(cfg, n_steps=3):
    p = Planner(cfg)
    x = state(x=0.3, vx=0.2)
    out = []
    for s in range(n_steps):
        res = p.plan(x, s * DT, s)
        out.append(res.u_seq.tobytes() + p.costs.tobytes())
    return out


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_bit_identical_across_thread_counts(cfg, precision):
    """planner.threads = 1 and 2 give the same bits, on float64 and float32 lanes. Planner.plan()
    sets the thread count itself, so the counts are set through the config, and checked after
    each plan()."""
    cfg = with_planner(cfg, precision=precision)
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here (set NUMBA_NUM_THREADS=2 to run this test)")
    before = numba.get_num_threads()
    out, used = {}, {}
    try:
        for threads in (1, 2):
            c = with_planner(cfg, threads=threads)
            p = Planner(c)
            assert p.threads == threads
            out[threads] = plan_bytes(c)
            p.plan(state(x=0.3, vx=0.2), 0.0, 0)
            used[threads] = numba.get_num_threads()
    finally:
        numba.set_num_threads(before)
    assert used == {1: 1, 2: 2}, used   # really ran with two thread counts
    assert out[1] == out[2]


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_a_samples_bits_do_not_depend_on_its_lane_or_block(cfg, precision):
    """The SIMD kernel runs every lane through the same instructions (no scalar remainder, no
    lane-dependent path): the same noise in lane 3 of block 0 and lane 11 of block 1 (aux
    prior), and in lane 0 of block 2 and lane 7 of block 3 (warm start), gives the same cost and
    terms, bit for bit."""
    p = Planner(with_planner(cfg, K=64, k_aux=32, precision=precision))  # blocks 0-1 aux, 2-3 not
    x = state(x=1.7, z=0.3, theta=0.1, vx=0.5, vz=0.1)  # in flight near the lying cylinder
    lo, hi = p.limits(x, FLIGHT_SPACE)
    ref = p.horizon_reference(4.0)
    p.u_prev = np.tile([p.m * p.g, 0.0, 0.05, 0.02], (p.T, 1))
    aux_rollout(x, ref, p.k_xi, p.k_xi_dot, FLIGHT_SPACE, p.att, p.m, p.g, p.phys[PHYS_E], p.dt,
                p.phys[PHYS_REST_SPEED], lo, hi, p.u_aux)
    offsets = noise_offsets(p.seed, 5, p.K_pad, p.span)
    lanes = np.arange(LANES)   # a block reads its lanes side by side from its first offset:
    offsets[LANES:2 * LANES] = offsets[3] - 11 + lanes             # lane 11 of block 1 = lane 3
    offsets[3 * LANES:4 * LANES] = offsets[2 * LANES] - 7 + lanes  # lane 7 of block 3 = 0 of 2
    costs, terms = np.empty(p.K_pad), np.empty((p.K_pad, N_TERMS))
    score_samples(x, p.u_aux, p.u_prev, p.k_aux, p.pool, offsets, p.noise, p.u_last, lo, hi, ref,
                  p.w, p.obstacles, p.map_grid, p.map_geom, p.fence_edges, p.fence_bounds, p.phys,
                  p.att, p._no_disturbance,
                  costs, terms,
                  np.arange(p.K_pad // LANES), p.ft)
    for a, b in ((3, 11 + LANES), (2 * LANES, 3 * LANES + 7)):
        assert costs[a] == costs[b] and np.array_equal(terms[a], terms[b])
    assert costs[3] != costs[4] and costs[3] != costs[2 * LANES]   # other windows, other priors


def test_noise_depends_on_seed_and_step_only():
    a = noise_offsets(0, 7, 1504, 4_000_000)
    np.testing.assert_array_equal(a, noise_offsets(0, 7, 1504, 4_000_000))
    assert np.mean(a == noise_offsets(0, 8, 1504, 4_000_000)) < 0.01
    assert np.mean(a == noise_offsets(1, 7, 1504, 4_000_000)) < 0.01
    assert len(np.unique(a)) > 1490 and a.min() >= 0 and a.max() < 4_000_000 + LANES
    assert np.array_equal(a[1:LANES] - a[0], np.arange(1, LANES))   # a block's lanes side by side
    np.testing.assert_array_equal(noise_offsets(0, 7, 100, 4_000_000), a[:100])


SUBPROCESS = """
import hashlib, numpy as np
from twdrone_mav.settings import load_config
from twdrone_mav.planner.planner import Planner
import numba
p = Planner(load_config())
x = np.zeros(12); x[0] = 0.3; x[6] = 0.2
h = hashlib.sha256()
for s in range(3):
    r = p.plan(x, 0.02 * s, s)
    h.update(r.u_seq.tobytes()); h.update(p.costs.tobytes())
print(numba.get_num_threads(), h.hexdigest())
"""


def test_bit_identical_across_processes_and_thread_env(cfg):
    digests = {}
    for threads in ("1", None):
        env = dict(os.environ)
        env.pop("NUMBA_NUM_THREADS", None)
        if threads:
            env["NUMBA_NUM_THREADS"] = threads
        out = subprocess.run([sys.executable, "-c", SUBPROCESS], env=env, capture_output=True,
                             text=True, check=True, timeout=120).stdout.split()
        digests[out[0]] = out[1]
    assert "1" in digests and len(digests) == 2, digests   # really ran with two thread counts
    assert len(set(digests.values())) == 1
    h = hashlib.sha256()
    for b in plan_bytes(cfg):
        h.update(b)
    assert h.hexdigest() == digests["1"]


# -- 9. warm start -----------------------------------------------------------------------------

def test_shift_drops_first_and_repeats_last():
    u = np.arange(12.0).reshape(3, 4)
    np.testing.assert_array_equal(shift(u), [[4, 5, 6, 7], [8, 9, 10, 11], [8, 9, 10, 11]])


def test_warm_start_is_the_shifted_solution_and_warmup_keeps_it(cfg):
    p = Planner(cfg)
    x = state(x=0.5, vx=0.3)
    res = p.plan(x, 1.0, 0)
    np.testing.assert_array_equal(p.u_prev, shift(res.u_seq))
    saved = p.u_prev.copy(), p.u_last.copy(), p.past.copy()
    p.warmup()
    for now, before in zip((p.u_prev, p.u_last, p.past), saved):
        np.testing.assert_array_equal(now, before)
    # the next step from the restored warm start equals one taken without the warmup
    q = Planner(cfg)
    q.plan(x, 1.0, 0)
    np.testing.assert_array_equal(p.plan(x, 1.02, 1).u_seq, q.plan(x, 1.02, 1).u_seq)


# -- 10. the closed loop on the paper scenario -------------------------------------------------

def test_closed_loop_paper_scenario(cfg):
    r = run_closed_loop(cfg, seed=0)
    assert r.reached_goal, (r.final_distance, r.final_speed)
    assert r.final_distance < 0.1 and r.final_speed < 0.05
    assert r.collisions == 0 and min(r.min_clearance) > 0.0
    top = 0.14 + 0.05 + inflation(0.28, 0.35)   # the lying cylinder's inflated top: 0.414 m
    assert r.max_altitude > top
    assert FLIGHT in r.modes and r.modes[0] == O_GROUND and r.modes[-1] == O_GROUND


def test_packing_lays_the_arrays_out_as_documented(cfg):
    """packing's named indices give the layouts rollout_cost documents (its old literal form)."""
    p, v = cfg.planner, cfg.vehicle
    sigma = np.asarray(p.sigma, dtype=float)
    np.testing.assert_array_equal(pack_weights(p), np.concatenate(
        [p.w_xi, p.w_xi_dot, p.w_xi_term, p.w_xi_dot_term, p.w_u, [p.w_obs, p.w_energy], p.w_du,
         [0.0, 0.0, 0.0]]))   # w_reverse, w_unknown and its speed: 0 unless set_forward, set_unknown
    np.testing.assert_array_equal(pack_phys(v, p, p.lambda_, sigma), np.array(
        [v.m, v.g, v.e, p.dt, v.g * p.dt, *(p.lambda_ / (2.0 * sigma)), 1.0 / (v.m * v.g)]))
    a = p.noise_corr
    np.testing.assert_array_equal(pack_noise(np.sqrt(sigma), a),
                                  [*np.sqrt(sigma), a, math.sqrt(1.0 - a * a)])
    ref = np.array([[1.0, 2.0, 0.0, 3.0, 4.0, 5.0], [1.0, 2.0, 0.5, 3.0, 4.0, 5.0]])
    np.testing.assert_array_equal(pack_reference(ref), [[1, 2, 0, 3, 4, 5, 1], [1, 2, 0.5, 3, 4, 5, 0]])


def test_attitude_transition_rows_are_each_axis_exponential():
    """Axes with the same gains share one exponential (computed once): every row is exactly the
    expm2 of its own axis, with equal gains and with three different ones."""
    for k_eta, k_eta_dot in (((400.0,) * 3, (40.0,) * 3), ((400.0, 250.0, 90.0), (40.0, 30.0, 12.0))):
        att = attitude_transition(k_eta, k_eta_dot, 0.013)
        for i, (k, kd) in enumerate(zip(k_eta, k_eta_dot)):
            np.testing.assert_array_equal(
                att[i, :4], expm2(np.array([[0.0, 1.0], [-k, -kd]]) * 0.013).ravel())
