"""The full hybrid plant of the paper (Sec. IV), integrated at 1 kHz or finer.

- Flight: m xi_dd = f R e_z - m g e_z; M eta_dd + C eta_dot = Psi^T tau.
- Ground (both wheels down, xi_z = 0): the constraint forces of eq. (6) hold z, stop lateral
  skid and keep roll at 0. The vertical constraint is one-sided: when f R_zz > m g the drone
  lifts off at the start of that step.
- External forces (sitl.* effects: wind, rolling resistance; sitl/effects.py) enter as one
  world-frame force f_ext held over the step, beside thrust and gravity; the ground's constraint
  forces act on their sum. f_ext = 0 is the paper's plant.
- Touchdown: the step that would cross z = 0 is split at the exact contact time (bisection on the
  integrator), the impulse of eqs. (8)-(9) is applied there, and the rest of the step continues
  from the post-impact state. A rebound slower than `rest_speed` comes to rest.

Integration is RK4 with the inputs held over a step. The kernels are numba functions over a
(12,) state [xi, eta, xi_dot, eta_dot] in the paper's z-up frame.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from twdrone_mav.model.dynamics import (coriolis_matrix, ground_forces, mass_matrix, matvec,
                                        psi_matrix, rotation, solve, touchdown_velocity)
from twdrone_mav.model.obstacles import clearances, pack_obstacles

REST_SPEED = 0.01  # m/s: a rebound slower than this stays on the ground (no Zeno bouncing)
_NO_FORCE = np.zeros(3)


@njit(cache=True)
def derivative(x, f, tau, on_ground, m, g, J, f_ext):
    """dx/dt for the flight or the ground-constrained dynamics."""
    eta = x[3:6]
    eta_dot = x[9:12]
    xi_dot = x[6:9]
    R = rotation(eta)
    force = f * R[:, 2] + f_ext
    force[2] -= m * g
    acc = force / m
    P = psi_matrix(eta)
    M = mass_matrix(eta, J)
    rhs = matvec(P.T.copy(), tau) - matvec(coriolis_matrix(eta, eta_dot, J), eta_dot)
    eta_dd = np.zeros(3)
    if on_ground:
        lam1, lam2 = ground_forces(eta[0], eta_dot[0], xi_dot, force, m)
        lam1 = force[2]  # bilateral while in contact: lift-off is decided at step start
        sps, cps = math.sin(eta[0]), math.cos(eta[0])
        acc[0] += sps * lam2 / m
        acc[1] -= cps * lam2 / m
        acc[2] -= lam1 / m
        eta_dd[0:2] = solve(M[0:2, 0:2].copy(), rhs[0:2].copy())
    else:
        eta_dd[:] = solve(M, rhs)
    dx = np.empty(12)
    dx[0:3] = xi_dot
    dx[3:6] = eta_dot
    dx[6:9] = acc
    dx[9:12] = eta_dd
    return dx


@njit(cache=True)
def rk4(x, f, tau, on_ground, m, g, J, h, f_ext):
    k1 = derivative(x, f, tau, on_ground, m, g, J, f_ext)
    k2 = derivative(x + 0.5 * h * k1, f, tau, on_ground, m, g, J, f_ext)
    k3 = derivative(x + 0.5 * h * k2, f, tau, on_ground, m, g, J, f_ext)
    k4 = derivative(x + h * k3, f, tau, on_ground, m, g, J, f_ext)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit(cache=True)
def project_ground(x):
    """Enforce the ground constraints exactly (removes the integrator's drift)."""
    x[2] = 0.0
    x[8] = 0.0
    x[5] = 0.0
    x[11] = 0.0
    c, s = math.cos(x[3]), math.sin(x[3])
    v = c * x[6] + s * x[7]
    x[6] = v * c
    x[7] = v * s


@njit(cache=True)
def lifts_off(x, f, m, g, f_ext):
    """True when the one-sided constraint would pull the drone down (lambda_1 > 0)."""
    return f * math.cos(x[4]) * math.cos(x[5]) + f_ext[2] - m * g > 0.0


@njit(cache=True)
def plant_step(x, on_ground, f, tau, m, g, J, e, h, rest_speed, f_ext):
    """Advance the state by h. Returns (x_next, on_ground, touched_down, contact_speed)."""
    if on_ground and lifts_off(x, f, m, g, f_ext):
        on_ground = False
    if on_ground:
        xn = rk4(x, f, tau, True, m, g, J, h, f_ext)
        project_ground(xn)
        return xn, True, False, 0.0
    xn = rk4(x, f, tau, False, m, g, J, h, f_ext)
    if xn[2] >= 0.0:
        return xn, False, False, 0.0
    # The step crosses the ground: find the contact time by bisection on the integrator.
    lo, hi = 0.0, h
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if rk4(x, f, tau, False, m, g, J, mid, f_ext)[2] >= 0.0:
            lo = mid
        else:
            hi = mid
    xc = rk4(x, f, tau, False, m, g, J, lo, f_ext)
    contact_speed = -xc[8]
    xc[6:9] = touchdown_velocity(xc[6:9].copy(), xc[3:6], e)
    xc[2] = 0.0
    xc[5] = 0.0   # eta+ = T3 eta-
    xc[11] = 0.0  # eta_dot+ = T3 eta_dot-
    rest = h - lo
    if xc[8] < rest_speed:
        project_ground(xc)
        if lifts_off(xc, f, m, g, f_ext):
            return rk4(xc, f, tau, False, m, g, J, rest, f_ext), False, True, contact_speed
        xn = rk4(xc, f, tau, True, m, g, J, rest, f_ext)
        project_ground(xn)
        return xn, True, True, contact_speed
    return rk4(xc, f, tau, False, m, g, J, rest, f_ext), False, True, contact_speed


class Plant:
    """The simulated vehicle: state, contact mode, collisions and a clock.

    `step(f, tau)` advances one plant step with thrust f (N, clipped to [0, thrust_max]) and body
    torque tau (N m, FLU, clipped to +-torque_max). Collisions with the inflated obstacles are
    checked after every step: `collisions` counts entries, `min_clearance` keeps the closest
    approach per obstacle.

    `effects` (sitl.effects.Effects, or None for the paper's plant) turns the commanded thrust and
    torque into what the actuators deliver, adds the external force, and makes the telemetry
    (`telemetry()`: what the autopilot's estimator reports, noisy and late).
    """

    def __init__(self, vehicle, obstacles=(), dt=0.001, x0=None, rest_speed=REST_SPEED,
                 effects=None, motion=None):
        self.vehicle = vehicle
        self.m, self.g, self.e = vehicle.m, vehicle.g, vehicle.e
        self.J = np.array(vehicle.J, dtype=float)
        self.thrust_max = vehicle.thrust_max
        self.torque_max = np.array(vehicle.torque_max, dtype=float)
        self.dt = dt
        self.rest_speed = rest_speed
        self.obstacles = pack_obstacles(obstacles, vehicle.d, vehicle.l)
        # the shapes themselves (no inflation): what a sensor sees (sitl/sensors.py)
        self.world_rows = pack_obstacles(obstacles, 0.0, 0.0)
        self.motion = motion   # sitl.world.WorldMotion: the obstacles that move, or None
        self.x = np.zeros(12) if x0 is None else np.array(x0, dtype=float)
        self.on_ground = self._start_contact()
        self.t = 0.0
        self.steps = 0
        self.touchdowns = 0
        self.collisions = 0
        self.in_collision = False
        self.min_clearance = np.full(len(self.obstacles), np.inf)
        self._clearance = np.full(len(self.obstacles), np.inf)
        self.max_altitude = float(self.x[2])
        self.flight_time = 0.0
        self.ground_time = 0.0
        self.effects = effects
        self.thrust = 0.0
        self._check_obstacles()
        if effects is not None:
            effects.start(self)

    def _inputs(self, f, tau):
        """(thrust, torque, external force) of a step: the commands clamped to the vehicle's
        limits, then the effects (lag, scales, wind); self.thrust the rotors' (the battery's load)."""
        f = min(max(float(f), 0.0), self.thrust_max)
        # np.clip's own two ufuncs, without its Python wrapper (this runs 1000 times a second)
        tau = np.minimum(np.maximum(np.asarray(tau, dtype=float), -self.torque_max), self.torque_max)
        f_ext = _NO_FORCE
        if self.effects is not None:
            f, tau, f_ext = self.effects.forces(self, f, tau)
        self.thrust = f
        return f, tau, f_ext

    def step(self, f, tau):
        """Advance one plant step; returns True when this step entered an obstacle."""
        f, tau, f_ext = self._inputs(f, tau)
        was_ground = self.on_ground
        self.x, self.on_ground, touched, _ = plant_step(
            self.x, self.on_ground, f, tau, self.m, self.g, self.J, self.e, self.dt, self.rest_speed,
            f_ext)
        self.touchdowns += int(touched)
        return self._account(was_ground)

    def come_to_rest(self, x) -> None:
        """The vehicle crashed at state x: it lies on the ground below it, still, from now on
        (rest() steps it)."""
        x = np.array(x, dtype=float)
        x[2] = min(x[2], 0.0)
        x[6:12] = 0.0
        self.x, self.on_ground, self.thrust = x, True, 0.0

    def rest(self) -> None:
        """A step of a vehicle that lies still (crashed): only time goes on."""
        self._account(True)

    def _account(self, was_ground: bool) -> int:
        """After a step: time, ground and flight time, altitude, the effects' record; the
        collisions entered (what step() returns)."""
        self.steps += 1
        self.t = self.steps * self.dt
        if was_ground and self.on_ground:
            self.ground_time += self.dt
        else:
            self.flight_time += self.dt
        self.max_altitude = max(self.max_altitude, float(self.x[2]))
        if self.effects is not None:
            self.effects.record(self)
        if self.motion is not None and self.motion.moving:   # where they are after this step
            self.motion.update(self.obstacles, self.t)
            self.motion.update(self.world_rows, self.t)
        return self._check_obstacles()

    def telemetry(self):
        """(state (12,), body rates (3,) FLU) as the vehicle reports them: exact for the paper's
        plant, through the estimator (noise, delay) with effects."""
        if self.effects is not None:
            return self.effects.telemetry(self)
        return self.x.copy(), self.body_rates()

    def _start_contact(self):
        """Whether the start state x stands on the ground (then made to satisfy the constraints)."""
        on = bool(self.x[2] <= 0.0 and self.x[8] <= 0.0)
        if on:
            project_ground(self.x)
        return on

    def touching(self):
        """[(obstacle index, signed clearance < 0)] of the obstacles the vehicle is in now."""
        return [(int(i), float(self._clearance[i])) for i in np.flatnonzero(self._clearance < 0.0)]

    def _check_obstacles(self):
        entered = False
        clearances(self.x[0], self.x[1], self.x[2], self.obstacles, self._clearance)
        self.min_clearance = np.minimum(self.min_clearance, self._clearance)
        inside = bool(self.touching())   # the plant's own contact rule (MuJoCo: its contacts)
        if inside and not self.in_collision:
            self.collisions += 1
            entered = True
        self.in_collision = inside
        return entered

    # Convenience views (copies: the plant owns its state).
    @property
    def xi(self):
        return self.x[0:3].copy()

    @property
    def eta(self):
        return self.x[3:6].copy()

    @property
    def xi_dot(self):
        return self.x[6:9].copy()

    @property
    def eta_dot(self):
        return self.x[9:12].copy()

    def body_rates(self):
        """Omega = Psi(eta) eta_dot (FLU)."""
        return matvec(psi_matrix(self.x[3:6]), self.x[9:12])

    def ground_lambda(self, f):
        """[lambda_1, lambda_2] the ground would exert now under thrust f (0, 0 in the air)."""
        if not self.on_ground:
            return 0.0, 0.0
        R = rotation(self.x[3:6])
        force = f * R[:, 2]
        force[2] -= self.m * self.g
        return ground_forces(self.x[3], self.x[9], self.x[6:9], force, self.m)
